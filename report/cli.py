"""`duss report RUN_DIR_OR_LOGS`: recompute metrics and figures from logs alone."""

from __future__ import annotations

import argparse
import sys

from duss.errors import DussError
from flightlog import FlightLogError
from report.api import default_out_dir, write_report


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(
        prog="duss report",
        description="Score a flight from its logs (metrics of docs/metrics.md) and write "
        "report.md, metrics.json and PNG plots. Accepts a run directory, vehicle CSV files, "
        "or PX4 ULog (.ulg) files, one per vehicle.",
    )
    ap.add_argument("logs", nargs="+", help="run directory, CSV logs, or .ulg files")
    ap.add_argument(
        "--out",
        help="output directory (default: the run directory; <first>-report/ for ULog files)",
    )
    ap.add_argument(
        "--rate", type=float, default=10.0, help="common resampling rate in Hz (default 10)"
    )
    args = ap.parse_args(argv)
    if not args.rate > 0:
        print("duss report: error: --rate must be > 0", file=sys.stderr)
        return 2
    src = args.logs[0] if len(args.logs) == 1 else args.logs
    try:
        out = args.out or str(default_out_dir(src))
        m = write_report(src, out, hz=args.rate)
    except (DussError, FlightLogError, OSError) as e:
        print(f"duss report: error: {e}", file=sys.stderr)
        return 1
    print(f"report written to {out}/report.md")
    print(m.summary())
    return 0
