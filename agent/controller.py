"""One control tick, pure: own state + neighbours + formation slot + target -> velocity (ENU).

Formation geometry comes from cvpf (offsets from the SET_FORMATION slots), the planar command
from `cvpf.vehicle_step`, and altitude from a separate P loop on z (formation control is planar,
paper eq. 2). Neighbours outside the current formation (no slot) only push away: they get the
repulsive potential, never the formation-keeping pull.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from types import MappingProxyType

import numpy as np

import cvpf
from agent.neighbours import NeighbourSet
from cvpf import CvpfParams
from duss.errors import DussError

#: Altitude hold: vz = clip(KZ * (z_target - z), +-VZ_MAX). Gentle: formation flight is planar.
KZ = 0.8
VZ_MAX = 1.0


class FormationPlanError(DussError, ValueError):
    """A SET_FORMATION cannot be turned into slots (the message is the reject reason)."""


@dataclass(frozen=True)
class FormationPlan:
    """A formation as the agent flies it: shape, slots by vehicle id, offsets by slot."""

    shape: str
    spacing: float
    heading_deg: float
    slots: Mapping[int, int]
    offsets: np.ndarray = field(repr=False, compare=False)  # (n, 2) ENU, centroid 0
    version: int = 0

    @classmethod
    def build(
        cls,
        shape: str,
        spacing: float,
        heading_deg: float,
        slots: Mapping[int, int],
        version: int = 0,
    ) -> FormationPlan:
        """Offsets = formation_offsets(shape, n, spacing, heading)[slot], n = len(slots)."""
        if not slots:
            raise FormationPlanError("formation has no slots")
        n = len(slots)
        bad = sorted(v for v, s in slots.items() if not 0 <= s < n)
        if bad:
            raise FormationPlanError(f"slot indices must be 0..{n - 1}; vehicles {bad} are not")
        if len(set(slots.values())) != n:
            raise FormationPlanError("two vehicles share a slot")
        try:
            offsets = cvpf.formation_offsets(shape, n, spacing, heading_deg)
        except cvpf.FormationError as exc:
            raise FormationPlanError(str(exc)) from None
        return cls(
            shape,
            float(spacing),
            float(heading_deg),
            MappingProxyType(dict(slots)),
            offsets,
            version,
        )

    @classmethod
    def by_id(
        cls,
        shape: str,
        spacing: float,
        heading_deg: float,
        vehicle_ids: tuple[int, ...],
        version: int = 0,
    ) -> FormationPlan:
        """Slots in ascending vehicle-id order: the default when a command names none."""
        return cls.build(
            shape, spacing, heading_deg, {v: i for i, v in enumerate(sorted(vehicle_ids))}, version
        )

    def offset_of(self, vid: int) -> np.ndarray | None:
        s = self.slots.get(vid)
        return None if s is None else self.offsets[s]


@dataclass(frozen=True)
class ControlOutput:
    cmd: tuple[float, float, float]  # ENU velocity setpoint
    slot: tuple[float, float]  # own slot position in the world (target + offset)
    offset: tuple[float, float]
    members: tuple[int, ...]  # neighbours used as formation members
    bystanders: tuple[int, ...]  # neighbours only avoided
    step: cvpf.StepResult


@lru_cache(maxsize=64)
def capped(params: CvpfParams, speed: float | None) -> CvpfParams:
    """`params` with v_limit capped by a GOTO speed (cached: validation is not free)."""
    if speed is None or speed >= params.v_limit:
        return params
    return params.with_overrides(v_limit=speed)


@lru_cache(maxsize=16)
def _repulsive(params: CvpfParams) -> CvpfParams:
    if params.potential == "s1_repulsive":
        return params
    return params.with_overrides(potential="s1_repulsive")


def altitude_rate(z: float, z_target: float) -> float:
    """The P loop on z (ENU up), clipped."""
    return max(-VZ_MAX, min(VZ_MAX, KZ * (z_target - z)))


def centroid(own_p: np.ndarray, nbrs: NeighbourSet) -> tuple[float, float]:
    """Centroid of own + neighbour positions: the target when none was ever given."""
    pts = np.vstack([own_p.reshape(1, 2), nbrs.p]) if len(nbrs.ids) else own_p.reshape(1, 2)
    c = pts.mean(axis=0)
    return float(c[0]), float(c[1])


def control_step(
    own_id: int,
    own_p: np.ndarray,
    own_v: np.ndarray,
    own_z: float,
    z_target: float,
    plan: FormationPlan,
    nbrs: NeighbourSet,
    target: tuple[float, float],
    prev_cmd: np.ndarray,
    dt: float,
    params: CvpfParams,
) -> ControlOutput:
    """CVPF for the planar command plus the altitude loop; `plan` must contain `own_id`."""
    own_off = plan.offset_of(own_id)
    if own_off is None:
        raise FormationPlanError(f"vehicle {own_id} has no slot in this formation")
    slots, ids = plan.slots, nbrs.ids
    member_slots = [slots[vid] for vid in ids if vid in slots]
    if len(member_slots) == len(ids):  # every neighbour flies the formation (the usual case)
        members, other_idx = ids, []
        nbr_p, nbr_v, nbr_age = nbrs.p, nbrs.v, nbrs.age
    else:
        member_idx = [i for i, vid in enumerate(ids) if vid in slots]
        other_idx = [i for i, vid in enumerate(ids) if vid not in slots]
        members = tuple(ids[i] for i in member_idx)
        m = np.asarray(member_idx, dtype=int)
        nbr_p, nbr_v, nbr_age = nbrs.p[m], nbrs.v[m], nbrs.age[m]
    nbr_off = plan.offsets[member_slots].reshape(-1, 2)
    tgt = np.array(target, dtype=float)
    step = cvpf.vehicle_step(
        own_p, own_v, own_off, nbr_p, nbr_v, nbr_off, nbr_age, tgt, prev_cmd, dt, params
    )
    cmd = step.cmd
    if other_idx:
        rep = _repulsive(params)
        o = np.asarray(other_idx, dtype=int)
        q = nbrs.p[o] + (nbrs.v[o] * nbrs.age[o, None] if params.delay_aware else 0.0)
        push = cvpf.potential_force(own_p, q, rep).reshape(-1, 2).sum(axis=0)
        norm = float(np.hypot(*push))
        if norm > params.a_max:
            push = push * (params.a_max / norm)
        cmd = cmd + params.zoom * push
        speed = float(np.hypot(*cmd))
        if speed > params.v_limit:
            cmd = cmd * (params.v_limit / speed)
    vz = altitude_rate(own_z, z_target)
    return ControlOutput(
        cmd=(float(cmd[0]), float(cmd[1]), vz),
        slot=(float(tgt[0] + own_off[0]), float(tgt[1] + own_off[1])),
        offset=(float(own_off[0]), float(own_off[1])),
        members=members,
        bystanders=tuple(ids[i] for i in other_idx),
        step=step,
    )
