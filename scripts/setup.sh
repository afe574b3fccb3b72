#!/usr/bin/env bash
# Set up a fresh machine for this project: a virtual environment in .venv with the
# project and its test extras, and (with --broker) the mosquitto MQTT broker the tests use.
set -euo pipefail
cd "$(dirname "$0")/.."

if [[ "${1:-}" == "--broker" ]] && ! command -v mosquitto >/dev/null 2>&1; then
    echo "setup: installing mosquitto (Debian package)"
    if [[ $(id -u) -eq 0 ]]; then SUDO=""; else SUDO="sudo"; fi
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq mosquitto >/dev/null
fi

PY=${PYTHON:-python3}
if [[ ! -x .venv/bin/python ]]; then
    echo "setup: creating .venv"
    "$PY" -m venv .venv
fi
# shellcheck disable=SC1091
. .venv/bin/activate
python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
# The CPU build of torch first, pinned: a looser range would pull a multi-GB CUDA build.
python -m pip install -q torch==2.13.0 2>&1 | grep -v "is ignored: it is neither" || true
python -m pip install -q -e ".[test]" 2>&1 | grep -vE "is ignored: it is neither|^\s*$" || true
python -c "import torch, casadi, pymavlink, mavsdk, aiomqtt; print('setup: ok, torch', torch.__version__)"
