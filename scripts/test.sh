#!/usr/bin/env bash
# Set up (if needed) and run the test suite. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh --broker
# shellcheck disable=SC1091
. .venv/bin/activate
exec python -m pytest -q "$@"
