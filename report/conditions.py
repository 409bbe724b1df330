"""The conditions block every scored run states (docs/metrics.md): read, completed, shown.

The demo writes conditions.json (or .yaml) into the run directory; a bare set of logs has none,
so whatever the logs themselves tell (vehicle count, spacing) is filled in and the rest is said
to be unknown rather than left out.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from duss.errors import ConfigError
from flightlog import Flight

CONDITION_KEYS: tuple[str, ...] = (
    "vehicle_count",
    "formation_spacing_m",
    "simulator",
    "wind",
    "position_noise",
    "link_delay",
    "link_loss",
    "cvpf_params",
    "potential_form",
)
UNKNOWN = "unknown"
#: Other names a writer may use for a condition (the first that is present counts).
ALIASES: dict[str, tuple[str, ...]] = {
    "vehicle_count": ("vehicles", "count", "n_vehicles"),
    "formation_spacing_m": ("formation_spacing", "spacing", "spacing_m"),
    "position_noise": ("position_noise_m", "gps_noise", "gps_noise_m"),
    "cvpf_params": ("cvpf", "cvpf_parameters", "params"),
    "link_delay": ("delay",),
    "link_loss": ("loss",),
}
CONDITION_FILES = ("conditions.json", "conditions.yaml", "conditions.yml")


def load_conditions(run_dir: Path | None) -> tuple[dict[str, Any], Path | None]:
    """The run's conditions mapping and the file it came from ({} and None when absent)."""
    if run_dir is None:
        return {}, None
    for name in CONDITION_FILES:
        p = run_dir / name
        if not p.is_file():
            continue
        try:
            text = p.read_text(encoding="utf-8")
            data = json.loads(text) if p.suffix == ".json" else yaml.safe_load(text)
        except (OSError, ValueError, yaml.YAMLError) as e:
            raise ConfigError(f"{p}: cannot read conditions: {e}") from None
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise ConfigError(f"{p}: conditions must be a mapping, got {type(data).__name__}")
        if isinstance(data.get("conditions"), dict):
            data = data["conditions"]
        return dict(data), p
    return {}, None


def complete_conditions(given: dict[str, Any], flight: Flight) -> dict[str, Any]:
    """Every CONDITION_KEYS entry present: given values first, then what the logs show."""
    out: dict[str, Any] = dict(given)

    def stated(key: str) -> bool:
        return key in out or any(a in out for a in ALIASES.get(key, ()))

    if not stated("vehicle_count"):
        out["vehicle_count"] = f"{len(flight.ids)} (from logs)"
    if not stated("formation_spacing_m"):
        sp = np.concatenate([v["spacing"] for v in flight.vehicles.values()])
        sp = np.unique(np.round(sp[np.isfinite(sp)], 2))
        if len(sp):
            out["formation_spacing_m"] = f"{', '.join(f'{s:g}' for s in sp)} (from logs)"
    for k in CONDITION_KEYS:
        if not stated(k):
            out[k] = UNKNOWN
    return out
