#!/usr/bin/env bash
# The package as a user gets it: build the wheel, install it with its default (flight)
# dependencies only into a fresh virtual environment outside the checkout, and from
# another directory fly a short demo mission against the bundled mock (no torch, no
# matplotlib: the lean set alone). Then add the [analysis] extra and redraw the plots
# with `uav-vlc analyze`. Uses pip's cache; needs only the package index.
set -euo pipefail
cd "$(dirname "$0")/.."
src=$PWD
PY=${PYTHON:-python3}
work=$(mktemp -d "${TMPDIR:-/tmp}/uav-vlc-wheel.XXXXXX")
trap 'rm -rf "$work"' EXIT
quiet() { grep -vE "is ignored: it is neither|^\s*$" || true; }
start=$(date +%s)

"$PY" -m venv "$work/venv"
"$work/venv/bin/python" -m pip install -q --upgrade pip 2>&1 | quiet
# from a clean copy of the tracked files: a build/ left in the checkout would add files the
# package's exclusions drop (the per-seed models)
build_from=$src
if git -C "$src" rev-parse --git-dir >/dev/null 2>&1; then
    mkdir "$work/src"
    git -C "$src" ls-files -z --cached --others --exclude-standard |
        (cd "$src" && tar --null -T - -cf -) | tar -xf - -C "$work/src"
    build_from=$work/src
fi
"$work/venv/bin/python" -m pip wheel -q --no-deps -w "$work/dist" "$build_from" 2>&1 | quiet
wheel=$(ls "$work"/dist/uav_vlc-*.whl)
echo "wheel: built $(basename "$wheel") ($(du -h "$wheel" | cut -f1))"
# the default models only: the per-seed files stay in the repository (pyproject.toml)
size=$(stat -c %s "$wheel")
if (( size > 20 * 1024 * 1024 )); then echo "wheel: $size bytes, more than 20 MB" >&2; exit 1; fi
if "$PY" -m zipfile -l "$wheel" | grep -E "vlc/models/[^ ]*_s[0-9]+\.(pt|npz|json|zip)" >&2; then
    echo "wheel: per-seed model files in the wheel (above)" >&2; exit 1
fi
"$work/venv/bin/python" -m pip install -q "$wheel" 2>&1 | quiet
echo "wheel: flight install $(du -sh "$work/venv" | cut -f1) ($("$work/venv/bin/python" -m pip list --format=freeze 2>/dev/null | cut -d= -f1 | tr '\n' ' '))"
for absent in torch gymnasium scipy cvxpy tensorboard matplotlib pyarrow mavsdk; do
    if "$work/venv/bin/python" -c "import importlib.util, sys; sys.exit(importlib.util.find_spec('$absent') is None)"; then
        echo "wheel: $absent is in the flight install; it must be an extra" >&2
        exit 1
    fi
done

t0=$(date +%s%N)
"$work/venv/bin/uav-vlc" fly --help >/dev/null
echo "wheel: uav-vlc fly --help took $(( ($(date +%s%N) - t0) / 1000000 )) ms"

mkdir "$work/elsewhere"
cd "$work/elsewhere"  # not the checkout: models and data must come from the wheel
# lock-step: the check is of the install, so a stall of the machine must not end the mission
"$work/venv/bin/uav-vlc" demo --slots 5 --lockstep --out run --quiet
"$work/venv/bin/python" - <<'PY'
import json, pathlib
s = json.loads(pathlib.Path("run/summary.json").read_text())
assert s["mission_complete"] and s["landed_home"] and s["disarmed"], s
assert s["policy"] == "meta-sac" and s["slots"] == 5, (s["policy"], s["slots"])
print(f"wheel: lean demo flew {s['slots']} slots with {s['policy']}, home error {s['home_error_m']:.2f} m")
PY
# the operator's view from the wheel: its page is package data, it needs nothing but the lean set
"$work/venv/bin/python" - "$work/venv/bin/uav-vlc" <<'PY'
import json, subprocess, sys, urllib.request
v = subprocess.Popen([sys.argv[1], "view", "run", "--listen", "127.0.0.1:0"], stdout=subprocess.PIPE, text=True)
try:
    url = v.stdout.readline().split()[1]
    for path in ("", "static/app.js", "static/draw.js", "static/style.css", "static/favicon.svg"):
        with urllib.request.urlopen(url + path, timeout=10) as r:
            assert r.status == 200 and r.read(), path
    with urllib.request.urlopen(url + "api/state", timeout=10) as r:
        st = json.load(r)
    assert st["slot_number"] == 5 and len(st["users"]) == 4, st
    print(f"wheel: uav-vlc view served the page and slot {st['slot_number']} of the lean demo")
finally:
    v.terminate()
    v.wait(10)
PY
"$work/venv/bin/python" -m pip install -q "$wheel[analysis]" 2>&1 | quiet
"$work/venv/bin/uav-vlc" analyze run >/dev/null
for f in trajectory_3d power rates; do test -s "run/$f.png" || { echo "wheel: run/$f.png missing" >&2; exit 1; }; done
echo "wheel: ok in $(( $(date +%s) - start )) s"
