"""Stage II: muscle-tendon forces of digits 2-5 through the extensor mechanism (source eq. 2.8-2.16, 4.2-4.13).

``tendons`` holds the tendon set, moment arms and passive torque; ``forces`` the exact batched solver
(:func:`solve_tendon_forces`, :class:`TendonForceSolver`); ``figures`` the force-profile plots.
"""

from .forces import STATUS_NAMES, ForceResult, TendonForceSolver, solve_tendon_forces
from .tendons import TENDONS, TendonParams, moment_arms, passive_torque, tendon_names, tendon_params

__all__ = ["TENDONS", "TendonParams", "tendon_params", "tendon_names", "moment_arms", "passive_torque",
           "solve_tendon_forces", "TendonForceSolver", "ForceResult", "STATUS_NAMES"]
