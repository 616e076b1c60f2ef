"""Features: tracks (:class:`Feature`), the database of tracks (:class:`FeatureDatabase`) and
triangulation + refinement (:class:`FeatureInitializer`, :func:`triangulate_features`).

Importing this package compiles nothing; the kernels in :mod:`.kernels` compile on first call.
"""
from .feature_database import FeatureDatabase
from .feature import Feature
from .feature_initializer import FeatureInitializer, StackedClones, triangulate_features
from .options import FeatureInitializerOptions

__all__ = [
    "Feature",
    "FeatureDatabase",
    "FeatureInitializer",
    "FeatureInitializerOptions",
    "StackedClones",
    "triangulate_features",
]
