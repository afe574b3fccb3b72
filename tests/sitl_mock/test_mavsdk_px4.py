"""Real MAVSDK (mavsdk-python 4.x, native binding) flies the PX4-flavoured mock over UDP.

The mock runs in this process at speedup 4: MAVSDK re-sends offboard setpoints at 20 Hz wall,
i.e. 5 Hz sim. The flight: health all OK -> arm -> takeoff -> offboard position (10, 5, -6)
NED the way MAVSDK's example enters it -> land -> disarmed.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Callable
from typing import Any

import pytest

mavsdk = pytest.importorskip("mavsdk")

from mavsdk.asyncio import Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.component_type import ComponentType  # noqa: E402

from sitl_mock import MockAutopilot, MockConfig  # noqa: E402

SPEEDUP = 4.0


async def first(gen: AsyncIterator[Any], pred: Callable[[Any], bool], timeout_s: float) -> Any:
    """First item of a MAVSDK subscription for which ``pred`` holds (TimeoutError otherwise)."""

    async def _scan() -> Any:
        async for item in gen:
            if pred(item):
                return item
        raise AssertionError("subscription ended")

    try:
        return await asyncio.wait_for(_scan(), timeout_s)
    finally:
        await gen.aclose()


async def test_mavsdk_flies_px4_mock(udp_port: int) -> None:
    cfg = MockConfig(flavor="px4", links=(f"udpout://127.0.0.1:{udp_port}",), speedup=SPEEDUP,
                     ready_after_s=2.0, params={"MPC_LAND_SPEED": 2.0, "MPC_TKO_SPEED": 3.0})
    async with MockAutopilot(cfg) as mock:
        conf = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(conf) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{udp_port}")
            system = await sdk.first_autopilot(timeout_s=10.0)
            assert system is not None, "MAVSDK did not discover the mock"
            telemetry, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

            await first(telemetry.subscribe_health_all_ok(), bool, 20.0)
            health = await telemetry.health()
            assert health.is_global_position_ok and health.is_home_position_ok and health.is_armable

            await action.set_takeoff_altitude(6.0)
            await action.arm()
            assert mock.armed
            await action.takeoff()
            await first(telemetry.subscribe_position_velocity_ned(),
                        lambda pv: pv.position.down_m < -5.7, 20.0)

            # MAVSDK's own example (examples/offboard_position_ned.py): one set_position_ned,
            # then start() at once. PX4 (offboardCheck.cpp) only needs the last setpoint to be
            # newer than COM_OF_LOSS_T, so this must enter OFFBOARD at the first attempt.
            target = PositionNedYaw(10.0, 5.0, -6.0, 0.0)
            await offboard.set_position_ned(target)
            await offboard.start()
            assert mock.mode.name == "OFFBOARD"
            # settled at the point (PX4's position loop overshoots a raw step: no command model
            # in OFFBOARD, and PositionControl's integrator, which the hold and the landing
            # keep, winds during it and decays with the loop's slow mode), so that the hold
            # after stop() is there and the integrator no longer pushes
            pv = await first(
                telemetry.subscribe_position_velocity_ned(),
                lambda pv: math.dist((pv.position.north_m, pv.position.east_m, pv.position.down_m),
                                     (10.0, 5.0, -6.0)) < 0.1
                and math.hypot(pv.velocity.north_m_s, pv.velocity.east_m_s) < 0.05, 60.0)
            assert abs(pv.position.north_m - 10.0) < 0.3  # reached the commanded NED point
            await offboard.stop()

            await action.land()
            await first(telemetry.subscribe_armed(), lambda armed: not armed, 30.0)
            assert not mock.armed and mock.vehicle.on_ground
            assert mock.mode.name == "AUTO.LAND"
            n, e, _ = mock.position_ned_m
            assert math.hypot(n - 10.0, e - 5.0) < 0.5  # landed below the offboard point
