"""``uav-vlc view`` without a browser: what it reads from a flight folder and MQTT, and its
HTTP server attacked (traversal, methods, huge and slow requests, many and stuck streams,
the token rule, DNS rebinding), read-only. The page in a real browser: test_view_browser.py."""

import asyncio
import contextlib
import hashlib
import json
import logging
import math
import os
import shutil
import socket
import time
from pathlib import Path

import aiomqtt
import pytest

from companion.view.app import Hub
from companion.view.broker import BrokerSource, parse_url
from companion.view.folder import FolderSource
from companion.view.model import FlightModel, slot_entry
from companion.view.server import Limits, ViewServer, needs_token

from .viewkit import get, journal, request

R_MIN = 0.5  # vlc.params physical profile, CommParams.r_min_bit_s_hz (the demo's)


def load(folder, **kw):
    model = FlightModel()
    src = FolderSource(folder, model, **kw)
    for _ in range(50):
        src.poll()
        if not src.catching_up and src.status != "waiting":
            break
    return model, src


# ----------------------------------------------------------------------------- reading
def test_slot_fields_are_read_defensively():
    assert slot_entry({"slot": "3", "t_s": 1.0}) is None  # no usable slot number
    assert slot_entry({"slot": 2, "t_s": float("nan")}) is None
    e = slot_entry({"slot": 2, "t_s": 1.0, "rates_bit_s_hz": [0.5, "x", float("inf"), None],
                    "led_mask": [1, "a"], "p_led_w": True, "plan_m": [[0, 0, 1], [1, 2], "x"],
                    "mode": "M" * 500, "future_field_w": 3.0})
    assert e["rates_bit_s_hz"] == [0.5, None, None, None]
    assert e["led_mask"] is None and e["p_led_w"] is None  # a bool is not a power
    assert e["plan_m"] == [[0.0, 0.0, 1.0]] and len(e["mode"]) == 80


def test_folder_state_matches_the_journal(view_demo):
    model, src = load(view_demo)
    assert src.status == "ended" and not model.skipped
    rows = journal(view_demo / "slots.jsonl")
    assert [e["slot"] for e in model.slots] == [r["slot"] for r in rows] == list(range(8))
    for r in rows:
        st = model.state_at(r["t_s"] + 0.5)  # within the slot
        assert st["slot"] == r["slot"] and st["slot_number"] == r["slot"] + 1 and st["n_slots"] == 8
        assert [u["rate_bit_s_hz"] for u in st["users"]] == r["rates_bit_s_hz"]
        assert [u["r_min_bit_s_hz"] for u in st["users"]] == [R_MIN] * 4
        assert [u["served"] for u in st["users"]] == [x >= R_MIN for x in r["rates_bit_s_hz"]]
        assert [led["on"] for led in st["leds"]] == r["led_mask"]
        assert st["power_w"] == {"propulsion": r["p_prop_w"], "leds": r["p_led_w"], "circuit": r["p_cir_w"],
                                 "total": r["p_tot_w"]}
        assert st["phase"] == "mission" and st["mode"] == "OFFBOARD"
        # the tlog's positions are put on mission time: the record's position (the newest
        # telemetry at the slot's start) is where the track is then, within V_max (10 m/s)
        # x 0.1 s (the record's sample and the view's may be one telemetry period, 0.05 s,
        # apart, and the view's time is within one setpoint period, 0.05 s)
        here = model.state_at(r["t_s"])["position_m"]
        assert math.dist(here, [r["x_m"], r["y_m"], r["z_m"]]) < 1.0, (r["slot"], here)
        # link health from the tlog: the stream sends 20 setpoints per mission second (a
        # 1 s window holds 20 +- 1), the mock's heartbeat comes every mission second
        link = st["link"]
        assert 19 <= link["setpoint_rate_hz"] <= 21 and 0 <= link["heartbeat_age_s"] < 1.1, link
        assert link["rejected_frames"] == r["rejected_frames"] == 0
    # after the flight: all LEDs off, the summary's figures
    end = model.state_at(None)
    assert end["ended"] and not any(led["on"] for led in end["leds"]) and end["phase"] == "landed"


def test_garbage_in_the_journals_is_skipped_and_counted(view_demo, tmp_path):
    d = tmp_path / "f"
    shutil.copytree(view_demo, d)
    good = (view_demo / "slots.jsonl").read_bytes().splitlines(keepends=True)
    bad = [b"not json\n", b"[1, 2]\n", b'{"slot": -1, "t_s": 3}\n', b"x" * (2 << 20) + b"\n",
           b"\xff\xfe\x00garbage\n", b"\n"]
    mixed = []
    for i, line in enumerate(good):
        mixed.append(line)
        if i < len(bad):
            mixed.append(bad[i])
    (d / "slots.jsonl").write_bytes(b"".join(mixed) + b'{"slot": 9, "t_s"')  # torn last line
    with open(d / "flight.tlog", "ab") as f:
        f.write(bytes(range(256)) * 64)  # junk after the last record
    model, _ = load(d)
    assert [e["slot"] for e in model.slots] == list(range(8))
    assert dict(model.skipped) == {"slots.jsonl: not JSON": 2, "slots.jsonl: not an object": 1,
                                   "slots.jsonl: no slot or t_s": 1, "slots.jsonl: line over 1 MiB": 1}
    assert model.state_at(None)["ended"]


def test_a_new_flight_into_the_folder_and_a_folder_that_disappears(view_demo, tmp_path):
    d = tmp_path / "f"
    shutil.copytree(view_demo, d)
    model, src = load(d)
    rev = model.revision
    assert len(model.slots) == 8
    shutil.rmtree(d)
    src.poll()
    assert src.status == "gone" and len(model.slots) == 8  # the last data stay on the page
    # demo writes the next flight into the same folder: new files (new inodes)
    d.mkdir()
    for name in ("events.jsonl", "slots.jsonl"):
        lines = (view_demo / name).read_text().splitlines(keepends=True)
        (d / name).write_text("".join(lines[:3] if name == "slots.jsonl" else lines))
    for _ in range(3):
        src.poll()
    assert model.revision > rev and [e["slot"] for e in model.slots] == [0, 1, 2]
    assert src.status != "ended"  # no summary.json yet


def test_a_second_start_event_begins_a_new_flight(tmp_path):
    """``fly`` appends into an existing folder: the view shows the newest flight only."""
    ev = [{"t_s": 0.0, "wall_unix_s": 100.0, "event": "start", "speedup": 1.0, "mission": {"n_slots": 2}},
          {"t_s": 0.0, "wall_unix_s": 200.0, "event": "start", "speedup": 1.0, "mission": {"n_slots": 3}}]
    sl = [{"slot": 0, "t_s": 5.0, "wall_unix_s": 105.0, "rates_bit_s_hz": [1.0]},
          {"slot": 0, "t_s": 5.0, "wall_unix_s": 205.0, "rates_bit_s_hz": [2.0]}]
    (tmp_path / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in ev))
    (tmp_path / "slots.jsonl").write_text("".join(json.dumps(s) + "\n" for s in sl))
    model, _ = load(tmp_path)
    assert model.mission["n_slots"] == 3 and len(model.slots) == 1
    assert model.state_at(6.0)["users"][0]["rate_bit_s_hz"] == 2.0


# ----------------------------------------------------------------------------- the server
@contextlib.asynccontextmanager
async def serving(folder, host="127.0.0.1", token=None, **limits):
    model, src = load(folder)
    hub = Hub(model, src, rate_hz=20)
    lim = {"head_timeout_s": 0.5, "slow_client_s": 0.5, "slow_client_bytes": 4096, "max_streams": 3,
           "max_connections": 16, **limits}
    server = ViewServer(hub, host, 0, token=token, limits=Limits(**lim))
    hub.server = server
    await server.start()
    task = asyncio.create_task(hub.run())
    try:
        yield server
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        await server.close()


async def test_routes_and_the_state_record(view_demo):
    async with serving(view_demo) as srv:
        p = srv.port
        status, h, body = await request("127.0.0.1", p, get("/", p))
        assert status == 200 and h["content-type"].startswith("text/html") and b"/static/app.js" in body
        assert "default-src 'none'" in h["content-security-policy"]  # nothing from elsewhere
        for path in ("/static/app.js", "/static/draw.js", "/static/style.css", "/static/favicon.svg"):
            assert (await request("127.0.0.1", p, get(path, p)))[0] == 200, path
        status, h, body = await request("127.0.0.1", p, get("/api/state", p))
        st = json.loads(body)
        assert status == 200 and h["content-type"] == "application/json"
        assert {"slot", "phase", "position_m", "users", "leds", "power_w"} <= set(st)
        assert all({"rate_bit_s_hz", "r_min_bit_s_hz"} <= set(u) for u in st["users"]) and len(st["users"]) == 4
        assert set(st["power_w"]) >= {"propulsion", "leds", "circuit"}
        rows = journal(view_demo / "slots.jsonl")
        _, _, body = await request("127.0.0.1", p, get(f"/api/state?t={rows[3]['t_s'] + 0.1}", p))
        assert json.loads(body)["slot"] == 3
        assert (await request("127.0.0.1", p, get("/api/state?t=soon", p)))[0] == 400
        hist = json.loads((await request("127.0.0.1", p, get("/api/history", p)))[2])
        assert len(hist["slots"]) == 8 and hist["track"] and hist["mission"]["r_min_bit_s_hz"] == R_MIN


TRAVERSALS = ["/static/../server.py", "/static/%2e%2e/server.py", "/static/..%2fserver.py", "//etc/passwd",
              "/static/app.js/../../../etc/passwd", "/../../etc/passwd", "/%2e%2e/%2e%2e/etc/passwd",
              "/static/", "/static", "/static/index.html?x=../../", "/static/..\\server.py",
              "/static/app.js%00.png", "/api/../static/app.js"]


async def test_path_traversal_finds_nothing(view_demo):
    async with serving(view_demo) as srv:
        p = srv.port
        for path in TRAVERSALS:
            status, _, body = await request("127.0.0.1", p, get(path, p))
            assert status == 404 and b"import" not in body and b"root:" not in body, (path, status)
        # not origin-form at all
        status, _, _ = await request("127.0.0.1", p, b"GET http://127.0.0.1/ HTTP/1.1\r\nHost: x\r\n\r\n")
        assert status == 400


async def test_read_only_every_other_method_is_refused(view_demo):
    before = snapshot(view_demo)
    async with serving(view_demo) as srv:
        p = srv.port
        for path in ("/", "/api/state", "/api/history", "/api/stream", "/static/app.js", "/nowhere"):
            for method in ("POST", "PUT", "DELETE", "PATCH", "OPTIONS", "TRACE", "CONNECT"):
                status, h, _ = await request("127.0.0.1", p, get(path, p, method=method))
                assert status == 405 and h["allow"] == "GET, HEAD", (method, path)
        status, _, _ = await request("127.0.0.1", p, get("/api/state", p, extra="Content-Length: 5\r\n") + b"hello")
        assert status == 413
        status, _, body = await request("127.0.0.1", p, get("/api/state", p, method="HEAD"))
        assert status == 200 and body == b""
    assert snapshot(view_demo) == before  # nothing in the flight folder changed


def test_the_view_has_no_way_to_the_vehicle():
    """Nothing in companion/view imports what talks MAVLink or publishes (the link, the
    transports, the autopilot's commands, the MQTT publisher)."""
    import ast
    from pathlib import Path

    import companion.view

    forbidden = {"companion.link", "companion.transport", "companion.autopilot", "companion.mqtt",
                 "companion.codec", "companion.setpoints", "companion.mission", "pymavlink.mavutil"}
    for path in Path(companion.view.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            assert not forbidden & set(names), (path.name, names)


def test_serving_a_flight_loads_nothing_that_talks_to_the_vehicle(view_demo):
    """The same rule at run time and through every import, lazy ones included: a fresh
    interpreter that reads a flight folder and answers /api/state and /api/history has
    loaded none of the modules that talk MAVLink to the vehicle or publish."""
    import subprocess
    import sys

    code = f"""
import asyncio, sys
from companion.view.app import Hub
from companion.view.folder import FolderSource
from companion.view.model import FlightModel
from companion.view.server import ViewServer
from tests.companion.viewkit import get, request

async def main():
    model = FlightModel()
    src = FolderSource({str(view_demo)!r}, model)
    for _ in range(50):
        src.poll()
    hub = Hub(model, src, rate_hz=20)
    server = ViewServer(hub, "127.0.0.1", 0)
    hub.server = server
    await server.start()
    task = asyncio.create_task(hub.run())
    for path in ("/api/state", "/api/history", "/"):
        status, _, _ = await request("127.0.0.1", server.port, get(path, server.port))
        assert status == 200, (path, status)
    task.cancel()
    await server.close()

asyncio.run(main())
forbidden = {{"companion.link", "companion.transport", "companion.autopilot", "companion.mqtt",
             "companion.codec", "companion.setpoints", "companion.mission", "companion.tcp",
             "pymavlink.mavutil", "paho", "aiomqtt"}}
print(sorted(forbidden & set(sys.modules)))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         cwd=Path(__file__).resolve().parents[2])
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout


def test_the_token_printed_at_start_is_the_one_the_server_wants(view_demo):
    """``uav-vlc view DIR --listen 127.0.0.2:0``: the one line it prints carries the token,
    and that token (and only it) opens the API."""
    import re
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "companion", "view", str(view_demo), "--listen", "127.0.0.2:0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        line = proc.stdout.readline()
        m = re.match(r"view: http://127\.0\.0\.2:(\d+)/\?token=([A-Za-z0-9_-]+) ", line)
        assert m, line
        port, token = int(m.group(1)), m.group(2)

        async def probe():
            plain = await request("127.0.0.2", port, get("/api/state", port, host="127.0.0.2"))
            wrong = await request("127.0.0.2", port, get("/api/state", port, host="127.0.0.2",
                                                         extra=f"Authorization: Bearer {token[::-1]}\r\n"))
            right = await request("127.0.0.2", port, get("/api/state", port, host="127.0.0.2",
                                                         extra=f"Authorization: Bearer {token}\r\n"))
            return plain[0], wrong[0], right[0]

        assert asyncio.run(probe()) == (403, 403, 200)
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=10)
    assert token not in err  # printed once, on stdout, never logged


def snapshot(folder):
    return {p.name: (p.stat().st_size, p.stat().st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest())
            for p in sorted(folder.iterdir())}


async def test_huge_and_slow_requests(view_demo):
    async with serving(view_demo) as srv:
        p = srv.port
        status, _, _ = await request("127.0.0.1", p, b"GET /" + b"a" * 20000 + b" HTTP/1.1\r\n\r\n")
        assert status == 431
        many = b"".join(b"X-%d: 1\r\n" % i for i in range(200))
        assert (await request("127.0.0.1", p, get("/", p, extra=many.decode())))[0] == 431
        # slowloris: heads that never finish hold a connection for head_timeout_s (0.5 s) at most
        slow = []
        for _ in range(5):
            r, w = await asyncio.open_connection("127.0.0.1", p)
            w.write(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n")
            slow.append((r, w))
        t0 = time.monotonic()
        assert (await request("127.0.0.1", p, get("/api/state", p)))[0] == 200  # others are served meanwhile
        for r, _w in slow:
            answer = await asyncio.wait_for(r.read(-1), 3.0)
            assert answer.startswith(b"HTTP/1.1 408")
        assert time.monotonic() - t0 < 2.0
        for _r, w in slow:
            w.close()
        assert srv.stats["http_408"] == 5


async def test_connection_limit(view_demo):
    async with serving(view_demo, max_connections=4) as srv:
        p = srv.port
        held = [await asyncio.open_connection("127.0.0.1", p) for _ in range(4)]
        await asyncio.sleep(0.1)
        status, _, _ = await request("127.0.0.1", p, get("/", p))
        assert status == 503
        for _, w in held:
            w.close()
        await asyncio.sleep(0.2)
        assert (await request("127.0.0.1", p, get("/", p)))[0] == 200


async def read_events(reader, n, timeout=5.0):
    """The first ``n`` SSE events (name, data) of a stream."""
    out, buf = [], b""
    async with asyncio.timeout(timeout):
        while len(out) < n:
            buf += await reader.read(65536)
            while b"\n\n" in buf:
                block, buf = buf.split(b"\n\n", 1)
                lines = dict(ln.split(": ", 1) for ln in block.decode().split("\n") if ": " in ln)
                if "event" in lines:
                    out.append((lines["event"], lines.get("data", "")))
    return out


async def open_stream(port):
    r, w = await asyncio.open_connection("127.0.0.1", port)
    w.write(get("/api/stream", port))
    head = await r.readuntil(b"\r\n\r\n")
    return r, w, head


async def test_stream_history_then_state_and_the_stream_limit(view_demo):
    async with serving(view_demo, max_streams=3) as srv:
        p = srv.port
        streams = [await open_stream(p) for _ in range(3)]
        assert all(b"text/event-stream" in h for _, _, h in streams)
        events = await read_events(streams[0][0], 2)
        assert [e for e, _ in events] == ["history", "state"]
        assert json.loads(events[1][1])["slot"] == 7
        status, _, _ = await request("127.0.0.1", p, get("/api/stream", p))
        assert status == 503 and srv.stats["refused_too_many_streams"] == 1
        streams[0][1].close()
        await asyncio.sleep(0.3)
        _, w, head = await open_stream(p)
        assert b"200 OK" in head
        w.close()
        for _, w2, _ in streams[1:]:
            w2.close()


async def test_a_client_that_never_reads_is_dropped(view_demo):
    async with serving(view_demo) as srv:
        p = srv.port
        stuck = socket.socket()
        stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1024)
        stuck.connect(("127.0.0.1", p))
        stuck.sendall(get("/api/stream", p))  # and never reads
        # the state changes at every tick (a replay request moves nothing; make time move)
        src = srv.hub.source
        src.display_time = lambda now_wall=None: time.monotonic() % 50
        r, w, _ = await open_stream(p)
        deadline = time.monotonic() + 10
        while not srv.stats["dropped_slow_clients"] and time.monotonic() < deadline:
            await asyncio.sleep(0.1)
        assert srv.stats["dropped_slow_clients"] == 1
        events = await read_events(r, 5)  # the reading client is served as before
        assert [e for e, _ in events][:1] == ["history"] and len(events) >= 5
        w.close()
        stuck.close()


async def test_token_when_bound_beyond_127_0_0_1(view_demo, caplog):
    """127.0.0.2 is loopback too, but not 127.0.0.1: the token rule applies."""
    assert needs_token("127.0.0.2") and needs_token("0.0.0.0") and not needs_token("127.0.0.1")
    caplog.set_level(logging.DEBUG)
    token = "t0k3n-" + "x" * 20
    async with serving(view_demo, host="127.0.0.2", token=token) as srv:
        p, h = srv.port, "127.0.0.2"
        for path in ("/", "/api/state", "/api/history", "/api/stream", "/static/app.js"):
            assert (await request(h, p, get(path, p, host=h)))[0] == 403, path
        assert (await request(h, p, get("/?token=wrong", p, host=h)))[0] == 403
        assert (await request(h, p, get("/api/state", p, host=h, extra="Authorization: Bearer nope\r\n")))[0] == 403
        status, hdr, _ = await request(h, p, get(f"/?token={token}", p, host=h))
        assert status == 303 and hdr["location"] == "/"  # the token leaves the address bar
        cookie = hdr["set-cookie"].split(";")[0]
        assert cookie == f"uavvlc_view_{p}={token}" and "HttpOnly" in hdr["set-cookie"]
        assert (await request(h, p, get("/api/state", p, host=h, extra=f"Cookie: a=b; {cookie}\r\n")))[0] == 200
        assert (await request(h, p, get("/", p, host=h, extra=f"Authorization: Bearer {token}\r\n")))[0] == 200
        assert (await request(h, p, get("/api/state", p, host=h, extra="Cookie: " + cookie[:-1] + "\r\n")))[0] == 403
    assert token not in caplog.text  # never logged


async def test_loopback_needs_a_loopback_host_header(view_demo):
    """A page on another site that rebinds its name to 127.0.0.1 cannot read the API."""
    async with serving(view_demo) as srv:
        p = srv.port
        status, _, _ = await request("127.0.0.1", p, get("/api/state", p, host="attacker.example"))
        assert status == 421
        assert (await request("127.0.0.1", p, get("/api/state", p, host="localhost")))[0] == 200


# ----------------------------------------------------------------------------- MQTT
def test_broker_url_and_payloads_are_checked():
    assert parse_url("mqtt://127.0.0.1") == ("127.0.0.1", 1883, False, "uavvlc", None)
    assert parse_url("mqtts://h:8884/fleet/7") == ("h", 8884, True, "fleet", 7)
    for bad in ("http://x", "mqtt://", "mqtt://h:99999", "mqtt://h/a/b/c", "mqtt://h/a/0", "mqtt://h/#"):
        with pytest.raises(ValueError):
            parse_url(bad)
    model = FlightModel()
    src = BrokerSource("mqtt://127.0.0.1:1/uavvlc", model)
    src.on_message("uavvlc/1/state", b'{"t_s": 10, "phase": "mission", "pos_enu_m": [1, 2, 3]}')
    for topic, payload in (("uavvlc/1/state", b"not json"), ("uavvlc/1/slot", b"[1]"),
                           ("uavvlc/1/slot", b'{"slot": 1}'), ("uavvlc/2/state", b'{"t_s": 11}'),
                           ("uavvlc/1/event", b"x" * 300_000), ("uavvlc/1/status", b"maybe"),
                           ("uavvlc/1/state", b"[" * 100_000 + b"]" * 100_000)):
        src.on_message(topic, payload)
    src.on_message("uavvlc/1/reports", b"{}")  # not shown, not counted
    assert dict(model.skipped) == {"mqtt state: not JSON": 2, "mqtt slot: not an object": 1,
                                   "mqtt slot: no t_s": 1, "mqtt: another vehicle (system 2)": 1,
                                   "mqtt event: over 256 KiB": 1, "mqtt status: neither online nor offline": 1}
    assert model.state_at(None)["position_m"] == [1.0, 2.0, 3.0]


def test_the_views_inbox_is_bounded_in_bytes():
    # what a flood can make the view hold: at most max_bytes of payloads (the oldest go), and
    # nothing over 256 KiB at all (aiomqtt queues a Message per arrival; these stand in for it)
    from types import SimpleNamespace

    from companion.view.broker import _Inbox

    model = FlightModel()
    inbox = _Inbox(model, max_bytes=1_000_000)
    for i in range(100):
        inbox.put_nowait(SimpleNamespace(topic="uavvlc/1/state", payload=bytes([i % 256]) * 200_000))
        assert inbox.bytes <= 1_000_000
    inbox.put_nowait(SimpleNamespace(topic="uavvlc/1/state", payload=b"x" * (256 * 1024 + 1)))
    assert inbox.qsize() == 5 and inbox.bytes == 5 * 200_000  # 5 x 200 kB fit in 1 MB
    assert inbox.get_nowait().payload[:1] == bytes([95])  # the newest five are kept: 95..99
    assert inbox.bytes == 4 * 200_000
    assert dict(model.skipped) == {"mqtt: dropped: the view fell behind": 95,
                                   "mqtt: over 256 KiB (dropped on arrival)": 1}


@pytest.mark.mqtt
async def test_a_huge_payload_through_the_broker_never_reaches_the_view(broker):
    model = FlightModel()
    src = BrokerSource(f"mqtt://127.0.0.1:{broker.port}", model, backoff_s=(0.1, 0.2))
    task = asyncio.create_task(src.run())
    try:
        deadline = time.monotonic() + 10
        while src.status != "live" and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        assert src.status == "live"
        await asyncio.sleep(0.3)  # subscribed
        async with aiomqtt.Client("127.0.0.1", broker.port, identifier="hostile") as pub:
            await pub.publish("uavvlc/1/event", b"{" + b" " * 2_000_000 + b"}", qos=1)
            await pub.publish("uavvlc/1/state", json.dumps({"t_s": 5.0, "pos_enu_m": [1, 2, 3]}), qos=1)
        while model.t_last != 5.0 and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        assert model.state_at(None)["position_m"] == [1.0, 2.0, 3.0]
        assert dict(model.skipped) == {"mqtt: over 256 KiB (dropped on arrival)": 1}
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError, aiomqtt.MqttError):
            await task


@pytest.mark.mqtt
async def test_broker_restart_and_the_view_never_publishes(broker_factory):
    b = broker_factory
    b.start()
    model = FlightModel()
    src = BrokerSource(f"mqtt://127.0.0.1:{b.port}", model, backoff_s=(0.1, 0.2))
    task = asyncio.create_task(src.run())
    seen = []

    async def watch():
        async with aiomqtt.Client("127.0.0.1", b.port, identifier="watcher") as c:
            await c.subscribe("#")
            async for m in c.messages:
                seen.append((str(m.topic), bytes(m.payload)))

    watcher = asyncio.create_task(watch())
    try:
        async def until(cond, timeout=10.0):
            deadline = time.monotonic() + timeout
            while not cond() and time.monotonic() < deadline:
                src.poll()
                await asyncio.sleep(0.05)
            return cond()

        assert await until(lambda: src.status == "live")
        sent = []
        async with aiomqtt.Client("127.0.0.1", b.port, identifier="companion") as pub:
            for i in range(5):
                payload = json.dumps({"t_s": 20.0 + i, "phase": "mission", "pos_enu_m": [i, 0, 15]}).encode()
                await pub.publish("uavvlc/1/state", payload)
                sent.append(("uavvlc/1/state", payload))
        assert await until(lambda: model.t_last == 24.0)
        assert await until(lambda: len(seen) >= 5)
        await asyncio.sleep(0.3)
        assert seen == sent  # everything on the broker came from the test: the view published nothing
        b.stop()
        assert await until(lambda: src.status == "reconnecting")
        assert "unreachable" in src.detail and model.state_at(None)["position_m"] == [4.0, 0.0, 15.0]
        b.start()
        assert await until(lambda: src.status == "live" and src.connects == 2)
        async with aiomqtt.Client("127.0.0.1", b.port, identifier="companion") as pub:
            await pub.publish("uavvlc/1/state", json.dumps({"t_s": 30.0, "pos_enu_m": [9, 9, 9]}))
        assert await until(lambda: model.t_last == 30.0)
    finally:
        for t in (task, watcher):
            t.cancel()
            with contextlib.suppress(asyncio.CancelledError, aiomqtt.MqttError):
                await t
