"""The mission file: a named list of steps with per-step timeouts, validated at load.

```yaml
name: paper
on_failure: land          # land | land_all | hold | none: what the runner sends if a step fails
on_vehicle_lost: continue # continue | hold | land_all | abort: when a vehicle goes silent
steps:
  - takeoff: {altitude: 10, timeout_s: 60}
  - hover: {seconds: 5}
  - set_formation: {shape: line, spacing: 8, heading_deg: 0}
  - wait_formed: {tolerance: 0.5, hold_s: 5, timeout_s: 60}
  - goto: {x: 30, y: 20, speed: 2.0, tolerance: 1.0, timeout_s: 90}
  - land: {timeout_s: 90}
```
Each step is a one-key mapping (or the bare name for a step without options: `- land`).
Unknown keys are errors naming the step (`steps[3].set_formation: unknown key 'shap'`).
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Union

from cvpf import FORMATIONS
from duss.errors import ConfigError
from swarmconfig import read_yaml

ON_FAILURE = ("land", "land_all", "hold", "none")
#: What the runner does when a vehicle stops reporting (silent for gcs.model.LOST_AFTER_S):
#: continue the mission with the others (the default: a distributed swarm flies on without a
#: member), HOLD every other vehicle and end the mission, LAND_ALL and end it, or abort (end the
#: mission as a failed step and send `on_failure`).
ON_VEHICLE_LOST = ("continue", "hold", "land_all", "abort")
DEFAULT_ON_VEHICLE_LOST = "continue"
SHAPES = tuple(f for f in FORMATIONS if f != "custom")  # custom needs offsets a file lacks


@dataclass(frozen=True)
class TakeoffStep:
    """TAKEOFF every vehicle; succeeds when all of them report `hovering`."""

    altitude: float | None = None  # None: the swarm config's `altitude`
    timeout_s: float = 60.0


@dataclass(frozen=True)
class HoverStep:
    """Wait `seconds` while the swarm keeps doing what it does (health is still checked)."""

    seconds: float = 5.0

    @property
    def timeout_s(self) -> float:
        return self.seconds


@dataclass(frozen=True)
class SetFormationStep:
    """SET_FORMATION; succeeds when every vehicle has accepted it (use wait_formed to settle)."""

    shape: str = "line"
    spacing: float | None = None  # None: the current spacing (or the config's)
    heading_deg: float | None = None  # None: the current heading (or the config's)
    timeout_s: float = 10.0


@dataclass(frozen=True)
class WaitFormedStep:
    """Succeeds once every vehicle is in formation and e_F <= tolerance for hold_s seconds."""

    tolerance: float = 0.5
    hold_s: float = 5.0
    timeout_s: float = 60.0


@dataclass(frozen=True)
class GotoStep:
    """GOTO (x, y) at `speed`; succeeds when the swarm centroid is within `tolerance` of it."""

    x: float = 0.0
    y: float = 0.0
    speed: float | None = None  # None: the CVPF v_limit
    tolerance: float = 1.0
    timeout_s: float = 120.0


@dataclass(frozen=True)
class LandStep:
    """LAND every vehicle; succeeds when every vehicle reports landed and disarmed."""

    timeout_s: float = 90.0


Step = Union[TakeoffStep, HoverStep, SetFormationStep, WaitFormedStep, GotoStep, LandStep]  # noqa: UP007

STEP_TYPES: dict[str, type[Any]] = {
    "takeoff": TakeoffStep,
    "hover": HoverStep,
    "set_formation": SetFormationStep,
    "wait_formed": WaitFormedStep,
    "goto": GotoStep,
    "land": LandStep,
}
_REQUIRED: dict[str, tuple[str, ...]] = {"goto": ("x", "y"), "set_formation": ("shape",)}
_POSITIVE = {"altitude", "timeout_s", "seconds", "spacing", "tolerance", "speed"}
_NON_NEGATIVE = {"hold_s"}


def step_name(step: Step) -> str:
    for name, cls in STEP_TYPES.items():
        if isinstance(step, cls):
            return name
    raise TypeError(f"not a mission step: {step!r}")


def describe(step: Step) -> str:
    """A short human line for progress output: `goto x=30 y=20 speed=2`."""
    parts = [step_name(step)]
    for f in dataclasses.fields(step):  # type: ignore[arg-type]
        v = getattr(step, f.name)
        if v is None or f.name == "timeout_s":
            continue
        parts.append(f"{f.name}={v:g}" if isinstance(v, float) else f"{f.name}={v}")
    return " ".join(parts)


@dataclass(frozen=True)
class MissionSpec:
    name: str
    steps: tuple[Step, ...]
    description: str = ""
    on_failure: str = "land"
    source: Path | None = None
    on_vehicle_lost: str = DEFAULT_ON_VEHICLE_LOST

    @property
    def total_timeout_s(self) -> float:
        return sum(s.timeout_s for s in self.steps)


def _number(value: Any, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{path}: expected a number, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{path}: must be finite, got {value!r}")
    return float(value)


def _parse_step(raw: Any, path: str) -> Step:
    body: Any
    if isinstance(raw, str):
        name, body = raw, {}
    elif isinstance(raw, Mapping) and len(raw) == 1:
        name, body = next(iter(raw.items()))
        if body is None:
            body = {}
    else:
        raise ConfigError(
            f"{path}: a step is one of {', '.join(STEP_TYPES)} "
            "written as `- name: {{options}}` or `- name`"
        )
    if name not in STEP_TYPES:
        raise ConfigError(f"{path}: unknown step {name!r} (known: {', '.join(STEP_TYPES)})")
    path = f"{path}.{name}"
    cls = STEP_TYPES[name]
    if name == "hover" and not isinstance(body, Mapping):
        body = {"seconds": body}  # `- hover: 5`
    if not isinstance(body, Mapping):
        raise ConfigError(f"{path}: expected a mapping of options, got {body!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    unknown = sorted(set(body) - set(fields))
    if unknown:
        raise ConfigError(
            f"{path}: unknown key(s) {', '.join(map(str, unknown))} (known: {', '.join(fields)})"
        )
    missing = [k for k in _REQUIRED.get(name, ()) if k not in body]
    if missing:
        raise ConfigError(f"{path}: missing {', '.join(missing)}")
    kwargs: dict[str, Any] = {}
    for key, value in body.items():
        kpath = f"{path}.{key}"
        if hints[key] is str:
            if not isinstance(value, str):
                raise ConfigError(f"{kpath}: expected a string, got {value!r}")
            kwargs[key] = value
            continue
        if value is None and "None" in str(hints[key]):
            kwargs[key] = None
            continue
        v = _number(value, kpath)
        if key in _POSITIVE and v <= 0:
            raise ConfigError(f"{kpath}: must be > 0, got {v:g}")
        if key in _NON_NEGATIVE and v < 0:
            raise ConfigError(f"{kpath}: must be >= 0, got {v:g}")
        kwargs[key] = v
    step: Step = cls(**kwargs)
    if isinstance(step, SetFormationStep) and step.shape not in SHAPES:
        known = ", ".join(SHAPES)
        raise ConfigError(f"{path}.shape: unknown formation {step.shape!r} (known: {known})")
    if isinstance(step, WaitFormedStep) and step.hold_s >= step.timeout_s:
        raise ConfigError(
            f"{path}: hold_s ({step.hold_s:g}) must be shorter than timeout_s ({step.timeout_s:g})"
        )
    return step


def parse_mission(raw: Any, source: Path | None = None) -> MissionSpec:
    """Validate a parsed YAML document into a MissionSpec (ConfigError names the bad key)."""
    if not isinstance(raw, Mapping):
        raise ConfigError("mission: expected a mapping with name and steps")
    known = ("name", "description", "on_failure", "on_vehicle_lost", "steps")
    unknown = sorted(set(raw) - set(known))
    if unknown:
        raise ConfigError(
            f"mission: unknown key(s) {', '.join(map(str, unknown))} (known: {', '.join(known)})"
        )
    name = raw.get("name", source.stem if source else "")
    if not isinstance(name, str) or not name:
        raise ConfigError("name: expected a non-empty string")
    description = raw.get("description", "") or ""
    if not isinstance(description, str):
        raise ConfigError("description: expected a string")
    on_failure = raw.get("on_failure", "land")
    if on_failure not in ON_FAILURE:
        raise ConfigError(f"on_failure: must be one of {', '.join(ON_FAILURE)}, got {on_failure!r}")
    on_lost = raw.get("on_vehicle_lost", DEFAULT_ON_VEHICLE_LOST)
    if on_lost not in ON_VEHICLE_LOST:
        raise ConfigError(
            f"on_vehicle_lost: must be one of {', '.join(ON_VEHICLE_LOST)}, got {on_lost!r}"
        )
    steps_raw = raw.get("steps")
    if not isinstance(steps_raw, list) or not steps_raw:
        raise ConfigError("steps: expected a non-empty list of steps")
    steps = tuple(_parse_step(s, f"steps[{i}]") for i, s in enumerate(steps_raw))
    return MissionSpec(
        name=name,
        steps=steps,
        description=description.strip(),
        on_failure=on_failure,
        source=source,
        on_vehicle_lost=on_lost,
    )


def load_mission(path: str | Path) -> MissionSpec:
    path = Path(path)
    raw = read_yaml(path, "mission file")
    try:
        return parse_mission(raw, source=path.resolve())
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
