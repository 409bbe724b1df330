"""MAVSDK's callback threads keep their Python thread state (agent/mavsdk_callbacks.py), flown
against the built-in simulator: ATTITUDE arrives at PX4's 100 Hz default on the API link."""

from __future__ import annotations

import asyncio
import ctypes
import threading
import time

from mavsdk.asyncio import ComponentType, Configuration
from mavsdk.mavsdk import Mavsdk
from mavsdk.plugins.telemetry import Telemetry

from agent.mavsdk_callbacks import keep_thread_state
from duss.launch import ProcessGroup
from duss.stack import start_sim, swarm_ports, wait_sim_ready
from swarmconfig import sitl_swarm

_get_state = ctypes.pythonapi.PyThreadState_Get
_get_state.restype = ctypes.c_void_p
_get_state.argtypes = []
_state_id = ctypes.pythonapi.PyThreadState_GetID
_state_id.restype = ctypes.c_uint64
_state_id.argtypes = [ctypes.c_void_p]


async def test_a_mavsdk_thread_keeps_one_python_thread_state(procs: ProcessGroup, ports) -> None:
    cfg = sitl_swarm(1, **swarm_ports(ports))
    sim = start_sim(procs, cfg, ports, status_interval=0)
    await asyncio.to_thread(wait_sim_ready, sim)
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        mavsdk.add_any_connection_with_handle(cfg.vehicle(1).autopilot)
        system = await asyncio.to_thread(mavsdk.first_autopilot, 15.0)
        assert system is not None, "no autopilot answered"
        states: dict[int, set[int]] = {}  # native thread -> ids of the thread states it ran on
        calls = [0]
        lock = threading.Lock()

        def on_attitude(_att: object, _ud: object) -> None:
            with lock:
                states.setdefault(threading.get_ident(), set()).add(_state_id(_get_state()))
                calls[0] += 1

        Telemetry(system).subscribe_attitude_euler(keep_thread_state(on_attitude))
        deadline = time.monotonic() + 15.0
        while calls[0] < 50 and time.monotonic() < deadline:
            await asyncio.sleep(0.05)  # ATTITUDE comes 100 times a second
        with lock:
            seen = {t: set(s) for t, s in states.items()}
            n = calls[0]
        assert n >= 50, f"{n} ATTITUDE callbacks within 15 s"
        assert all(len(s) == 1 for s in seen.values()), (
            f"a new Python thread state per call: {seen}"
        )
        assert threading.get_ident() not in seen  # they ran on MAVSDK's own threads
    finally:
        mavsdk.destroy()
