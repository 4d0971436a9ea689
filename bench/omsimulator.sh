#!/usr/bin/env bash
# Build OMSimulator from its public source and fly exported SSPs in it, against our master.
# Run by hand (not in CI: it fetches from GitHub and builds OMSimulator, about 6 minutes on
# 2 cores (365 s measured, Debian 12 x86_64); the 8 runs and ours then take about 1 minute):
#
#     bash bench/omsimulator.sh DEST                  # speed_profile and hover_disturbed
#     bash bench/omsimulator.sh DEST speed_profile    # the scenarios named
#
#   OMSimulator  https://github.com/OpenModelica/OMSimulator at b3cd4589 (v3.0.0-111,
#                2025-11-03), with its 3rdParty submodule at the commit it pins (1168b8e:
#                SUNDIALS 5.4, Xerces, fmi4c, minizip, zlib, pugixml ...); CMake,
#                -DOMS_ENABLE_TESTSUITE=OFF -DOMS_ENABLE_OMSimulatorGui=OFF, Release
#
# OMSimulator lands in $OMS_PREFIX (default DEST/install; its bin/OMSimulator), its sources
# and build tree in DEST/src and DEST/build, the runs in DEST/out/<scenario>_fmi<V>_<kind>.*:
# the exported .ssp, OMSimulator's result .csv and log, our own run (results/). Each SSP is
# exported unchanged (fwmav-cosim export-ssp SCENARIO X.ssp --fmi-version V --fmu-kind K) and
# run from a bare environment (env -i PATH=/usr/bin:/bin), as the FMUs promise to need
# nothing set up in the host:
#     OMSimulator --stopTime=<the SSD's stopTime> --resultFile=X.csv --tempDir=T X.ssp
# (from the command line OMSimulator takes start and stop from its --startTime/--stopTime,
# default 0 and 1 s, not from the SSD's DefaultExperiment; the step, 1 ms, from the SSD's
# oms:FixedStepMaster). Ours: fwmav-cosim run SCENARIO --algorithm jacobi --stepping fixed
# --step <the same> (OMSimulator's oms-ma master is Jacobi-like). A summary gives, per run,
# OMSimulator's exit code, its warnings/errors, and the largest |OMSimulator - ours| over
# every plant, controller and reference column both have.
#
# Variables:
#   OMS_REPO       where to clone OMSimulator from (default the GitHub URL above)
#   OMS_3RDPARTY   where to clone its 3rdParty submodule from (default: as .gitmodules says,
#                  GitHub); a local mirror works, e.g. OMS_REPO=/mirrors/OMSimulator.git
#                  OMS_3RDPARTY=/mirrors/OMSimulator-3rdParty.git
#                  (the mirror must hold the commit OMS_COMMIT pins; see OMS_COMMIT)
#   OMS_COMMIT     the OMSimulator commit (default b3cd4589, the one tested; a newer one
#                  needs the 3rdParty commit it pins, e.g. SUNDIALS 7 from 2026-07 on)
#   OMS_PREFIX     the install folder (default DEST/install); an OMSimulator already there
#                  is reused (delete it to rebuild)
#   KINDS          FMU kinds to fly (default "portable python": the portable C FMUs need no
#                  Python; the Python FMUs use the Python they were built with, this venv's)
#   VERSIONS       FMI versions (default "2 3")
#   PYTHON         the Python with fwmav_cosim (default .venv/bin/python of the clone)
#
# Needs git, cmake (>= 3.16), a C/C++17 compiler and make or ninja (installed from apt if
# missing, with sudo when not root). Debian 12 was the test bed (CMake 3.25, GCC 12, 2-core
# x86_64). Exit code 0 only if every OMSimulator run exited 0 and wrote its result file.
#
# Known (docs/ssp.md, "OMSimulator"): OMSimulator imports no String parameter (neither an
# ssc:String connector nor an ssv:String value). The SSP binds a String only when it differs
# from the FMU's own default: speed_profile's profile does not, so its SSP has none;
# hover_disturbed's does ("0:0, 10:0"), so OMSimulator logs "Unknown ParameterBinding-type"
# and flies the FMU's default profile: its differences from ours there are that, not noise.
set -euo pipefail

usage() { echo "usage: $0 DEST [SCENARIO ...]" >&2; exit 2; }
[ $# -ge 1 ] || usage
ROOT=$(cd "$(dirname "$0")/.." && pwd)
mkdir -p "$1"
DEST=$(cd "$1" && pwd)
shift
SCENARIOS=("$@")
[ ${#SCENARIOS[@]} -gt 0 ] || SCENARIOS=(speed_profile hover_disturbed)
SRC=$DEST/src BUILD=$DEST/build OUT=$DEST/out
PREFIX=${OMS_PREFIX:-$DEST/install}
mkdir -p "$OUT"
JOBS=$(nproc 2>/dev/null || echo 2)
OMS_REPO=${OMS_REPO:-https://github.com/OpenModelica/OMSimulator.git}
OMS_COMMIT=${OMS_COMMIT:-b3cd4589ef766dc7537837acfcb4ee378308c989}
KINDS=${KINDS:-portable python}
VERSIONS=${VERSIONS:-2 3}
PYTHON=${PYTHON:-$ROOT/.venv/bin/python}
[ -x "$PYTHON" ] || PYTHON=python3
OMS=$PREFIX/bin/OMSimulator

log() { printf '\n== %s\n' "$*"; }

# ---- packages --------------------------------------------------------------------------------
PKGS="git cmake make gcc g++"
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

# ---- OMSimulator -------------------------------------------------------------------------------
if [ ! -x "$OMS" ]; then
  log "OMSimulator ${OMS_COMMIT:0:8} from $OMS_REPO"
  if [ ! -d "$SRC/.git" ]; then
    git clone --quiet --no-checkout "$OMS_REPO" "$SRC"
    # no testsuite/ (not built here; its binary resources are the bulk of the clone, and a
    # partial mirror may lack them)
    git -C "$SRC" sparse-checkout set --no-cone '/*' '!/testsuite/'
  fi
  git -C "$SRC" -c advice.detachedHead=false checkout --quiet "$OMS_COMMIT"
  sub=()
  if [ -n "${OMS_3RDPARTY:-}" ]; then
    # the submodule's URL as .gitmodules gives it, rewritten to the mirror
    sub=(-c "url.$OMS_3RDPARTY.insteadOf=$(git -C "$SRC" config -f .gitmodules submodule.3rdParty.url)"
         -c protocol.file.allow=always)
  fi
  git -C "$SRC" "${sub[@]}" submodule update --init --recursive --quiet
  generator=()
  ! command -v ninja >/dev/null || generator=(-G Ninja)
  start=$(date +%s)
  cmake -S "$SRC" -B "$BUILD" "${generator[@]}" -DCMAKE_BUILD_TYPE=Release \
    -DCMAKE_INSTALL_PREFIX="$PREFIX" -DOMS_ENABLE_TESTSUITE=OFF -DOMS_ENABLE_OMSimulatorGui=OFF \
    >"$DEST/configure.log" 2>&1 || { tail -40 "$DEST/configure.log"; exit 1; }
  cmake --build "$BUILD" --target install --parallel "$JOBS" >"$DEST/build.log" 2>&1 \
    || { grep -m 20 -B 2 -A 8 "error" "$DEST/build.log" || tail -60 "$DEST/build.log"; exit 1; }
  echo "built in $(( ($(date +%s) - start) / 60 )) min ($JOBS jobs; logs in $DEST)"
fi
# this commit installs its schemas in lib/<arch>/OMSimulator/schema, but its SSD validator
# looks for them in share/OMSimulator/schema (and warns "could not load the ssd schema file",
# skipping the validation): link them there, so that it validates the SSPs we give it
schemas=$(find "$PREFIX/lib" -type d -path "*/OMSimulator/schema" 2>/dev/null | head -n 1)
if [ -n "$schemas" ] && [ ! -e "$PREFIX/share/OMSimulator/schema" ]; then
  mkdir -p "$PREFIX/share/OMSimulator"
  ln -s "$schemas" "$PREFIX/share/OMSimulator/schema"
fi
"$OMS" --version

# ---- the runs ------------------------------------------------------------------------------------
# HOME only for OMSimulator's own settings.json (it warns without one); the FMUs need nothing
mkdir -p "$OUT/home"
BARE=(env -i PATH=/usr/bin:/bin HOME="$OUT/home")
failed=0
rows=()
for scenario in "${SCENARIOS[@]}"; do
  for version in $VERSIONS; do
    for kind in $KINDS; do
      run=${scenario}_fmi${version}_${kind}
      log "$run"
      rm -rf "${OUT:?}/$run".* "$OUT/$run-tmp" "$OUT/$run-ours"
      "$PYTHON" -m fwmav_cosim export-ssp "$scenario" "$OUT/$run.ssp" --fmi-version "$version" \
        --fmu-kind "$kind" >"$OUT/$run.export.log" 2>&1 || { cat "$OUT/$run.export.log"; exit 1; }
      # the step and stop time the SSP carries
      read -r step stop < <("$PYTHON" - "$OUT/$run.ssp" <<'EOF'
import sys, zipfile
from xml.etree import ElementTree as ET
from fwmav_cosim.ssp import OMS_NS, SSD_NS
root = ET.fromstring(zipfile.ZipFile(sys.argv[1]).read("SystemStructure.ssd"))
master = root.find(f".//{{{OMS_NS}}}FixedStepMaster")
print(master.get("stepSize"), root.find(f"{{{SSD_NS}}}DefaultExperiment").get("stopTime"))
EOF
      )
      mkdir -p "$OUT/$run-tmp"
      start=$(date +%s)
      set +e
      (cd "$OUT" && "${BARE[@]}" "$OMS" --stopTime="$stop" --resultFile="$run.csv" \
        --tempDir="$run-tmp" "$run.ssp" >"$run.log" 2>&1)
      oms_rc=$?
      set -e
      seconds=$(( $(date +%s) - start ))
      rm -rf "$OUT/$run-tmp"
      "$PYTHON" -m fwmav_cosim run "$scenario" --algorithm jacobi --stepping fixed --step "$step" \
        --fmi-version "$version" --fmu-kind "$kind" --out "$OUT/$run-ours" --no-plots --quiet \
        >"$OUT/$run.ours.log" 2>&1 || { tail -20 "$OUT/$run.ours.log"; exit 1; }
      notes=$(grep -cE "^(warning|error)" "$OUT/$run.log" || true)
      diff="-"
      if [ "$oms_rc" -eq 0 ] && [ -s "$OUT/$run.csv" ]; then
        diff=$("$PYTHON" - "$OUT/$run.csv" "$OUT/$run-ours/$scenario/results.csv" <<'EOF'
import sys
import numpy as np
def read(path):
    with open(path) as f:
        header = [h.strip().strip('"').split(" [")[0] for h in f.readline().split(",")]
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    # OMSimulator's columns are <model>.<system>.<role>.<variable>
    names = [".".join(h.split(".")[2:]) if h.count(".") >= 3 else h for h in header]
    return {n: data[:, i] for i, n in enumerate(names)}
oms, ours = read(sys.argv[1]), read(sys.argv[2])
# OMSimulator writes two rows per communication point (before and after passing the
# connections): the last one at each time is the communication point's state
last = np.r_[np.diff(oms["time"]) > 0, True]
oms = {n: v[last] for n, v in oms.items()}
assert len(oms["time"]) == len(ours["time"]), "time grids differ"
assert np.max(np.abs(oms["time"] - ours["time"])) < 1e-9, "time grids differ"
common = [n for n in ours if n != "time" and n in oms]
worst = max(common, key=lambda n: np.max(np.abs(oms[n] - ours[n])))
print(f"{np.max(np.abs(oms[worst] - ours[worst])):.3g} ({worst}; {len(common)} columns, "
      f"t = 0..{ours['time'][-1]:g}; ours as results.csv prints it, 10 digits)")
EOF
        ) || diff="(comparison failed)"
      else
        failed=1
        tail -n 20 "$OUT/$run.log"
      fi
      echo "OMSimulator: exit $oms_rc in ${seconds} s, $notes warning/error lines; max |OMSimulator - ours| = $diff"
      grep -E "^(warning|error)" "$OUT/$run.log" | sort | uniq -c | head -5 || true
      rows+=("$(printf '| %-30s | %4s | %5s | %4s | %s |' "$run" "$oms_rc" "$seconds" "$notes" "$diff")")
    done
  done
done

log "summary (outputs and logs in $OUT)"
echo "| run | OMSimulator exit | s | warning/error lines | max abs difference from ours (column) |"
echo "|---|---|---|---|---|"
printf '%s\n' "${rows[@]}"
if [ "$failed" -ne 0 ]; then
  echo "some OMSimulator runs failed (logs in $OUT)"
  exit 1
fi
echo "every OMSimulator run exited 0 and wrote its result file"
