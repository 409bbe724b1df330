"""The report's Python API: score a run, or score it and write report.md, metrics.json, PNGs."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from duss.errors import ConfigError
from flightlog import FlightLogError, read_flight

from .conditions import complete_conditions, load_conditions
from .metrics import Analysis, RunMetrics, compute
from .plots import write_plots
from .render import render_markdown, write_metrics_json
from .ulog import ulog_to_logs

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
        return compute(flight, conditions, hz=hz)
    except FlightLogError as e:
        raise ConfigError(str(e)) from None


def score_run(run_dir: Source, hz: float = 10.0) -> RunMetrics:
    """The metrics of a run, from its logs alone (nothing is written except for ULog input)."""
    return analyse(run_dir, hz=hz).metrics


def write_report(run_dir: Source, out_dir: str | os.PathLike[str] | None = None,
                 hz: float = 10.0) -> RunMetrics:
    """Score a run and write metrics.json, report.md and the PNG figures into out_dir
    (default: the run directory)."""
    out = Path(out_dir) if out_dir is not None else default_out_dir(run_dir)
    an = analyse(run_dir, hz=hz, work_dir=out)
    out.mkdir(parents=True, exist_ok=True)
    source = ", ".join(str(p) for p in _paths(run_dir))
    plots = write_plots(an, out)
    write_metrics_json(an.metrics, out / "metrics.json", source)
    (out / "report.md").write_text(render_markdown(an, plots, source), encoding="utf-8")
    return an.metrics
