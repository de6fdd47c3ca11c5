"""swarmform.core: the formation controller, pure and I/O-free (ALGORITHM.md).

float64 numpy/scipy only, any N >= 2; imports nothing from the rest of swarmform.

Where each equation is defined (once; paper numbering, ALGORITHM.md "One control step"):

- eqs. 2-4, 6, 8, 9 (VRB position, centring, Jacobian, pseudo-inverse): ``transform``
- eq. 10 (consensus term, wrapped angles): ``consensus``
- eqs. 11-21 and 27 (``Sigma_ij``, ``lambda_max``, ``xi``, eq. 17 bound, eq. 21 required
  distance; also eq. 45's inflation): ``chance``
- eqs. 25-26 (``Gamma_ij`` and the pair sets, precomputed per formation): ``formation``
- eqs. 28-34, replaced by the conservative tangent half-planes: ``linearise``
- eqs. 36-38 (the 2-D projection): ``projection``; the pair constraints of one step, with
  exact pair pruning: ``constraints``
- eqs. 39-40, 42 (speed limit, Euler update): ``limits``
- eqs. 44-47 (obstacle repulsion): ``apf``
- the step, ALGORITHM steps 1-7: ``step``; ``real`` lets one formula run on floats or arrays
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
    vrb_xy,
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
    "vrb_xy",
    "xi_from_p_coll",
]
