"""Hostile input at the companion's MAVLink boundary: framing, signing, reply address, values,
setpoints, failing logs; and the fuzz flight through a hostile-autopilot proxy."""

import asyncio
import math
import os
import socket
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.analyze import tlog_flight
from companion.app import build_params, build_planner, load_policy
from companion.autopilot import Autopilot, SetpointLimits
from companion.clock import Clock
from companion.codec import FrameParser, SigningCodec
from companion.config import load as load_config
from companion.demo import MockProcess, mock_argv
from companion.leds import SimulationLedDriver
from companion.link import MavlinkLink
from companion.mission import Companion
from companion.records import Journal, read_journal
from companion.rejections import Rejections
from companion.tlog import TlogWriter, read_tlog
from companion.users import SimulatedUsers
from companion.vehicle import VehicleState
from vlc.alloc.baselines import GreedyAllocator

from .fly_process import MOCK_ARGS
from .hostile import CLASSES, EXPECTED, SIGNED_CLASSES, HostileProxy

KEY = bytes(range(32))


def _mav(sysid=1, compid=1, key=None, link_id=0, ts=None):
    m = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        m.signing.secret_key, m.signing.link_id, m.signing.sign_outgoing = key, link_id, True
        m.signing.timestamp = ts if ts is not None else 10**12
    return m


def _pos(m, z=-15.0, t_ms=1000, vx=0.5):
    # non-zero last fields: MAVLink 2 trims trailing zero bytes of a payload
    return m.local_position_ned_encode(t_ms, 1.0, 2.0, z, vx, 0.25, 0.125).pack(m)


def _parser(key=None):
    codec = SigningCodec(None)
    if key is not None:
        codec.signing.secret_key = key
        codec.signing.timestamp = 10**12
        codec.signing.allow_unsigned_callback = lambda _m, i: i == mavlink2.MAVLINK_MSG_ID_RADIO_STATUS
    rej = Rejections("test", __import__("logging").getLogger("test"))
    return FrameParser(codec, rej.reject), rej


# --- framing ----------------------------------------------------------------------------
def test_a_truncated_frame_does_not_swallow_the_next_one_in_a_stream():
    p, rej = _parser()
    m = _mav()
    good = _pos(m)
    out = p.feed(good[:20] + good + good)  # pymavlink's parse_buffer loses the second frame here
    assert [x.get_type() for x in out] == ["LOCAL_POSITION_NED"] * 2
    assert rej.as_dict() == {"bad_crc": 1}  # one run of junk, counted once


def test_each_datagram_is_parsed_on_its_own():
    p, rej = _parser()
    good = _pos(_mav())
    assert p.feed_datagram(good[:30]) == []  # truncated: not glued to the next datagram
    assert [x.get_type() for x in p.feed_datagram(good)] == ["LOCAL_POSITION_NED"]
    assert p.feed_datagram(b"\x00\x01junk") == []
    assert rej.as_dict() == {"truncated": 1, "bad_prefix": 1}


def test_garbage_between_frames_counts_once_per_run():
    p, rej = _parser()
    good = _pos(_mav())
    bad = bytearray(good)
    bad[-1] ^= 0xFF
    out = p.feed_datagram(b"\x01\x02\x03" + good + bytes(bad) + good)
    assert len(out) == 2
    assert rej.as_dict() == {"bad_prefix": 1, "bad_crc": 1}


# --- signing ----------------------------------------------------------------------------
def test_a_forged_frame_with_a_huge_timestamp_does_not_blind_the_stream():
    p, rej = _parser(KEY)
    genuine = _mav(key=KEY, ts=10**12)
    forged = _mav(key=os.urandom(32), ts=2**48 - 2)  # wrong key, timestamp near the maximum
    assert len(p.feed_datagram(_pos(genuine))) == 1
    assert p.feed_datagram(_pos(forged)) == []
    assert len(p.feed_datagram(_pos(genuine))) == 1  # pymavlink's check_signature: "old timestamp"
    assert rej.as_dict() == {"bad_signature": 1}
    assert max(p.codec.signing.stream_timestamps.values()) < 2**40
    assert p.codec.signing.timestamp < 2**40


def test_replays_unsigned_and_stale_streams_are_refused_by_reason():
    p, rej = _parser(KEY)
    g = _mav(key=KEY, ts=10**12)
    first = _pos(g)
    assert len(p.feed_datagram(first)) == 1
    assert len(p.feed_datagram(_pos(g))) == 1
    assert p.feed_datagram(first) == []  # replay: timestamp not newer than the stream's
    assert p.feed_datagram(_pos(_mav())) == []  # unsigned
    radio = _mav()
    assert len(p.feed_datagram(radio.radio_status_encode(200, 190, 100, 0, 0, 0, 0).pack(radio))) == 1
    # a new stream (another link id) more than one minute behind our timestamp
    old = _mav(key=KEY, link_id=3, ts=10**12 - 60 * 100_000 - 1)
    assert p.feed_datagram(_pos(old)) == []
    assert rej.as_dict() == {"replay": 1, "unsigned": 1, "stale_stream": 1}


# --- reply address ----------------------------------------------------------------------
def _udp_sock():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


async def _recv(sock, timeout=2.0):
    loop = asyncio.get_running_loop()
    return await asyncio.wait_for(loop.sock_recv(sock, 4096), timeout)


async def test_udpin_answers_only_the_autopilot_it_identified():
    port = _udp_sock()
    p = port.getsockname()[1]
    port.close()
    link = MavlinkLink(f"udpin://127.0.0.1:{p}", system_id=1, component_id=191)
    state = VehicleState(clock=Clock(1.0).now)
    link.add_listener(state.on_message)
    link.peer_gate = state.is_from_autopilot
    ap_sock, attacker, camera = _udp_sock(), _udp_sock(), _udp_sock()
    async with link:
        ap = _mav(1, 1)
        ap_sock.sendto(ap.heartbeat_encode(2, 12, 0, 0, 3).pack(ap), ("127.0.0.1", p))
        await asyncio.sleep(0.05)
        for _ in range(50):  # one-byte datagrams from another port, and a camera of system 1
            attacker.sendto(b"\x00", ("127.0.0.1", p))
        cam = _mav(1, 100)
        camera.sendto(cam.heartbeat_encode(30, 8, 0, 0, 3).pack(cam), ("127.0.0.1", p))
        await asyncio.sleep(0.05)
        link.send(link.mav.heartbeat_encode(18, 8, 0, 0, 4))
        data = await _recv(ap_sock)
        assert mavlink2.MAVLink(None).parse_buffer(data)[0].get_srcComponent() == 191
        with pytest.raises(TimeoutError):
            await _recv(attacker, 0.2)
        with pytest.raises(TimeoutError):
            await _recv(camera, 0.1)
    assert link.stats["bad_prefix"] == 50
    assert state.rejections["other_component"] == 1
    for s in (ap_sock, attacker, camera):
        s.close()


# --- values -----------------------------------------------------------------------------
class _FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def _msg(raw):
    return mavlink2.MAVLink(None).parse_buffer(raw)[0]


def _locked_state():
    clock = _FakeClock()
    st = VehicleState(clock=clock)
    ap = _mav(1, 1)
    st.on_message(_msg(ap.heartbeat_encode(2, 12, 0, 0, 3).pack(ap)))
    return st, clock, ap


def test_non_finite_and_absurd_values_are_refused_and_counted():
    st, _clock, ap = _locked_state()
    st.on_message(_msg(_pos(ap, z=-15.0, t_ms=1000)))
    good = st.pos_m.copy()
    for bad in (float("nan"), float("inf"), 1e30):
        st.on_message(_msg(ap.local_position_ned_encode(1000, 0, 0, -15, bad, 0, 0).pack(ap)))
    st.on_message(_msg(ap.home_position_encode(0, 0, 0, float("nan"), 0, 0, [1, 0, 0, 0], 0, 0, 0).pack(ap)))
    st.on_message(_msg(ap.sys_status_encode(0, 0, 0, 0, 0, 0, 101, 0, 0, 0, 0, 0, 0).pack(ap)))
    assert np.array_equal(st.pos_m, good) and np.all(np.isfinite(st.vel_m_s))
    assert not st.home_set and np.all(np.isfinite(st.home_enu_m))  # NaN home never stored
    assert math.isnan(st.battery_pct)
    assert st.rejections.as_dict() == {"non_finite": 3, "out_of_bounds": 2}


def test_a_spoofed_altitude_is_an_implausible_jump_but_real_motion_is_not():
    st, clock, ap = _locked_state()
    st.on_message(_msg(_pos(ap, z=-0.1, t_ms=1000)))
    clock.t = 0.05
    st.on_message(_msg(_pos(ap, z=-15.0, t_ms=1050)))  # 15 m in 50 ms: a spoof
    assert st.pos_m[2] == pytest.approx(0.1, abs=1e-6)
    clock.t = 1.0
    st.on_message(_msg(_pos(ap, z=-3.0, t_ms=2000)))  # 2.9 m in 1 s: a climb
    assert st.pos_m[2] == pytest.approx(3.0)
    clock.t = 1.05
    st.on_message(_msg(_pos(ap, z=-3.0, t_ms=4_000_000)))  # time far ahead: would poison the next
    clock.t = 1.1
    st.on_message(_msg(_pos(ap, z=-3.1, t_ms=2100)))
    assert st.pos_time_s == pytest.approx(2.1)
    assert st.rejections.as_dict() == {"implausible_jump": 1, "time_jump": 1}
    clock.t = 10.0  # nothing accepted for longer than reanchor_s (e.g. an EKF reset): start over
    st.on_message(_msg(_pos(ap, z=-40.0, t_ms=11000)))
    assert st.pos_m[2] == pytest.approx(40.0) and st.reanchors == 1


def test_other_components_and_systems_are_ignored():
    st, _clock, _ap = _locked_state()
    cam, other = _mav(1, 100), _mav(2, 1)
    st.on_message(_msg(cam.sys_status_encode(0, 0, 0, 0, 0, 0, 5, 0, 0, 0, 0, 0, 0).pack(cam)))
    st.on_message(_msg(other.heartbeat_encode(2, 12, 128, 0, 4).pack(other)))
    st.on_message(_msg(cam.command_ack_encode(400, 0).pack(cam)))
    assert math.isnan(st.battery_pct) and st.target_system == 1 and st.heartbeats == 1
    assert st.rejections.as_dict() == {"other_component": 2, "other_system": 1}


# --- setpoints: the last line of defence --------------------------------------------------
class _Sent:
    def __init__(self):
        self.mav = _mav(1, 191)
        self.out = []

    def send(self, msg):
        self.out.append(msg)


def test_setpoints_never_leave_the_envelope_or_v_max():
    params = build_params(load_config(None))
    f = params.flight
    link = _Sent()
    ap = Autopilot(link, VehicleState(target_system=1), Clock(1.0))  # type: ignore[arg-type]
    ap.limits = SetpointLimits.from_flight(f)
    ap.send_setpoint([1e30, -1e30, 1e30], [1e30, 0, 0], [0, 0, 1e30])
    ap.send_setpoint([float("nan"), 0, 15], [0, 0, 0])
    ap.send_setpoint([0, 0, 15], [0, float("inf"), 0])
    ap.send_setpoint([1, 2, 15], [1, 1, 0])
    assert len(link.out) == 2
    m = link.out[0]
    assert (m.y, m.x, -m.z) == (f.box_max_m[0], f.box_min_m[1], f.box_max_m[2])  # NED on the wire
    assert math.hypot(m.vx, m.vy, m.vz) == pytest.approx(f.v_max_m_s)
    assert math.hypot(m.afx, m.afy, m.afz) == pytest.approx(f.a_max_m_s2)
    assert ap.setpoint_rejections.as_dict() == {"acceleration_clamped": 1, "non_finite": 2,
                                                "position_clamped": 1, "velocity_clamped": 1}


# --- failing logs -----------------------------------------------------------------------
@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_log_writers_on_a_full_disk_never_raise(tmp_path):
    (tmp_path / "t.tlog").symlink_to("/dev/full")
    (tmp_path / "j.jsonl").symlink_to("/dev/full")
    seen = []
    w = TlogWriter(tmp_path / "t.tlog", flush_interval_s=0.0)
    w.on_failure = lambda name, err: seen.append((name, err))
    j = Journal(tmp_path / "j.jsonl")
    j.on_failure = lambda name, err: seen.append((name, err))
    for _ in range(3):
        w.write(b"\xfd" * 30)
        j.write({"a": 1})
    w.close()
    j.close()
    assert [n for n, _ in seen] == ["t.tlog", "j.jsonl"]  # once each
    assert all("No space left" in e for _, e in seen)


def test_a_log_that_cannot_be_created_is_reported_not_raised(tmp_path):
    # The log directory's place is taken by a file: creating it fails (as root too, unlike
    # a read-only directory).
    (tmp_path / "taken").write_text("")
    w = TlogWriter(tmp_path / "taken" / "x.tlog")
    j = Journal(tmp_path / "taken" / "x.jsonl")
    w.write(b"x")
    j.write({"a": 1})
    w.close()
    j.close()
    assert w.error.startswith(("FileExistsError", "NotADirectoryError")), w.error
    assert j.error and j.count == 0


# --- flights ----------------------------------------------------------------------------
async def _fly(out: Path, *, flavor="ardupilot", slots=6, speedup=4.0, key=None, proxy=None,
               cfg=None, lockstep=False):
    """One flight through ``proxy``; ``lockstep``: mission time in lock-step with the mock (the
    proxy forwards the TIMESYNC exchange like any frame), so a loaded machine cannot stall it."""
    if lockstep:
        speedup = 1.0
    extra = ["--ready-after", "0.5", *MOCK_ARGS[flavor], *(["--lockstep"] if lockstep else [])] + (
        ["--signing-key", key.hex()] if key else [])
    mock = MockProcess(mock_argv(flavor, speedup, "udp", extra), out / "mock.log")
    over = {"mission": {"n_slots": slots, "policy": "greedy", "auto_arm": True}, "link": {},
            "safety": {"param_check": "warn"}}
    if key is not None:
        (out / "key").write_text(key.hex() + "\n")
        over["link"]["signing_key_file"] = str(out / "key")
    for k, v in (cfg or {}).items():
        over.setdefault(k, {}).update(v)
    c = load_config(None, over)
    params = build_params(c)
    allocator, _ = load_policy(c.mission.policy, params)
    planner = build_planner(params, c.mission.planner_horizon_slots, c.mission.tracking_margin)
    injector = None
    try:
        url = await mock.start("udp")
        if proxy is not None:
            url = await proxy.start(url)
        c = c.with_(link={"url": url, "connect_timeout_s": 60.0, "lockstep": lockstep})
        comp = Companion(c, params, allocator=allocator, fallback=GreedyAllocator(params), planner=planner,
                         users=SimulatedUsers(params, seed=c.mission.seed), leds=SimulationLedDriver(),
                         out_dir=out, clock=Clock(speedup))
        if proxy is not None:
            injector = asyncio.create_task(proxy.inject(
                ready=lambda: comp.state is not None and comp.state.have_position,
                stop=lambda: str(comp.phase) in ("landed", "aborted")))
        result = await comp.run()
        drops = proxy.drops if proxy is not None else 0
    finally:
        if injector is not None:
            injector.cancel()
        if proxy is not None:
            proxy.close()
        await mock.stop()
    return result, comp, drops


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
async def test_a_full_disk_does_not_stop_the_flight(tmp_path):
    # The tlog and both journals on /dev/full: every write fails with a real ENOSPC.
    for name in ("flight.tlog", "events.jsonl", "slots.jsonl"):
        (tmp_path / name).symlink_to("/dev/full")
    result, comp, _ = await _fly(tmp_path, flavor="px4", slots=3, speedup=8.0)
    assert result.ok, result.summary.get("abort_reason")
    fails = result.summary["log_failures"]
    assert set(fails) == {"flight.tlog", "events.jsonl", "slots.jsonl"}
    assert all("No space left" in e for e in fails.values())
    ev = [e for e in comp.events if e["event"] == "log_write_failed"]
    assert sorted(e["file"] for e in ev) == sorted(fails)  # one event per file, not per write
    assert len(comp.slot_records) == 3 and (tmp_path / "slots.parquet").exists()


async def test_summary_on_a_full_disk_is_reported_once_and_the_flight_ends_normally(tmp_path, caplog,
                                                                                   monkeypatch):
    from companion.fly import EXIT_OK
    from companion.fly import fly as fly_command

    from .disk import FullDisk, on_first_write_to

    # `uav-vlc fly`'s own ending (in-process): the disk is full when summary.json is written
    # (ENOSPC injected at the write, tests/companion/disk.py; summary.json is written to a
    # temporary file and renamed, so a symlink to /dev/full would simply be replaced)
    out = tmp_path / "out"
    out.mkdir()
    FullDisk(out, on_first_write_to(".summary.json.tmp")).install(monkeypatch)
    mock = MockProcess(mock_argv("px4", 1.0, "udp", ["--ready-after", "0.5", "--deploy-params", "--lockstep"]),
                       tmp_path / "mock.log")
    try:
        url = await mock.start("udp")
        cfg = load_config(None, {"mission": {"n_slots": 2, "policy": "greedy", "auto_arm": True},
                                 "link": {"url": url, "lockstep": True}, "log": {"plots": False}})
        code, s = await fly_command(cfg, out, speedup=1.0, quiet=True)
    finally:
        await mock.stop()
    assert code == EXIT_OK and s["mission_complete"] is True
    assert s["log_failures"] == {"summary.json": "OSError: No space left on device"}
    assert not (out / "summary.json").exists()  # not an empty one
    from companion.outputs import logs_line

    assert logs_line(s) == "summary.json not written: the disk is full"  # fly's closing line
    assert not [r for r in caplog.records if r.exc_info]  # no traceback


def _check_setpoints(out: Path, comp, result):
    """Every setpoint we sent (the tlog) finite, within V_max and the envelope; those from the
    flight to the mission start until the landing inside the box itself."""
    f = comp.params.flight
    lim = SetpointLimits.from_flight(f)
    ev = {e["event"] + ":" + str(e.get("phase_new", "")): e["wall_unix_s"] for e in comp.events}
    t0, t1 = ev["phase:to_start"], ev["phase:landing"]
    n = inside = 0
    for t_us, m in read_tlog(out / "flight.tlog"):
        if m.get_type() != "SET_POSITION_TARGET_LOCAL_NED" or m.get_srcComponent() != 191:
            continue
        n += 1
        p = np.array([m.y, m.x, -m.z])  # NED -> ENU
        v = np.array([m.vy, m.vx, -m.vz])
        assert np.all(np.isfinite(p)) and np.all(np.isfinite(v)), m
        assert np.linalg.norm(v) <= f.v_max_m_s + 1e-4, m
        assert np.all(p >= np.array(lim.lo_m) - 1e-4) and np.all(p <= np.array(lim.hi_m) + 1e-4), m
        if t0 + 0.2 < t_us / 1e6 < t1:
            inside += 1
            assert np.all(p >= np.array(f.box_min_m) - 1e-4) and np.all(p <= np.array(f.box_max_m) + 1e-4), m
    assert n > 100 and inside > 50


def _check_counted(proxy: HostileProxy, result, drops: int):
    """Each injected class counted, exactly, under its own reasons (less what the kernel
    dropped on a full socket buffer, measured); genuine traffic adds no rejection there."""
    rej = result.summary["rejections"]
    for cls in proxy.classes:
        group, reasons = EXPECTED[cls]
        got = sum(rej[group].get(r, 0) for r in reasons)
        assert proxy.injected[cls] - drops <= got <= proxy.injected[cls], (cls, got, proxy.injected[cls], rej)
    expected_reasons = {r for cls in proxy.classes for r in EXPECTED[cls][1]}
    other = {k: v for g in ("link", "telemetry") for k, v in rej[g].items()
             if k not in expected_reasons and k != "before_autopilot"}
    assert other == {}, other
    assert rej["setpoints"] == {}  # telemetry checks held: the last line of defence never fired


async def _fuzz_flight(tmp_path, per_class, slots, signed, flavor, rate_hz, speedup=2.0, lockstep=True):
    # Lock-step (the default): injection at rate_hz per mission second, and a stall of the test
    # machine cannot look like a link loss caused by the traffic. On wall time (the soak tier),
    # speed-up 2 or 1 gives the 3 s heartbeat timeout 1.5 s of wall time or more.
    classes = CLASSES + (SIGNED_CLASSES if signed else ())
    proxy = HostileProxy(classes, per_class, key=KEY if signed else None, rate_hz=rate_hz, seed=1)
    result, comp, drops = await _fly(tmp_path, flavor=flavor, slots=slots, key=KEY if signed else None,
                                     proxy=proxy, speedup=speedup, lockstep=lockstep)
    assert result.ok, result.summary.get("abort_reason")
    assert all(proxy.injected[c] == per_class for c in classes), proxy.injected  # all sent in flight
    fs = result.summary["failsafes"]
    assert not {"link_lost", "pilot_takeover", "low_battery", "mode_lost_during_link_loss"} & set(fs), fs
    assert drops <= sum(proxy.injected.values()) // 20, drops  # else the count check below is weak
    _check_counted(proxy, result, drops)
    _check_setpoints(tmp_path, comp, result)
    # No injected position was ever taken: the accepted track has neither the +200 m
    # altitudes nor the +40 m/s speeds (so no spoof ended the take-off early either).
    f = comp.params.flight
    track = np.array([s.pos_m for s in comp.state.history])
    speed = np.linalg.norm(np.array([s.vel_m_s for s in comp.state.history]), axis=1)
    assert np.all(track[:, 2] <= f.box_max_m[2]) and np.all(speed <= f.v_max_m_s), (track.max(0), speed.max())
    assert np.all(np.linalg.norm(np.diff(track, axis=0), axis=1) < 1.0)
    assert math.isfinite(result.home_error_m) and result.home_error_m < 1.0
    # The tlog holds the refused frames too: its analysis applies the same checks, counts
    # them (the value and source reasons exactly as in flight) and keeps them off the track.
    fl = tlog_flight(tmp_path / "flight.tlog", speedup=speedup, lockstep=lockstep)
    live = result.summary["rejections"]["telemetry"]
    for reason in ("non_finite", "out_of_bounds", "other_system", "other_component"):
        assert fl["rejected"].get(reason, 0) == live.get(reason, 0), (reason, fl["rejected"], live)
    t2 = fl["_track"]
    assert np.all(t2[:, 2] <= f.box_max_m[2]) and fl["max_speed_m_s"] <= f.v_max_m_s, (t2.max(0), fl)
    assert np.all(np.linalg.norm(np.diff(t2, axis=0), axis=1) < 1.0)


async def test_fuzz_hostile_autopilot_signed(tmp_path):
    """All classes, signing on, 1500 frames per class (16 500 in all) in one short mission."""
    await _fuzz_flight(tmp_path, per_class=1500, slots=8, signed=True, flavor="ardupilot", rate_hz=1500)


@pytest.mark.soak
@pytest.mark.timeout(900)
@pytest.mark.parametrize(("signed", "flavor"), [(False, "px4"), (True, "ardupilot")])
async def test_fuzz_hostile_autopilot_20000_per_class(tmp_path, signed, flavor):
    # 8 or 11 classes x 20 000 frames at 1500/s (the default tier's rate): 107 s or 147 s of
    # injection; 160 slots in real time (speed-up 1: a long flight meets more stalls of a
    # loaded machine) are 160 s, plus take-off and landing
    await _fuzz_flight(tmp_path, per_class=20_000, slots=160, signed=signed, flavor=flavor, rate_hz=1500,
                       speedup=1.0, lockstep=False)


def test_journal_survives_what_it_wrote(tmp_path):
    j = Journal(tmp_path / "a.jsonl")
    j.write({"x": float("nan")})
    j.close()
    assert read_journal(tmp_path / "a.jsonl") == [{"x": None}]
