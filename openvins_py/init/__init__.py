"""Static and dynamic initializers (initialization report): pure components on arrays.

- :class:`StaticInitializer` - gravity alignment and biases from a stationary IMU window.
- :class:`DynamicInitializer` - linear system (Eq. 30), gravity-constrained least squares
  (Section 3.5), state recovery (Eqs. 45-51), MLE refinement and covariance (Section 4).
- :class:`InitResult` - what both return.

Importing compiles nothing (the Numba kernels in :mod:`.kernels` compile on first use).
"""
from .dynamic_init import DynamicInitializer
from .options import InitializerOptions
from .result import InitResult
from .static_init import StaticInitializer

__all__ = ["DynamicInitializer", "StaticInitializer", "InitResult", "InitializerOptions"]
