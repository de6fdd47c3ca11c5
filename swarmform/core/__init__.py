"""swarmform.core: the formation controller, pure and I/O-free (ALGORITHM.md).

float64 numpy/scipy only, any N >= 2; imports nothing from the rest of swarmform.
"""

from swarmform.core.chance import xi_from_p_coll
from swarmform.core.formation import Formation
from swarmform.core.shapes import make_shape
from swarmform.core.step import (
    ControllerParams,
    StepDiagnostics,
    StepInput,
    StepResult,
    step,
)
from swarmform.core.transform import (
    ETA_SIZE,
    PHI,
    SX,
    SY,
    TX,
    TY,
    Eta,
    centre_base,
    jacobian,
    right_pseudo_inverse,
    vrb_position,
    vrb_positions,
)

__all__ = [
    "ETA_SIZE",
    "PHI",
    "SX",
    "SY",
    "TX",
    "TY",
    "ControllerParams",
    "Eta",
    "Formation",
    "StepDiagnostics",
    "StepInput",
    "StepResult",
    "centre_base",
    "jacobian",
    "make_shape",
    "right_pseudo_inverse",
    "step",
    "vrb_position",
    "vrb_positions",
    "xi_from_p_coll",
]
