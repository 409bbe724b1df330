"""Read a run's logs back: per-vehicle column arrays, events, and resampling onto one clock.

Vehicles log at their own control ticks (about 20 Hz, not aligned), so cross-vehicle metrics need
a common time grid; `Flight.resample` interpolates each vehicle only inside its own data, never
across a gap, and never extrapolates.
"""

from __future__ import annotations

import csv
import io
import os
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flightlog.schema import (
    BOOL_COLUMNS,
    EVENT_COLUMNS,
    FALSE_WORDS,
    REQUIRED_COLUMNS,
    STANDARD_COLUMNS,
    STRING_COLUMNS,
    TRUE_WORDS,
    FlightLogError,
)

HOLD_COLUMNS: tuple[str, ...] = (
    "slot_x",
    "slot_y",
    "target_x",
    "target_y",
    "spacing",
    "cmd_vx",
    "cmd_vy",
    "cmd_vz",
    "missed_deadlines",
    "battery",
    "loop_period",
    "nbr_age_max",
)
"""Columns resampled by zero-order hold rather than linear interpolation."""

_VEHICLE_FILE = re.compile(r"vehicle-(\d+)\.csv$")


@dataclass(frozen=True)
class Event:
    """One line of events.csv; `vehicle` is None for swarm-wide (GCS) events."""

    t: float
    vehicle: int | str | None
    kind: str
    detail: str


@dataclass
class VehicleLog:
    """One vehicle's log as column arrays: floats (NaN = empty), bools, or str objects.

    Every STANDARD_COLUMNS name is present (filled with NaN / '' when the file lacked it);
    `present` names the columns the file really had.
    """

    vehicle: int
    columns: dict[str, np.ndarray]
    present: frozenset[str]
    path: Path | None = None
    blank: dict[str, np.ndarray] = field(default_factory=dict)  # bool columns: empty cells

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.columns[name]
        except KeyError:
            raise KeyError(f"vehicle {self.vehicle}: no column {name!r}") from None

    def __contains__(self, name: object) -> bool:
        return name in self.columns

    def __len__(self) -> int:
        return len(self.columns["t"])

    @property
    def t(self) -> np.ndarray:
        return self.columns["t"]

    def known(self, name: str) -> np.ndarray:
        """Rows where the column has a value (bool columns read empty cells as False)."""
        a = self.columns[name]
        if name in self.blank:
            return ~self.blank[name]
        if name not in self.present:
            return np.zeros(len(a), dtype=bool)
        if a.dtype.kind == "f":
            return np.isfinite(a)
        if a.dtype.kind == "O":
            return np.array([bool(s) for s in a], dtype=bool)
        return np.ones(len(a), dtype=bool)

    def has(self, name: str) -> bool:
        """True if the file had this column with at least one non-empty value."""
        if name not in self.present:
            return False
        if name in self.blank:
            return bool((~self.blank[name]).any())
        a = self.columns[name]
        if a.dtype.kind == "f":
            return bool(np.isfinite(a).any())
        if a.dtype.kind == "O":
            return any(bool(s) for s in a)
        return len(a) > 0


@dataclass(frozen=True)
class Resampled:
    """Every vehicle on one time grid: numeric columns as (N, T) floats, NaN where no data.

    String columns are (N, T) object arrays holding the last logged value ('' where no data).
    """

    t: np.ndarray
    ids: tuple[int, ...]
    values: dict[str, np.ndarray]
    valid: np.ndarray  # (N, T) bool: vehicle has data around this grid time

    def __getitem__(self, name: str) -> np.ndarray:
        return self.values[name]


@dataclass
class Flight:
    """All vehicle logs and events of one flight, on the shared clock."""

    vehicles: dict[int, VehicleLog]
    events: list[Event] = field(default_factory=list)
    source: Path | None = None
    warnings: list[str] = field(default_factory=list)

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(sorted(self.vehicles))

    def __getitem__(self, vehicle: int) -> VehicleLog:
        return self.vehicles[vehicle]

    def span(self) -> tuple[float, float]:
        """First and last logged time over all vehicles."""
        ts = [v.t for v in self.vehicles.values() if len(v)]
        if not ts:
            raise FlightLogError("flight has no rows")
        return float(min(t[0] for t in ts)), float(max(t[-1] for t in ts))

    def merged(self) -> dict[str, np.ndarray]:
        """Every row of every vehicle in one table (long format), sorted by t."""
        cols = set.intersection(*(set(v.columns) for v in self.vehicles.values()))
        order = [c for c in STANDARD_COLUMNS if c in cols] + sorted(cols - set(STANDARD_COLUMNS))
        out = {c: np.concatenate([self.vehicles[i].columns[c] for i in self.ids]) for c in order}
        idx = np.argsort(out["t"], kind="stable")
        return {c: a[idx] for c, a in out.items()}

    def resample(
        self,
        hz: float = 10.0,
        columns: Iterable[str] | None = None,
        max_gap: float = 1.0,
        hold: Iterable[str] = HOLD_COLUMNS,
    ) -> Resampled:
        """Interpolate every vehicle onto a grid of multiples of 1/hz over the flight's span.

        Numeric columns: linear between the two neighbouring samples (NaN if either is empty or
        they are more than `max_gap` apart, NaN outside the vehicle's first..last sample).
        Columns in `hold` (commanded values that change in steps: slots, targets, spacing,
        setpoints, counters), bool and string columns: the last sample at or before the grid
        time (zero-order hold), so a step is never smeared into values nobody commanded.
        """
        if not hz > 0:
            raise FlightLogError(f"resample rate must be > 0, got {hz}")
        t0, t1 = self.span()
        first, last = int(np.ceil(t0 * hz - 1e-9)), int(np.floor(t1 * hz + 1e-9))
        grid = np.arange(first, last + 1) / hz
        held = frozenset(hold)
        ids = self.ids
        names = (
            list(columns)
            if columns is not None
            else [c for c in STANDARD_COLUMNS if c not in ("t", "vehicle")]
        )
        values: dict[str, np.ndarray] = {}
        valid = np.zeros((len(ids), len(grid)), dtype=bool)
        for n, vid in enumerate(ids):
            log = self.vehicles[vid]
            t = log.t
            if len(t) == 0:
                continue
            before = np.searchsorted(t, grid, side="right") - 1  # last sample at or before
            inside = (before >= 0) & (grid <= t[-1])
            kc = np.clip(before, 0, len(t) - 1)
            k1 = np.clip(kc + 1, 0, len(t) - 1)
            dt = t[k1] - t[kc]
            exact = np.isclose(grid, t[kc], rtol=0.0, atol=1e-9) | (k1 == kc)
            gap_ok = exact | (dt <= max_gap)
            ok = inside & gap_ok
            valid[n] = ok
            w = np.where(dt > 0, (grid - t[kc]) / np.where(dt > 0, dt, 1.0), 0.0)
            for name in names:
                a = log[name]
                if name not in values:
                    if a.dtype.kind == "O":
                        values[name] = np.full((len(ids), len(grid)), "", dtype=object)
                    else:
                        values[name] = np.full((len(ids), len(grid)), np.nan)
                if a.dtype.kind == "O":
                    values[name][n] = np.where(ok, a[kc], "")
                elif a.dtype.kind == "b" or name in held:
                    values[name][n] = np.where(ok, a[kc].astype(float), np.nan)
                else:
                    af = a.astype(float)
                    v0, v1 = af[kc], af[k1]
                    lin = np.where(exact, v0, v0 + (v1 - v0) * w)
                    values[name][n] = np.where(ok, lin, np.nan)
        return Resampled(t=grid, ids=ids, values=values, valid=valid)


def _split_complete(text: str, path: Path, warnings: list[str]) -> list[list[str]]:
    """CSV rows of a file, dropping a final line cut short by a crash (no trailing newline)."""
    if text and not text.endswith("\n"):
        cut = text.rfind("\n")
        warnings.append(f"{path}: dropped an incomplete last line (writer was interrupted)")
        text = text[: cut + 1] if cut >= 0 else ""
    return list(csv.reader(io.StringIO(text)))


def _parse_float(s: str, where: str) -> float:
    if s == "":
        return np.nan
    try:
        return float(s)
    except ValueError:
        raise FlightLogError(f"{where}: not a number: {s!r}") from None


def _parse_bool(s: str, where: str) -> bool:
    w = s.strip().lower()
    if w in TRUE_WORDS:
        return True
    if w in FALSE_WORDS or w == "":
        return False
    try:
        return float(w) != 0.0
    except ValueError:
        raise FlightLogError(f"{where}: not a boolean: {s!r}") from None


def _read_text(p: Path) -> str:
    try:
        return p.read_text(encoding="utf-8")
    except OSError as e:
        raise FlightLogError(f"{p}: cannot read: {e.strerror}") from None


def read_vehicle_csv(
    path: str | os.PathLike[str], warnings: list[str] | None = None, strict: bool = True
) -> VehicleLog:
    """Parse one vehicle CSV; `strict` requires every column of docs/metrics.md."""
    p = Path(path)
    warns = warnings if warnings is not None else []
    text = _read_text(p)
    rows = _split_complete(text, p, warns)
    if not rows:
        raise FlightLogError(f"{p}: empty file, no header row")
    header = [h.strip() for h in rows[0]]
    if len(set(header)) != len(header):
        raise FlightLogError(f"{p}: repeated column names in header")
    missing = [c for c in (REQUIRED_COLUMNS if strict else ("t",)) if c not in header]
    if missing:
        raise FlightLogError(f"{p}: missing required columns {missing}")
    body = rows[1:]
    for ln, r in enumerate(body, start=2):
        if len(r) != len(header):
            raise FlightLogError(f"{p}:{ln}: {len(r)} fields, header has {len(header)}")
    raw = {h: [r[i] for r in body] for i, h in enumerate(header)}
    cols: dict[str, np.ndarray] = {}
    blank: dict[str, np.ndarray] = {}
    for h, vals in raw.items():
        if h in BOOL_COLUMNS:
            blank[h] = np.array([s.strip() == "" for s in vals], dtype=bool)
            cols[h] = np.array(
                [_parse_bool(s, f"{p}:{i + 2}:{h}") for i, s in enumerate(vals)], dtype=bool
            )
        elif h in STRING_COLUMNS:
            cols[h] = np.array(vals, dtype=object) if vals else np.array([], dtype=object)
        elif h in STANDARD_COLUMNS:
            try:  # fast path: numpy parses the strings
                cols[h] = np.array([s or "nan" for s in vals], dtype=float)
            except ValueError:  # find and name the bad cell
                cols[h] = np.array(
                    [_parse_float(s, f"{p}:{i + 2}:{h}") for i, s in enumerate(vals)], dtype=float
                )
        else:  # extra column: numeric if every cell is, else text
            try:
                cols[h] = np.array([s or "nan" for s in vals], dtype=float)
            except ValueError:
                cols[h] = np.array(vals, dtype=object)
    if len(body) and not np.isfinite(cols["t"]).all():
        bad = int(np.flatnonzero(~np.isfinite(cols["t"]))[0]) + 2
        raise FlightLogError(f"{p}:{bad}: empty or non-finite t")
    m = _VEHICLE_FILE.search(p.name)
    file_id = int(m.group(1)) if m else None
    vid: int | None = None
    if "vehicle" in cols and np.isfinite(cols["vehicle"]).any():
        ids = np.unique(cols["vehicle"][np.isfinite(cols["vehicle"])])
        if len(ids) != 1:
            raise FlightLogError(f"{p}: rows of several vehicles {ids.astype(int).tolist()}")
        vid = int(ids[0])
        if file_id is not None and file_id != vid:
            raise FlightLogError(f"{p}: file name says vehicle {file_id}, rows say {vid}")
    vid = vid if vid is not None else file_id
    if vid is None:
        raise FlightLogError(f"{p}: no vehicle id (empty 'vehicle' column, name not vehicle-N.csv)")
    n = len(body)
    for c in STANDARD_COLUMNS:
        if c not in cols:
            if c in BOOL_COLUMNS:
                cols[c] = np.zeros(n, dtype=bool)
                blank[c] = np.ones(n, dtype=bool)
            elif c in STRING_COLUMNS:
                cols[c] = np.array([""] * n, dtype=object)
            else:
                cols[c] = np.full(n, np.nan)
    cols["vehicle"] = np.full(n, float(vid))
    order = np.argsort(cols["t"], kind="stable")
    if not np.all(order == np.arange(n)):
        warns.append(f"{p}: rows not in time order; sorted")
        cols = {c: a[order] for c, a in cols.items()}
        blank = {c: a[order] for c, a in blank.items()}
    return VehicleLog(vehicle=vid, columns=cols, present=frozenset(header), path=p, blank=blank)


def read_events(path: str | os.PathLike[str], warnings: list[str] | None = None) -> list[Event]:
    """Parse an events CSV (t, vehicle, kind, detail); header lines anywhere are skipped."""
    p = Path(path)
    warns = warnings if warnings is not None else []
    text = _read_text(p)
    out: list[Event] = []
    for ln, r in enumerate(_split_complete(text, p, warns), start=1):
        if not r or tuple(c.strip() for c in r) == EVENT_COLUMNS:
            continue
        if len(r) < 3:
            raise FlightLogError(f"{p}:{ln}: an event needs t, vehicle, kind[, detail]")
        t = _parse_float(r[0], f"{p}:{ln}:t")
        if not np.isfinite(t):
            raise FlightLogError(f"{p}:{ln}: event without a finite time")
        v = r[1].strip()
        veh: int | str | None
        if v == "":
            veh = None
        else:
            try:
                veh = int(float(v))
            except ValueError:
                veh = v
        out.append(Event(t=t, vehicle=veh, kind=r[2].strip(), detail=",".join(r[3:])))
    return out


def _is_events_file(path: Path) -> bool:
    if path.name.startswith("events"):
        return True
    try:
        with open(path, encoding="utf-8") as f:
            first = f.readline()
    except OSError:
        return False
    return tuple(c.strip() for c in next(csv.reader([first]), [])) == EVENT_COLUMNS


def read_flight(
    source: str | os.PathLike[str] | Iterable[str | os.PathLike[str]], strict: bool = True
) -> Flight:
    """Read a run directory (vehicle-*.csv, events*.csv), one CSV, or a list of CSV files.

    Logs of the same vehicle from several files (an agent restarted) are joined in time order.
    """
    warns: list[str] = []
    src_dir: Path | None = None
    if isinstance(source, (str, os.PathLike)):
        sp = Path(source)
        if sp.is_dir():
            src_dir = sp
            files = sorted(sp.glob("vehicle-*.csv")) + sorted(sp.glob("events*.csv"))
            if not any(_VEHICLE_FILE.search(f.name) for f in files):
                files = sorted(sp.glob("*.csv"))
        elif sp.exists():
            files = [sp]
        else:
            raise FlightLogError(f"{sp}: no such file or directory")
    else:
        files = [Path(s) for s in source]
        for f in files:
            if not f.is_file():
                raise FlightLogError(f"{f}: no such file")
    events: list[Event] = []
    per_vehicle: dict[int, list[VehicleLog]] = {}
    for f in files:
        if _is_events_file(f):
            events.extend(read_events(f, warns))
        else:
            log = read_vehicle_csv(f, warns, strict=strict)
            per_vehicle.setdefault(log.vehicle, []).append(log)
    if not per_vehicle:
        raise FlightLogError(f"{source}: no vehicle logs found")
    vehicles: dict[int, VehicleLog] = {}
    for vid, logs in per_vehicle.items():
        if len(logs) == 1:
            vehicles[vid] = logs[0]
            continue
        names = set.intersection(*(set(lg.columns) for lg in logs))
        cols = {c: np.concatenate([lg.columns[c] for lg in logs]) for c in names}
        blanks = {c: np.concatenate([lg.blank[c] for lg in logs]) for c in BOOL_COLUMNS}
        order = np.argsort(cols["t"], kind="stable")
        vehicles[vid] = VehicleLog(
            vehicle=vid,
            columns={c: a[order] for c, a in cols.items()},
            present=frozenset.intersection(*(lg.present for lg in logs)),
            path=logs[0].path,
            blank={c: a[order] for c, a in blanks.items()},
        )
        warns.append(f"vehicle {vid}: joined {len(logs)} log files")
    events.sort(key=lambda e: e.t)
    if src_dir is None and len(files) >= 1:
        parents = {f.parent for f in files}
        src_dir = parents.pop() if len(parents) == 1 else None
    return Flight(vehicles=vehicles, events=events, source=src_dir, warnings=warns)
