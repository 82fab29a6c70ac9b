"""handdyn: biodynamic modelling of multi-fingered hand movement.

Two stages (Ch. II of the source dissertation): Stage I (``handdyn.stage1``) identifies a parametric
agonist/antagonist torque actuator that makes forward dynamics track measured finger kinematics; Stage II
(``handdyn.stage2``) maps joint torques to the forces of 11 tendons per digit through the extensor
mechanism.  ``handdyn.core`` holds what both stand on (model constants, anthropometry, trials, skeletal
dynamics) and ``handdyn.analysis`` the invariants and the probabilistic model.
"""

from . import _jaxconfig  # noqa: F401  (float64 and the compilation cache before any JAX use)

__version__ = "0.1.0"

from .core.parameters import DIGITS, JOINTS, JOINT_COLUMNS, load_model  # noqa: E402
from .errors import HanddynError, InputError  # noqa: E402

__all__ = ["DIGITS", "JOINTS", "JOINT_COLUMNS", "load_model", "HanddynError", "InputError", "__version__"]
