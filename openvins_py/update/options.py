"""Options of the measurement updaters."""
from dataclasses import dataclass

# zupt_mode: "ekf" (every state variable updated by the zero-velocity measurements: the
# stationary stretches inform velocity, biases, tilt and, through their correlations, the
# poses), "hold_position" (the same, but the current IMU position is a Schmidt consider state:
# held while at rest, the clone poses are updated) or "hold" (IMU position and every clone
# pose held as consider states while at rest).
ZUPT_MODES = ("ekf", "hold_position", "hold")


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
    zupt_mode: str = "hold_position"    # zupt_mode: ekf | hold_position | hold (ZUPT_MODES)
