"""Telling a PX4 SITL fault from a DUSS failure, for the one rerun tests/conftest.py allows.

PX4 v1.16 SITL (SIH) now and then stops publishing its baro, magnetometer, GPS and
battery in flight on a loaded machine: seen once in about twenty suites, all four within 0.1 s
of arming, the estimator running on. PX4 then reports "Preflight Fail: No valid data from Baro 0"
(STATUSTEXT, and on its console) and lands on its own. SIH simulates those sensors inside the
PX4 process, so nothing outside it can stop them: such a flight says nothing about DUSS.
"""

from __future__ import annotations

import re
from pathlib import Path

_STALL = re.compile(r"Preflight Fail: No valid data from (\w+ \d+)")


def px4_sensor_stall(root: Path) -> str:
    """What PX4 said of its own sensors under `root` (its console logs, the agents' events), or
    "" when it said nothing of the kind."""
    said: set[str] = set()
    for log in (*root.rglob("px4/vehicle-*/out.log"), *root.rglob("events.csv")):
        said.update(_STALL.findall(log.read_text(errors="replace")))
    if not said:
        return ""
    return f"PX4 stopped publishing its SIH sensors: no valid data from {', '.join(sorted(said))}"
