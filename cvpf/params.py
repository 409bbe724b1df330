"""CVPF parameters: one frozen dataclass, the paper's Table 2 as defaults, validated on load.

Why one dataclass: the swarm config, the GCS's SET_PARAMS command and every agent must agree on
the same names and the same checks; `from_mapping` is the only door from YAML/wire into cvpf.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from cvpf.errors import CvpfError

#: Potential forms (see docs/cvpf.md):
#: "printed"      eq. 7 as printed (alpha*ln((d+delta)^2) + beta/(d+delta)): attractive at every
#:                d > 0, cannot avoid collisions. Kept as the documented erratum / negative control.
#: "s1"           swapped-role reading alpha*[ln(d^2+beta) + delta/(d^2+beta)], Table 2 values:
#:                equilibrium sqrt(delta-beta) = 12.24 m whatever the formation (fights it).
#: "s1_tied"      S1 with delta_ij = |o_i - o_j|^2 + beta per pair: equilibrium = formation edge.
#: "s1_repulsive" S1 with delta = d_rep^2 + beta, used only for d < d_rep (its force is zero at
#:                d_rep, so no jump): pure collision avoidance, never fights the formation.
POTENTIAL_FORMS: tuple[str, ...] = ("printed", "s1", "s1_tied", "s1_repulsive")


class CvpfParamError(CvpfError):
    """A CVPF parameter set is invalid; the message names the key and the rule broken."""


_ZOOM_TOL = 1e-9


@dataclass(frozen=True)
class CvpfParams:
    """Gains and limits of the CVPF law. Defaults: paper Table 2 plus the working potential."""

    alpha: float = 10.0  # potential weight (eq. 7)
    beta: float = 0.1  # eq. 7 constant (S1: regulariser)
    delta: float = 150.0  # eq. 7 constant (S1: repulsion weight)
    v_limit: float = 3.0  # m/s, speed limit of the commanded velocity (eq. 11)
    a_max: float = 5.0  # m/s^2, command rate limit and potential clip
    zoom: float = 0.6  # s, eq. 11 time constant; must be >= v_limit / a_max
    k_formation: float = 0.1  # K_ij, formation (position) gain, eq. 9
    k_velocity: float = 1.2  # Kp, velocity gain, eq. 8
    comm_range: float = 50.0  # m, R of eq. 1: neighbours strictly closer than R
    potential: str = "s1_repulsive"
    d_rep: float = 6.0  # m, repulsion radius of "s1_repulsive" (<= 0.8 x smallest edge)
    r_coll: float = 3.0  # m, collision distance used by scoring and tests
    t_look: float = 1.0  # s, S1 forms see the pair at min(d, d in t_look s): brake in time
    normalise: bool = True  # divide consensus sums by |N_i| (False: the paper's summed form)
    delay_aware: bool = True  # extrapolate neighbours to now (False: use messages as they are)
    max_age: float = 1.5  # s, neighbour states older than this are dropped

    def __post_init__(self) -> None:
        _validate(self)

    @classmethod
    def paper(cls) -> CvpfParams:
        """Table 2 exactly, printed potential, summed and delay-unaware: the paper's behaviour."""
        return cls(potential="printed", normalise=False, delay_aware=False, t_look=0.0)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any]) -> CvpfParams:
        """Build from a YAML/wire mapping; unknown keys and bad values raise CvpfParamError."""
        if not isinstance(mapping, Mapping):
            raise CvpfParamError(f"cvpf parameters must be a mapping, got {type(mapping).__name__}")
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(str(k) for k in mapping if k not in known)
        if unknown:
            raise CvpfParamError(
                f"unknown cvpf parameter(s): {', '.join(unknown)} (known: {', '.join(known)})"
            )
        values: dict[str, Any] = {}
        for key, raw in mapping.items():
            values[key] = _coerce(key, known[key].type, raw)
        return cls(**values)

    def to_mapping(self) -> dict[str, Any]:
        """Plain dict that `from_mapping` reads back to an equal object."""
        return dataclasses.asdict(self)

    def with_overrides(self, **kw: Any) -> CvpfParams:
        """A copy with some fields changed (e.g. per-vehicle v_limit, a_max), re-validated."""
        merged = self.to_mapping()
        unknown = sorted(k for k in kw if k not in merged)
        if unknown:
            raise CvpfParamError(f"unknown cvpf parameter(s): {', '.join(unknown)}")
        for key, raw in kw.items():
            merged[key] = _coerce(key, _FIELD_TYPES[key], raw)
        return CvpfParams(**merged)


_FIELD_TYPES: dict[str, Any] = {f.name: f.type for f in fields(CvpfParams)}


def _coerce(key: str, ftype: Any, raw: Any) -> Any:
    tname = ftype if isinstance(ftype, str) else getattr(ftype, "__name__", str(ftype))
    if tname == "bool":
        if not isinstance(raw, bool):
            raise CvpfParamError(f"cvpf.{key} must be true or false, got {raw!r}")
        return raw
    if tname == "float":
        if isinstance(raw, bool) or not isinstance(raw, (int, float)):
            raise CvpfParamError(f"cvpf.{key} must be a number, got {raw!r}")
        return float(raw)
    if tname == "str":
        if not isinstance(raw, str):
            raise CvpfParamError(f"cvpf.{key} must be a string, got {raw!r}")
        return raw
    raise CvpfParamError(f"cvpf.{key}: unsupported type {tname}")  # pragma: no cover


def _validate(p: CvpfParams) -> None:
    for f in fields(p):
        val = getattr(p, f.name)
        tname = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", "")
        if tname == "float":
            if isinstance(val, bool) or not isinstance(val, (int, float)):
                raise CvpfParamError(f"cvpf.{f.name} must be a number, got {val!r}")
            if math.isnan(val) or (math.isinf(val) and f.name != "max_age"):
                raise CvpfParamError(f"cvpf.{f.name} must be finite, got {val!r}")
            if val < 0:
                raise CvpfParamError(f"cvpf.{f.name} must not be negative, got {val!r}")
        elif tname == "bool" and not isinstance(val, bool):
            raise CvpfParamError(f"cvpf.{f.name} must be true or false, got {val!r}")
    for name in ("v_limit", "a_max", "zoom", "comm_range", "max_age"):
        if getattr(p, name) <= 0:
            raise CvpfParamError(f"cvpf.{name} must be positive, got {getattr(p, name)!r}")
    if p.potential not in POTENTIAL_FORMS:
        raise CvpfParamError(
            f"cvpf.potential must be one of {', '.join(POTENTIAL_FORMS)}, got {p.potential!r}"
        )
    if p.potential == "s1_repulsive":
        if p.d_rep <= 0:
            raise CvpfParamError("cvpf.d_rep must be positive for potential s1_repulsive")
        if p.d_rep >= 0.9 * p.comm_range:
            raise CvpfParamError(
                f"cvpf.d_rep ({p.d_rep}) must be below 0.9 x comm_range ({p.comm_range})"
            )
    # Eq. 11 slows down linearly over |s| <= v_limit*zoom: the deceleration it asks for at the
    # switch is v_limit/zoom, which the vehicle can only deliver if it is <= a_max.
    if p.zoom < p.v_limit / p.a_max * (1 - _ZOOM_TOL):
        raise CvpfParamError(
            f"cvpf.zoom ({p.zoom}) is inconsistent with v_limit/a_max "
            f"({p.v_limit}/{p.a_max} = {p.v_limit / p.a_max:.3g} s): eq. 11 would ask for "
            f"{p.v_limit / p.zoom:.3g} m/s^2 > a_max; raise zoom or a_max, or lower v_limit"
        )
