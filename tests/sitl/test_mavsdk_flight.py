"""The real MAVSDK 4.1 client flies the simulator exactly as it would fly PX4 SITL."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any

import pymap3d
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

pytestmark = [pytest.mark.flight, pytest.mark.xdist_group("sitl-flight"), pytest.mark.timeout(150)]


class Client:
    """One MAVSDK connection to one vehicle, with its plugins."""

    def __init__(self, system: Any) -> None:
        self.system = system
        self.action = ActionAsync(system)
        self.offboard = OffboardAsync(system)
        self.telemetry = TelemetryAsync(system)
        self.param = ParamAsync(system)

    async def wait_for(self, stream: str, pred: Callable[[Any], bool], timeout: float) -> Any:
        async def _w() -> Any:
            async for x in getattr(self.telemetry, f"subscribe_{stream}")():
                if pred(x):
                    return x
            raise AssertionError(f"{stream} stream ended")

        return await asyncio.wait_for(_w(), timeout)

    async def wait_healthy(self) -> None:
        await self.wait_for(
            "health",
            lambda h: (
                h.is_global_position_ok
                and h.is_home_position_ok
                and h.is_local_position_ok
                and h.is_armable
            ),
            15.0,
        )

    async def takeoff(self, alt: float) -> None:
        await self.action.set_takeoff_altitude(alt)
        assert abs(await self.action.get_takeoff_altitude() - alt) < 1e-3
        await self.action.arm()
        await self.action.takeoff()
        await self.wait_for("landed_state", lambda s: s == LandedState.TAKING_OFF, 10.0)
        await self.wait_for("flight_mode", lambda m: m == FlightMode.HOLD, 25.0)
        await self.wait_for("position", lambda p: p.relative_altitude_m > alt - 0.3, 10.0)


@asynccontextmanager
async def connect(port: int) -> AsyncIterator[Client]:
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await m.first_autopilot(timeout_s=10.0)
        assert system is not None, f"no autopilot on {port}"
        yield Client(system)


async def _offboard_then_fallback(port: int, sysid: int, autopilot: str) -> None:
    async with connect(port) as c:
        assert await c.system.get_system_id() == sysid
        await c.wait_healthy()
        await c.takeoff(5.0)
        assert await c.telemetry.in_air()
        start = (await c.telemetry.position_velocity_ned()).position
        await c.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await c.offboard.start()
        await c.wait_for("flight_mode", lambda m: m == FlightMode.OFFBOARD, 5.0)
        samples: list[tuple[float, Any]] = []

        async def record() -> None:
            async for pv in c.telemetry.subscribe_position_velocity_ned():
                samples.append((time.monotonic(), pv))

        recorder = asyncio.create_task(record(), name=f"record-v{sysid}")
        t0 = time.monotonic()
        await c.offboard.set_velocity_ned(VelocityNedYaw(1.5, -1.0, 0.0, 0.0))
        await asyncio.sleep(3.0)
        t1 = time.monotonic()
        await c.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await asyncio.sleep(2.5)
        recorder.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await recorder
        end = (await c.telemetry.position_velocity_ned()).position
        dn, de = end.north_m - start.north_m, end.east_m - start.east_m
        held = [pv.velocity for t, pv in samples if t0 + 1.5 <= t <= t1]
        stopped = [pv.velocity for t, pv in samples if t >= t1 + 1.5]
        assert len(held) >= 5 and len(stopped) >= 5, (len(held), len(stopped))
        vn = sum(v.north_m_s for v in held) / len(held)
        ve = sum(v.east_m_s for v in held) / len(held)
        vd = sum(v.down_m_s for v in held) / len(held)
        rest = max(math.hypot(v.north_m_s, v.east_m_s) for v in stopped)
        print(
            f"\n{autopilot} v{sysid}: offboard step moved dn {dn:.2f} de {de:.2f} m in "
            f"{t1 - t0:.2f} s; velocity held ({vn:.2f}, {ve:.2f}, {vd:.2f}) m/s, at most "
            f"{rest:.2f} m/s after the stop"
        )
        # The claim: the autopilot flies the commanded velocity in its own estimate (what
        # telemetry reports). PX4 v1.16 SIH holds 75-80 % of this 1.8 m/s setpoint 1.5-3 s into
        # the step (its velocity PI's integrator still catching up; measured in 12 vehicle runs:
        # 1.07-1.19 north, -0.67 to -0.83 east), within 5 degrees of its direction. Where the
        # vehicle ends up is that velocity plus the estimator's corrections: EKF2 creeps
        # 0.1-0.37 m/s in any direction (docs/cvpf.md, "Real PX4"), 2 m over the 5.5 s window
        # (2.6 m once), so the displacement is only checked to go the commanded way. The
        # built-in simulator models both (its position controller and estimator, docs/sitl.md;
        # measured 1.15-1.16, -0.78 to -0.92) and must meet the same bounds.
        speed, cmd = math.hypot(vn, ve), math.hypot(1.5, 1.0)
        heading_err = math.degrees(abs(math.atan2(ve, vn) - math.atan2(-1.0, 1.5)))
        assert 0.6 * cmd < speed < 1.05 * cmd and heading_err < 10.0, (vn, ve)
        assert abs(vd) < 0.3, vd
        assert rest < 0.5, rest
        along = (1.5 * dn - 1.0 * de) / cmd
        assert along > 0.5 * cmd * (t1 - t0 - 0.8), (dn, de, t1 - t0)
        assert abs(end.down_m - start.down_m) < 2.0, (end.down_m, start.down_m)
    # The client is gone: setpoints stop, PX4 v1.16 falls back to Position (COM_OBL_RC_ACT 0)
    async with connect(port) as c:
        await c.wait_for("flight_mode", lambda m: m == FlightMode.POSCTL, 6.0)
        await c.action.land()
        await c.wait_for("flight_mode", lambda m: m == FlightMode.LAND, 5.0)
        await c.wait_for("landed_state", lambda s: s == LandedState.ON_GROUND, 25.0)
        await c.wait_for("armed", lambda a: not a, 6.0)


async def test_three_vehicles_offboard_flight_and_fallback(
    start_sim: Any, ports: Any, autopilot: str
) -> None:
    start_sim(3, px4=autopilot == "px4")
    await asyncio.gather(
        *(_offboard_then_fallback(ports.api_remote + i, i + 1, autopilot) for i in range(3))
    )


async def _goto_hold_rtl(port: int) -> None:
    async with connect(port) as c:
        await c.wait_healthy()
        home = await c.telemetry.home()
        await c.action.set_return_to_launch_altitude(4.0)
        await c.takeoff(3.0)
        await c.action.hold()
        # goto 6 m north, 4 m above home
        lat, lon, _ = pymap3d.ned2geodetic(
            6.0, 0.0, 0.0, home.latitude_deg, home.longitude_deg, home.absolute_altitude_m
        )
        await c.action.goto_location(lat, lon, home.absolute_altitude_m + 4.0, 0.0)

        def arrived(p: Any) -> bool:
            n, e, d = pymap3d.geodetic2ned(
                p.latitude_deg,
                p.longitude_deg,
                p.absolute_altitude_m,
                home.latitude_deg,
                home.longitude_deg,
                home.absolute_altitude_m,
            )
            return math.hypot(n - 6.0, e) < 0.5 and abs(-d - 4.0) < 0.5

        await c.wait_for("position", arrived, 20.0)
        await c.action.return_to_launch()
        await c.wait_for("flight_mode", lambda m: m == FlightMode.RETURN_TO_LAUNCH, 5.0)
        await c.wait_for("armed", lambda a: not a, 45.0)
        pv = await c.telemetry.position_velocity_ned()
        assert math.hypot(pv.position.north_m, pv.position.east_m) < 1.0


async def _kill(port: int) -> None:
    async with connect(port) as c:
        await c.wait_healthy()
        await c.takeoff(3.0)
        with pytest.raises(ActionError) as err:
            await c.action.disarm()  # in the air: PX4 refuses
        assert err.value.result.name == "COMMAND_DENIED"
        await c.action.kill()
        await c.wait_for("armed", lambda a: not a, 3.0)
        # PX4's land detector reports the ground as soon as the motors are off (disarmed), so
        # ON_GROUND comes while it still falls: the fall itself shows in the estimate.
        await c.wait_for("landed_state", lambda s: s == LandedState.ON_GROUND, 6.0)
        await c.wait_for("position_velocity_ned", lambda pv: pv.position.down_m > -0.2, 5.0)


async def _preflight_disarm(port: int) -> None:
    async with connect(port) as c:
        await c.wait_healthy()
        await c.param.set_param_float("COM_DISARM_PRFLT", 3.0)
        assert await c.param.get_param_float("COM_DISARM_PRFLT") == pytest.approx(3.0)
        await c.action.arm()
        await c.wait_for("armed", lambda a: a, 3.0)
        text = await c.wait_for("status_text", lambda t: "preflight" in t.text, 8.0)
        assert "Disarmed by auto preflight disarming" in text.text
        await c.wait_for("armed", lambda a: not a, 3.0)


async def test_goto_hold_rtl_kill_and_auto_disarm(start_sim: Any, ports: Any) -> None:
    start_sim(3)
    await asyncio.gather(
        _goto_hold_rtl(ports.api_remote),
        _kill(ports.api_remote + 1),
        _preflight_disarm(ports.api_remote + 2),
    )
