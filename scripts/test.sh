#!/usr/bin/env bash
# Set up (if needed) and run the test suite; with no arguments also the installed-wheel
# check (scripts/check_wheel.sh). Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
if [[ -z "${UAV_VLC_SETUP_DONE:-}" ]]; then bash scripts/setup.sh --broker --browser; fi
# shellcheck disable=SC1091
. .venv/bin/activate
python -m pytest -q "$@"
if [[ $# -eq 0 ]]; then bash scripts/check_wheel.sh; fi
