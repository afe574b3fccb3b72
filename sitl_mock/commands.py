"""The MAVLink command table (COMMAND_LONG / COMMAND_INT, legacy SET_MODE, the empty mission)
and the table of every other message the mock acts on.

Each MAV_CMD the mock implements has one handler; what differs between autopilots (result
codes, texts, take-off, mode decoding) is asked of the personality. A retry (confirmation
> 0, same parameters, within 2 s) is answered again and not acted on twice, as both
autopilots do. Injected ``Faults.deny_commands`` are answered DENIED.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.parameters import ParamError
from sitl_mock.personality import ACCEPTED, DENIED, UNSUPPORTED, Result
from sitl_mock.setpoints import decode_local, global_as_local

if TYPE_CHECKING:
    from sitl_mock.autopilot import MockAutopilot
    from sitl_mock.links import LinkState

FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: force
LOCKSTEP_MAX_STEP_S = 60.0  # lock-step: the furthest one TIMESYNC request moves sim time [s]


def finite(x: float, default: float) -> float:
    """NaN/inf command parameters mean 'use the default'."""
    return x if math.isfinite(x) else default


class CommandTable:
    """Commands of one mock vehicle."""

    def __init__(self, ap: MockAutopilot) -> None:
        self.ap = ap
        self._last: dict[tuple[int, int, int], tuple[tuple[float, ...], float, int]] = {}
        self.handlers: dict[int, Callable[[LinkState, list[float]], Result]] = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            mavlink.MAV_CMD_NAV_TAKEOFF: lambda ls, p: ap.personality.takeoff(p),
            mavlink.MAV_CMD_NAV_LAND: lambda ls, p: self._to_mode(ap.personality.land_mode),
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda ls, p: self._to_mode(ap.personality.rtl_mode),
            mavlink.MAV_CMD_DO_SET_MODE: self._set_mode,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                lambda ls, p: ap.streams.set_interval(ls, int(finite(p[0], -1.0)), finite(p[1], 0.0)),
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: lambda ls, p: (ACCEPTED, None),
            mavlink.MAV_CMD_DO_CHANGE_SPEED: self._change_speed,
        }

    def handle(self, ls: LinkState, msg: Any) -> None:
        """COMMAND_LONG or COMMAND_INT: act, answer COMMAND_ACK (and STATUSTEXT when there is text)."""
        ap = self.ap
        ap.counters["commands"] += 1
        cmd = msg.command
        if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_COMMAND_INT:
            p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7, msg.y / 1e7, msg.z]
            confirmation = 0
        else:
            p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
            confirmation = msg.confirmation
        src = (msg.get_srcSystem(), msg.get_srcComponent(), cmd)
        key = tuple(x if math.isfinite(x) else 1e30 for x in p)
        prev = self._last.get(src)
        if prev is not None and confirmation > 0 and prev[0] == key and ap.sim_time_s - prev[1] < 2.0:
            ap.counters["duplicate_commands"] += 1  # a retry: answer again, do not act twice
            ap.send(ls, self._ack(msg, prev[2]))
            return
        if cmd in ap.faults.deny_commands:
            result, text = DENIED, None
        else:
            handler = self.handlers.get(cmd)
            result, text = handler(ls, p) if handler else (UNSUPPORTED, None)
        self._last[src] = (key, ap.sim_time_s, result)
        if text:
            ap.statustext(2 if result != ACCEPTED else 6, text)
        ap.send(ls, self._ack(msg, result))
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE and result == ACCEPTED:
            m = ap.telemetry.build(int(p[0]))
            if m is not None:
                ap.send(ls, m)
        elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES and result == ACCEPTED:
            ap.send(ls, ap.telemetry.autopilot_version())

    @staticmethod
    def _ack(msg: Any, result: int) -> Any:
        return mavlink.MAVLink_command_ack_message(
            command=msg.command, result=result, progress=0, result_param2=0,
            target_system=msg.get_srcSystem(), target_component=msg.get_srcComponent())

    # ------------------------------------------------------------------ handlers
    def _arm_disarm(self, ls: LinkState, p: list[float]) -> Result:
        ap = self.ap
        force = finite(p[1], 0.0) == FORCE_MAGIC
        if finite(p[0], 0.0) >= 0.5:
            return ap.arm(force)
        if not ap.armed:
            return ACCEPTED, None
        if not ap.vehicle.on_ground and not force:
            return ap.personality.disarm_refused()
        ap.disarm("external command" if not force else "forced")
        return ACCEPTED, None

    def _to_mode(self, name: str) -> Result:
        self.ap.set_mode(self.ap.personality.mode(name))
        return ACCEPTED, None

    def _set_mode(self, ls: LinkState, p: list[float]) -> Result:
        base = int(finite(p[0], 1.0))
        mode, refused = self.ap.personality.decode_do_set_mode(base, int(finite(p[1], 0.0)), int(finite(p[2], 0.0)))
        if mode is None:
            return refused
        return self.ap.personality.request_mode(mode)

    def _request_message(self, ls: LinkState, p: list[float]) -> Result:
        msg_id = int(finite(p[0], -1.0))
        if not self.ap.telemetry.can_build(msg_id):
            return self.ap.personality.unknown_message_results(msg_id)[1], None
        return ACCEPTED, None

    def _change_speed(self, ls: LinkState, p: list[float]) -> Result:
        speed = finite(p[1], -1.0)
        if speed > 0:
            name, value = self.ap.personality.change_speed(speed)
            try:
                self.ap.params.set(name, value)
            except ParamError as exc:
                return DENIED, str(exc)
        return ACCEPTED, None

    # ------------------------------------------------------------------ other messages
    def set_mode_message(self, msg: Any) -> None:
        """Legacy SET_MODE: as DO_SET_MODE, but never acknowledged (ArduCopter 4.7 in the
        reference trace switches without an ACK)."""
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return
        personality = self.ap.personality
        mode = personality.mode_of_custom(msg.custom_mode)
        if mode is None:
            personality.unknown_mode_text(msg.custom_mode)
            return
        _, text = personality.request_mode(mode)
        if text:
            self.ap.statustext(2, text)

    def mission(self, ls: LinkState, msg: Any) -> None:
        """The mock stores no mission: it reports an empty one, accepts a clear and refuses
        uploads (MAV_MISSION_UNSUPPORTED), so mission-aware clients do not time out."""
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        mtype = getattr(msg, "mission_type", 0)
        mid = msg.get_msgId()
        if mid == mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST:
            self.ap.send(ls, mavlink.MAVLink_mission_count_message(src, comp, 0, mtype))
            return
        if mid == mavlink.MAVLINK_MSG_ID_MISSION_COUNT and msg.count > 0:
            result = mavlink.MAV_MISSION_UNSUPPORTED
        else:
            result = mavlink.MAV_MISSION_ACCEPTED
        self.ap.send(ls, mavlink.MAVLink_mission_ack_message(src, comp, result, mtype))


class MessageTable:
    """What the mock does with each message it receives (everything else is ignored)."""

    def __init__(self, ap: MockAutopilot) -> None:
        self.ap = ap
        self._handlers = self._make_handlers()

    def _make_handlers(self) -> dict[int, tuple[bool, Callable[[LinkState, Any], None]]]:
        """msg id -> (only when addressed to this vehicle, handler)."""
        m = mavlink
        ap = self.ap
        cmd, par = ap.commands, ap.param_protocol
        return {
            m.MAVLINK_MSG_ID_HEARTBEAT: (False, self._heartbeat),
            m.MAVLINK_MSG_ID_COMMAND_LONG: (True, cmd.handle),
            m.MAVLINK_MSG_ID_COMMAND_INT: (True, cmd.handle),
            m.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: (True, self._local_setpoint),
            m.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT: (True, self._global_setpoint),
            m.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: (True, par.request_list),
            m.MAVLINK_MSG_ID_PARAM_REQUEST_READ: (True, par.request_read),
            m.MAVLINK_MSG_ID_PARAM_SET: (True, par.set),
            m.MAVLINK_MSG_ID_TIMESYNC: (False, self._timesync),
            m.MAVLINK_MSG_ID_REQUEST_DATA_STREAM: (True, ap.streams.request_data_stream),
            m.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: (True, cmd.mission),
            m.MAVLINK_MSG_ID_MISSION_COUNT: (True, cmd.mission),
            m.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: (True, cmd.mission),
            m.MAVLINK_MSG_ID_SET_MODE: (False, self._set_mode_message),
            m.MAVLINK_MSG_ID_SETUP_SIGNING: (True, lambda ls, msg: ap.linkset.setup_signing(msg)),
            m.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: (False, self._payload_power),
        }

    def _for_me(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.ap.config.sysid) and tc in (0, self.ap.config.compid)

    def handle(self, ls: LinkState, msg: Any) -> None:
        """One received message (already framed, verified, not a fault drop)."""
        entry = self._handlers.get(msg.get_msgId())
        if entry is None:
            return
        addressed, fn = entry
        if addressed and not self._for_me(msg):
            return
        fn(ls, msg)

    def _heartbeat(self, ls: LinkState, msg: Any) -> None:
        if self.ap.personality.is_gcs_heartbeat(msg):
            self.ap.last_gcs_hb = self.ap.sim_time_s
            if self.ap.gcs_failsafe:
                self.ap.gcs_failsafe = False
                self.ap.personality.gcs_regained()

    def _timesync(self, ls: LinkState, msg: Any) -> None:
        """Answer a request (tc1 = 0) as PX4 and ArduPilot do: tc1 = our time in ns, ts1 echoed
        (PX4 ``MavlinkTimesync::handle_message``, ArduPilot ``GCS_MAVLINK::handle_timesync``;
        both only ever send tc1 >= 0).

        In lock-step mode the first client that asks (its link and its system/component ids)
        is the time master: its request's ts1 is the sim time to step to first (ns), and the
        answer says that this is a lock-step simulator with a negative tc1, -(sim ns + 1),
        which no real autopilot sends: the companion's lock-step is negotiated by it. A
        request with ts1 < 0 from the time master releases lock-step (the wall clock runs sim
        time from then on, as after its silence). Anyone else gets the ordinary answer."""
        if msg.tc1 != 0:
            return
        ap = self.ap
        ids = (msg.get_srcSystem(), msg.get_srcComponent())
        master = ap.config.lockstep and not ap.lockstep_released and (
            ap.time_master is None or (ap.time_master is ls and ap.time_master_ids == ids))
        if master and msg.ts1 < 0:
            ap.release_lockstep("released by the time master")
            master = False
        if master:
            ap.time_master, ap.time_master_ids = ls, ids
            ap.time_master_wall = time.monotonic()
            # at most LOCKSTEP_MAX_STEP_S at once: a request far ahead cannot freeze the mock
            ap.step_until(min(msg.ts1 / 1e9, ap.sim_time_s + LOCKSTEP_MAX_STEP_S))
            answer = mavlink.MAVLink_timesync_message(tc1=-(int(ap.sim_time_s * 1e9) + 1), ts1=msg.ts1)
            ap.linkset.send_control(ls, answer)  # the clock is not the vehicle's radio: a fault spares it
            return
        ap.send(ls, mavlink.MAVLink_timesync_message(tc1=max(1, int(ap.sim_time_s * 1e9)), ts1=msg.ts1))

    def _payload_power(self, ls: LinkState, msg: Any) -> None:
        """NAMED_VALUE_FLOAT "LED_W": what the (simulated) LED array and its driver draw from
        the flight battery, in W. The simulation's wire from the payload to the power module
        (a real autopilot only logs the message; its current sensor measures the load):
        the battery carries it for PAYLOAD_POWER_HOLD_S after each report."""
        from sitl_mock.autopilot import PAYLOAD_POWER_MAX_W

        name = msg.name if isinstance(msg.name, str) else bytes(msg.name).decode(errors="replace")
        if name.rstrip("\x00") != "LED_W":
            return
        v = float(msg.value)
        if not (math.isfinite(v) and 0.0 <= v <= PAYLOAD_POWER_MAX_W):
            self.ap.counters["bad_payload_power"] += 1
            return
        self.ap.payload_power = (self.ap.sim_time_s, v)

    def _set_mode_message(self, ls: LinkState, msg: Any) -> None:
        if msg.target_system == self.ap.config.sysid:
            self.ap.commands.set_mode_message(msg)

    def _local_setpoint(self, ls: LinkState, msg: Any) -> None:
        v = self.ap.vehicle
        sp = decode_local(msg, v.pos_m, v.yaw_rad, self.ap.sim_time_s)
        if sp is None:
            self.ap.counters["bad_setpoints"] += 1
            return
        self.ap.personality.accept_setpoint(ls, sp, msg.type_mask)

    def _global_setpoint(self, ls: LinkState, msg: Any) -> None:
        local = global_as_local(msg, self.ap.telemetry.ned_of, self.ap.config.home[2])
        if local is None:
            self.ap.counters["bad_setpoints"] += 1
            return
        self._local_setpoint(ls, local)
