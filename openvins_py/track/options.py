"""Options of the visual front-end."""
from dataclasses import dataclass, field

HISTOGRAM_METHODS = ("NONE", "HISTOGRAM", "CLAHE")


@dataclass
class TrackerOptions:
    use_klt: bool = True            # use_klt (False: ORB descriptors)
    num_pts: int = 150              # num_pts (per camera)
    fast_threshold: int = 20        # fast_threshold
    grid_x: int = 5                 # grid_x
    grid_y: int = 5                 # grid_y
    min_px_dist: int = 10           # min_px_dist
    klt_fb_px: float = 0.0          # klt_fb_px (KLT temporal forward-backward gate; 0: off, OpenVINS)
    klt_max_err: float = 10.0       # klt_max_err (KLT temporal LK residual gate [grey levels]; 0: off, OpenVINS)
    klt_win_size: int = 15          # klt_win_size (KLT window side [px]; OpenVINS 15)
    klt_pyr_levels: int = 5         # klt_pyr_levels (KLT pyramid levels above the image; OpenVINS 5)
    track_anchor_px: float = 0.0    # track_anchor_px (KLT/ORB first-patch refinement, max correction [px]; 0: off, OpenVINS)
    track_anchor_max_err: float = 0.0  # track_anchor_max_err (its residual gate [grey levels]; 0: none)
    detect_min_missing: int = 0     # detect_min_missing (KLT top-up; OpenVINS hard-codes 20)
    knn_ratio: float = 0.70         # knn_ratio
    desc_pool_factor: int = 3       # desc_pool_factor (ORB: match into num_pts x this corners; 1: OpenVINS)
    track_frequency: float = 20.0   # track_frequency [Hz]
    downsample_cameras: bool = False  # downsample_cameras
    num_opencv_threads: int = 4     # num_opencv_threads
    histogram_method: str = "HISTOGRAM"  # histogram_method
    use_mask: bool = False          # use_mask
    masks: dict = field(default_factory=dict)  # mask0, mask1, ... -> image paths
    use_aruco: bool = False         # use_aruco
    num_aruco: int = 1024           # num_aruco
    downsize_aruco: bool = True     # downsize_aruco
