"""Visual front-end: grid FAST extraction, KLT and ORB-descriptor trackers.

Importing this package compiles nothing; the kernels in :mod:`.kernels` compile on first call.
"""
from .grid import detect_grid_features, refine_subpixel, select_spaced
from .options import HISTOGRAM_METHODS, TrackerOptions
from .track_aruco import ARUCO_DICTIONARY, TrackAruco, aruco_feature_ids
from .track_base import CameraTrackState, TrackBase
from .track_descriptor import TrackDescriptor, knn_ratio_mutual_matches
from .track_klt import TrackKLT

__all__ = [
    "ARUCO_DICTIONARY",
    "TrackAruco",
    "aruco_feature_ids",
    "CameraTrackState",
    "HISTOGRAM_METHODS",
    "TrackBase",
    "TrackDescriptor",
    "TrackKLT",
    "TrackerOptions",
    "detect_grid_features",
    "knn_ratio_mutual_matches",
    "make_tracker",
    "refine_subpixel",
    "select_spaced",
]


def make_tracker(cameras, options=None, database=None, **kwargs):
    """``TrackKLT`` when ``options.use_klt`` (default) else ``TrackDescriptor``."""
    options = options if options is not None else TrackerOptions()
    cls = TrackKLT if options.use_klt else TrackDescriptor
    return cls(cameras, options, database, **kwargs)
