"""The one landmark-representation enum (seed: "Point Feature Representations").

:class:`Representation` is an ``IntEnum``: its members are the integer codes the Numba kernels
of ``update/representations.py`` take, its names the ``feat_rep_*`` config values. Every other
name list or code table is derived from it.
"""
import enum

__all__ = ["Representation", "REPRESENTATION_NAMES"]


class Representation(enum.IntEnum):
    GLOBAL_3D = 0
    GLOBAL_FULL_INVERSE_DEPTH = 1
    ANCHORED_3D = 2
    ANCHORED_FULL_INVERSE_DEPTH = 3
    ANCHORED_MSCKF_INVERSE_DEPTH = 4
    ANCHORED_INVERSE_DEPTH_SINGLE = 5

    @property
    def size(self):
        """Error-state size: 1 for the single depth, else 3."""
        return 1 if self is Representation.ANCHORED_INVERSE_DEPTH_SINGLE else 3

    @property
    def anchored(self):
        """True for the representations expressed in an anchor camera frame."""
        return self >= Representation.ANCHORED_3D

    @classmethod
    def parse(cls, value):
        """Member for a name (case-insensitive), a code or a member; ``ValueError`` listing the
        valid names (or codes) otherwise."""
        if isinstance(value, cls):
            return value
        if isinstance(value, bool):
            raise ValueError(f"unknown feature representation {value!r}")
        if isinstance(value, int) or type(value).__name__.startswith(("int", "uint")):
            try:
                return cls(int(value))
            except ValueError:
                raise ValueError(f"unknown feature representation code {value!r}; valid codes: "
                                 + ", ".join(f"{int(r)}={r.name}" for r in cls)) from None
        key = str(value).strip().upper()
        if key not in cls.__members__:
            raise ValueError(f"unknown feature representation {value!r}; valid names: "
                             + ", ".join(cls.__members__))
        return cls.__members__[key]


REPRESENTATION_NAMES = tuple(r.name for r in Representation)
