"""The report's Python API: score a run, or score it and write report.md, metrics.json, PNGs."""

from __future__ import annotations

import dataclasses
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from duss.errors import ConfigError
from flightlog import FlightLogError, read_flight
from report.conditions import complete_conditions, load_conditions
from report.metrics import compute
from report.plots import write_plots
from report.render import render_markdown, write_metrics_json
from report.results import Analysis, RunMetrics
from report.ulog import find_run_ulogs, ulog_to_logs, ulog_with_agent_logs

Source = str | os.PathLike[str] | Sequence[str | os.PathLike[str]]


def _paths(source: Source) -> list[Path]:
    if isinstance(source, (str, os.PathLike)):
        return [Path(source)]
    return [Path(s) for s in source]


def default_out_dir(source: Source) -> Path:
    """Where a report goes without --out: the run directory itself, the CSVs' folder, or
    `<first>-report/` beside ULog files."""
    paths = _paths(source)
    if not paths:
        raise ConfigError("no logs given")
    if len(paths) == 1 and paths[0].is_dir():
        return paths[0]
    if all(p.suffix.lower() == ".ulg" for p in paths):
        return paths[0].with_name(paths[0].stem + "-report")
    return paths[0].parent


def analyse(source: Source, hz: float = 10.0, work_dir: Path | None = None) -> Analysis:
    """Read logs (run dir, CSV files, or PX4 .ulg files) and compute every metric.

    ULog files are first converted to vehicle CSVs in `work_dir` (default: default_out_dir).
    """
    paths = _paths(source)
    if not paths:
        raise ConfigError("no logs given")
    ulgs = [p for p in paths if p.suffix.lower() == ".ulg"]
    extra: dict[str, Any] = {}
    if ulgs:
        if len(ulgs) != len(paths):
            raise ConfigError("give either ULog files or CSV logs, not both")
        for p in ulgs:
            if not p.is_file():
                raise ConfigError(f"{p}: no such file")
        out = work_dir if work_dir is not None else default_out_dir(paths)
        run_dir, extra = ulog_to_logs(ulgs, out)
        flight = read_flight(sorted(run_dir.glob("vehicle-*.csv")))
        flight.source = run_dir
    else:
        try:
            flight = read_flight(paths[0] if len(paths) == 1 else paths)
        except FlightLogError as e:
            raise ConfigError(str(e)) from None
    given, _ = load_conditions(flight.source)
    conditions = complete_conditions({**extra, **given}, flight)
    try:
        an = compute(flight, conditions, hz=hz)
    except FlightLogError as e:
        raise ConfigError(str(e)) from None
    if not ulgs and len(paths) == 1 and paths[0].is_dir() and find_run_ulogs(paths[0]):
        px4, notes = _px4_views(paths[0], given, conditions, hz)
        an = dataclasses.replace(an, px4=px4, px4_notes=tuple(notes))
    return an


def _px4_views(
    run_dir: Path, given: dict[str, Any], conditions: dict[str, Any], hz: float
) -> tuple[dict[str, RunMetrics], list[str]]:
    """Score a --px4 run again from PX4's ULogs: alone, and with the agents' slots."""
    out: dict[str, RunMetrics] = {}
    notes: list[str] = []
    runs = find_run_ulogs(run_dir)
    with tempfile.TemporaryDirectory(prefix="duss-ulog-") as tmp:
        d, extra = ulog_to_logs([r.path for r in runs], Path(tmp) / "alone")
        alone = read_flight(sorted(d.glob("vehicle-*.csv")))
        out["ulog_only"] = compute(alone, {**conditions, **extra}, hz=hz).metrics
        epoch, origin = given.get("epoch_unix"), given.get("origin")
        if not isinstance(epoch, (int, float)) or not isinstance(origin, dict):
            notes.append(
                "the run states no epoch_unix and origin (conditions.json): PX4's "
                "ULogs cannot be placed on the agents' clock and frame"
            )
            return out, notes
        try:
            d, more = ulog_with_agent_logs(
                run_dir,
                Path(tmp) / "slots",
                float(epoch),
                (float(origin["lat"]), float(origin["lon"]), float(origin["alt"])),
            )
        except (ConfigError, KeyError, ValueError, TypeError) as e:
            notes.append(f"ULogs not scored with the agents' slots: {e}")
            return out, notes
        notes += more
        merged = read_flight(d)
        out["ulog_with_slots"] = compute(merged, conditions, hz=hz).metrics
    return out, notes


def score_run(run_dir: Source, hz: float = 10.0) -> RunMetrics:
    """The metrics of a run, from its logs alone (nothing is written except for ULog input)."""
    return analyse(run_dir, hz=hz).metrics


def write_report(
    run_dir: Source, out_dir: str | os.PathLike[str] | None = None, hz: float = 10.0
) -> RunMetrics:
    """Score a run and write metrics.json, report.md and the PNG figures into out_dir
    (default: the run directory)."""
    out = Path(out_dir) if out_dir is not None else default_out_dir(run_dir)
    an = analyse(run_dir, hz=hz, work_dir=out)
    out.mkdir(parents=True, exist_ok=True)
    source = ", ".join(str(p) for p in _paths(run_dir))
    plots = write_plots(an, out)
    write_metrics_json(an.metrics, out / "metrics.json", source, an.px4)
    (out / "report.md").write_text(render_markdown(an, plots, source), encoding="utf-8")
    return an.metrics
