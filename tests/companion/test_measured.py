"""The measured power and the wind estimate: the battery meter, the wind parser, the
transition journal, and a flight in field conditions whose measured power is checked
against Zeng's formula along the vehicle's own telemetry."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.battery import BatteryLimits, BatteryMeter, limits_for
from companion.transitions import TransitionError, read_transitions
from companion.wind import WindEstimate, wind_enu_of_wind_msg

from .flights import fly

G = 9.80665


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def frames(sysid: int = 1):
    enc = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    dec = mavlink2.MAVLink(None)

    def make(msg):
        return dec.parse_buffer(bytearray(msg.pack(enc)))[0]
    return make


def battery_status(mv_cells, ca, *, ext=(0, 0, 0, 0), bid=0):
    cells = list(mv_cells) + [65535] * (10 - len(mv_cells))
    return mavlink2.MAVLink_battery_status_message(
        id=bid, battery_function=0, type=1, temperature=32767, voltages=cells, current_battery=ca,
        current_consumed=-1, energy_consumed=-1, battery_remaining=50, voltages_ext=list(ext))


def sys_status(mv, ca):
    return mavlink2.MAVLink_sys_status_message(0, 0, 0, 500, mv, ca, 50, 0, 0, 0, 0, 0, 0)


def meter(clock, **limits):
    return BatteryMeter(clock, lambda m: m.get_srcSystem() == 1 and m.get_srcComponent() == 1,
                        limits=BatteryLimits(**limits))


def test_mean_power_is_the_zero_order_hold_integral_of_v_times_i() -> None:
    clk, make = Clock(), frames()
    m = meter(clk)
    # 16.0 V (4 x 4000 mV) at 6.25 A = 100 W from t = 0, 16.0 V at 12.5 A = 200 W from t = 0.5
    for t, ca in ((0.0, 625), (0.5, 1250)):
        clk.t = t
        m.on_message(make(battery_status([4000] * 4, ca)))
    r = m.mean_power(0.0, 1.0)
    assert r.power_w == pytest.approx(0.5 * 100.0 + 0.5 * 200.0) and r.samples == 2
    assert r.source == "BATTERY_STATUS" and r.coverage == 1.0
    # a window starting between samples holds the earlier one: [0.25, 1] = 0.25 x 100 + 0.5 x 200
    assert m.mean_power(0.25, 1.0).power_w == pytest.approx((0.25 * 100.0 + 0.5 * 200.0) / 0.75)


def test_pack_voltage_as_ardupilot_and_px4_send_it() -> None:
    clk, make = Clock(), frames()
    m = meter(clk)
    # ArduPilot without cell monitoring: the pack voltage in the first entries, in chunks of
    # at most 65534 mV (send_battery_status); 14S at 58.8 V = 65534 + ... no: 58800 mV in one
    m.on_message(make(battery_status([58800], 1000)))
    clk.t = 1.0
    assert m.mean_power(0.0, 1.0).power_w == pytest.approx(58.8 * 10.0)
    # 24S at 100 V: 65534 + 34466 mV in two entries
    m2 = meter(clk)
    m2.on_message(make(battery_status([65534, 34466], 200)))
    clk.t = 2.0
    assert m2.mean_power(1.0, 2.0).power_w == pytest.approx(100.0 * 2.0)
    # cells 11-14 in voltages_ext (0 = none)
    m3 = meter(clk)
    m3.on_message(make(battery_status([4000] * 10, 100, ext=(4000, 4000, 0, 0))))
    clk.t = 3.0
    assert m3.mean_power(2.0, 3.0).power_w == pytest.approx(48.0 * 1.0)


def test_sys_status_stands_in_when_no_battery_status_covers_the_window() -> None:
    clk, make = Clock(), frames()
    m = meter(clk)
    m.on_message(make(sys_status(15000, 1000)))
    clk.t = 0.5
    m.on_message(make(battery_status([4000] * 4, -1)))  # current not measured: no sample, no refusal
    clk.t = 1.0
    r = m.mean_power(0.0, 1.0)
    assert r.power_w == pytest.approx(150.0) and r.source == "SYS_STATUS"
    assert m.rejections.total == 0


def test_missing_stale_and_hostile_battery_telemetry() -> None:
    from vlc.params import profile

    clk, make = Clock(), frames()
    # the companion's bound for Zeng's airframe: ten times hover (168.5 W) plus avionics (15 W)
    lim = limits_for(profile("physical"))
    assert lim.max_power_w == pytest.approx(10 * (168.5 + 15.0), abs=1.0)
    m = meter(clk, max_power_w=lim.max_power_w)
    assert m.mean_power(0.0, 1.0).power_w is None and m.mean_power(0.0, 1.0).reason == "no_samples"
    m.on_message(make(battery_status([4000] * 4, 1000)))
    clk.t = 10.0
    r = m.mean_power(9.0, 10.0)  # the last sample is 9 s old: older than max_age_s (2 s)
    assert r.power_w is None and r.reason == "stale"
    half = m.mean_power(1.0, 4.0)  # held 2 s into a 3 s window: 1/3 covered, below one half
    assert half.power_w is None and half.coverage == pytest.approx(1.0 / 3.0)
    hostile = [battery_status([4000] * 4, -500),  # a charging current in flight
               battery_status([65534] * 10, 1000),  # 655 V
               battery_status([4000] * 4, 32767),  # 16 V x 327 A = 5.2 kW: far beyond this airframe
               sys_status(65000, 20000)]  # 65 V x 200 A = 13 kW
    for msg in hostile:
        m.on_message(make(msg))
    m.on_message(frames(sysid=7)(battery_status([4000] * 4, 1000)))  # another vehicle: ignored
    m.on_message(make(battery_status([4000] * 4, 1000, bid=1)))  # another pack: not this supply
    good = make(battery_status([4000] * 4, 500))
    m.on_message(good)
    m.on_message(good)  # replayed: the same frame (sequence number and content) again
    assert m.rejections.as_dict() == {"negative_current": 1, "out_of_bounds": 3, "repeated_frame": 1}
    assert m.accepted == 2


def test_wind_messages_decode_to_east_north() -> None:
    # ArduPilot's WIND for air moving 3.5 m/s east, 4 m/s north (send_wind: from
    # atan2(-3.5, -4) = -138.81 deg, 5.315 m/s)
    e, n = wind_enu_of_wind_msg(math.degrees(math.atan2(-3.5, -4.0)), math.hypot(3.5, 4.0), 0.0)
    assert (e, n) == pytest.approx((3.5, 4.0))
    # a wind FROM the north (direction 0) blows south; from the east (90) blows west
    assert wind_enu_of_wind_msg(0.0, 5.0, 0.0) == pytest.approx((0.0, -5.0))
    assert wind_enu_of_wind_msg(90.0, 5.0, 0.0) == pytest.approx((-5.0, 0.0), abs=1e-12)
    # the speed is 3-D: with 3 m/s down the horizontal part is 4 m/s
    assert wind_enu_of_wind_msg(180.0, 5.0, 3.0) == pytest.approx((0.0, 4.0), abs=1e-12)
    clk, make = Clock(), frames()
    w = WindEstimate(clk, lambda m: m.get_srcSystem() == 1)
    w.on_message(make(mavlink2.MAVLink_wind_cov_message(0, 4.0, 3.0, 0.0, 0.5, 0.0, 500.0, 0.0, 0.0)))
    assert w.estimate() == pytest.approx([3.0, 4.0]) and w.source == "WIND_COV"  # wind_x north, wind_y east
    for bad in (mavlink2.MAVLink_wind_message(float("nan"), 3.0, 0.0), mavlink2.MAVLink_wind_message(0.0, 1e30, 0.0),
                mavlink2.MAVLink_wind_message(0.0, -2.0, 0.0), mavlink2.MAVLink_wind_message(0.0, 2.0, 5.0),
                mavlink2.MAVLink_wind_message(900.0, 2.0, 0.0),
                mavlink2.MAVLink_wind_cov_message(0, 1e30, 0.0, 0.0, 0.5, 0.0, 500.0, 0.0, 0.0)):
        w.on_message(make(bad))
    w.on_message(make(mavlink2.MAVLink_wind_cov_message(0, float("nan"), float("nan"), 0, 0, 0, 0, 0, 0)))
    w.on_message(frames(sysid=9)(mavlink2.MAVLink_wind_message(0.0, 20.0, 0.0)))
    assert w.rejections.as_dict() == {"non_finite": 1, "out_of_bounds": 5, "unknown": 1}
    assert w.estimate() == pytest.approx([3.0, 4.0])
    clk.t = 11.0
    assert w.estimate() is None  # older than 10 s: unknown


def _journal(tmp_path, lines):
    p = tmp_path / "transitions.jsonl"
    p.write_text("".join(x if isinstance(x, str) else json.dumps(x) + "\n" for x in lines))
    return p


HEAD = {"kind": "header", "format": "uav-vlc-transitions", "version": 1, "n_slots": 5, "n_users": 2, "n_leds": 4,
        "profile": "field"}


def _slot(k, obs=(0.1, 0.2), act=(0.5,)):
    return {"kind": "slot", "slot": k, "policy_input": list(obs), "action_raw": list(act),
            "rates_bit_s_hz": [1.0, 1.0], "violation": [0.0] * 9, "feasible": True, "p_battery_w": 180.0}


def test_transition_journal_reading_skips_and_counts_what_is_broken(tmp_path) -> None:
    lines = [HEAD, _slot(0), "{damaged\n", _slot(1, obs=(9.0, 9.0)),
             {**_slot(2), "rates_bit_s_hz": [1.0]},  # wrong length
             {**_slot(3), "p_battery_w": "lots"}, [1, 2], _slot(4), '{"kind": "slot", "slot": 3, "policy_']
    head, slots, bad = read_transitions(_journal(tmp_path, lines))
    assert head["format"] == "uav-vlc-transitions" and bad == 5
    assert [s["slot"] for s in slots] == [0, 1, 4]
    assert slots[0]["next_policy_input"] == [9.0, 9.0]  # slot 1 follows slot 0
    assert slots[1]["next_policy_input"] is None and slots[2]["next_policy_input"] is None  # a gap, the end
    with pytest.raises(TransitionError, match="no header"):
        read_transitions(_journal(tmp_path, [_slot(0)]))
    with pytest.raises(TransitionError, match="no header"):
        read_transitions(_journal(tmp_path, []))
    with pytest.raises(TransitionError, match="version 9"):
        read_transitions(_journal(tmp_path, [{**HEAD, "version": 9}]))
    with pytest.raises(TransitionError, match="cannot read"):
        read_transitions(tmp_path / "none.jsonl")


def test_a_slot_the_journal_cannot_write_is_left_out_and_the_journal_goes_on(tmp_path) -> None:
    from types import SimpleNamespace

    from companion.transitions import TransitionJournal

    def rec(k, policy_input):
        return SimpleNamespace(slot=k, t_s=float(k), slots_left=3 - k, policy_input=policy_input, action_raw=[0.5],
                               fallback=None, allocator="x", measured=dict, score=None, wind_estimate_m_s=None,
                               kinematics=None, interrupted=False)

    j = TransitionJournal(tmp_path / "transitions.jsonl", HEAD)
    j.write(rec(0, [0.1, 0.2]))
    j.write(rec(1, ["not a number"]))  # a policy that returned junk: no exception reaches the flight loop
    j.write(rec(2, [0.3, 0.4]))
    j.close()
    _, slots, bad = read_transitions(tmp_path / "transitions.jsonl")
    assert [s["slot"] for s in slots] == [0, 2] and bad == 0 and j.unwritable == 1 and not j.journal.error


def test_transition_headers_with_wrong_values_are_named_in_one_line(tmp_path) -> None:
    for key, bad in (("n_slots", "abc"), ("n_users", None), ("n_leds", 0), ("policy", [1]), ("profile", None)):
        with pytest.raises(TransitionError, match=f"damaged header: {key} ") as e:
            read_transitions(_journal(tmp_path, [{**HEAD, key: bad}, _slot(0)]))
        assert "\n" not in str(e.value)
    _, slots, bad = read_transitions(_journal(tmp_path, [HEAD, {**_slot(0), "p_battery_w": 1e300}]))
    assert slots == [] and bad == 1  # beyond 100 V x 400 A, what the battery meter accepts at all


def _zeng_w(v: float, weight_n: float) -> float:
    """Zeng et al. 2019 eq. (12) with Table I's rotor at all-up weight ``weight_n``."""
    rho, s, a, omega, rad = 1.225, 0.05, 0.503, 300.0, 0.4
    p0 = 0.012 / 8.0 * rho * s * a * omega**3 * rad**3
    pi = 1.1 * weight_n**1.5 / math.sqrt(2.0 * rho * a)
    v0 = math.sqrt(weight_n / (2.0 * rho * a))
    return (p0 * (1.0 + 3.0 * v**2 / 120.0**2) + pi * math.sqrt(math.sqrt(1.0 + v**4 / (4.0 * v0**4))
                                                              - v**2 / (2.0 * v0**2)) + 0.5 * rho * 0.6 * s * a * v**3)


async def test_measured_power_in_wind_is_zeng_along_the_vehicles_own_track(tmp_path) -> None:
    # 4 m/s wind towards the east, 0.5 kg payload, PX4 with drag fusion (its wind estimate)
    result, comp, _ = await fly(tmp_path, slots=8, mock_args=["--wind", "0,4", "--payload-kg", "0.5",
                                                              "--param", "EKF2_DRAG_CTRL=1"])
    assert result.ok, result.summary.get("abort_reason")
    rows = comp.slot_records
    w = 20.0 + 0.5 * G
    hist = list(comp.state.history)
    t = np.array([s.t_s for s in hist])
    v = np.array([s.vel_m_s for s in hist])  # ENU
    measured, expected, bound = [], [], []
    for r in rows:
        a, b = r["t_s"], r["t_s"] + 1.0
        sel = (t >= a) & (t < b)
        assert sel.sum() >= 15  # 20 Hz telemetry
        air = np.hypot(v[sel, 0] - 4.0, v[sel, 1])
        p = np.array([_zeng_w(x, w) for x in air]) + w * np.maximum(v[sel, 2], 0.0)  # climb: W v_up
        expected.append(float(np.mean(p)) + 15.0 + r["p_led_w"] + r["p_cir_w"])  # avionics, LEDs
        measured.append(r["p_battery_w"])
        # each 10 Hz sample is held until the next: the mean lags the power by up to 0.1 s,
        # |error| <= max |dP/dt| x 0.1 s, plus 1 % for the 20 Hz velocity samples themselves
        dpdt = np.max(np.abs(np.diff(p) / np.diff(t[sel]))) if sel.sum() > 1 else 0.0
        bound.append(0.01 + dpdt * 0.1 / expected[-1])
        assert r["p_battery_samples"] >= 9 and r["p_battery_source"] == "BATTERY_STATUS"
        assert r["wind_est_east_m_s"] == pytest.approx(4.0, abs=1e-4)  # WIND_COV: air moving east
        assert r["wind_est_north_m_s"] == pytest.approx(0.0, abs=1e-4)
        assert r["p_prop_measured_w"] == pytest.approx(r["p_battery_w"] - 15.0 - r["p_led_w"] - r["p_cir_w"])
    m, e = np.asarray(measured), np.asarray(expected)
    assert np.all(np.abs(m / e - 1.0) < np.asarray(bound)), (m, e, bound)
    assert abs(m.mean() / e.mean() - 1.0) < 0.005
    s = result.summary
    assert s["mean_p_battery_w"] == pytest.approx(m.mean()) and s["p_battery_slots"] == 8
    assert s["battery_telemetry"]["rejected"] == {} and s["wind_estimate"]["source"] == "WIND_COV"
    head, slots, bad = read_transitions(tmp_path / "transitions.jsonl")
    assert bad == 0 and [x["slot"] for x in slots] == list(range(8)) and slots[-1]["done"]
    assert head["field_conditions"] is None and head["policy"]["name"] == "greedy"
    assert all(x["policy_input"] is None for x in slots)  # greedy has no policy input


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
async def test_a_full_disk_under_the_transition_journal_does_not_stop_the_flight(tmp_path) -> None:
    (tmp_path / "transitions.jsonl").symlink_to("/dev/full")
    result, comp, _ = await fly(tmp_path, slots=3)
    assert result.ok, result.summary.get("abort_reason")
    assert "No space left" in result.summary["log_failures"]["transitions.jsonl"]
    assert len(comp.slot_records) == 3


async def test_kill_9_leaves_a_transition_journal_adapt_can_read(tmp_path) -> None:
    import signal

    from companion.records import read_journal

    from .fly_process import fly_process

    async with fly_process(tmp_path, "px4") as f:
        await f.wait_slots(5)
        os.kill(f.proc.pid, signal.SIGKILL)
        f.proc.wait(5)
        out = f.out
    head, slots, bad = read_transitions(out / "transitions.jsonl")
    journal = read_journal(out / "slots.jsonl")
    assert head["policy"]["name"] == "greedy" and bad <= 1  # at most the line being written
    assert len(slots) >= 5 and [s["slot"] for s in slots] == list(range(len(slots)))
    assert abs(len(slots) - len(journal)) <= 1  # the two journals end at the same slot (+-1 in flight)
    assert all(s["p_battery_w"] is not None for s in slots)


async def test_hostile_battery_and_wind_frames_are_refused_and_the_measurement_holds(tmp_path, monkeypatch) -> None:
    """A hostile link (tests/companion/hostile.py's proxy) injects absurd, negative, foreign and
    repeated battery frames and absurd wind estimates during a flight: each is refused under
    its reason, and the measured power is that of the same flight without them."""
    from . import test_hostile
    from .hostile import HostileProxy, _codec

    class PowerAttack(HostileProxy):
        last_battery: bytes | None = None

        def _from_mock(self, data, addr):
            super()._from_mock(data, addr)
            for m in mavlink2.MAVLink(None).parse_buffer(data) or []:
                # repeats start with the injection (once the companion flies the mission): before it
                # has chosen its autopilot (companion.startup's identity window) no frame is the
                # autopilot's, so no repeat could be told from the original
                started = any(self.injected[c] for c in self.classes)
                if m.get_type() == "BATTERY_STATUS" and started and self.injected["bat_repeat"] < self.per_class \
                        and self.companion is not None:
                    self._down.sendto(bytes(m.get_msgbuf()), self.companion)  # the same frame again, at once
                    self.injected["bat_repeat"] += 1

        def make(self, cls):
            mav, r = self._plain, self.rng
            cells = [4000] * 4 + [65535] * 6
            if cls == "bat_absurd":
                k = r.randrange(3)
                v = [65534] * 10 if k == 0 else cells
                ca = 32767 if k == 1 else 1000
                rem = 127 if k == 2 else 50
                return mav.battery_status_encode(0, 0, 1, 32767, v, ca, -1, -1, rem).pack(mav)
            if cls == "bat_negative":
                return mav.battery_status_encode(0, 0, 1, 32767, cells, -r.randint(2, 3000), -1, -1, 50).pack(mav)
            if cls == "bat_other_system":
                o = _codec(r.randint(2, 250), 1)
                return o.battery_status_encode(0, 0, 1, 32767, cells, 30000, -1, -1, 50).pack(o)
            if cls == "wind_absurd":
                bad = r.choice([float("nan"), float("inf"), 1e30, -1e30])
                return mav.wind_cov_encode(0, bad if r.random() < 0.5 else 1.0, bad, 0.0, 0.5, 0.0, 500.0, 0, 0).pack(mav)
            raise ValueError(cls)

    monkeypatch.setitem(test_hostile.MOCK_ARGS, "px4", ["--param", "EKF2_DRAG_CTRL=1", "--wind", "0,3"])
    classes = ("bat_absurd", "bat_negative", "bat_other_system", "wind_absurd")
    proxy = PowerAttack(classes, 30, rate_hz=100.0, seed=3)
    (tmp_path / "attacked").mkdir()
    (tmp_path / "clean").mkdir()
    result, comp, _ = await test_hostile._fly(tmp_path / "attacked", flavor="px4", slots=4, proxy=proxy, lockstep=True)
    clean, _, _ = await test_hostile._fly(tmp_path / "clean", flavor="px4", slots=4, lockstep=True)
    assert result.ok and clean.ok, result.summary.get("abort_reason")
    got = result.summary["battery_telemetry"]["rejected"]
    nan_wind = result.summary["wind_estimate"]["rejected"]
    assert all(proxy.injected[c] == 30 for c in classes) and proxy.injected["bat_repeat"] == 30
    assert got == {"out_of_bounds": 30, "negative_current": 30, "repeated_frame": 30}
    assert sum(nan_wind.values()) == 30 and set(nan_wind) <= {"unknown", "out_of_bounds"}  # each once
    assert result.summary["rejections"]["telemetry"]["other_system"] >= 30  # VehicleState counts the foreigners
    m, c = result.summary["mean_p_battery_w"], clean.summary["mean_p_battery_w"]
    assert m == pytest.approx(c, rel=0.005)
    assert all(r["wind_est_east_m_s"] == pytest.approx(3.0, abs=1e-4) for r in comp.slot_records)


def test_lock_step_gives_the_same_records_in_field_conditions(tmp_path) -> None:
    """docs/reproducibility.md with the measured columns: the same seed and conditions give
    the same slot records (but the wall-clock columns) and the same transition journal."""
    from companion.cli import main
    from companion.records import read_journal

    wall = {"wall_unix_s", "decision_ms", "planner_ms"}
    runs = []
    for name in ("a", "b"):
        out = tmp_path / name
        assert main(["demo", "--lockstep", "--slots", "5", "--seed", "3", "--field-seed", "3", "--no-plots",
                     "--quiet", "--out", str(out)]) in (0, 1)  # 1: a gust at the touch-down (home tolerance)
        runs.append(([{k: v for k, v in r.items() if k not in wall} for r in read_journal(out / "slots.jsonl")],
                     (out / "transitions.jsonl").read_text()))
    assert len(runs[0][0]) == 5 and runs[0][0][0]["p_battery_w"] is not None
    assert runs[0][0] == runs[1][0]
    assert runs[0][1] == runs[1][1]


async def test_a_missing_battery_stream_leaves_the_slots_unmeasured_and_the_flight_flies(tmp_path) -> None:
    """An autopilot without a current sensor (ArduPilot BATT_MONITOR voltage-only): no
    BATTERY_STATUS reaches the companion, SYS_STATUS says current -1 (unknown). Every slot says
    ``no_samples``, nothing is made up, the mission flies and lands as usual."""
    from . import test_hostile
    from .hostile import HostileProxy

    class NoCurrent(HostileProxy):
        def _from_mock(self, data, addr):
            frames = mavlink2.MAVLink(None).parse_buffer(bytearray(data)) or []
            if any(m.get_type() == "BATTERY_STATUS" for m in frames):
                return  # one frame a datagram from the mock: dropped whole
            st = [m for m in frames if m.get_type() == "SYS_STATUS"]
            if st and self.companion is not None:
                m = st[0]
                m.current_battery = -1
                self._down.sendto(bytes(m.pack(self._plain)), self.companion)
                return
            super()._from_mock(data, addr)

    proxy = NoCurrent((), 0)
    result, comp, _ = await test_hostile._fly(tmp_path, flavor="px4", slots=3, proxy=proxy, lockstep=True)
    assert result.ok, result.summary.get("abort_reason")
    assert [r["p_battery_reason"] for r in comp.slot_records] == ["no_samples"] * 3
    assert all(r["p_battery_w"] is None and r["p_prop_measured_w"] is None for r in comp.slot_records)
    s = result.summary
    assert s["p_battery_slots"] == 0 and s["battery_telemetry"] == {"accepted": 0, "rejected": {}}
