"""Outgoing MAVLink: the telemetry streams' payloads and the replies' frames (PX4's mavlink streams).

A stream's payload is built once per tick and shared by every link of its vehicle (PX4 builds
one per link; the bytes are the same). The four high-rate messages are packed and framed for all
due links at once with numpy (`VectorFramer`); the rest are built per vehicle on first use in a
tick and framed one by one.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sitl import battery
from sitl.geo import LocalFrames
from sitl.link import ONBOARD_RATES, STREAMS, Link
from sitl.mavwire import encoder, vector_framer
from sitl.modes import base_mode, custom_mode
from sitl.params import PARAM_DEFS, encode_value
from sitl.physics import Physics, quaternion
from sitl.vehicle import Vehicle

COMPID = 1
MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_PX4 = 12
FLIGHT_SW_VERSION = (1 << 24) | (16 << 16) | (0 << 8) | 255  # v1.16.0 official
CAPABILITIES = 1 | 2 | 4 | 8 | 16 | 32 | 64 | 128 | 2048 | 8192 | 16384 | 32768

# SYS_STATUS sensor bits
_GYRO, _ACCEL, _MAG, _BARO, _GPS = 1, 2, 4, 8, 32
_MOTORS, _AHRS, _BATTERY, _PREARM, _EXT = 1 << 15, 1 << 21, 1 << 25, 1 << 28, 1 << 31
_SENSORS_BASE = _GYRO | _ACCEL | _MAG | _BARO | _MOTORS | _AHRS | _BATTERY

MSG_IDS: dict[int, str] = {encoder(n).msgid: n for n in ONBOARD_RATES}
_VECTOR: dict[str, np.dtype] = {
    "ATTITUDE": np.dtype(
        [
            ("t", "<u4"),
            ("roll", "<f4"),
            ("pitch", "<f4"),
            ("yaw", "<f4"),
            ("rs", "<f4"),
            ("ps", "<f4"),
            ("ys", "<f4"),
        ]
    ),
    "ATTITUDE_QUATERNION": np.dtype(
        [
            ("t", "<u4"),
            ("q", "<f4", (4,)),
            ("rs", "<f4"),
            ("ps", "<f4"),
            ("ys", "<f4"),
            ("off", "<f4", (4,)),
        ]
    ),
    "LOCAL_POSITION_NED": np.dtype([("t", "<u4"), ("p", "<f4", (3,)), ("v", "<f4", (3,))]),
    "GLOBAL_POSITION_INT": np.dtype(
        [
            ("t", "<u4"),
            ("lat", "<i4"),
            ("lon", "<i4"),
            ("alt", "<i4"),
            ("rel", "<i4"),
            ("v", "<i2", (3,)),
            ("hdg", "<u2"),
        ]
    ),
}


@dataclass
class _Batch:
    """One tick's payloads of a vectorised message for every vehicle."""

    payloads: np.ndarray  # (n, length) uint8
    valid: np.ndarray  # (n,) bool: False = the vehicle sends none (no position fix)
    crc: np.ndarray | None = None  # (n,) the payloads' part of the frame CRC, when needed


def send(lk: Link, sysid: int, name: str, *fields: Any) -> None:
    """Queue one message of ours on a link, fields in MAVLink wire order."""
    lk.queue(encoder(name).frame(lk.next_seq(), sysid, COMPID, *fields))


def send_payload(lk: Link, sysid: int, name: str, payload: bytes) -> None:
    """Queue one message of ours whose payload is already packed."""
    lk.queue(encoder(name).frame_payload(lk.next_seq(), sysid, COMPID, payload))


def send_param(v: Vehicle, lk: Link, idx: int) -> None:
    """PARAM_VALUE of parameter `idx` (an answer, an echo of a set, or one of a list)."""
    d = PARAM_DEFS[idx]
    value = v.params.values[idx]
    send(
        lk,
        v.sysid,
        "PARAM_VALUE",
        encode_value(value, d.type),
        len(PARAM_DEFS),
        idx,
        d.name.encode(),
        int(d.type),
    )


def statustext_payload(severity: int, text: str) -> bytes:
    """STATUSTEXT of one message (PX4 cuts it at 50 bytes, no chunking)."""
    return encoder("STATUSTEXT").payload.pack(severity, text.encode("utf-8")[:50], 0, 0)


def autopilot_version(sysid: int) -> bytes:
    """AUTOPILOT_VERSION of a PX4 v1.16.0 build with a per-vehicle uid."""
    uid = 0x5349544C00000000 + sysid - 1
    git = list(b"d055sitl")
    uid2 = [0] * 18
    uid2[0] = sysid - 1
    return encoder("AUTOPILOT_VERSION").payload.pack(
        CAPABILITIES,
        uid,
        FLIGHT_SW_VERSION,
        FLIGHT_SW_VERSION,
        0,
        0,
        0,
        0,
        *git,
        *([0] * 8),
        *([0] * 8),
        *uid2,
    )


class MavlinkStreams:
    """This tick's telemetry payloads of every vehicle; `new_tick()` forgets the last tick's."""

    def __init__(
        self,
        phys: Physics,
        vehicles: Sequence[Vehicle],
        frames: LocalFrames,
        clock: Callable[[], float],
    ) -> None:
        self.phys = phys
        self.vehicles = vehicles
        self.frames = frames
        self.clock = clock
        self._payload_cache: dict[tuple[str, int], bytes | None] = {}
        self._batches: dict[str, _Batch] = {}
        self._geo: np.ndarray | None = None
        self._geo_pos: np.ndarray | None = None
        self._geo_last = np.zeros((phys.n, 3))
        self._av_payloads: dict[int, bytes] = {}
        self._sysids = np.array([v.sysid for v in vehicles], np.uint8)
        self._builders: dict[str, Callable[[Vehicle], bytes | None]] = {
            "HEARTBEAT": self._heartbeat,
            "SYS_STATUS": self._sys_status,
            "EXTENDED_SYS_STATE": self._extended_sys_state,
            "GPS_RAW_INT": self._gps_raw_int,
            "HOME_POSITION": self._home_position,
            "BATTERY_STATUS": self._battery_status,
            "VFR_HUD": self._vfr_hud,
            "SYSTEM_TIME": self._system_time,
            "ALTITUDE": self._altitude,
            "HIL_STATE_QUATERNION": self._hil_state_quaternion,
        }

    def new_tick(self) -> None:
        """The state moved: every payload is built again on its next use."""
        self._payload_cache.clear()
        self._batches.clear()
        self._geo = None

    def payload(self, name: str, i: int) -> bytes | None:
        """This tick's payload of a message for vehicle i (shared by its links); None = none."""
        if name in _VECTOR:
            batch = self._batch(name)
            return batch.payloads[i].tobytes() if batch.valid[i] else None
        key = (name, i)
        cache = self._payload_cache
        if key in cache:
            return cache[key]
        builder = self._builders.get(name)
        payload = cache[key] = None if builder is None else builder(self.vehicles[i])
        return payload

    def due_frames(
        self, rows: np.ndarray, cols: np.ndarray, vehicle: np.ndarray, seq0: np.ndarray
    ) -> tuple[np.ndarray, list[bytes], np.ndarray]:
        """The frames of the due (link row, stream column) pairs, in the pairs' (row-major) order.

        vehicle: (m,) each pair's vehicle index; seq0: each link's next sequence number. A pair
        whose vehicle sends nothing (no position fix, no home yet) has no frame and uses no
        sequence number. Returns the link row of each frame, the frames, and every link's next
        sequence number after them.
        """
        m = len(rows)
        out: list[bytes | None] = [None] * m
        valid = np.zeros(m, bool)
        vectors: list[tuple[str, np.ndarray]] = []
        singles: list[tuple[int, str, bytes]] = []
        for c in np.unique(cols).tolist():
            name = STREAMS[c]
            sel = np.flatnonzero(cols == c)
            if name in _VECTOR:
                valid[sel] = self._batch(name).valid[vehicle[sel]]
                vectors.append((name, sel))
                continue
            for j in sel.tolist():
                data = self.payload(name, int(vehicle[j]))
                if data is not None:
                    valid[j] = True
                    singles.append((j, name, data))
        # sequence numbers: consecutive per link over the frames that exist, in pair order
        before = np.cumsum(valid) - valid
        first = np.ones(m, bool)
        first[1:] = rows[1:] != rows[:-1]
        start = np.maximum.accumulate(np.where(first, np.arange(m), 0))
        seq = (seq0[rows] + before - before[start]) & 0xFF
        seq1 = (seq0 + np.bincount(rows[valid], minlength=len(seq0))) & 0xFF
        sysids = self._sysids[vehicle]
        for name, sel in vectors:
            sel = sel[valid[sel]]
            if not len(sel):
                continue
            batch = self._batch(name)
            framer = vector_framer(name, COMPID)
            if batch.crc is None:
                batch.crc = framer.payload_crc(batch.payloads)
            veh = vehicle[sel]
            buf = framer.frames(seq[sel], sysids[sel], batch.payloads[veh], batch.crc[veh])
            size = framer.size
            for k, j in enumerate(sel.tolist()):
                out[j] = buf[k * size : (k + 1) * size]
        for j, name, data in singles:
            out[j] = encoder(name).frame_payload(int(seq[j]), int(sysids[j]), COMPID, data)
        frames = [f for f in out if f is not None]
        return rows[valid], frames, seq1

    def autopilot_version(self, sysid: int) -> bytes:
        """AUTOPILOT_VERSION payload of a vehicle (it never changes: built once)."""
        got = self._av_payloads.get(sysid)
        if got is None:
            got = self._av_payloads[sysid] = autopilot_version(sysid)
        return got

    def geodetic(self) -> np.ndarray:
        """(N, 3) lat, lon, alt of the reported positions; recomputed only when they moved."""
        if self._geo is None:
            p = self.phys.reported_pos()
            if self._geo_pos is not None and np.array_equal(p, self._geo_pos):
                self._geo = self._geo_last
            else:
                self._geo = self._geo_last = self.frames.ned_to_geodetic(p)
                self._geo_pos = p.copy()
        return self._geo

    def _batch(self, name: str) -> _Batch:
        batch = self._batches.get(name)
        if batch is None:
            batch = self._batches[name] = self._build_batch(name)
        return batch

    def _build_batch(self, name: str) -> _Batch:
        """The hot high-rate messages, packed for all vehicles at once with numpy."""
        ph = self.phys
        n = ph.n
        arr = np.zeros(n, dtype=_VECTOR[name])
        arr["t"] = int(self.clock() * 1000) & 0xFFFFFFFF
        if name == "ATTITUDE":
            arr["roll"], arr["pitch"], arr["yaw"] = ph.roll, ph.pitch, ph.yaw
            arr["rs"], arr["ps"], arr["ys"] = ph.rollspeed, ph.pitchspeed, ph.yawspeed
        elif name == "ATTITUDE_QUATERNION":
            q = quaternion(ph.roll, ph.pitch, ph.yaw)
            arr["q"] = q
            arr["rs"], arr["ps"], arr["ys"] = ph.rollspeed, ph.pitchspeed, ph.yawspeed
        elif name == "LOCAL_POSITION_NED":
            arr["p"] = ph.reported_pos()
            arr["v"] = ph.est_vel
        elif name == "GLOBAL_POSITION_INT":
            g = self.geodetic()
            home_alt = np.array([v.home_alt for v in self.vehicles])
            arr["lat"] = np.round(g[:, 0] * 1e7)
            arr["lon"] = np.round(g[:, 1] * 1e7)
            arr["alt"] = np.round(g[:, 2] * 1000)
            arr["rel"] = np.round((g[:, 2] - home_alt) * 1000)
            arr["v"] = np.clip(np.round(ph.est_vel * 100), -32768, 32767)
            arr["hdg"] = np.round(np.degrees(ph.yaw) * 100) % 36000
        payloads = arr.view(np.uint8).reshape(n, arr.itemsize)
        if name in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"):
            valid = np.fromiter((v.gps_ok for v in self.vehicles), bool, n)
        else:
            valid = np.ones(n, bool)
        return _Batch(payloads, valid)

    # -------------------------------------------------- one message per vehicle
    def _heartbeat(self, v: Vehicle) -> bytes:
        st = v.nav_state
        return encoder("HEARTBEAT").payload.pack(
            custom_mode(st),
            MAV_TYPE_QUADROTOR,
            MAV_AUTOPILOT_PX4,
            base_mode(st, v.armed),
            v.system_status,
            3,
        )

    def _sys_status(self, v: Vehicle) -> bytes:
        present = _SENSORS_BASE | _GPS | _PREARM | _EXT
        health = _SENSORS_BASE | _EXT
        if v.gps_ok:
            health |= _GPS
        if v.can_arm() is None:
            health |= _PREARM
        volt, cur, rem = battery.electrics(v.battery, v.params, v.armed)
        return encoder("SYS_STATUS").payload.pack(
            present,
            present,
            health,
            250,
            round(volt * 1000),
            round(cur * 100),
            0,
            0,
            0,
            0,
            0,
            0,
            round(rem * 100),
            0,
            0,
            0,
        )

    def _extended_sys_state(self, v: Vehicle) -> bytes:
        return encoder("EXTENDED_SYS_STATE").payload.pack(0, int(v.landed_state))

    def _gps_raw_int(self, v: Vehicle) -> bytes:
        enc = encoder("GPS_RAW_INT").payload
        if not v.gps_ok:
            no_fix = (0, 0, 0, 65535, 65535, 65535, 65535, 1, 0, 0, 0, 0, 0, 0, 0)
            return enc.pack(round(self.clock() * 1e6), *no_fix)
        g = self.geodetic()[v.index]
        vel = self.phys.est_vel[v.index]
        gs = math.hypot(vel[0], vel[1])
        cog = round(math.degrees(math.atan2(vel[1], vel[0])) * 100) % 36000 if gs > 0.1 else 65535
        return enc.pack(
            round(self.clock() * 1e6),
            round(g[0] * 1e7),
            round(g[1] * 1e7),
            round(g[2] * 1000),
            70,
            110,
            min(round(gs * 100), 65534),
            cog,
            3,
            12,
            round(g[2] * 1000) + 47000,
            700,
            1100,
            200,
            0,
            0,
        )

    def _home_position(self, v: Vehicle) -> bytes | None:
        h = v.home
        if h is None:
            return None
        return encoder("HOME_POSITION").payload.pack(
            round(h.lat * 1e7),
            round(h.lon * 1e7),
            round(h.alt * 1000),
            h.ned[0],
            h.ned[1],
            h.ned[2],
            1.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            round(self.clock() * 1e6),
        )

    def _battery_status(self, v: Vehicle) -> bytes:
        volt, cur, rem = battery.electrics(v.battery, v.params, v.armed)
        cells = battery.cells(v.params)
        cell_mv = round(volt * 1000 / cells)
        voltages = [cell_mv] * min(cells, 10) + [65535] * (10 - min(cells, 10))
        charge = 1 + v.battery_warned
        return encoder("BATTERY_STATUS").payload.pack(
            round(v.consumed_mah),
            -1,
            32767,
            *voltages,
            round(cur * 100),
            0,
            1,
            1,
            round(rem * 100),
            0,
            charge,
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def _vfr_hud(self, v: Vehicle) -> bytes:
        i, ph = v.index, self.phys
        vel = ph.est_vel[i]
        g = self.geodetic()[i] if v.gps_ok else (0.0, 0.0, v.origin[2] - ph.est_pos[i, 2])
        hdg = round(math.degrees(ph.yaw[i])) % 360
        thr = (
            0 if not ph.thrust_on[i] else min(100, round(float(np.linalg.norm(ph.thr_sp[i])) * 100))
        )
        gs = math.hypot(vel[0], vel[1])
        return encoder("VFR_HUD").payload.pack(gs, gs, g[2], -vel[2], hdg, thr)

    def _system_time(self, v: Vehicle) -> bytes:
        return encoder("SYSTEM_TIME").payload.pack(
            round(time.time() * 1e6), int(self.clock() * 1000) & 0xFFFFFFFF
        )

    def _altitude(self, v: Vehicle) -> bytes:
        z = self.phys.est_pos[v.index, 2]
        amsl = v.origin[2] - z
        rel = amsl - v.home_alt
        return encoder("ALTITUDE").payload.pack(
            round(self.clock() * 1e6), amsl, amsl, -z, rel, math.nan, -1.0
        )

    def _hil_state_quaternion(self, v: Vehicle) -> bytes:
        """The simulator's ground truth, as PX4 SIH sends it."""
        i, ph = v.index, self.phys
        g = self.frames.ned_to_geodetic(ph.pos[i : i + 1])[0]
        q = quaternion(ph.roll[i : i + 1], ph.pitch[i : i + 1], ph.yaw[i : i + 1])[0]
        vel = np.clip(np.round(ph.vel[i] * 100), -32768, 32767).astype(int)
        acc = ph.acc[i] - np.array([0.0, 0.0, 9.80665])
        mg = np.clip(np.round(acc / 9.80665 * 1000), -32768, 32767).astype(int)
        speed = min(65535, round(float(np.linalg.norm(ph.vel[i])) * 100))
        return encoder("HIL_STATE_QUATERNION").payload.pack(
            round(self.clock() * 1e6),
            *q.tolist(),
            float(ph.rollspeed[i]),
            float(ph.pitchspeed[i]),
            float(ph.yawspeed[i]),
            round(g[0] * 1e7),
            round(g[1] * 1e7),
            round(g[2] * 1000),
            *vel.tolist(),
            speed,
            speed,
            *mg.tolist(),
        )
