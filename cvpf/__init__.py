"""CVPF formation library (pure numpy/scipy): arrays in, arrays out, no I/O, no asyncio.

See docs/cvpf.md for the derivation of the working potential, the erratum of the printed one and
the delay analysis. `cvpf.pointmass` holds a point-mass swarm for closed-loop checks.
"""

from cvpf.errors import CvpfError, CvpfInputError
from cvpf.formations import FORMATIONS, FormationError, assign_slots, formation_offsets
from cvpf.geometry import (
    SETTLE_FLOOR_M,
    SETTLE_FRACTION,
    SETTLE_HOLD_S,
    formation_diameter,
    formation_error,
    formation_residuals,
    min_separation,
    pair_distances,
    pairs_of,
    settled_from,
    settling_threshold,
)
from cvpf.law import StepResult, formation_term, swarm_step, target_velocity, vehicle_step
from cvpf.neighbours import neighbour_pairs
from cvpf.params import POTENTIAL_FORMS, R_COLL_M, CvpfParamError, CvpfParams
from cvpf.potential import pair_potential, potential_force

__all__ = [
    "FORMATIONS",
    "POTENTIAL_FORMS",
    "R_COLL_M",
    "SETTLE_FLOOR_M",
    "SETTLE_FRACTION",
    "SETTLE_HOLD_S",
    "CvpfError",
    "CvpfInputError",
    "CvpfParamError",
    "CvpfParams",
    "FormationError",
    "StepResult",
    "assign_slots",
    "formation_diameter",
    "formation_error",
    "formation_offsets",
    "formation_residuals",
    "formation_term",
    "min_separation",
    "neighbour_pairs",
    "pair_distances",
    "pair_potential",
    "pairs_of",
    "potential_force",
    "settled_from",
    "settling_threshold",
    "swarm_step",
    "target_velocity",
    "vehicle_step",
]
