"""Flight reports: the metrics of docs/metrics.md, figures, report.md and metrics.json.

Reads logs through flightlog only, so a DUSS run, a set of external CSVs and PX4 ULog files are
all scored the same way.
"""

from report.api import analyse, default_out_dir, score_run, write_report
from report.conditions import CONDITION_KEYS, complete_conditions, load_conditions
from report.geometry import dominant_frequency, formation_error, velocity_consensus_error
from report.metrics import (
    R_COLL_M,
    Analysis,
    CollisionEvent,
    GotoResult,
    PhaseMetrics,
    RunMetrics,
    Series,
    compute,
)
from report.plots import PLOT_FILES, write_plots
from report.ulog import load_ulog, ulog_to_logs

__all__ = [
    "CONDITION_KEYS",
    "PLOT_FILES",
    "R_COLL_M",
    "Analysis",
    "CollisionEvent",
    "GotoResult",
    "PhaseMetrics",
    "RunMetrics",
    "Series",
    "analyse",
    "complete_conditions",
    "compute",
    "default_out_dir",
    "dominant_frequency",
    "formation_error",
    "load_conditions",
    "load_ulog",
    "score_run",
    "ulog_to_logs",
    "velocity_consensus_error",
    "write_plots",
    "write_report",
]
