#!/usr/bin/env bash
# Build two outside FMU checkers from their public sources and run them on every FMU in fmus/.
# Run by hand (not in CI: it fetches from GitHub):
#
#     bash bench/external_checkers.sh DEST [FMU_DIR]      # FMU_DIR defaults to fmus/
#     bash bench/external_checkers.sh DEST fmus/portable   # the portable FMUs (docs/portable.md)
#     bash bench/external_checkers.sh DEST fmus/portable/fmi3   # FMI 3.0: fmusim (the checker
#                                                               # is FMI 1.0/2.0 only)
#
#   fmusim      the Modelica Reference-FMUs' simulator, C version, tag v0.0.39
#               (https://github.com/modelica/Reference-FMUs), against Debian's libxml2-dev,
#               zlib1g-dev, libminizip-dev and libsundials-dev
#   fmuCheck    the FMU Compliance Checker (https://github.com/modelica-tools/FMUComplianceChecker),
#               master at c704b98 (its last commit; the 2.0.4 tag fetches FMI Library from
#               svn.jmodelica.org, which is gone), which fetches and builds FMI Library 2.0.3
#               (https://github.com/modelon-community/fmi-library) itself
#
# Both land in DEST/bin; sources and build trees in DEST/src and DEST/build; the runs' outputs
# in DEST/out/<FMU>.*. Every FMU is run from a bare environment (env -i PATH=/usr/bin:/bin),
# as the FMUs promise to need nothing set up in the host:
#   fmusim   --interface-type cs --stop-time 0.5 --output-interval 1e-3   (co-simulation, 1 ms)
#   fmuCheck -k cs -h 1e-3 -s 0.5 -l 3                                     (its CS test)
# and a summary is printed: exit codes, the last time fmusim wrote, the checker's
# "N Warning(s)" / "N Error(s)". The script's exit code is 0 only if every run exited 0 and
# the checker reported 0 warnings and 0 errors for every FMU.
#
# Already-built tools in DEST/bin are reused (delete them to rebuild). Needs: git, cmake,
# a C/C++ compiler and make, and the apt packages above (installed if missing, with sudo
# when not root). Debian 12 was the test bed (SUNDIALS 6.4, CMake 3.25, GCC 12).
#
# Without access to github.com, clone from mirrors with git's URL rewriting, which also
# reaches the checker's CMake clone of FMI Library, e.g.
#   GIT_CONFIG_COUNT=1 GIT_CONFIG_KEY_0=url.file:///mirrors/fmi-library.git.insteadOf \
#   GIT_CONFIG_VALUE_0=https://github.com/modelon-community/fmi-library.git bash bench/external_checkers.sh DEST
set -euo pipefail

usage() { echo "usage: $0 DEST [FMU_DIR]" >&2; exit 2; }
[ $# -ge 1 ] && [ $# -le 2 ] || usage
ROOT=$(cd "$(dirname "$0")/.." && pwd)
mkdir -p "$1"
DEST=$(cd "$1" && pwd)
FMU_DIR=$(cd "${2:-$ROOT/fmus}" && pwd)
BIN=$DEST/bin SRC=$DEST/src BUILD=$DEST/build OUT=$DEST/out
mkdir -p "$BIN" "$SRC" "$BUILD" "$OUT"
JOBS=$(nproc 2>/dev/null || echo 2)

RF_URL=https://github.com/modelica/Reference-FMUs.git
RF_TAG=v0.0.39
CHK_URL=https://github.com/modelica-tools/FMUComplianceChecker.git
CHK_COMMIT=c704b983b979f57681a5322889360b7688248088
# FMI Library (fmi-library 2.0.3, a CMake 2.8 project) under CMake >= 4, which refuses
# cmake_minimum_required < 3.5 unless told (the variable is also read from the environment,
# so it reaches the checker's ExternalProject build of FMI Library); older CMake ignores it
export CMAKE_POLICY_VERSION_MINIMUM=3.5

log() { printf '\n== %s\n' "$*"; }

# ---- packages --------------------------------------------------------------------------------
PKGS="libxml2-dev zlib1g-dev libminizip-dev libsundials-dev git cmake make gcc g++"
missing=""
for p in $PKGS; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep "ok installed" >/dev/null || missing="$missing $p"
done
if [ -n "$missing" ]; then
  log "installing:$missing"
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO=sudo
  # shellcheck disable=SC2086
  $SUDO apt-get install -y -qq --no-install-recommends $missing || \
    { $SUDO apt-get update -qq && $SUDO apt-get install -y -qq --no-install-recommends $missing; }
fi

# ---- fmusim ------------------------------------------------------------------------------------
if [ ! -x "$BIN/fmusim" ]; then
  log "fmusim: Reference-FMUs $RF_TAG"
  if [ ! -d "$SRC/Reference-FMUs/.git" ]; then
    git -c advice.detachedHead=false clone --quiet --depth 1 --branch "$RF_TAG" "$RF_URL" \
      "$SRC/Reference-FMUs"
  fi
  # Not its CMake project: fmusim/CMakeLists.txt links static libraries from
  # build/{cvode,libxml2,zlib}-<platform>/install, which build/build_*.py download and build
  # (CVODE 7.3.0, libxml2, zlib 1.3.1, whose contrib/minizip sources it also compiles in).
  # Here the same sources (the list in fmusim/CMakeLists.txt) are compiled against Debian's
  # libxml2, minizip (the same contrib/minizip code, as libminizip), zlib and SUNDIALS.
  cd "$SRC/Reference-FMUs"
  sources="fmusim/FMI1CSSimulation.c fmusim/FMI1MESimulation.c fmusim/FMI2CSSimulation.c
    fmusim/FMI2MESimulation.c fmusim/FMI3CSSimulation.c fmusim/FMI3MESimulation.c fmusim/FMICVode.c
    fmusim/FMIEuler.c fmusim/FMIModelDescription.c fmusim/FMIRecorder.c fmusim/FMISimulation.c
    fmusim/FMIStaticInput.c fmusim/FMIUtil.c fmusim/FMIZip.c fmusim/csv.c fmusim/fmusim.c
    fmusim/miniunzip.c src/FMI.c src/FMI1.c src/FMI2.c src/FMI3.c
    src/structured_variable_name.yy.c src/structured_variable_name.tab.c"
  defines=(-DFMUSIM_VERSION="\"${RF_TAG#v}\"")
  # fmusim is written for SUNDIALS 7 (SUNContext_Create(SUN_COMM_NULL, ...)); Debian 12 has
  # 6.4, whose SUNContext_Create takes a void* communicator and has no SUN_COMM_NULL
  if ! grep -rqs "SUN_COMM_NULL" /usr/include/sundials/; then
    defines+=(-DSUN_COMM_NULL=NULL)
  fi
  sundials_libs=(-lsundials_cvode -lsundials_nvecserial -lsundials_sunmatrixdense
                 -lsundials_sunlinsoldense)
  if ls /usr/lib/*/libsundials_core.* /usr/lib/libsundials_core.* >/dev/null 2>&1; then
    sundials_libs+=(-lsundials_core)        # SUNDIALS >= 7 splits its core into this library
  fi
  # shellcheck disable=SC2086
  ${CC:-cc} -O2 -o "$BIN/fmusim" -Ifmusim -Iinclude -I/usr/include/libxml2 \
    -I/usr/include/minizip "${defines[@]}" $sources \
    -lxml2 -lminizip -lz "${sundials_libs[@]}" -ldl -lm >"$BUILD/fmusim-build.log" 2>&1 \
    || { tail -40 "$BUILD/fmusim-build.log"; exit 1; }
  cd - >/dev/null
fi
"$BIN/fmusim" --version

# ---- FMU Compliance Checker ---------------------------------------------------------------------
CHECKER=$BIN/fmuCheck.linux64
if [ ! -x "$CHECKER" ]; then
  log "FMU Compliance Checker ${CHK_COMMIT:0:7} (+ FMI Library 2.0.3, fetched by its CMake)"
  if [ ! -d "$SRC/FMUComplianceChecker/.git" ]; then
    git clone --quiet "$CHK_URL" "$SRC/FMUComplianceChecker"
  fi
  git -C "$SRC/FMUComplianceChecker" -c advice.detachedHead=false checkout --quiet "$CHK_COMMIT"
  # BUILD.md's build; the install prefix is where fmuCheck.linux64 goes
  cmake -S "$SRC/FMUComplianceChecker" -B "$BUILD/FMUComplianceChecker" -DCMAKE_BUILD_TYPE=Release \
    -DFMUCHK_INSTALL_PREFIX="$BIN" >"$BUILD/checker-configure.log" 2>&1 \
    || { tail -40 "$BUILD/checker-configure.log"; exit 1; }
  cmake --build "$BUILD/FMUComplianceChecker" --target install --parallel "$JOBS" \
    >"$BUILD/checker-build.log" 2>&1 || { tail -60 "$BUILD/checker-build.log"; exit 1; }
fi
"$CHECKER" -v 2>&1 | head -3 || true

# ---- run both on every FMU -------------------------------------------------------------------
shopt -s nullglob
fmus=("$FMU_DIR"/*.fmu)
[ ${#fmus[@]} -gt 0 ] || { echo "no FMUs in $FMU_DIR (run python build.py)" >&2; exit 1; }
BARE=(env -i PATH=/usr/bin:/bin)
failed=0
rows=()
for fmu in "${fmus[@]}"; do
  name=$(basename "$fmu" .fmu)
  log "$name"
  rm -f "$OUT/$name".fmusim.* "$OUT/$name".checker.*
  set +e
  "${BARE[@]}" "$BIN/fmusim" --interface-type cs --stop-time 0.5 --output-interval 1e-3 \
    --log-level warning --output-file "$OUT/$name.fmusim.csv" "$fmu" >"$OUT/$name.fmusim.log" 2>&1
  sim_rc=$?
  rm -rf "$OUT/tmp-$name"; mkdir -p "$OUT/tmp-$name"
  "${BARE[@]}" "$CHECKER" -k cs -h 1e-3 -s 0.5 -l 3 -t "$OUT/tmp-$name" \
    -o "$OUT/$name.checker.csv" -e "$OUT/$name.checker.log" "$fmu" >/dev/null 2>&1
  chk_rc=$?
  set -e
  rm -rf "$OUT/tmp-$name"
  last_time="" rows_written=0
  if [ -s "$OUT/$name.fmusim.csv" ]; then
    last_time=$(tail -n 1 "$OUT/$name.fmusim.csv" | cut -d, -f1)
    rows_written=$(($(wc -l <"$OUT/$name.fmusim.csv") - 1))
  fi
  warnings=$(grep -Eo '[0-9]+ Warning\(s\)' "$OUT/$name.checker.log" 2>/dev/null | grep -Eo '^[0-9]+' || echo "?")
  errors=$(grep -Eo '[0-9]+ Error\(s\)' "$OUT/$name.checker.log" 2>/dev/null | grep -Eo '^[0-9]+' || echo "?")
  echo "fmusim: exit $sim_rc, $rows_written rows to t = ${last_time:-?}"
  [ ! -s "$OUT/$name.fmusim.log" ] || tail -n 5 "$OUT/$name.fmusim.log"
  echo "checker: exit $chk_rc, $warnings Warning(s) $errors Error(s)"
  if [ "$sim_rc" -ne 0 ] || [ "$chk_rc" -ne 0 ] || [ "$warnings" != 0 ] || [ "$errors" != 0 ]; then
    failed=1
    grep -E '^\[(WARNING|ERROR|FATAL)\]' "$OUT/$name.checker.log" | head -10 || true
  fi
  rows+=("$(printf '| %-20s | %4s | %5s | %-6s | %4s | %s / %s |' "$name" "$sim_rc" \
    "$rows_written" "${last_time:-?}" "$chk_rc" "$warnings" "$errors")")
done

log "summary ($FMU_DIR; outputs and logs in $OUT)"
echo "| FMU                  | fmusim exit | rows | last t | checker exit | warnings / errors |"
echo "|---|---|---|---|---|---|"
printf '%s\n' "${rows[@]}"
if [ "$failed" -ne 0 ]; then
  echo "some runs failed or the checker reported warnings/errors (logs in $OUT)"
  exit 1
fi
echo "all FMUs: fmusim exit 0; checker exit 0 with 0 Warning(s) 0 Error(s)"
