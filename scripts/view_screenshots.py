"""Screenshots of the operator's page at three moments of a demo, for docs/companion.md.

Flies ``uav-vlc demo --view`` (PX4 mock, in real time: ``--speedup 1``) with the mock's
battery starting at 22.4 % (so that the companion's low-battery failsafe, 20 %, fires during
the mission and the autopilot returns to launch), watches the view's own ``/api/state`` and
takes a screenshot with headless Chromium (Playwright, Debian's ``/usr/bin/chromium``) when

1. the mission is under way (slot 8 or later), all normal;
2. the low-battery failsafe has fired (the vehicle returns to launch);
3. the flight is over (landed, the page stays open with the replay slider).

    python scripts/view_screenshots.py [--out docs/figures]

writes ``view_1_mission.png``, ``view_2_failsafe.png``, ``view_3_ended.png``. The moments
are chosen from the page's own data, so they do not depend on the machine's speed.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
         "--disable-sync", "--no-first-run"]


def state(url: str) -> dict:
    with urllib.request.urlopen(url + "api/state", timeout=5) as r:
        return json.load(r)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "figures"))
    ap.add_argument("--width", type=int, default=1440)
    ap.add_argument("--height", type=int, default=900)
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="uav-vlc-view-shots-"))
    demo = subprocess.Popen(
        [sys.executable, "-m", "companion", "demo", "--out", "demo-out", "--quiet", "--no-plots",
         "--view", "127.0.0.1:0", "--speedup", "1", "--mock-arg=--battery-start-pct=22.4"],
        stdout=subprocess.PIPE, text=True, cwd=work, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert demo.stdout is not None
    url = ""
    while not url:
        line = demo.stdout.readline()
        if not line:
            raise SystemExit("the demo ended before its view started")
        if line.startswith("uav-vlc demo: view at "):
            url = line.split()[-1]
    moments = [
        ("view_1_mission.png", lambda s: s["phase"] == "mission" and (s["slot"] or 0) >= 8),
        ("view_2_failsafe.png", lambda s: "low_battery" in s["failsafes"] and (s["last_failsafe"] or {})
         .get("age_s", 99) >= 3.0),
        ("view_3_ended.png", lambda s: s["ended"]),
    ]
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
            page = browser.new_page(viewport={"width": args.width, "height": args.height})
            errors: list[str] = []
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.goto(url)
            for name, ready in moments:
                deadline = time.monotonic() + 180
                while not ready(state(url)):
                    if time.monotonic() > deadline:
                        raise SystemExit(f"{name}: the moment did not come within 180 s")
                    time.sleep(0.1)
                page.wait_for_timeout(700)  # the page shows what the stream sent
                page.screenshot(path=str(out / name))
                s = state(url)
                print(f"{name}: phase {s['phase']}, slot {s['slot_number']}, t {s['t_s']} s, "
                      f"failsafes {s['failsafes'] or 'none'}")
            browser.close()
            if errors:
                raise SystemExit(f"console errors: {errors}")
    finally:
        if demo.poll() is None:
            demo.send_signal(signal.SIGTERM)
        demo.wait(30)
    print(f"demo exit status {demo.returncode} (1: the mission did not complete, as intended); screenshots in {out}")
    return 0 if demo.returncode in (0, 1) else 1


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
