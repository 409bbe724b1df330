"""PX4 ULog files -> the flight-log CSV columns, so a PX4 flight is scored like a DUSS one.

One .ulg per vehicle. Positions come from vehicle_local_position, moved into one shared ENU frame
through each log's EKF origin (ref_lat/ref_lon/ref_alt) or, failing that, from
vehicle_global_position; NED becomes ENU here. Logs share a clock through GPS UTC time
(sensor_gps / vehicle_gps_position time_utc_usec); without it each log starts at t = 0 and the
report says the clocks are not shared. Formation columns stay empty: PX4 does not log slots.

A `duss sitl --px4` run keeps each vehicle's ULogs in RUN_DIR/px4/vehicle-<id>/log/ beside a
clock.csv of (unix time, PX4 boot time) pairs (SIH logs no UTC time). With the run's epoch
(conditions.json `epoch_unix`) that places the ULog on the agents' clock, and
`ulog_with_agent_logs` then scores PX4's own position estimate against the formation slots the
agents logged: the formation metrics a ULog alone cannot give.
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d
from pyulog import ULog

from duss.errors import ConfigError
from flightlog import STANDARD_COLUMNS, FlightLogWriter, vehicle_log_path

NAV_STATE_NAMES = {
    0: "manual",
    1: "altctl",
    2: "posctl",
    3: "mission",
    4: "hold",
    5: "return_to_launch",
    10: "acro",
    12: "descend",
    13: "termination",
    14: "offboard",
    15: "stabilized",
    17: "takeoff",
    18: "land",
    19: "follow_me",
    20: "precision_land",
    21: "orbit",
}
ARMING_STATE_ARMED = 2
_TOPICS = [
    "vehicle_local_position",
    "vehicle_global_position",
    "vehicle_status",
    "vehicle_land_detected",
    "trajectory_setpoint",
    "battery_status",
    "sensor_gps",
    "vehicle_gps_position",
]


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
            ref = (
                float(lp["ref_lat"][k]),
                float(lp["ref_lon"][k]),
                float(lp["ref_alt"][k]) if "ref_alt" in lp else 0.0,
            )
    gp = _dataset(ulog, "vehicle_global_position")
    glla = None
    if gp is not None and len(gp.get("timestamp", ())):
        glla = (
            np.asarray(gp["timestamp"], float) * 1e-6,
            np.asarray(gp["lat"], float),
            np.asarray(gp["lon"], float),
            np.asarray(gp["alt"], float),
        )
    st = _dataset(ulog, "vehicle_status")
    if st is not None and len(st.get("timestamp", ())):
        ts = np.asarray(st["timestamp"], float) * 1e-6
        nav = _hold(ts, st["nav_state"], tb)
        cols["mode"] = np.array(
            [
                NAV_STATE_NAMES.get(int(v), f"nav_state_{int(v)}") if np.isfinite(v) else ""
                for v in nav
            ],
            dtype=object,
        )
        cols["armed"] = _hold(ts, np.asarray(st["arming_state"]) == ARMING_STATE_ARMED, tb, 0.0)
    ld = _dataset(ulog, "vehicle_land_detected")
    if ld is not None and len(ld.get("timestamp", ())):
        cols["in_air"] = 1.0 - _hold(
            np.asarray(ld["timestamp"], float) * 1e-6, np.asarray(ld["landed"], float), tb, 1.0
        )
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
                d = (
                    np.asarray(g["time_utc_usec"], float)[good]
                    - np.asarray(g["timestamp"], float)[good]
                ) * 1e-6
                utc = float(np.median(d))
                break
    sys_id = ulog.initial_parameters.get("MAV_SYS_ID")
    return UlogVehicle(
        path=path,
        sys_id=int(sys_id) if sys_id is not None else None,
        t_boot=tb,
        utc_offset_s=utc,
        ref=ref,
        columns=cols,
        global_lla=glla,
    )


CLOCK_FILE = "clock.csv"  # written by `duss sitl --px4` beside each vehicle's logs
SLOT_COLUMNS = (
    "state",
    "formation",
    "offset_x",
    "offset_y",
    "slot_x",
    "slot_y",
    "spacing",
    "target_x",
    "target_y",
    "members",
    "neighbours",
)
"""What a ULog lacks and the agents' logs give: the formation the vehicle was asked to hold."""


@dataclass(frozen=True)
class RunUlog:
    """A vehicle's PX4 ULog inside a run directory and the clock pairs that date it."""

    vehicle: int
    path: Path
    clock: Path | None
    others: tuple[Path, ...] = ()  # further ULogs of the same vehicle (not scored)


def find_run_ulogs(run_dir: Path) -> list[RunUlog]:
    """The ULogs a `duss sitl --px4` run left in RUN_DIR/px4/vehicle-<id>/ (largest first)."""
    out: list[RunUlog] = []
    for d in sorted((run_dir / "px4").glob("vehicle-*")):
        try:
            vid = int(d.name.split("-", 1)[1])
        except ValueError:
            continue
        ulgs = sorted(d.glob("log/**/*.ulg"), key=lambda p: p.stat().st_size, reverse=True)
        if ulgs:
            clock = d / CLOCK_FILE
            out.append(RunUlog(vid, ulgs[0], clock if clock.is_file() else None, tuple(ulgs[1:])))
    return out


def read_clock(path: Path) -> tuple[float, float]:
    """(a, b) with unix = a + b * boot, fitted to the pairs of a clock.csv (one pair: b = 1)."""
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError) as e:
        raise ConfigError(f"{path}: not a clock file: {e}") from None
    if data.shape[0] == 0 or data.shape[1] != 2:
        raise ConfigError(f"{path}: no (unix_s, px4_boot_s) pairs")
    unix, boot = data[:, 0], data[:, 1]
    if len(unix) == 1 or np.ptp(boot) < 1.0:
        return float(np.median(unix - boot)), 1.0
    b, a = np.polyfit(boot, unix, 1)
    return float(a), float(b)


def _boot_to_unix(v: UlogVehicle, clock: Path | None) -> np.ndarray | None:
    if v.utc_offset_s is not None:
        return v.t_boot + v.utc_offset_s
    if clock is not None:
        a, b = read_clock(clock)
        return a + b * v.t_boot
    return None


def _frame(v: UlogVehicle, origin: tuple[float, float, float]) -> dict[str, np.ndarray]:
    """The vehicle's columns with x, y, z in the ENU frame about `origin`."""
    c = dict(v.columns)
    if v.ref is not None:
        e, n, u = pymap3d.geodetic2enu(v.ref[0], v.ref[1], v.ref[2], *origin)
        c["x"], c["y"], c["z"] = c["x"] + e, c["y"] + n, c["z"] + u
    elif v.global_lla is not None:
        tg, lat, lon, alt = v.global_lla
        e, n, u = pymap3d.geodetic2enu(lat, lon, alt, *origin)
        c["x"], c["y"], c["z"] = (
            np.interp(v.t_boot, tg, e),
            np.interp(v.t_boot, tg, n),
            np.interp(v.t_boot, tg, u),
        )
    return c


def _hold_any(
    t_src: np.ndarray, values: np.ndarray, t: np.ndarray, max_age_s: float = 1.0
) -> list[Any]:
    """Zero-order hold of any column (strings too); None where the source has no recent row."""
    if len(t_src) == 0:
        return [None] * len(t)
    k = np.searchsorted(t_src, t, side="right") - 1
    ok = (k >= 0) & (t - t_src[np.clip(k, 0, len(t_src) - 1)] <= max_age_s)
    return [values[j] if good else None for j, good in zip(k, ok, strict=True)]


def _write_rows(path: Path, vid: int, t: np.ndarray, cols: dict[str, Any]) -> None:
    if path.exists():
        path.unlink()
    extras = [c for c in cols if c not in STANDARD_COLUMNS]
    with FlightLogWriter(path, extras, vehicle=vid) as w:
        for k in range(len(t)):
            row: dict[str, Any] = {"t": float(t[k])}
            for name, arr in cols.items():
                val = arr[k]
                if name in ("armed", "in_air"):
                    row[name] = bool(val > 0.5) if val is not None and np.isfinite(val) else None
                else:
                    row[name] = val
            w.write(row)


def ulog_with_agent_logs(
    run_dir: Path, out_dir: Path, epoch_unix: float, origin: tuple[float, float, float]
) -> tuple[Path, list[str]]:
    """Vehicle CSVs of PX4's own estimate (the ULogs of a --px4 run) carrying the agents'
    formation slots, on the agents' clock and in their frame; returns out_dir and notes."""
    from flightlog import read_flight

    agents = read_flight(run_dir)
    notes: list[str] = []
    out_dir.mkdir(parents=True, exist_ok=True)
    written = 0
    for ru in find_run_ulogs(run_dir):
        if ru.vehicle not in agents.ids:
            notes.append(f"vehicle {ru.vehicle}: a ULog but no agent log; left out")
            continue
        v = load_ulog(ru.path)
        unix = _boot_to_unix(v, ru.clock)
        if unix is None:
            notes.append(
                f"vehicle {ru.vehicle}: no GPS UTC time and no {CLOCK_FILE}: cannot "
                "place its ULog on the agents' clock; left out"
            )
            continue
        if ru.others:
            notes.append(
                f"vehicle {ru.vehicle}: scored {ru.path.name}, the largest of "
                f"{1 + len(ru.others)} ULogs"
            )
        t = unix - epoch_unix
        cols: dict[str, Any] = _frame(v, origin)
        log = agents[ru.vehicle]
        for name in SLOT_COLUMNS:
            if name in log.present:
                known = log.known(name)
                cols[name] = _hold_any(log.t[known], log[name][known], t)
        _write_rows(out_dir / f"vehicle-{ru.vehicle}.csv", ru.vehicle, t, cols)
        written += 1
    if not written:
        raise ConfigError(f"{run_dir}: no PX4 ULog could be placed on the agents' clock")
    events = run_dir / "events.csv"
    if events.is_file():
        shutil.copyfile(events, out_dir / "events.csv")
    return out_dir, notes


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
        c = _frame(v, origin) if origin is not None else dict(v.columns)
        if origin is not None and v.ref is None and v.global_lla is None:
            notes.append(f"{v.path.name}: no EKF origin or global position, local frame kept")
        t = (v.t_boot + (v.utc_offset_s or 0.0) - epoch) if shared_clock else v.t_boot - v.t_boot[0]
        _write_rows(vehicle_log_path(out_dir, vid), vid, t, c)
    cond: dict[str, Any] = {"simulator": "unknown (PX4 ULog)", "source": [str(p) for p in paths]}
    if origin is not None:
        cond["origin"] = {"lat": origin[0], "lon": origin[1], "alt": origin[2]}
    if notes:
        cond["ulog_notes"] = notes
    return out_dir, cond
