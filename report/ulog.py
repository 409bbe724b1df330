"""PX4 ULog files -> the flight-log CSV columns, so a PX4 flight is scored like a DUSS one.

One .ulg per vehicle. Positions come from vehicle_local_position, moved into one shared ENU frame
through each log's EKF origin (ref_lat/ref_lon/ref_alt) or, failing that, from
vehicle_global_position; NED becomes ENU here. Logs share a clock through GPS UTC time
(sensor_gps / vehicle_gps_position time_utc_usec); without it each log starts at t = 0 and the
report says the clocks are not shared. Formation columns stay empty: PX4 does not log slots.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d
from pyulog import ULog

from duss.errors import ConfigError
from flightlog import FlightLogWriter, vehicle_log_path

NAV_STATE_NAMES = {
    0: "manual", 1: "altctl", 2: "posctl", 3: "mission", 4: "hold", 5: "return_to_launch",
    10: "acro", 12: "descend", 13: "termination", 14: "offboard", 15: "stabilized",
    17: "takeoff", 18: "land", 19: "follow_me", 20: "precision_land", 21: "orbit",
}
ARMING_STATE_ARMED = 2
_TOPICS = ["vehicle_local_position", "vehicle_global_position", "vehicle_status",
           "vehicle_land_detected", "trajectory_setpoint", "battery_status", "sensor_gps",
           "vehicle_gps_position"]


@dataclass(frozen=True)
class UlogVehicle:
    """One ULog file, reduced to the columns we score, on the file's own boot clock (s)."""

    path: Path
    sys_id: int | None
    t_boot: np.ndarray
    utc_offset_s: float | None  # add to t_boot for UTC seconds
    ref: tuple[float, float, float] | None
    columns: dict[str, np.ndarray]
    global_lla: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None  # t, lat, lon, alt


def _dataset(ulog: ULog, name: str) -> dict[str, np.ndarray] | None:
    try:
        return dict(ulog.get_dataset(name).data)
    except (KeyError, IndexError, ValueError):
        return None


def _hold(t_src: np.ndarray, v: np.ndarray, t: np.ndarray, default: float = np.nan) -> np.ndarray:
    """Last value at or before each t (zero-order hold), `default` before the first sample."""
    k = np.searchsorted(t_src, t, side="right") - 1
    out = np.asarray(v, dtype=float)[np.clip(k, 0, len(v) - 1)]
    return np.where(k >= 0, out, default)


def _field(d: dict[str, np.ndarray], *names: str) -> np.ndarray | None:
    for n in names:
        if n in d:
            return np.asarray(d[n], dtype=float)
    return None


def load_ulog(path: Path) -> UlogVehicle:
    """Parse one .ulg into columns on its boot clock; a clear error if it lacks positions."""
    try:
        ulog = ULog(str(path), _TOPICS)
    except Exception as e:  # pyulog raises many kinds for a broken file
        raise ConfigError(f"{path}: not a readable ULog file: {e}") from None
    lp = _dataset(ulog, "vehicle_local_position")
    if lp is None or len(lp.get("timestamp", ())) == 0:
        raise ConfigError(f"{path}: no vehicle_local_position in the log; cannot score it")
    tb = np.asarray(lp["timestamp"], dtype=float) * 1e-6
    cols: dict[str, np.ndarray] = {}
    n_ = len(tb)
    x_ned = np.asarray(lp["x"], float)
    y_ned = np.asarray(lp["y"], float)
    z_ned = np.asarray(lp["z"], float)
    cols["x"], cols["y"], cols["z"] = y_ned, x_ned, -z_ned
    for enu, ned, sign in (("vx", "vy", 1.0), ("vy", "vx", 1.0), ("vz", "vz", -1.0)):
        v = _field(lp, ned)
        cols[enu] = sign * v if v is not None else np.full(n_, np.nan)
    ref = None
    if "ref_lat" in lp and "ref_lon" in lp:
        ok = np.asarray(lp.get("xy_global", np.ones(n_)), bool) & (np.abs(lp["ref_lat"]) > 1e-9)
        if ok.any():
            k = int(np.flatnonzero(ok)[0])
            ref = (float(lp["ref_lat"][k]), float(lp["ref_lon"][k]),
                   float(lp["ref_alt"][k]) if "ref_alt" in lp else 0.0)
    gp = _dataset(ulog, "vehicle_global_position")
    glla = None
    if gp is not None and len(gp.get("timestamp", ())):
        glla = (np.asarray(gp["timestamp"], float) * 1e-6, np.asarray(gp["lat"], float),
                np.asarray(gp["lon"], float), np.asarray(gp["alt"], float))
    st = _dataset(ulog, "vehicle_status")
    if st is not None and len(st.get("timestamp", ())):
        ts = np.asarray(st["timestamp"], float) * 1e-6
        nav = _hold(ts, st["nav_state"], tb)
        cols["mode"] = np.array([NAV_STATE_NAMES.get(int(v), f"nav_state_{int(v)}")
                                 if np.isfinite(v) else "" for v in nav], dtype=object)
        cols["armed"] = _hold(ts, np.asarray(st["arming_state"]) == ARMING_STATE_ARMED, tb, 0.0)
    ld = _dataset(ulog, "vehicle_land_detected")
    if ld is not None and len(ld.get("timestamp", ())):
        cols["in_air"] = 1.0 - _hold(np.asarray(ld["timestamp"], float) * 1e-6,
                                     np.asarray(ld["landed"], float), tb, 1.0)
    sp = _dataset(ulog, "trajectory_setpoint")
    if sp is not None and len(sp.get("timestamp", ())):
        tsp = np.asarray(sp["timestamp"], float) * 1e-6
        vxn = _field(sp, "vx", "velocity[0]")
        vye = _field(sp, "vy", "velocity[1]")
        vzd = _field(sp, "vz", "velocity[2]")
        if vxn is not None and vye is not None and vzd is not None:
            cols["cmd_vx"], cols["cmd_vy"] = _hold(tsp, vye, tb), _hold(tsp, vxn, tb)
            cols["cmd_vz"] = -_hold(tsp, vzd, tb)
    bat = _dataset(ulog, "battery_status")
    if bat is not None and len(bat.get("timestamp", ())) and "remaining" in bat:
        cols["battery"] = _hold(np.asarray(bat["timestamp"], float) * 1e-6, bat["remaining"], tb)
    utc = None
    for name in ("sensor_gps", "vehicle_gps_position"):
        g = _dataset(ulog, name)
        if g is not None and "time_utc_usec" in g:
            good = np.asarray(g["time_utc_usec"], float) > 0
            if good.any():
                d = (np.asarray(g["time_utc_usec"], float)[good]
                     - np.asarray(g["timestamp"], float)[good]) * 1e-6
                utc = float(np.median(d))
                break
    sys_id = ulog.initial_parameters.get("MAV_SYS_ID")
    return UlogVehicle(path=path, sys_id=int(sys_id) if sys_id is not None else None, t_boot=tb,
                       utc_offset_s=utc, ref=ref, columns=cols, global_lla=glla)


def ulog_to_logs(paths: Sequence[str | Path], out_dir: Path) -> tuple[Path, dict[str, Any]]:
    """Convert .ulg files (one per vehicle) into vehicle-<id>.csv files in out_dir.

    Returns out_dir and the conditions the conversion can state (clock and frame notes).
    """
    if not paths:
        raise ConfigError("no ULog files given")
    vehicles = [load_ulog(Path(p)) for p in paths]
    sys_ids = [v.sys_id for v in vehicles]
    ids: list[int] = list(range(1, len(vehicles) + 1))
    if None not in sys_ids and len(set(sys_ids)) == len(sys_ids):
        ids = [int(s) for s in sys_ids if s is not None]
    notes: list[str] = []
    shared_clock = all(v.utc_offset_s is not None for v in vehicles)
    if shared_clock:
        epoch = min(v.t_boot[0] + (v.utc_offset_s or 0.0) for v in vehicles)
    else:
        notes.append("no GPS UTC time in every log: each log starts at t = 0, clocks not shared")
    origin = next((v.ref for v in vehicles if v.ref is not None), None)
    if origin is None:
        g = next((v.global_lla for v in vehicles if v.global_lla is not None), None)
        if g is not None:
            origin = (float(g[1][0]), float(g[2][0]), float(g[3][0]))
    if origin is None:
        notes.append("no EKF origin or global position: each vehicle in its own local frame")
    out_dir.mkdir(parents=True, exist_ok=True)
    for vid, v in zip(ids, vehicles, strict=True):
        c = dict(v.columns)
        if origin is not None and v.ref is not None:
            e, n, u = pymap3d.geodetic2enu(v.ref[0], v.ref[1], v.ref[2], *origin)
            c["x"], c["y"], c["z"] = c["x"] + e, c["y"] + n, c["z"] + u
        elif origin is not None and v.global_lla is not None:
            tg, lat, lon, alt = v.global_lla
            e, n, u = pymap3d.geodetic2enu(lat, lon, alt, *origin)
            c["x"], c["y"], c["z"] = (np.interp(v.t_boot, tg, e), np.interp(v.t_boot, tg, n),
                                      np.interp(v.t_boot, tg, u))
        elif origin is not None:
            notes.append(f"{v.path.name}: no EKF origin or global position, local frame kept")
        t = (v.t_boot + (v.utc_offset_s or 0.0) - epoch) if shared_clock else v.t_boot - v.t_boot[0]
        p = vehicle_log_path(out_dir, vid)
        if p.exists():
            p.unlink()
        with FlightLogWriter(p, vehicle=vid) as w:
            for k in range(len(t)):
                row: dict[str, Any] = {"t": float(t[k])}
                for name, arr in c.items():
                    val = arr[k]
                    if name in ("armed", "in_air"):
                        row[name] = bool(val > 0.5) if np.isfinite(val) else None
                    else:
                        row[name] = val
                w.write(row)
    cond: dict[str, Any] = {"simulator": "unknown (PX4 ULog)", "source": [str(p) for p in paths]}
    if origin is not None:
        cond["origin"] = {"lat": origin[0], "lon": origin[1], "alt": origin[2]}
    if notes:
        cond["ulog_notes"] = notes
    return out_dir, cond
