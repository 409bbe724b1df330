"""CVPF formation library (pure numpy/scipy): arrays in, arrays out, no I/O, no asyncio.

See docs/cvpf.md for the derivation of the working potential, the erratum of the printed one and
the delay analysis. `cvpf.pointmass` holds a point-mass swarm for closed-loop checks.
"""

from cvpf.formations import FORMATIONS, FormationError, assign_slots, formation_offsets
from cvpf.law import (
    CvpfInputError,
    StepResult,
    formation_term,
    neighbour_pairs,
    pair_potential,
    potential_force,
    swarm_step,
    target_velocity,
    vehicle_step,
)
from cvpf.params import POTENTIAL_FORMS, CvpfParamError, CvpfParams

__all__ = [
    "FORMATIONS",
    "POTENTIAL_FORMS",
    "CvpfInputError",
    "CvpfParamError",
    "CvpfParams",
    "FormationError",
    "StepResult",
    "assign_slots",
    "formation_offsets",
    "formation_term",
    "neighbour_pairs",
    "pair_potential",
    "potential_force",
    "swarm_step",
    "target_velocity",
    "vehicle_step",
]
