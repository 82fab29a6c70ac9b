"""Stage II: muscle-tendon forces of digits 2-5 through the extensor mechanism (source eq. 2.8-2.16, 4.2-4.13).

``tendons`` holds the tendon set, moment arms and passive torque; ``network`` the tendon network as data
(:func:`network.finger_network` builds the digit's); ``layout`` the QP's variables and rows by name;
``backends`` the QP solvers behind one interface; ``batch`` the batching rule; ``search`` the a_LE search;
``forces`` the orchestrator (:func:`solve_tendon_forces`, :func:`solve_network_forces`,
:class:`TendonForceSolver`); ``figures`` the force-profile plots.
"""

# Imported on first use (PEP 562), like the package's own API: ``handdyn.stage2.figures`` is imported by a
# drawing process that has no JAX (handdyn.figure_process), and the solvers below import it.
_API = {
    **{n: ("forces", n) for n in ("STATUS_NAMES", "ForceResult", "TendonForceSolver", "solve_network_forces",
                                  "solve_tendon_forces")},
    **{n: ("network", n) for n in ("MomentArm", "NetworkError", "NetworkRow", "Term", "TendonNetwork",
                                   "finger_network")},
    **{n: ("tendons", n) for n in ("TENDONS", "TendonParams", "moment_arms", "passive_torque", "tendon_names",
                                   "tendon_params")},
}


def __getattr__(name):
    if name in _API:
        import importlib

        mod, attr = _API[name]
        return getattr(importlib.import_module(f"{__name__}.{mod}"), attr)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["TENDONS", "TendonParams", "tendon_params", "tendon_names", "moment_arms", "passive_torque",
           "solve_tendon_forces", "solve_network_forces", "TendonForceSolver", "ForceResult", "STATUS_NAMES",
           "TendonNetwork", "MomentArm", "Term", "NetworkRow", "NetworkError", "finger_network"]
