"""Options of the feature triangulation and refinement (OpenVINS defaults)."""
from dataclasses import dataclass


@dataclass
class FeatureInitializerOptions:
    triangulate_1d: bool = False   # fi_triangulate_1d: depth-only triangulation along anchor bearing
    refine_features: bool = True   # fi_refine_features: Gauss-Newton/LM refinement
    max_runs: int = 5              # fi_max_runs
    init_lamda: float = 1e-3       # fi_init_lamda
    max_lamda: float = 1e10        # fi_max_lamda
    min_dx: float = 1e-6           # fi_min_dx
    min_dcost: float = 1e-6        # fi_min_dcost
    lam_mult: float = 10.0         # fi_lam_mult
    min_dist: float = 0.10         # fi_min_dist [m]
    max_dist: float = 60.0         # fi_max_dist [m]
    max_baseline: float = 40.0     # fi_max_baseline: max distance/baseline ratio
    max_cond_number: float = 10000.0  # fi_max_cond_number
