"""Options of the measurement updaters."""
from dataclasses import dataclass

# zupt_mode: "ekf" (every state variable updated by the zero-velocity measurements: the
# stationary stretches inform velocity, biases, tilt and, through their correlations, the
# poses), "hold_position" (the same, but the current IMU position is a Schmidt consider state:
# held while at rest, the clone poses are updated) or "hold" (IMU position and every clone
# pose held as consider states while at rest) or "ekf_deferred" (the plain EKF update, the
# IMU position's correction kept aside while at rest and applied when motion resumes: the
# estimates of "ekf" once moving, the IMU position held while at rest).
ZUPT_MODES = ("ekf", "hold_position", "hold", "ekf_deferred")


@dataclass
class UpdaterOptions:
    chi2_multipler: float = 5.0  # up_{msckf,slam,aruco}_chi2_multipler
    sigma_pix: float = 1.0       # up_{msckf,slam,aruco}_sigma_px

    @property
    def sigma_pix_sq(self):
        return self.sigma_pix ** 2


@dataclass
class ZuptOptions:
    try_zupt: bool = False              # try_zupt
    zupt_chi2_multipler: float = 1.0    # zupt_chi2_multipler (0: disparity-only)
    zupt_max_velocity: float = 1.0      # zupt_max_velocity [m/s]
    zupt_noise_multiplier: float = 1.0  # zupt_noise_multiplier
    zupt_max_disparity: float = 1.0     # zupt_max_disparity [px] (0: IMU-only)
    zupt_only_at_beginning: bool = False  # zupt_only_at_beginning
    zupt_mode: str = "hold_position"    # zupt_mode: one of ZUPT_MODES


@dataclass
class RobustOptions:
    """Fault handling of the visual updates (issue 15): the innovation monitor
    (:mod:`openvins_py.update.innovation_monitor`) and the MSCKF's robust gating."""
    monitor_enabled: bool = True          # monitor_enabled
    monitor_window: int = 5               # monitor_window [updates]
    monitor_nis_threshold: float = 1.35   # monitor_nis_threshold (window median chi2/dof over the run's level)
    monitor_min_features: int = 30        # monitor_min_features
    monitor_cooldown: int = 3             # monitor_cooldown [updates]
    monitor_inflation: float = 4.0        # monitor_inflation (k of k dx dx^T)
    monitor_drift_window: int = 30        # monitor_drift_window [updates] of the correction test
    monitor_drift_short_window: int = 5   # monitor_drift_short_window [updates] (0: off)
    monitor_drift_threshold: float = 45.0  # monitor_drift_threshold (chi2 3 dof, times the run level)
    # A track whose largest reprojection residual through its triangulated point exceeds this
    # many sigma_px is refused before the chi2 gate (inf: off).
    max_reproj_sigma: float = 8.0         # up_msckf_max_reproj_sigma
    # Features rejected by the chi2 gate below this multiple of their threshold are re-tested
    # against the state after the update with the accepted ones (0: off).
    retest_mult: float = 4.0              # up_msckf_retest_mult
