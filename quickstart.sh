#!/usr/bin/env bash
# One command: set up (venv + install), build what is missing or stale (design + FMUs),
# run the default closed-loop scenario. Extra arguments go to `fwmav-cosim run`.
set -euo pipefail
cd "$(dirname "$0")"
if [ ! -x .venv/bin/python ]; then
  "${PYTHON:-python3}" -m venv .venv
fi
. .venv/bin/activate
python -m pip install --quiet --upgrade pip
python -m pip install --quiet -e .
python build.py --if-needed
python -m fwmav_cosim run speed_profile "$@"
