"""handdyn: biodynamic modelling of multi-fingered hand movement.

Two stages (Ch. II of the source dissertation): Stage I (``handdyn.stage1``) identifies a parametric
agonist/antagonist torque actuator that makes forward dynamics track measured finger kinematics; Stage II
(``handdyn.stage2``) maps joint torques to the forces of 11 tendons per digit through the extensor
mechanism.  ``handdyn.core`` holds what both stand on (model constants, anthropometry, trials, skeletal
dynamics) and ``handdyn.analysis`` the invariants and the probabilistic model.
"""

from . import _jaxconfig  # noqa: F401  (float64 and the compilation cache whenever JAX is imported)

__version__ = "0.1.0"

from .core.parameters import DIGITS, JOINTS, JOINT_COLUMNS, load_model  # noqa: E402
from .errors import HanddynError, InputError  # noqa: E402

# The public API, imported lazily so that ``import handdyn`` stays quick.
_API = {
    "read_trial": ("handdyn.core.io", "read_trial"),
    "write_trial_csv": ("handdyn.core.io", "write_trial_csv"),
    "write_mot": ("handdyn.core.io", "write_mot"),
    "trial_from_dataframe": ("handdyn.core.io", "trial_from_dataframe"),
    "trial_from_arrays": ("handdyn.core.io", "trial_from_arrays"),
    "Trial": ("handdyn.core.trial", "Trial"),
    "prepare_kinematics": ("handdyn.core.signal", "prepare_kinematics"),
    "hand_segments": ("handdyn.core.anthropometry", "hand_segments"),
    "ChainParams": ("handdyn.core.dynamics", "ChainParams"),
    "inverse_dynamics": ("handdyn.core.dynamics", "inverse_dynamics"),
    "forward_dynamics": ("handdyn.core.dynamics", "forward_dynamics"),
    "inverse": ("handdyn.core.inverse", "trial_inverse_dynamics"),
    "fit": ("handdyn.api", "fit"),
    "forces": ("handdyn.api", "forces"),
    "ActuatorIdentifier": ("handdyn.stage1.identify", "ActuatorIdentifier"),
    "fit_hand": ("handdyn.stage1.identify", "fit_hand"),
    "simulate": ("handdyn.stage1.simulate", "simulate"),
    "TendonForceSolver": ("handdyn.stage2.forces", "TendonForceSolver"),
    "solve_tendon_forces": ("handdyn.stage2.forces", "solve_tendon_forces"),
    "tendon_params": ("handdyn.stage2.tendons", "tendon_params"),
    "make_example_trial": ("handdyn.examples", "make_example_trial"),
    "load_hand_model": ("handdyn.model", "load_hand_model"),
}


def __getattr__(name):
    if name in _API:
        import importlib

        mod, attr = _API[name]
        return getattr(importlib.import_module(mod), attr)
    raise AttributeError(f"module 'handdyn' has no attribute {name!r}")


__all__ = ["DIGITS", "JOINTS", "JOINT_COLUMNS", "load_model", "HanddynError", "InputError", "__version__", *_API]
