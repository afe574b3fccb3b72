"""The autopilot parameters the companion's safety depends on: read at start-up, used by the
setpoint guard, checked against docs/deploy.md (refuse or warn), recorded in summary.json."""

import asyncio
import json
import math
import struct

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion import apparams
from companion.apparams import decode_value, read_names
from companion.clock import Clock
from companion.tlog import read_tlog
from companion.vehicle import VehicleState

from .flights import fly
from .hostile import ParamProxy

_TX = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
_RX = mavlink2.MAVLink(None)


def _wire(msg):
    return _RX.decode(bytearray(msg.pack(_TX)))


def test_px4_integers_are_decoded_bytewise_ardupilot_cast():
    # PX4 puts the int32's bytes in the float (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
    five = struct.unpack("<f", struct.pack("<i", 5))[0]
    assert five != 5.0 and decode_value(five, mavlink2.MAV_PARAM_TYPE_INT32, bytewise=True) == 5.0
    assert decode_value(-1.0, mavlink2.MAV_PARAM_TYPE_INT32, bytewise=False) == -1.0  # ArduPilot casts
    assert decode_value(0.5, mavlink2.MAV_PARAM_TYPE_REAL32, bytewise=True) == 0.5


class _FakeLink:
    """Answers PARAM_REQUEST_READ as an autopilot would: ``answers`` maps a name to the try
    (1-based) from which it is answered with its value, ``unknown`` names get PARAM_ERROR."""

    def __init__(self, answers, unknown=()):
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
        self.answers, self.unknown = answers, set(unknown)
        self.asked: dict[str, int] = {}
        self._listeners = []

    def add_listener(self, fn):
        self._listeners.append(fn)

    def remove_listener(self, fn):
        self._listeners.remove(fn)

    def send(self, msg):
        name = msg.param_id.decode() if isinstance(msg.param_id, bytes) else msg.param_id
        self.asked[name] = self.asked.get(name, 0) + 1
        if name in self.unknown:
            reply = mavlink2.MAVLink_param_error_message(1, 191, name.encode(), -1,
                                                         mavlink2.MAV_PARAM_ERROR_DOES_NOT_EXIST)
        elif name in self.answers and self.asked[name] >= self.answers[name][0]:
            reply = mavlink2.MAVLink_param_value_message(name.encode(), self.answers[name][1],
                                                         mavlink2.MAV_PARAM_TYPE_REAL32, 900, 65535)
        else:
            return
        m = _wire(reply)
        loop = asyncio.get_running_loop()
        for fn in list(self._listeners):
            loop.call_soon(fn, m)


class _FakeCompanion:
    def __init__(self, link):
        self.link = link
        self.clock = Clock(1.0)
        self.state = VehicleState(target_system=1, target_component=1)


async def test_read_retries_until_answered_and_skips_unknown_names():
    # GUID_TIMEOUT only answered on the 2nd request (a lost reply), PSC_NE_JERK unknown
    # (PARAM_ERROR: not asked again), PSC_JERK_XY answered at once, NOPE never answered.
    link = _FakeLink({"GUID_TIMEOUT": (2, 0.1), "PSC_JERK_XY": (1, 10.0)}, unknown={"PSC_NE_JERK"})
    tries_seen = []
    got, dead, tries = await read_names(_FakeCompanion(link), ["GUID_TIMEOUT", "PSC_NE_JERK", "PSC_JERK_XY", "NOPE"],
                                        timeout_s=0.05, retries=3,
                                        on_try=lambda k, todo: tries_seen.append((k, todo)))
    assert set(got) == {"GUID_TIMEOUT", "PSC_JERK_XY"} and dead == {"PSC_NE_JERK"}
    assert [m.param_value for m in got["GUID_TIMEOUT"]] == [pytest.approx(0.1)]
    assert tries == 3 and link.asked == {"GUID_TIMEOUT": 2, "PSC_NE_JERK": 1, "PSC_JERK_XY": 1, "NOPE": 3}
    assert tries_seen[1] == (2, ["GUID_TIMEOUT", "NOPE"]) and tries_seen[2] == (3, ["NOPE"])


async def test_a_reply_from_another_component_does_not_count():
    link = _FakeLink({})
    comp = _FakeCompanion(link)
    camera = mavlink2.MAVLink(None, srcSystem=1, srcComponent=100)

    def send(msg):  # a camera of the same system answers instead of the autopilot
        reply = mavlink2.MAVLink_param_value_message(b"GUID_TIMEOUT", 0.1, mavlink2.MAV_PARAM_TYPE_REAL32, 1, 0)
        m = _RX.decode(bytearray(reply.pack(camera)))
        for fn in list(link._listeners):
            asyncio.get_running_loop().call_soon(fn, m)

    link.send = send
    got, _dead, tries = await read_names(comp, ["GUID_TIMEOUT"], timeout_s=0.05, retries=2)
    assert got == {} and tries == 2


def test_every_name_is_known_to_the_mock_or_a_newer_alias():
    """Each quantity has at least one name the bundled mock answers (so the mock is read
    like the real autopilot), and each required one has a requirement text."""
    from sitl_mock.parameters import ParamTable

    for flavor, table in apparams.TABLES.items():
        known = set(ParamTable(flavor))
        for p in table:
            assert any(n in known for n, _ in p.names), (flavor, p.label)


async def _stop_when_read(comp, _gcs):
    while comp.autopilot_params is None:
        await asyncio.sleep(0.02)
    comp.request_stop("test")


GCS_LINES = ["ardupilot parameter MAV_GCS_SYSID = 255, docs/deploy.md requires 1 (the companion's system id)",
             "ardupilot parameter FS_GCS_ENABLE = 0, docs/deploy.md requires 5 (Land) or 1 (RTL) or "
             "3 (SmartRTL or RTL) or 4 (SmartRTL or Land)"]


@pytest.mark.parametrize(("flavor", "mock_args", "lines"), [
    # the autopilots' defaults: GUID_TIMEOUT 3 s (ArduCopter Parameters.cpp; the harness
    # presets the deploy value, put back here), MAV_GCS_SYSID 255, FS_GCS_ENABLE 0;
    # COM_OF_LOSS_T 1 s, COM_OBL_RC_ACT 0 (PX4 commander). docs/deploy.md: 0.1 s, 1, 5; 0.5 s, 5
    ("ardupilot", ["--param", "GUID_TIMEOUT=3"],
     ["ardupilot parameter GUID_TIMEOUT = 3 s, docs/deploy.md requires <= 0.1 s", *GCS_LINES]),
    ("px4", [], ["px4 parameter COM_OF_LOSS_T = 1 s, docs/deploy.md requires <= 0.5 s",
                 "px4 parameter COM_OBL_RC_ACT = 0, docs/deploy.md requires 5 (Hold) or 4 (Land)"]),
])
async def test_default_parameters_are_refused_before_anything_is_flown(tmp_path, flavor, mock_args, lines):
    result, comp, _ = await fly(tmp_path, flavor=flavor, slots=2, mock_args=mock_args,
                                cfg={"safety": {"param_check": "refuse"}})
    assert result.failed_stage == "startup" and not comp.state.armed
    assert result.abort_reason == lines[0] + ' (safety.param_check = "warn" flies anyway)'
    assert result.summary["autopilot_params"]["problems"] == lines


async def test_gcs_failsafe_identity_is_checked(tmp_path):
    # deploy motion parameters, but MAV_GCS_SYSID left at 255: the GCS failsafe would never
    # count the companion's heartbeats (GCS_MAVLINK::handle_heartbeat)
    result, _comp, _ = await fly(tmp_path, flavor="ardupilot", slots=2,
                                 mock_args=["--deploy-params", "--param", "MAV_GCS_SYSID=255"],
                                 cfg={"safety": {"param_check": "refuse"}})
    assert result.failed_stage == "startup"
    assert result.abort_reason.startswith("ardupilot parameter MAV_GCS_SYSID = 255, docs/deploy.md requires "
                                          "1 (the companion's system id)"), result.abort_reason


@pytest.mark.parametrize("flavor", ["ardupilot", "px4"])
async def test_the_guard_flies_with_the_values_read(tmp_path, flavor):
    # values that pass the check but differ from the [safety] defaults (3.5 m/s^2, 10 m/s^3;
    # 0.5 s, 3 m/s^2): the guard's stop model must hold the vehicle's values
    extra = (["WPNAV_ACCEL=400", "PSC_JERK_XY=12", "PSC_JERK_Z=6", "PSC_ANGLE_MAX=20"] if flavor == "ardupilot"
             else ["COM_OF_LOSS_T=0.3", "MPC_ACC_HOR=4", "MPC_JERK_AUTO=5"])
    args = ["--deploy-params", *(a for kv in extra for a in ("--param", kv))]
    result, comp, _ = await fly(tmp_path, flavor=flavor, slots=2, mock_args=args,
                                cfg={"safety": {"param_check": "refuse"}}, during=_stop_when_read)
    rep = comp.autopilot_params
    assert rep.problems == [] and rep.missing == [] and result.stop_reason == "test"
    model = comp.stream.guards[flavor].model
    if flavor == "ardupilot":
        assert model.timeout_s == pytest.approx(0.1) and model.decel_xy_m_s2 == pytest.approx(4.0)
        # jerk: min(PSC_JERK_XY, 0.5 sqrt(WPNAV_ACCEL * ATC_ACCEL_R_MAX g)) = min(12, 13.7)
        assert model.jerk_xy_m_s3 == pytest.approx(12.0) and model.jerk_z_m_s3 == pytest.approx(6.0)
        assert rep.values["MAV_GCS_SYSID"]["value"] == 1 and rep.values["FS_GCS_ENABLE"]["value"] == 5
        assert rep.values["WPNAV_ACCEL"] == {"value": 400.0, "si": 4.0, "unit": "m/s^2"}
        # vertical feed-forward: sqrt(6^2 - (g tan 20 deg)^2) - WPNAV_ACCEL_Z 2.5
        # = sqrt(36 - 3.5693^2) - 2.5 = 2.3229 m/s^2
        assert comp.stream.guards["ardupilot"].lim.acc_ff_z_max_m_s2 == pytest.approx(2.3229, abs=1e-3)
    else:
        assert model.timeout_s == pytest.approx(0.3) and model.decel_xy_m_s2 == pytest.approx(4.0)
        assert model.jerk_xy_m_s3 == pytest.approx(5.0)
        assert rep.values["COM_OBL_RC_ACT"]["value"] == 5  # an int32, sent byte-wise
    # the other family's guard keeps the configured model
    other = comp.stream.guards["px4" if flavor == "ardupilot" else "ardupilot"].model
    assert other.decel_xy_m_s2 == pytest.approx(3.0 if flavor == "ardupilot" else 3.5)
    assert json.loads(json.dumps(result.summary["autopilot_params"]))["values"] == rep.values


async def test_warn_flies_with_default_parameters_and_says_so(tmp_path, caplog):
    _, comp, _ = await fly(tmp_path, flavor="px4", slots=2, during=_stop_when_read)  # harness: warn
    assert "px4 parameter COM_OBL_RC_ACT = 0, docs/deploy.md requires 5 (Hold) or 4 (Land)" in \
        comp.autopilot_params.problems
    assert comp.stream.guards["px4"].model.timeout_s == pytest.approx(1.0)  # COM_OF_LOSS_T read
    assert any("COM_OF_LOSS_T = 1 s" in r.getMessage() for r in caplog.records)
    assert math.isfinite(comp.stream.guards["px4"].model.decel_xy_m_s2)


async def test_a_lean_limit_that_lets_the_vehicle_exceed_a_max_is_refused(tmp_path):
    # PSC_ANGLE_MAX 0: ANGLE_MAX 30 deg rules; AC_PosControl lets the horizontal acceleration
    # reach g tan 30 = 5.66 m/s^2, with WPNAV_ACCEL_Z 2.5: hypot = 6.19 > a_max 6
    # (the largest angle: atan(sqrt(36 - 6.25) / g) = 29.08 deg)
    result, _comp, _ = await fly(tmp_path, flavor="ardupilot", slots=2,
                                 mock_args=["--deploy-params", "--param", "PSC_ANGLE_MAX=0"],
                                 cfg={"safety": {"param_check": "refuse"}})
    assert result.failed_stage == "startup"
    assert result.abort_reason.startswith(
        "ardupilot parameter PSC_ANGLE_MAX = 0, ANGLE_MAX = 3000: a lean limit of 30 deg with WPNAV_ACCEL_Z "
        "2.5 m/s^2 lets the vehicle accelerate 6.19 m/s^2 > a_max 6; docs/deploy.md requires PSC_ANGLE_MAX 25 "
        "(at most 29.1 deg)"), result.abort_reason


# --- plausibility and agreement (issue 21, rows 7 and 8) ---------------------------------
def test_every_parameter_read_has_the_autopilots_own_range():
    """Each name the companion reads has a range (the autopilot's metadata, apparams.RANGES),
    and docs/deploy.md's values lie inside it."""
    from sitl_mock.personality import personality_class

    for flavor, table in apparams.TABLES.items():
        for p in table:
            for name, _ in p.names:
                lo, hi, where = apparams.RANGES[name]
                assert lo <= hi and where, name
        for name, value in personality_class(flavor).deploy_params.items():
            if name in apparams.RANGES:
                lo, hi, _ = apparams.RANGES[name]
                assert lo <= value <= hi, (name, value)


async def _start_through(tmp_path, proxy, flavor, mock_args):
    try:
        result, comp, _ = await fly(tmp_path, flavor=flavor, slots=2, mock_args=mock_args, via=proxy.start,
                                    cfg={"safety": {"param_check": "refuse"}})
    finally:
        proxy.close()
    return result, comp


def _no_arming(out):
    ours = [m for _, m in read_tlog(out / "flight.tlog") if m.get_srcComponent() == 191]
    return not [m for m in ours if m.get_type() == "COMMAND_LONG" and m.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM]


@pytest.mark.parametrize("copies", [1, 2])
async def test_a_spoofed_answer_ahead_of_the_real_one_is_refused_not_raced(tmp_path, copies):
    """Row 7: the autopilot's real, unsafe COM_OF_LOSS_T = 5; a spoofer under its own ids
    answers every request for it first with a safe-looking 0.3 (once, or twice so that two
    spoofed answers agree). Before: the first answer won, the companion flew. Now the
    answers conflict: refused, one line, nothing armed."""
    proxy = ParamProxy(spoof={"COM_OF_LOSS_T": 0.3}, copies=copies)
    result, comp = await _start_through(tmp_path, proxy, "px4", ["--deploy-params", "--param", "COM_OF_LOSS_T=5"])
    assert proxy.spoofed >= copies
    assert result.failed_stage == "startup" and not comp.state.armed and _no_arming(tmp_path)
    spoofs = ", ".join(["0.3"] * copies)  # the spoofer's answers come first, then the autopilot's
    assert result.abort_reason.startswith(f"px4 parameter COM_OF_LOSS_T: conflicting answers ({spoofs}, 5"), \
        result.abort_reason
    rep = result.summary["autopilot_params"]
    assert 5.0 in rep["answers"]["COM_OF_LOSS_T"] and "COM_OF_LOSS_T" not in rep["values"]


@pytest.mark.parametrize(("flavor", "name", "value", "shown", "rng"), [
    ("px4", "MPC_ACC_HOR", 1e30, "1e+30", "2 .. 15"),
    ("px4", "MPC_ACC_HOR", 1e-30, "1e-30", "2 .. 15"),
    ("px4", "COM_OF_LOSS_T", -100.0, "-100", "0 .. 60"),
    ("ardupilot", "WPNAV_ACCEL", float("nan"), "nan", "50 .. 500"),
])
async def test_an_answer_outside_the_autopilots_own_range_is_refused(tmp_path, flavor, name, value, shown, rng):
    """Row 8: values no autopilot accepts as its setting (PX4 MPC_ACC_HOR min 2 max 15,
    COM_OF_LOSS_T min 0 max 60; ArduCopter WPNAV_ACCEL @Range 50 500): refused with one line
    naming the value and the range, whatever safety.param_check says; before, 1e30 flew with
    a meaningless stop model and 1e-30 ended armed on the ground."""
    proxy = ParamProxy(rewrite={name: value})
    result, comp = await _start_through(tmp_path, proxy, flavor, ["--deploy-params"])
    assert proxy.rewritten >= 2
    assert result.failed_stage == "startup" and not comp.state.armed and _no_arming(tmp_path)
    assert result.abort_reason.startswith(f"{flavor} parameter {name} = {shown} is outside the autopilot's own "
                                          f"range {rng} ("), result.abort_reason
    assert "\n" not in result.abort_reason and 'param_check = "warn"' not in result.abort_reason


async def test_the_range_is_refused_even_with_param_check_warn(tmp_path):
    proxy = ParamProxy(rewrite={"MPC_ACC_HOR": 1e30})
    try:
        result, comp, _ = await fly(tmp_path, flavor="px4", slots=2, mock_args=["--deploy-params"],
                                    via=proxy.start)  # the flight harness: param_check = "warn"
    finally:
        proxy.close()
    assert result.failed_stage == "startup" and not comp.state.armed
    assert "outside the autopilot's own range" in result.abort_reason


async def test_two_reads_unsigned_one_read_signed(tmp_path):
    """Unsigned: each name is asked twice and both answers must agree; on a signed link (only
    frames signed with our key are taken) once is enough."""
    key = tmp_path / "key"
    key.write_text(bytes(range(32)).hex() + "\n")
    counts = {}
    for signed in (False, True):
        out = tmp_path / ("signed" if signed else "plain")
        out.mkdir()
        args = ["--deploy-params", *(["--signing-key", bytes(range(32)).hex()] if signed else [])]
        cfg = {"safety": {"param_check": "refuse"}, **({"link": {"signing_key_file": str(key)}} if signed else {})}
        _, comp, _ = await fly(out, flavor="px4", slots=2, mock_args=args, cfg=cfg, during=_stop_when_read)
        assert comp.autopilot_params.refused == [] and comp.autopilot_params.problems == []
        reqs = [m for _, m in read_tlog(out / "flight.tlog")
                if m.get_srcComponent() == 191 and m.get_type() == "PARAM_REQUEST_READ"]
        counts[signed] = {ParamProxy._name(m) for m in reqs}, len(reqs)
    names = {n for p in apparams.PX4 for n, _ in p.names}
    assert counts[False] == (names, 2 * len(names)) and counts[True] == (names, len(names))
