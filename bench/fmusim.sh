#!/usr/bin/env bash
# Build the Modelica Reference-FMUs' fmusim from its public source and check our serialized FMU
# states through it: fmusim's --final-fmu-state-file / --initial-fmu-state-file, for the plant
# and a controller, FMI 2.0 and 3.0, Python and portable (C) FMUs. Run by hand (not in CI: it
# fetches from GitHub; fmusim builds in about 6 s on 2 cores, the FMUs in about 25 s, the runs
# take about 1.5 min):
#
#     bash bench/fmusim.sh DEST
#     FMU_DIR=/tmp/fmus bash bench/fmusim.sh DEST      # FMUs already built (python build.py fmus)
#
#   fmusim  https://github.com/modelica/Reference-FMUs, tag v0.0.39 (commit c8d4e6d9, its last
#           release with fmusim: v0.0.40 removed it), fmusim/CMakeLists.txt unchanged, built
#           through a wrapper CMake project (DEST/fmusim-build/wrapper, written by this script)
#           against Debian's libxml2-dev, zlib1g-dev, libminizip-dev and libsundials-dev in
#           place of the static builds that its build/build_{cvode,libxml2,zlib}.py download:
#           zlib's contrib/minizip sources are replaced by Debian's libminizip (the same code),
#           and on SUNDIALS 6 (Debian 12: 6.4.1; fmusim is written for CVODE 7.3) with
#           -DSUN_COMM_NULL=NULL (SUNDIALS 6's SUNContext_Create takes a void* communicator;
#           7 has SUNComm and SUN_COMM_NULL). CVODE is used only by fmusim's Model Exchange
#           runs, never by the co-simulation runs here.
#   Two binaries: DEST/bin/fmusim-upstream (the tag as is) and DEST/bin/fmusim (the tag plus
#   DEST/fmusim-build/patches/fmusim-free-fmu-state.patch, applied to a copy of FMIUtil.c in
#   the build tree). v0.0.39's FMISaveFMUStateToFile and FMIRestoreFMUStateFromFile call
#   FMI2FreeFMUstate / FMI3FreeFMUState with the state itself instead of its address (the
#   argument is fmi2FMUstate* / fmi3FMUState*; a void* converts silently): a strict FMU then
#   reads the state's first bytes as the state pointer and refuses it (ours: "fmi2FreeFMUstate:
#   not an FMU state of this instance ..."), so fmusim exits 3 after writing the state file,
#   and a restored run stops before its first step. The patch passes &FMUState. The
#   round trips run with the patched binary; the upstream one is run once per kind for the
#   record (expected: exit 3 with that message; not a failure of this script).
#
# Each FMU kind (python: the FMUs of FMU_DIR and FMU_DIR/fmi3; portable: FMU_DIR/portable and
# FMU_DIR/portable/fmi3), from a bare environment (env -i PATH=/usr/bin:/bin), co-simulation:
#   full  fmusim --stop-time 2 --output-file full.csv X.fmu
#   a     fmusim --stop-time 1 --final-fmu-state-file s.bin --output-file a.csv X.fmu
#   b     fmusim --start-time 1 --stop-time 2 --initial-fmu-state-file s.bin --output-file b.csv X.fmu
# all with --interface-type cs --output-interval H; the controller also with --input-file
# (a generated CSV of its 8 inputs over 0..2 s: a speed ramp, wingbeat means, the wing phase psi
# at 26 Hz, so that its half-wingbeat updates and integrators run; with constant inputs its
# outputs are constant). b's rows (t in [1, 2]) must equal full's rows at t >= 1 within TOL.
# H = 2^-10 s (GRID, the check): fmusim's communication points are start + n H, exact in
# binary for this H, so the resumed run steps exactly as the uninterrupted one and is expected
# bit-identical. H = 1e-3 s (GRID_INFO, for information, not checked): 1000 x 1e-3 = 1 but
# 1001 x 1e-3 != 1 + 1e-3, so the resumed run's steps differ from the uninterrupted one's by an
# ulp and the outputs by up to ~1e-12.
# Refusals, per kind: the controller's state into the plant and the plant's state truncated to
# half: fmusim must exit with an error (1..127, not a signal), the FMU logging why.
#
# Variables:
#   RF_REPO    where to get Reference-FMUs (default the GitHub URL above; a local git dir, e.g.
#              a bare mirror, is read with git archive)
#   RF_TAG     the tag (default v0.0.39)
#   FMU_DIR    use these FMUs instead of building them (python build.py fmus --dest a temporary
#              folder, with the design of fmus/design)
#   PYTHON     the Python with fwmav_fmu (default .venv/bin/python of the clone)
#   TOL        the largest |b - full| accepted on the GRID runs (default 1e-12)
#
# Already-built fmusim binaries in DEST/bin are reused (delete them to rebuild). Needs git, cmake
# (>= 3.17), a C compiler, make or ninja, patch and the apt packages above (installed if missing,
# with sudo when not root). Debian 12 was the test bed (CMake 3.25, GCC 12, SUNDIALS 6.4.1,
# libxml2 2.9.14, zlib 1.2.13, minizip 1.1). Outputs in DEST/out/fmusim/<kind>_<model>.*.
# Exit code 0 only if every round trip matched within TOL and every refusal was an error exit.
set -euo pipefail

usage() { echo "usage: $0 DEST" >&2; exit 2; }
[ $# -eq 1 ] || usage
ROOT=$(cd "$(dirname "$0")/.." && pwd)
mkdir -p "$1"
DEST=$(cd "$1" && pwd)
BIN=$DEST/bin SRC=$DEST/src/Reference-FMUs BUILD=$DEST/fmusim-build OUT=$DEST/out/fmusim
mkdir -p "$BIN" "$SRC" "$BUILD" "$OUT"
RF_REPO=${RF_REPO:-https://github.com/modelica/Reference-FMUs.git}
RF_TAG=${RF_TAG:-v0.0.39}
PYTHON=${PYTHON:-$ROOT/.venv/bin/python}
[ -x "$PYTHON" ] || PYTHON=python3
TOL=${TOL:-1e-12}
GRID=0.0009765625   # 2^-10 s
GRID_INFO=0.001
FMUSIM=$BIN/fmusim UPSTREAM=$BIN/fmusim-upstream

log() { printf '\n== %s\n' "$*"; }

# ---- packages --------------------------------------------------------------------------------
PKGS="libxml2-dev zlib1g-dev libminizip-dev libsundials-dev git cmake make gcc patch"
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
if [ ! -f "$SRC/fmusim/fmusim.c" ]; then
  log "Reference-FMUs $RF_TAG from $RF_REPO"
  if [ -d "$RF_REPO" ]; then
    gitdir=$RF_REPO
  else
    gitdir=$DEST/src/Reference-FMUs.git
    [ -d "$gitdir" ] || git clone --quiet --bare --depth 1 --branch "$RF_TAG" "$RF_REPO" "$gitdir"
  fi
  # fmusim needs only these (a partial mirror may lack fmusim-gui's large files)
  git --git-dir="$gitdir" archive "$RF_TAG" -- fmusim include src | tar -x -C "$SRC"
  git --git-dir="$gitdir" rev-parse "$RF_TAG^{commit}" >"$SRC/COMMIT"
fi
[ ! -f "$SRC/COMMIT" ] || echo "Reference-FMUs $RF_TAG at $(cat "$SRC/COMMIT")"

mkdir -p "$BUILD/wrapper" "$BUILD/patches"
cat >"$BUILD/wrapper/CMakeLists.txt" <<'EOF'
# fmusim (Reference-FMUs/fmusim/CMakeLists.txt, unchanged) against Debian's libraries instead of
# the static builds that build/build_{cvode,libxml2,zlib}.py download into build/*/install.
cmake_minimum_required(VERSION 3.17)
project(fmusim-debian C)
set(RF_SRC "" CACHE PATH "Reference-FMUs source tree")
set(FMI_ARCHITECTURE x86_64 CACHE STRING "")
add_subdirectory(${RF_SRC}/fmusim fmusim)

find_package(LibXml2 REQUIRED)
find_package(ZLIB REQUIRED)
find_path(MINIZIP_INCLUDE_DIR unzip.h PATH_SUFFIXES minizip REQUIRED)
find_library(MINIZIP_LIBRARY minizip REQUIRED)
find_path(SUNDIALS_INCLUDE_DIR cvode/cvode.h REQUIRED)
find_library(SUNDIALS_CVODE sundials_cvode REQUIRED)
find_library(SUNDIALS_CORE sundials_core)          # SUNDIALS >= 7 only
file(STRINGS ${SUNDIALS_INCLUDE_DIR}/sundials/sundials_config.h _v REGEX "define SUNDIALS_VERSION ")
message(STATUS "SUNDIALS: ${_v}")

# the sources minus zlib's contrib/minizip (from a zlib 1.3.1 source tree): Debian's libminizip
get_target_property(_srcs fmusim SOURCES)
list(FILTER _srcs EXCLUDE REGEX "contrib/minizip")
target_include_directories(fmusim PRIVATE ${MINIZIP_INCLUDE_DIR} ${LIBXML2_INCLUDE_DIRS} ${SUNDIALS_INCLUDE_DIR})
set(_libs ${LIBXML2_LIBRARIES} ${MINIZIP_LIBRARY} ${ZLIB_LIBRARIES} ${SUNDIALS_CVODE})
if (SUNDIALS_CORE)
  list(APPEND _libs ${SUNDIALS_CORE})
else ()
  # SUNDIALS 6 (Debian 12: 6.4.1): SUNContext_Create(void* comm, ...), no SUN_COMM_NULL
  # (7: SUNComm comm)
  target_compile_definitions(fmusim PRIVATE SUN_COMM_NULL=NULL)
endif ()
set_property(TARGET fmusim PROPERTY LINK_LIBRARIES ${_libs} ${CMAKE_DL_LIBS} m)

# Optional patches to fmusim's sources (each a -p1 diff against the Reference-FMUs tree),
# applied to copies in the build tree: the source tree stays as fetched.
set(FMUSIM_PATCHES "" CACHE STRING "patch files to apply to copies of the sources")
foreach (_patch ${FMUSIM_PATCHES})
  file(STRINGS ${_patch} _targets REGEX "^\\+\\+\\+ b/")
  foreach (_t ${_targets})
    string(REGEX REPLACE "^\\+\\+\\+ b/([^\t ]+).*" "\\1" _rel "${_t}")
    get_filename_component(_name ${_rel} NAME)
    if (NOT EXISTS ${CMAKE_BINARY_DIR}/patched/${_rel})
      configure_file(${RF_SRC}/${_rel} ${CMAKE_BINARY_DIR}/patched/${_rel} COPYONLY)
    endif ()
    list(TRANSFORM _srcs REPLACE "(^|.*/)${_name}$" ${CMAKE_BINARY_DIR}/patched/${_rel})
  endforeach ()
  execute_process(COMMAND patch -p1 --forward --quiet -i ${_patch}
                  WORKING_DIRECTORY ${CMAKE_BINARY_DIR}/patched RESULT_VARIABLE _rc)
  if (NOT _rc EQUAL 0)
    message(FATAL_ERROR "${_patch} does not apply")
  endif ()
  message(STATUS "applied ${_patch}")
endforeach ()
set_property(TARGET fmusim PROPERTY SOURCES ${_srcs})
EOF
cat >"$BUILD/patches/fmusim-free-fmu-state.patch" <<'EOF'
--- a/fmusim/FMIUtil.c
+++ b/fmusim/FMIUtil.c
@@ -627,12 +627,12 @@
      case FMIMajorVersion2:
          CALL(FMI2DeSerializeFMUstate(S, serializedFMUState, serializedFMUStateSize, &FMUState));
          CALL(FMI2SetFMUstate(S, FMUState));
-         CALL(FMI2FreeFMUstate(S, FMUState));
+         CALL(FMI2FreeFMUstate(S, &FMUState));
          break;
      case FMIMajorVersion3:
          CALL(FMI3DeserializeFMUState(S, serializedFMUState, serializedFMUStateSize, &FMUState));
          CALL(FMI3SetFMUState(S, FMUState));
-         CALL(FMI3FreeFMUState(S, FMUState));
+         CALL(FMI3FreeFMUState(S, &FMUState));
          break;
      default:
          // TODO: log message
@@ -700,9 +700,9 @@
     free(serializedFMUState);
 
     if (S->fmiMajorVersion == FMIMajorVersion2) {
-        CALL(FMI2FreeFMUstate(S, FMUState));
+        CALL(FMI2FreeFMUstate(S, &FMUState));
     } else {
-        CALL(FMI3FreeFMUState(S, FMUState));
+        CALL(FMI3FreeFMUState(S, &FMUState));
     }
 
 TERMINATE:
EOF

build_fmusim() {  # NAME VERSION [PATCH]: DEST/fmusim-build/build-NAME -> DEST/bin/...
  local name=$1 version=$2 patches=${3:-} target
  target=$BIN/fmusim; [ "$name" = fixed ] || target=$BIN/fmusim-$name
  [ ! -x "$target" ] || return 0
  log "fmusim ($name): cmake in $BUILD/build-$name"
  local generator=() start
  ! command -v ninja >/dev/null || generator=(-G Ninja)
  start=$(date +%s.%N)
  rm -rf "$BUILD/build-$name"
  cmake -S "$BUILD/wrapper" -B "$BUILD/build-$name" "${generator[@]}" -DCMAKE_BUILD_TYPE=Release \
    -DRF_SRC="$SRC" -DFMUSIM_VERSION="\"$version\"" -DFMUSIM_PATCHES="$patches" \
    >"$BUILD/configure-$name.log" 2>&1 || { tail -40 "$BUILD/configure-$name.log"; exit 1; }
  cmake --build "$BUILD/build-$name" --parallel "$(nproc 2>/dev/null || echo 2)" \
    >"$BUILD/build-$name.log" 2>&1 || { grep -m 20 -A 5 "error" "$BUILD/build-$name.log"; exit 1; }
  install -m 755 "$BUILD/build-$name/fmusim/fmusim" "$target"
  echo "built $target in $(printf '%.1f' "$(echo "$(date +%s.%N) - $start" | bc)") s"
}
build_fmusim upstream "${RF_TAG#v}"
build_fmusim fixed "${RF_TAG#v}+free-fmu-state-fix" "$BUILD/patches/fmusim-free-fmu-state.patch"
"$UPSTREAM" --version
"$FMUSIM" --version

# ---- the FMUs ----------------------------------------------------------------------------------
if [ -z "${FMU_DIR:-}" ]; then
  FMU_DIR=$(mktemp -d /tmp/fmusim_fmus.XXXXXX)
  trap 'rm -rf "$FMU_DIR"' EXIT
  [ -f "$ROOT/fmus/design/gain_schedule.json" ] || \
    { echo "no design in $ROOT/fmus/design: run python build.py design" >&2; exit 1; }
  cp -r "$ROOT/fmus/design" "$FMU_DIR/"
  log "our FMUs: python build.py fmus --dest $FMU_DIR --quiet"
  start=$(date +%s)
  (cd "$ROOT" && "$PYTHON" build.py fmus --dest "$FMU_DIR" --quiet >"$OUT/build-fmus.log" 2>&1) \
    || { tail -30 "$OUT/build-fmus.log"; exit 1; }
  echo "built in $(( $(date +%s) - start )) s"
fi
FMU_DIR=$(cd "$FMU_DIR" && pwd)

# the controller's inputs over 0..2 s on the finer grid (fmusim interpolates continuous inputs)
"$PYTHON" - "$OUT/controller_input.csv" <<'EOF'
import math, sys
names = ["vx_ref", "u_mean", "w_mean", "q_mean", "chi_mean", "vx_mean", "vz_mean", "psi"]
with open(sys.argv[1], "w") as f:
    f.write(",".join(["time"] + names) + "\n")
    for n in range(2 * 4096 + 1):
        t = n / 4096
        row = [t, 0.5 * t, 0.3 * t + 0.05 * math.sin(5 * t), 0.02 * math.cos(3 * t),
               0.1 * math.sin(7 * t), 1.22 - 0.05 * t, 0.25 * t, 0.01 * math.sin(2 * t),
               2 * math.pi * 26 * t]
        f.write(",".join(repr(float(v)) for v in row) + "\n")
EOF

# ---- the runs ------------------------------------------------------------------------------------
BARE=(env -i PATH=/usr/bin:/bin)
COMPARE=$(cat <<'EOF'
import sys
import numpy as np
def read(path):
    with open(path) as f:
        header = [h.strip().strip('"') for h in f.readline().split(",")]
    return header, np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
hf, full = read(sys.argv[1])
hb, part = read(sys.argv[2])
lo, hi = float(sys.argv[3]), float(sys.argv[4])
if hf != hb:
    sys.exit("columns differ")
ref = full[(full[:, 0] >= lo - 1e-9) & (full[:, 0] <= hi + 1e-9)]
part = part[(part[:, 0] >= lo - 1e-9) & (part[:, 0] <= hi + 1e-9)]
if ref.shape != part.shape or len(part) < 2:
    sys.exit(f"rows differ: {len(ref)} uninterrupted, {len(part)} resumed")
if np.max(np.abs(ref[:, 0] - part[:, 0])) > 0:
    sys.exit("time grids differ")
d = np.abs(ref[:, 1:] - part[:, 1:])
i, j = np.unravel_index(np.argmax(d), d.shape)
moving = int(np.sum(np.ptp(ref[:, 1:], axis=0) > 0))
print(f"{d.max():.3g} {'identical' if np.array_equal(ref, part) else 'differs'} "
      f"{hf[1 + j]}@{ref[i, 0]:g} {len(part)} {len(hf) - 1} {moving}")
EOF
)
failed=0
rows=() refusals=() upstream_rows=()
fmu_of() {  # KIND MODEL
  case $1 in
    fmi2-python) echo "$FMU_DIR/$2.fmu" ;;
    fmi3-python) echo "$FMU_DIR/fmi3/$2.fmu" ;;
    fmi2-portable) echo "$FMU_DIR/portable/$2.fmu" ;;
    fmi3-portable) echo "$FMU_DIR/portable/fmi3/$2.fmu" ;;
  esac
}
sim() {  # LOG BINARY ARGS...: the exit code of fmusim, its output in LOG
  local out=$1; shift
  set +e
  "${BARE[@]}" "$@" >"$out" 2>&1
  local rc=$?
  set -e
  return $rc
}
for kind in fmi2-python fmi2-portable fmi3-python fmi3-portable; do
  for model in FwmavPlant FwmavController; do
    fmu=$(fmu_of "$kind" "$model")
    [ -f "$fmu" ] || { echo "missing $fmu" >&2; exit 1; }
    extra=()
    [ "$model" = FwmavPlant ] || extra=(--input-file "$OUT/controller_input.csv")
    for grid in "$GRID" "$GRID_INFO"; do
      run=${kind}_${model}_h$grid
      log "$run"
      rm -f "$OUT/$run".*
      opts=(--interface-type cs --output-interval "$grid" "${extra[@]}")
      start=$(date +%s.%N)
      rc_full=0 rc_a=0 rc_b=0
      sim "$OUT/$run.full.log" "$FMUSIM" "${opts[@]}" --stop-time 2 --output-file "$OUT/$run.full.csv" "$fmu" || rc_full=$?
      sim "$OUT/$run.a.log" "$FMUSIM" "${opts[@]}" --stop-time 1 --final-fmu-state-file "$OUT/$run.state" \
        --output-file "$OUT/$run.a.csv" "$fmu" || rc_a=$?
      sim "$OUT/$run.b.log" "$FMUSIM" "${opts[@]}" --start-time 1 --stop-time 2 \
        --initial-fmu-state-file "$OUT/$run.state" --output-file "$OUT/$run.b.csv" "$fmu" || rc_b=$?
      seconds=$(printf '%.1f' "$(echo "$(date +%s.%N) - $start" | bc)")
      size=$(stat -c %s "$OUT/$run.state" 2>/dev/null || echo "-")
      cat "$OUT/$run".{full,a,b}.log | head -n 5
      result="- - - - - -" before="-"
      if [ "$rc_full$rc_a$rc_b" = 000 ]; then
        result=$("$PYTHON" -c "$COMPARE" "$OUT/$run.full.csv" "$OUT/$run.b.csv" 1 2 2>&1) || result="(failed: $result)"
        # and the first leg against the uninterrupted run, t in [0, 1]: the same steps
        before=$("$PYTHON" -c "$COMPARE" "$OUT/$run.full.csv" "$OUT/$run.a.csv" 0 1 2>&1 | cut -d' ' -f1) || true
      fi
      read -r maxdiff same worst nrows ncols moving <<<"$result" || true
      [ "$same" != identical ] || worst="-"
      ok=yes
      if [ "$rc_full$rc_a$rc_b" != 000 ] || ! [[ $maxdiff =~ ^[0-9.e+-]+$ ]] || \
         ! "$PYTHON" -c "import sys; sys.exit(not float('$maxdiff') <= float('$TOL'))"; then
        ok=no
      fi
      checked=check
      if [ "$grid" != "$GRID" ]; then
        checked=info
      elif [ $ok = no ]; then
        failed=1
      fi
      echo "exit $rc_full/$rc_a/$rc_b in $seconds s; state $size bytes; [1,2]: max |b - full| = $maxdiff ($same, at ${worst:-}; $nrows rows x $ncols outputs, $moving moving); [0,1]: $before"
      rows+=("$(printf '| %-13s | %-15s | %-12s | %-5s | %5s | %-5s | %5s | %-9s | %-9s | %-16s | %-9s | %s |' \
        "$kind" "$model" "$grid" "$checked" "$size" "$rc_full/$rc_a/$rc_b" "$seconds" "$maxdiff" "$same" \
        "${worst:-}" "$before" "$ok")")
    done
  done
  # ---- refusals: another model's state, a truncated state (the GRID runs' files) -------------
  plant=$(fmu_of "$kind" FwmavPlant)
  ctrl_state=$OUT/${kind}_FwmavController_h$GRID.state
  plant_state=$OUT/${kind}_FwmavPlant_h$GRID.state
  if [ -s "$plant_state" ] && [ -s "$ctrl_state" ]; then
    head -c $(( $(stat -c %s "$plant_state") / 2 )) "$plant_state" >"$OUT/${kind}_truncated.state"
    for case in controller truncated; do
      state=$ctrl_state
      [ $case = controller ] || state=$OUT/${kind}_truncated.state
      rc=0
      sim "$OUT/${kind}_refuse_$case.log" "$FMUSIM" --interface-type cs --output-interval "$GRID" \
        --start-time 1 --stop-time 1.1 --initial-fmu-state-file "$state" \
        --output-file "$OUT/${kind}_refuse_$case.csv" "$plant" || rc=$?
      message=$(grep -m 1 -E "^\[Error\]" "$OUT/${kind}_refuse_$case.log" | cut -c1-150 || true)
      verdict=refused
      if [ "$rc" -eq 0 ] || [ "$rc" -ge 128 ] || [ -z "$message" ]; then
        verdict="NOT REFUSED"; failed=1
      fi
      echo "$kind, $case state into the plant: exit $rc, $verdict: $message"
      refusals+=("$(printf '| %-13s | %-10s | %4s | %-11s | %s |' "$kind" "$case" "$rc" "$verdict" "$message")")
    done
  fi
  # ---- the unpatched tag, for the record ------------------------------------------------------
  rc=0
  sim "$OUT/${kind}_upstream.log" "$UPSTREAM" --interface-type cs --output-interval "$GRID" \
    --stop-time 0.01 --final-fmu-state-file "$OUT/${kind}_upstream.state" "$plant" || rc=$?
  message=$(grep -m 1 -E "^\[Error\]" "$OUT/${kind}_upstream.log" | cut -c1-110 || true)
  upstream_rows+=("$(printf '| %-13s | %4s | %5s | %s |' "$kind" "$rc" \
    "$(stat -c %s "$OUT/${kind}_upstream.state" 2>/dev/null || echo -)" "${message:-(none)}")")
done

log "summary (fmusim $("$FMUSIM" --version | cut -d' ' -f2); FMUs of $FMU_DIR; outputs in $OUT)"
echo "Round trip: full 0..2 s vs a 0..1 s (--final-fmu-state-file) + b 1..2 s (--initial-fmu-state-file)"
echo "| kind | model | output interval | | state bytes | exit full/a/b | s | max abs b - full, t in [1,2] | | largest at | max abs a - full, t in [0,1] | within $TOL |"
echo "|---|---|---|---|---|---|---|---|---|---|---|---|"
printf '%s\n' "${rows[@]}"
echo
echo "Refusals (fmusim --initial-fmu-state-file into the plant):"
echo "| kind | state | exit | | first error line |"
echo "|---|---|---|---|---|"
printf '%s\n' "${refusals[@]}"
echo
echo "Unpatched fmusim $RF_TAG, --final-fmu-state-file (expected: exit 3, the FreeFMUstate bug above):"
echo "| kind | exit | state bytes | first error line |"
echo "|---|---|---|---|"
printf '%s\n' "${upstream_rows[@]}"
if [ "$failed" -ne 0 ]; then
  echo "MISMATCH: a round trip on the $GRID s grid differed by more than $TOL or failed, or a bad state was not refused"
  exit 1
fi
echo "every round trip on the $GRID s grid within $TOL; every bad state refused with an error"
