"""What the ground side is told about a flight (MQTT, the operator view, companion.view).

:func:`mission_info` is the mission's static figures (the ``start`` event, the retained
MQTT ``mission`` message); :func:`publish_state` publishes the vehicle's state with the
link's health at ``mqtt.state_rate_hz`` while the companion flies."""

from __future__ import annotations

from typing import Any

from companion.rejections import rejected_frames


def mission_info(comp: Any) -> dict[str, Any]:
    """What a ground view needs to draw the mission and judge its figures (the ``start``
    event, the retained MQTT ``mission`` message): sizes, R_min, the box, the LEDs."""
    p, f = comp.params, comp.params.flight
    return {"n_leds": p.led.n_leds, "n_users": p.comm.n_users, "n_slots": f.n_slots,
            "slot_s": f.slot_s, "r_min_bit_s_hz": p.comm.r_min_bit_s_hz, "p_max_w": p.comm.p_max_w,
            "box_min_m": list(f.box_min_m), "box_max_m": list(f.box_max_m), "home_m": list(f.home_m),
            "v_max_m_s": f.v_max_m_s, "a_max_m_s2": f.a_max_m_s2,
            "led_i_low_a": p.led.i_low_a, "led_i_dc0_a": p.led.i_dc0_a, "led_i_high_a": p.led.i_high_a,
            "led_tilt_deg": p.optics.led_tilt_deg, "dimming_eta": p.led.dimming_eta,
            "policy": getattr(comp.allocator, "name", "?"), "speedup": comp.clock.speedup,
            "lockstep": comp.cfg.link.lockstep}


async def publish_state(comp: Any) -> None:
    """The ``state`` topic at ``mqtt.state_rate_hz`` (mission time), until cancelled."""
    st = comp.state
    assert comp.mqtt is not None
    period = 1.0 / comp.cfg.mqtt.state_rate_hz
    sent, t_prev = comp.stream.sent, comp.clock.now()
    while True:
        await comp.clock.sleep(period)
        now = comp.clock.now()
        # setpoints sent per mission second since the last state message
        rate = (comp.stream.sent - sent) / (now - t_prev) if now > t_prev else float("nan")
        sent, t_prev = comp.stream.sent, now
        comp.mqtt.publish("state", {
            "t_s": round(now, 3), "phase": str(comp.phase), "slot": comp.slot_index,
            "mode": st.mode_name, "armed": st.armed, "battery_pct": st.battery_pct,
            "pos_enu_m": st.pos_m.tolist(), "vel_enu_m_s": st.vel_m_s.tolist(),
            "link_ok": comp.link_ok, "paused": comp.paused,
            # link health for the operator view
            "heartbeat_age_s": round(st.heartbeat_age_s(), 3), "setpoint_rate_hz": round(rate, 2),
            "rejected_frames": rejected_frames(comp.link, st)})
