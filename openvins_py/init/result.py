"""The record an initializer returns (independent of the filter's State class)."""
from dataclasses import dataclass, field

import numpy as np


# Error-state size of each kind of entry of ``InitResult.clone_covariance_order``.
BLOCK_SIZES = {"imu": 15, "clone": 6, "extrinsics": 6, "intrinsics": 8, "timeoffset": 1}


@dataclass
class InitResult:
    """Initial state for the filter.

    - ``timestamp``: IMU-clock time of the state (for the dynamic initializer: the newest frame;
      with a refined time offset, its camera time plus that offset).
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
    - ``calibration``: with ``init_dyn_mle_opt_calib``, the refined calibration:
      ``{"cameras": {cam_id: {"q_ItoC" (4,), "p_IinC" (3,), "calib8" (8,)}}, "timeoffset": t_d}``
      (``t_imu = t_cam + t_d``), else None. Its covariance is in ``clone_covariance``, after the
      clones: entries ``("extrinsics", cam_id)`` (6: ``[dtheta_ItoC, p_IinC]``, JPL left error as
      the filter's), ``("intrinsics", cam_id)`` (8) and ``("timeoffset", 0)`` (1).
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
    calibration: dict = None

    def covariance_slices(self):
        """``{entry: slice}`` of every entry of ``clone_covariance_order`` in
        ``clone_covariance`` (sizes :data:`BLOCK_SIZES`)."""
        out = {}
        i = 0
        for key in self.clone_covariance_order:
            n = BLOCK_SIZES[key[0]]
            out[key] = slice(i, i + n)
            i += n
        return out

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
