"""Non-finite telemetry is refused as ``non_finite`` wherever the companion reads a float
(issue 21, "also thin today"): a NaN in a velocity alone, with the position plausible,
passes every other check (NaN compares false with every bound and every jump limit), so
only the finiteness check stops it; +-inf would be caught later as ``out_of_bounds``, and
the reason shows which check caught it. Each case alone, against one accepted sample."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.users import ReportStore
from companion.vehicle import VehicleState

NAN, INF = float("nan"), float("inf")
FIELDS = ("x", "y", "z", "vx", "vy", "vz")
GOOD = {"x": 1.0, "y": 2.0, "z": -15.0, "vx": 0.5, "vy": 0.25, "vz": 0.125}  # NED, plausible


class _Clock:
    t = 0.0

    def __call__(self) -> float:
        return self.t


def _msg(raw: bytes):
    return mavlink2.MAVLink(None).parse_buffer(raw)[0]


def _state():
    clock = _Clock()
    st = VehicleState(clock=clock)
    ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    st.on_message(_msg(ap.heartbeat_encode(2, 12, 0, 0, 3).pack(ap)))
    st.on_message(_msg(ap.local_position_ned_encode(1000, *GOOD.values()).pack(ap)))
    assert len(st.history) == 1 and not st.rejections.as_dict()
    return st, clock, ap


@pytest.mark.parametrize("bad", [NAN, INF, -INF], ids=["nan", "+inf", "-inf"])
@pytest.mark.parametrize("field", FIELDS)
def test_a_non_finite_local_position_field_alone_is_refused_as_non_finite(field, bad):
    st, clock, ap = _state()
    pos, vel = st.pos_m.copy(), st.vel_m_s.copy()
    clock.t = 0.1  # 0.1 s later: the same position and velocity would be a plausible sample
    values = {**GOOD, field: bad}
    st.on_message(_msg(ap.local_position_ned_encode(1100, *values.values()).pack(ap)))
    assert st.rejections.as_dict() == {"non_finite": 1}
    assert np.array_equal(st.pos_m, pos) and np.array_equal(st.vel_m_s, vel) and len(st.history) == 1
    # and the next good sample is taken as usual
    clock.t = 0.2
    st.on_message(_msg(ap.local_position_ned_encode(1200, *GOOD.values()).pack(ap)))
    assert len(st.history) == 2 and np.all(np.isfinite(st.vel_m_s))


@pytest.mark.parametrize("bad", [NAN, INF, -INF], ids=["nan", "+inf", "-inf"])
@pytest.mark.parametrize("field", ("x", "y", "z"))
def test_a_non_finite_home_position_field_is_refused_as_non_finite(field, bad):
    st, _clock, ap = _state()
    home = {"x": 0.0, "y": 0.0, "z": 0.0, field: bad}
    st.on_message(_msg(ap.home_position_encode(0, 0, 0, home["x"], home["y"], home["z"], [1, 0, 0, 0],
                                               0, 0, 0).pack(ap)))
    assert st.rejections.as_dict() == {"non_finite": 1}
    assert not st.home_set and np.all(np.isfinite(st.home_enu_m))


@pytest.mark.parametrize("csi", ["NaN", "Infinity", "-Infinity"])
def test_a_non_finite_csi_value_in_a_user_report_is_refused_as_non_finite(csi):
    # a NaN gain passes the range test (NaN < 0 and NaN > max_csi are both false)
    from vlc.params import profile

    params = profile("physical")
    store = ReportStore(params, clock=lambda: 1_800_000_000.0)
    gains = ", ".join(["1e-6"] * (params.led.n_leds - 1) + [csi])
    assert not store.ingest(f'{{"user": 0, "t": 1800000000.0, "csi": [{gains}]}}'.encode())
    assert store.stats()["dropped"] == {"non_finite": 1} and not store.latest
    assert store.ingest(f'{{"user": 0, "t": 1800000000.0, "csi": [{", ".join(["1e-6"] * params.led.n_leds)}]}}'
                        .encode())
    assert all(math.isfinite(x) for x in store.latest[0].csi)
