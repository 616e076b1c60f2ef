"""The record an initializer returns (independent of the filter's State class)."""
from dataclasses import dataclass, field

import numpy as np


@dataclass
class InitResult:
    """Initial state for the filter.

    - ``timestamp``: IMU-clock time of the state (for the dynamic initializer: the newest frame).
    - ``imu_state`` (16,): ``[q_GtoI (JPL xyzw), p_IinG, v_IinG, b_g, b_a]`` at ``timestamp``.
    - ``covariance`` (15,15): that IMU state's covariance, error order
      ``[dtheta, p, v, b_g, b_a]`` with ``R_GtoI = (I - [dtheta]x) R_GtoI_hat``, after the
      configured inflation. ``covariance_raw`` is the same before inflation.
    - ``clones``: IMU-clock time -> ``(q_GtoI (4,), p_IinG (3,))`` for every frame used
      (the newest frame included).
    - ``clone_covariance``: joint covariance in the order given by ``clone_covariance_order``:
      ``("imu", t)`` 15 rows (inflated like ``covariance``) then ``("clone", t)`` 6 rows
      ``[dtheta, p]`` per clone in increasing time (not inflated); None if not available.
    - ``features``: feature id -> ``p_FinG`` (3,).
    - ``linear_result``: the pre-MLE estimates (dict) or None.
    - ``timing``: step name -> seconds.
    - ``clone_states``: time -> full 16-vector state of every frame (for diagnostics).
    """
    timestamp: float
    imu_state: np.ndarray
    covariance: np.ndarray
    clones: dict = field(default_factory=dict)
    clone_covariance: np.ndarray = None
    clone_covariance_order: list = field(default_factory=list)
    features: dict = field(default_factory=dict)
    linear_result: dict = None
    timing: dict = field(default_factory=dict)
    covariance_raw: np.ndarray = None
    clone_states: dict = field(default_factory=dict)
    method: str = ""

    def gauge_anchor(self):
        """``(t_imu, q_GtoI, p_IinG)`` of the state whose yaw and position the initializer
        fixed: the oldest clone of a dynamic init, else the state itself (static init)."""
        if self.clone_states:
            t0 = min(self.clone_states)
            x = self.clone_states[t0]
            return float(t0), x[0:4].copy(), x[4:7].copy()
        return float(self.timestamp), self.imu_state[0:4].copy(), self.imu_state[4:7].copy()

    @property
    def q_GtoI(self):
        return self.imu_state[0:4]

    @property
    def p_IinG(self):
        return self.imu_state[4:7]

    @property
    def v_IinG(self):
        return self.imu_state[7:10]

    @property
    def bias_g(self):
        return self.imu_state[10:13]

    @property
    def bias_a(self):
        return self.imu_state[13:16]
