"""Filter state: State (variables + covariance), StateHelper (EKF update, clone, marginalize,
initialize) and Propagator (discrete / RK4 / analytical IMU integration, FEJ).

Names are loaded lazily so that ``openvins_py.state.options`` can be imported from lower
layers (``types``) without a cycle.
"""
_LAZY = {
    "State": ("state", "State"),
    "StateHelper": ("state_helper", "StateHelper"),
    "CovarianceError": ("errors", "CovarianceError"),
    "Propagator": ("propagator", "Propagator"),
    "StateOptions": ("options", "StateOptions"),
}

__all__ = list(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        import importlib
        mod_name, attr = _LAZY[name]
        mod = importlib.import_module(f"{__name__}.{mod_name}")
        return getattr(mod, attr)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
