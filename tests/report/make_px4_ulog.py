"""Record the committed real PX4 ULog tests/report/data/px4-sih-hop/ from a short PX4 SIH flight.

Real PX4 v1.16 SITL (the build DUSS_PX4_BIN names) started through sitl.px4 exactly as
`duss sitl --px4` does, with one change so that the file stays small: PX4's logger reads its
topic list from etc/logging/logger_topics.txt, written here with only what report/ulog.py reads,
at 10 Hz. A MAVSDK client takes off to 3 m, holds, flies 3 m north in offboard and lands; PX4
ends the log at disarm (SDLOG_MODE 1). The ULog and the instance's clock.csv are copied out.

    DUSS_PX4_BIN=.../bin/px4 .venv/bin/python -m tests.report.make_px4_ulog [PORT_BASE]
"""

from __future__ import annotations

import asyncio
import os
import shutil
import sys
import tempfile
import threading
from pathlib import Path

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from duss.stack import Ports, world_ports
from sitl import WorldConfig
from sitl.px4 import (
    Px4Build,
    plan_vehicles,
    prepare_work_dir,
    sample_clocks,
    start_instance,
    stop_instances,
    wait_ready,
)

OUT = Path(__file__).parent / "data" / "px4-sih-hop"
TOPICS = {
    "vehicle_local_position": 100,
    "vehicle_global_position": 100,
    "vehicle_status": 100,
    "vehicle_land_detected": 100,
    "trajectory_setpoint": 100,
    "battery_status": 1000,
    "sensor_gps": 1000,
}  # topic: interval in ms


async def _fly(port: int) -> None:
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await m.first_autopilot(timeout_s=30.0)
        assert system is not None
        tel, action, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        async for h in tel.subscribe_health():
            if h.is_global_position_ok and h.is_home_position_ok:
                break
        await action.set_takeoff_altitude(3.0)
        await action.arm()
        await action.takeoff()
        await asyncio.sleep(9.0)
        await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await off.start()
        await off.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
        await asyncio.sleep(3.0)
        await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await asyncio.sleep(2.0)
        await off.stop()
        await action.land()
        async for armed in tel.subscribe_armed():
            if not armed:
                break


def main(argv: list[str]) -> int:
    build = Px4Build.locate(os.environ["DUSS_PX4_BIN"])
    ports = Ports.block(int(argv[0]) if argv else 30000)
    cfg = WorldConfig(
        count=1,
        **world_ports(ports),
        gcs_link=False,
    )
    with tempfile.TemporaryDirectory(prefix="duss-ulog-fixture-") as tmp:
        work = Path(tmp)
        bin_dir = prepare_work_dir(build, work)
        logging = work / "etc" / "logging"
        logging.mkdir(parents=True, exist_ok=True)
        (logging / "logger_topics.txt").write_text(
            "".join(f"{name} {ms}\n" for name, ms in TOPICS.items())
        )
        vehicles = plan_vehicles(cfg, work)
        instances = [start_instance(build, v, {}, bin_dir) for v in vehicles]
        stop = threading.Event()
        try:
            wait_ready(build, instances, 60.0, stop.is_set)
            sample_clocks(build, vehicles)
            asyncio.run(_fly(ports.api_remote))
            sample_clocks(build, vehicles)
        finally:
            stop_instances(instances)
        ulgs = sorted((vehicles[0].cwd / "log").rglob("*.ulg"))
        assert len(ulgs) == 1, ulgs
        if OUT.exists():
            shutil.rmtree(OUT)
        OUT.mkdir(parents=True)
        shutil.copyfile(ulgs[0], OUT / "vehicle-1.ulg")
        shutil.copyfile(vehicles[0].cwd / "clock.csv", OUT / "clock.csv")
    print(f"{OUT / 'vehicle-1.ulg'}: {(OUT / 'vehicle-1.ulg').stat().st_size} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
