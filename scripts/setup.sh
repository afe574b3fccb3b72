#!/usr/bin/env bash
# Set up a fresh machine for development: a virtual environment in .venv with the project
# (editable) and all its extras (train, experiments, analysis, test); with --dev also ruff
# and mypy; with --broker the mosquitto MQTT broker the tests use (Debian package); with
# --browser Debian's chromium, the headless browser of the view's page tests.
# The vehicle's flight install is different and smaller: `pip install uav-vlc` (docs/deploy.md).
set -euo pipefail
cd "$(dirname "$0")/.."

broker=0 browser=0 extras="test"
for arg in "$@"; do
    case "$arg" in
        --broker) broker=1 ;;
        --browser) browser=1 ;;
        --dev) extras="dev" ;;
        *) echo "setup: unknown option $arg (use --broker, --browser, --dev)" >&2; exit 2 ;;
    esac
done

if [[ $broker -eq 1 ]] && ! command -v mosquitto >/dev/null 2>&1; then
    echo "setup: installing mosquitto (Debian package)"
    if [[ $(id -u) -eq 0 ]]; then SUDO=""; else SUDO="sudo"; fi
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq mosquitto >/dev/null
    apt_updated=1
fi
if [[ $browser -eq 1 ]] && [[ ! -x /usr/bin/chromium ]]; then
    echo "setup: installing chromium (Debian package, for the view's browser tests)"
    if [[ $(id -u) -eq 0 ]]; then SUDO=""; else SUDO="sudo"; fi
    if [[ -z "${apt_updated:-}" ]]; then $SUDO apt-get update -qq; fi
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq chromium >/dev/null
fi

PY=${PYTHON:-python3}
if [[ ! -x .venv/bin/python ]]; then
    echo "setup: creating .venv (first run: about 2 minutes to install the packages)"
    "$PY" -m venv .venv
fi
# shellcheck disable=SC1091
. .venv/bin/activate
# pip's output without the noise: local index notes, setuptools' editable-install banner
quiet() {
    sed -e '/BuildBackendWarning: Editable installation/,/with strategy, WheelFile/d' |
        grep -vE "is ignored: it is neither|^\s*$" || true
}
python -m pip install -q --upgrade pip 2>&1 | quiet
# The CPU build of torch first, pinned: a looser range would pull a multi-GB CUDA build.
python -m pip install -q torch==2.13.0 2>&1 | quiet
python -m pip install -q -e ".[$extras]" 2>&1 | quiet
python -c "import torch, casadi, pymavlink, mavsdk, aiomqtt, matplotlib, cvxpy; print('setup: ok, torch', torch.__version__)"
if [[ $extras == dev ]]; then
    echo "setup: $(ruff --version), $(mypy --version | cut -d' ' -f1-2)"
fi
