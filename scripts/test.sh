#!/usr/bin/env bash
# Set up (if needed) and run the test suite; with no arguments also the installed-wheel
# check (scripts/check_wheel.sh), the suite on two workers (UAV_VLC_TEST_WORKERS sets how many).
# Extra arguments go to pytest instead (one process, unless they say -n).
set -euo pipefail
cd "$(dirname "$0")/.."
if [[ -z "${UAV_VLC_SETUP_DONE:-}" ]]; then bash scripts/setup.sh --broker --browser; fi
# shellcheck disable=SC1091
. .venv/bin/activate
if [[ $# -eq 0 ]]; then
    # the suite on two workers (pytest-xdist), each test file on one of them (a file's module
    # fixtures run once); then, alone, the tests that measure wall-clock rates (marker serial)
    python -m pytest -q -n "${UAV_VLC_TEST_WORKERS:-2}" --dist loadfile -m "not soak and not ray and not explore and not serial"
    python -m pytest -q -m "serial and not soak and not ray and not explore"
    bash scripts/check_wheel.sh
else
    python -m pytest -q "$@"
fi
