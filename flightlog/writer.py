"""Crash-safe CSV writers: one file per vehicle per flight, plus the run's events.csv.

Rows are buffered as whole lines and written out at least every `flush_interval` seconds, so a
process killed with -9 loses at most that much of its log and never leaves a half-written row
behind from our side.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from flightlog.schema import EVENT_COLUMNS, STANDARD_COLUMNS, FlightLogError


def format_value(value: Any) -> str:
    """One cell: bools as 1/0, floats compact to 1e-6, None/NaN empty, sequences joined by ';'."""
    t = type(value)  # the types of a control tick's row first, without isinstance chains
    if t is float:
        if value != value:
            return ""
        if value - value == 0.0:  # finite
            s = f"{value:.6f}".rstrip("0").rstrip(".")
            return "0" if s in ("-0", "") else s
    elif t is str:
        return value  # type: ignore[no-any-return]
    elif t is bool:
        return "1" if value else "0"
    elif t is int:
        return str(value)
    elif t is tuple and all(type(v) is int for v in value):  # neighbour / member ids
        return ";".join(map(str, value))
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return "1" if value else "0"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        f = float(value)
        if math.isnan(f):
            return ""
        if math.isinf(f):
            return "inf" if f > 0 else "-inf"
        s = f"{f:.6f}".rstrip("0").rstrip(".")
        return "0" if s in ("-0", "") else s
    if isinstance(value, str):
        return value
    if isinstance(value, (list, tuple, set, frozenset, np.ndarray)):
        items = sorted(value) if isinstance(value, (set, frozenset)) else list(value)
        return ";".join(format_value(v) for v in items)
    raise FlightLogError(f"cannot log a value of type {type(value).__name__}: {value!r}")


_NUMBERS = frozenset({float, int, bool})
#: Types whose equal values always format to the same cell (the per-column memo of `write`).
_MEMO_TYPES = frozenset({float, int, bool, str, tuple})
_CSV_SPECIAL = re.compile(r'[,"\r\n]')


def _csv_cell(text: str) -> str:
    """`text` as the csv module writes it in a row (quoted when it holds , " or a newline)."""
    if _CSV_SPECIAL.search(text) is None:
        return text
    return '"' + text.replace('"', '""') + '"'


def vehicle_log_path(run_dir: str | os.PathLike[str], vehicle: int) -> Path:
    """Where vehicle `vehicle`'s log lives in a run directory (`vehicle-<id>.csv`)."""
    return Path(run_dir) / f"vehicle-{int(vehicle)}.csv"


def new_run_dir(base: str | os.PathLike[str] = "runs", now: float | None = None) -> Path:
    """Create and return `base/YYYYmmdd-HHMMSS` (with -2, -3... appended if it exists)."""
    root = Path(base)
    root.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(time.time() if now is None else now))
    for n in range(1, 10_000):
        candidate = root / (stamp if n == 1 else f"{stamp}-{n}")
        try:
            candidate.mkdir()
        except FileExistsError:
            continue
        return candidate
    raise FlightLogError(f"no free run directory name for {stamp} under {root}")


class FlightLogWriter:
    """Writes one vehicle's flight log: header row, one row per control tick.

    Columns: STANDARD_COLUMNS then `extra_columns`. A row may omit columns (written empty) but may
    not name a column that was not declared: that raises FlightLogError, so a typo is found at once
    instead of silently losing data. `vehicle`, when given, fills rows that omit it.

    Durability: every row is handed to the OS at the first `write` at least `flush_interval`
    seconds after the previous flush, so the rows a crash can lose span less than that interval
    of clock time. A writer that stops writing keeps its last rows buffered until `flush`/`close`.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        extra_columns: Iterable[str] = (),
        *,
        vehicle: int | None = None,
        flush_interval: float = 0.5,
        fsync: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        extras = tuple(extra_columns)
        dup = [c for c in extras if c in STANDARD_COLUMNS or extras.count(c) > 1]
        if dup:
            raise FlightLogError(f"extra columns repeat standard or each other: {sorted(set(dup))}")
        bad = [c for c in extras if not c or any(ch in c for ch in ',"\r\n')]
        if bad:
            raise FlightLogError(f"bad extra column names: {bad!r}")
        if not flush_interval > 0 or flush_interval > 1.0:
            raise FlightLogError(f"flush_interval must be in (0, 1] s, got {flush_interval}")
        self.path = Path(path)
        self.columns: tuple[str, ...] = STANDARD_COLUMNS + extras
        self._index = {c: i for i, c in enumerate(self.columns)}
        self._vehicle = vehicle
        self._flush_interval = flush_interval
        self._fsync = fsync
        self._clock = clock
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._file: TextIO | None = open(  # noqa: SIM115 - lives as long as the writer
                self.path, "x", newline="", encoding="utf-8"
            )
        except FileExistsError:
            raise FlightLogError(f"{self.path}: log file exists; one file per flight") from None
        self._buf = io.StringIO()
        csv.writer(self._buf, lineterminator="\n").writerow(self.columns)  # rows: write()
        n = len(self.columns)
        self._blank = [""] * n
        self._last_v: list[Any] = [None] * n  # per column: the last value memoised,
        self._last_t: list[type | None] = [None] * n  # its type (None: nothing yet)
        self._last_c: list[str] = [""] * n  # and its cell text
        self._vehicle_cell = "" if vehicle is None else str(int(vehicle))
        self.rows_written = 0
        self._last_flush = self._clock()
        self.flush()

    def write(self, row: Mapping[str, Any]) -> None:
        """Append one row; flushes to the OS if the last flush is `flush_interval` old."""
        if self._file is None:
            raise FlightLogError(f"{self.path}: write after close")
        index = self._index
        if not row.keys() <= index.keys():
            unknown = [k for k in row if k not in index]
            raise FlightLogError(
                f"{self.path}: unknown columns {sorted(unknown)}; declare them in extra_columns"
            )
        if row.get("t") is None:
            raise FlightLogError(f"{self.path}: row without 't'")
        # A control tick writes 20 rows a second of ~30 cells, and about half of them repeat
        # the row before (slot, spacing, target, mode, members...). So each column keeps its
        # last value and text, a repeated value costs one comparison, and the others are
        # format_value's text (its float branch inline). Equal values of these types format
        # alike (1, 1.0 and True are all "1"), and a NaN never equals the one before.
        cells = self._blank.copy()
        last_v = self._last_v
        last_t = self._last_t
        last_c = self._last_c
        for k, v in row.items():
            i = index[k]
            t = type(v)
            if t is last_t[i]:
                try:
                    if v == last_v[i]:
                        cells[i] = last_c[i]
                        continue
                except ValueError:  # an array inside a tuple: no truth value
                    pass
            if t is float:
                if v - v == 0.0:  # finite
                    c = f"{v:.6f}".rstrip("0").rstrip(".")
                    if c == "-0":
                        c = "0"
                elif v != v:  # NaN: the cell stays empty
                    continue
                else:
                    c = format_value(v)
            else:
                c = format_value(v)
                if t not in _NUMBERS:
                    c = _csv_cell(c)
                if t not in _MEMO_TYPES or (t is tuple and not all(type(x) is int for x in v)):
                    cells[i] = c  # only id tuples are kept: another tuple may hold a list
                    continue
            cells[i] = c
            last_v[i] = v
            last_t[i] = t
            last_c[i] = c
        if "vehicle" not in row and self._vehicle is not None:
            cells[1] = self._vehicle_cell
        self._buf.write(",".join(cells) + "\n")
        self.rows_written += 1
        if self._clock() - self._last_flush >= self._flush_interval:
            self.flush()

    def flush(self) -> None:
        """Write every buffered row to the OS (and to disk if fsync was asked)."""
        if self._file is None:
            return
        data = self._buf.getvalue()
        if data:
            self._file.write(data)
            self._buf.seek(0)
            self._buf.truncate()
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())
        self._last_flush = self._clock()

    def close(self) -> None:
        """Flush and close; closing twice is harmless."""
        if self._file is None:
            return
        self.flush()
        self._file.close()
        self._file = None

    @property
    def closed(self) -> bool:
        return self._file is None

    def __enter__(self) -> FlightLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class EventLogWriter:
    """Appends to a run's events.csv (t, vehicle, kind, detail), one atomic write per event.

    Several processes (the GCS and every agent) may append to the same file: each line goes out in
    one O_APPEND write, so lines never interleave. Events are rare, so each is written at once.
    """

    def __init__(self, path: str | os.PathLike[str], *, fsync: bool = False) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fsync = fsync
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_EXCL, 0o644)
            created = True
        except FileExistsError:
            fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)
            created = False
        self._fd: int | None = fd
        if created:
            self._emit(EVENT_COLUMNS)

    def _emit(self, cells: Sequence[str]) -> None:
        if self._fd is None:
            raise FlightLogError(f"{self.path}: write after close")
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow(cells)
        os.write(self._fd, buf.getvalue().encode("utf-8"))
        if self._fsync:
            os.fsync(self._fd)

    def log(self, t: float, vehicle: int | str | None, kind: str, detail: str = "") -> None:
        """Record one event; `vehicle` None (or 'gcs') for swarm-wide events."""
        if not isinstance(kind, str) or not kind:
            raise FlightLogError(f"{self.path}: event kind must be a non-empty string")
        if t is None or not math.isfinite(float(t)):
            raise FlightLogError(f"{self.path}: event time must be finite, got {t!r}")
        self._emit([format_value(float(t)), format_value(vehicle), kind, str(detail)])

    def write(self, row: Mapping[str, Any]) -> None:
        """Dict form of `log` for symmetry with FlightLogWriter."""
        unknown = [k for k in row if k not in EVENT_COLUMNS]
        if unknown:
            raise FlightLogError(f"{self.path}: unknown event columns {sorted(unknown)}")
        self.log(row["t"], row.get("vehicle"), row["kind"], row.get("detail", ""))

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> EventLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
