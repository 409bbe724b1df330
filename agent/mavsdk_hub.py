"""One MAVSDK instance shared by many autopilots (`duss agent --id A-B --shared-mavsdk`).

agent/host.py runs many vehicles in one process; with `--shared-mavsdk` every vehicle's link is
a connection of this one instance and each `Autopilot` (agent/autopilot.py) takes its system by
MAVLink system id. docs/scale.md says why it is not the default.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable
from typing import Any

from mavsdk.asyncio import ComponentType, Configuration
from mavsdk.mavsdk import Mavsdk

#: How often an autopilot waiting on a shared MavsdkHub looks at the known systems again.
HUB_RESCAN_S = 1.0


class MavsdkHub:
    """One MAVSDK instance serving many autopilots, each on its own connection (agent host).

    A MAVSDK instance costs an I/O thread, a callback thread and timers; one per vehicle is
    the field deployment (one process, one autopilot), but 100 of them in one host process
    contend for the GIL with 100 callback threads. Here every vehicle's link is a connection
    of the same instance and each Autopilot takes the system with its MAVLink system id
    (MAVSDK routes a targeted message only to the connection that system was heard on).
    Autopilots sharing a hub must have distinct system ids.
    """

    def __init__(self) -> None:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self.mavsdk = Mavsdk(cfg)
        self._lock = threading.Lock()
        self._waiting: dict[int, Callable[[Any], None]] = {}
        self._taken: set[int] = set()
        self._sub = self.mavsdk.subscribe_on_new_system(lambda _ud: self._scan())

    def add_connection(self, url: str) -> Any:
        """Open one more connection (a handle for `remove_connection`)."""
        return self.mavsdk.add_any_connection_with_handle(url)

    def remove_connection(self, handle: Any) -> None:
        with contextlib.suppress(Exception):
            self.mavsdk.remove_connection(handle)

    def wait_system(self, sysid: int, found: Callable[[Any], None]) -> None:
        """Call `found(system)` (from MAVSDK's thread, or now) once system `sysid` is known."""
        with self._lock:
            self._waiting[sysid] = found
        self._scan()

    def cancel(self, sysid: int) -> None:
        with self._lock:
            self._waiting.pop(sysid, None)

    def release(self, sysid: int) -> None:
        with self._lock:
            self._taken.discard(sysid)

    def rescan(self) -> None:
        """Look at the known systems again (one may have shown its autopilot since)."""
        self._scan()

    def _scan(self) -> None:
        with self._lock:
            if not self._waiting:
                return
            ready = []
            for system in self.mavsdk.get_systems():
                sid = system.get_system_id()
                cb = self._waiting.pop(sid, None)
                if cb is not None and system.has_autopilot() and sid not in self._taken:
                    self._taken.add(sid)
                    ready.append((cb, system))
                elif cb is not None:
                    self._waiting[sid] = cb
        for cb, system in ready:
            cb(system)

    def close(self) -> None:
        """Release the instance (after every Autopilot on it closed)."""
        self.mavsdk.unsubscribe_on_new_system(self._sub)
        self.mavsdk.destroy()
