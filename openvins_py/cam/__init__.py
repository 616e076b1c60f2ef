"""Camera models (radtan, equidistant/fisheye) with Numba kernels in :mod:`.kernels`.

Importing this package compiles nothing; kernels compile on first call.
"""
from .kernels import MODEL_EQUI, MODEL_RADTAN
from .models import MODEL_NAMES, CamBase, CamEqui, CamRadtan, make_camera

__all__ = [
    "CamBase",
    "CamRadtan",
    "CamEqui",
    "make_camera",
    "MODEL_NAMES",
    "MODEL_RADTAN",
    "MODEL_EQUI",
]
