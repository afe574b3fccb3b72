"""The operator's page in a real headless browser: Debian's chromium driven by Playwright.

What the page shows is checked against ``slots.jsonl`` (the slot number, every user's rate
and verdict, the glowing LEDs), not against what the page happens to print: from a
finished lock-step demo's flight folder (and its replay slider), live while a lock-step
demo flies with ``--view``, and from MQTT through a real mosquitto broker (which is then
restarted under the open page). Every page loads with no console error and no request
leaving 127.0.0.1 (each request is recorded; one to anywhere else would be aborted and
fail the test).
"""

import importlib.util
import os
import subprocess
import sys
import threading
import time
from urllib.parse import urlsplit

import pytest

from .viewkit import ViewProc, journal, lockstep_demo

CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
         "--disable-sync", "--no-first-run"]
R_MIN = 0.5  # vlc.params physical profile, CommParams.r_min_bit_s_hz (the demo's)
THIN = "\u2009"  # the page's space between a number and its unit

pytestmark = [
    pytest.mark.skipif(
        not os.path.exists(CHROMIUM) or importlib.util.find_spec("playwright") is None,
        reason="needs Debian's chromium at /usr/bin/chromium (scripts/setup.sh --browser installs it; "
               ".ci/run does) and playwright (the [test] extra)"),
    # the live tests count the updates reaching the page per wall second (>= 5): with a test of
    # another worker beside them the view was starved to 4.75 a second once; they run alone
    pytest.mark.serial,
]

SAMPLE = """() => ({
  slot: document.getElementById('slot').textContent,
  phase: document.getElementById('phase').textContent,
  src: document.getElementById('src').textContent,
  states: window.viewStats.states,
  leds: [...document.querySelectorAll('#leds g[data-led]')].map((e) => e.dataset.on),
  users: [...document.querySelectorAll('#users .urow')].map((e) =>
    [e.querySelector('.rate').textContent, e.querySelector('.verdict').textContent]),
})"""


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        yield b
        b.close()


class Page:
    """A page with every request recorded and console errors collected."""

    def __init__(self, browser, url):
        self.ctx = browser.new_context(viewport={"width": 1440, "height": 900})
        self.requests, self.errors, self.blocked = [], [], []
        self.ctx.on("request", lambda r: self.requests.append(r.url))
        self.ctx.route(lambda u: urlsplit(u).hostname != "127.0.0.1",
                       lambda route: (self.blocked.append(route.request.url), route.abort()))
        self.page = self.ctx.new_page()
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.goto(url)

    def sample(self):
        return self.page.evaluate(SAMPLE)

    def until(self, cond, timeout_s=30.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            s = self.sample()
            if cond(s):
                return s
            self.page.wait_for_timeout(50)
        raise AssertionError(f"the page never showed it; last: {self.sample()}")

    def close(self):
        assert not self.errors, self.errors
        assert not self.blocked, self.blocked
        assert self.requests and all(urlsplit(u).hostname == "127.0.0.1" for u in self.requests), self.requests
        self.ctx.close()


def expected(rec, leds=True, ended=False):
    """What the page must show for one slot record (slots.jsonl); ``ended``: after the flight
    (the LEDs off, the last slot's verdicts in the past tense)."""
    was = "was " if ended else ""
    out = {"slot": f"{rec['slot'] + 1} / {rec['slots_left'] + rec['slot']}",
           "users": [[f"{r:.3f}{THIN}bit/s/Hz", was + ("served" if r >= R_MIN else "not served")]
                     for r in rec["rates_bit_s_hz"]]}
    if leds:
        out["leds"] = ["1" if m else "0" for m in rec["led_mask"]]
    return out


def check_live(samples, rows, n_slots):
    """Each sample taken while the mission flew shows one slot's record exactly."""
    by_slot = {f"{r['slot'] + 1} / {n_slots}": r for r in rows}
    shown = []
    for s in samples:
        if s["phase"] != "mission" or s["slot"] not in by_slot:
            continue
        e = expected(by_slot[s["slot"]])
        assert s["users"] == e["users"] and s["leds"] == e["leds"], (s, e)
        shown.append(int(s["slot"].split(" / ")[0]))
    # it moved on as the mission did: a 60-slot lock-step mission lasts >= 1.5 s wall on any
    # machine (a slot's decision and plan take >= 25 ms), i.e. >= 7 ticks at 5 Hz
    assert shown == sorted(shown) and len(set(shown)) >= 5, shown
    return shown


def test_page_of_a_finished_flight_folder_and_its_replay(browser, view_demo):
    rows = journal(view_demo / "slots.jsonl")
    view = ViewProc(str(view_demo))
    try:
        pg = Page(browser, view.url)
        last = expected(rows[-1], leds=False, ended=True)
        s = pg.until(lambda s: s["slot"] == last["slot"] and s["users"])
        assert s["users"] == last["users"]
        assert s["leds"] == ["0"] * 10  # the flight is over: all LEDs off
        assert s["src"] == "flight ended"
        # the replay slider: the middle of slot 4 (index 3)
        pg.page.eval_on_selector("#slider", f"(e) => {{ e.value = {rows[3]['t_s'] + 0.5}; "
                                            "e.dispatchEvent(new Event('input')); }")
        e = expected(rows[3])
        s = pg.until(lambda s: s["slot"] == e["slot"])
        assert s["users"] == e["users"] and s["leds"] == e["leds"] and s["src"] == "replay"
        pg.close()
    finally:
        view.stop()


def _watch(proc, lines):
    for line in proc.stdout:
        lines.append(line)


def test_page_follows_a_lockstep_demo_live(browser, tmp_path):
    out = tmp_path / "demo-out"
    proc = subprocess.Popen([sys.executable, "-m", "companion", "demo", "--lockstep", "--slots", "60",
                             "--out", str(out), "--quiet", "--no-plots", "--view", "127.0.0.1:0"],
                            stdout=subprocess.PIPE, text=True)
    lines: list[str] = []
    try:
        url = proc.stdout.readline().split()[-1]
        assert url.startswith("http://127.0.0.1:"), url
        threading.Thread(target=_watch, args=(proc, lines), daemon=True).start()
        pg = Page(browser, url)
        samples, t = [], []
        deadline = time.monotonic() + 120
        while not any(ln.startswith("view: still serving") for ln in lines) and time.monotonic() < deadline:
            samples.append(pg.sample())
            t.append(time.monotonic())
            pg.page.wait_for_timeout(40)
        rows = journal(out / "slots.jsonl")
        assert len(rows) == 60
        check_live(samples, rows, 60)
        # >= 5 updates a second reached the page while the mission flew
        mission = [(ti, s["states"]) for ti, s in zip(t, samples, strict=True) if s["phase"] == "mission"]
        span = mission[-1][0] - mission[0][0]
        assert span > 1.0, span
        assert mission[-1][1] - mission[0][1] >= 5 * span - 1, (mission[0], mission[-1])
        # the flight is over and the page stays with it (the view keeps serving)
        s = pg.until(lambda s: s["src"] == "flight ended")
        assert s["slot"] == "60 / 60" and s["users"] == expected(rows[-1], ended=True)["users"]
        pg.close()
    finally:
        if proc.poll() is None:
            proc.terminate()
        proc.wait(30)
    assert proc.returncode == 0  # the mission's status, not the signal's


@pytest.mark.mqtt
def test_page_from_mqtt_through_mosquitto_and_a_broker_restart(browser, broker, tmp_path):
    cfg = tmp_path / "mqtt.toml"
    cfg.write_text(f"[mqtt]\nenabled = true\nhost = \"127.0.0.1\"\nport = {broker.port}\n")
    view = ViewProc(f"mqtt://127.0.0.1:{broker.port}")
    try:
        pg = Page(browser, view.url)
        pg.until(lambda s: s["src"] in ("live", "connected, quiet"))
        out = tmp_path / "demo-out"
        demo = threading.Thread(target=lockstep_demo, args=(out, 60, "--config", str(cfg)))
        demo.start()
        samples = []
        while demo.is_alive():
            samples.append(pg.sample())
            pg.page.wait_for_timeout(40)
        demo.join()
        rows = journal(out / "slots.jsonl")
        check_live(samples, rows, 60)
        s = pg.until(lambda s: s["src"] == "flight ended")  # the companion's "offline"
        assert s["slot"] == "60 / 60" and s["users"] == expected(rows[-1], ended=True)["users"]
        broker.stop()
        pg.until(lambda s: s["src"] == "broker down, reconnecting")
        broker.start()
        s = pg.until(lambda s: s["src"] == "flight ended")  # back, with the retained status
        assert s["slot"] == "60 / 60"
        pg.close()
    finally:
        view.stop()
