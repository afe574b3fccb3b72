#!/usr/bin/env bash
# Set up (if needed) and fly the closed-loop demo against the bundled mock autopilot.
# Extra arguments go to `uav-vlc demo`; results land in demo-out/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# shellcheck disable=SC1091
. .venv/bin/activate
exec uav-vlc demo --out demo-out "$@"
