"""Point-feature landmark with its representation (see the seed's "Point Feature
Representations")."""
import numpy as np

from .representation import REPRESENTATION_NAMES, Representation
from .vec import Vec

_SINGLE = Representation.ANCHORED_INVERSE_DEPTH_SINGLE
_FULL_ID = (Representation.GLOBAL_FULL_INVERSE_DEPTH, Representation.ANCHORED_FULL_INVERSE_DEPTH)
_XYZ = (Representation.GLOBAL_3D, Representation.ANCHORED_3D)


def _parse(feat_representation):
    try:
        return Representation.parse(feat_representation)
    except ValueError:
        raise ValueError(f"unknown feature representation {feat_representation!r}; valid: "
                         f"{REPRESENTATION_NAMES}") from None


def representation_size(feat_representation):
    """Error-state size of a representation (1 for the single-depth one, else 3)."""
    return _parse(feat_representation).size


def is_relative_representation(feat_representation):
    """True for the anchored representations (expressed in the anchor camera frame)."""
    return _parse(feat_representation).anchored


class Landmark(Vec):
    """A feature kept in the state.

    ``Landmark(feat_representation="GLOBAL_3D", featid=-1)``: a name or a
    :class:`Representation` member; a plain int first argument is read as the dimension (3, or
    1 for ``ANCHORED_INVERSE_DEPTH_SINGLE``). Parameters:

    - ``GLOBAL_3D`` / ``ANCHORED_3D``: ``[x, y, z]``;
    - ``*_FULL_INVERSE_DEPTH``: ``[theta, phi, rho]``, ``p = 1/rho [cos t sin p, sin t sin p, cos p]``;
    - ``ANCHORED_MSCKF_INVERSE_DEPTH``: ``[alpha, beta, rho]``, ``p = [alpha, beta, 1] / rho``;
    - ``ANCHORED_INVERSE_DEPTH_SINGLE``: ``[rho]``, ``p = bearing_single / rho`` with a fixed unit
      bearing (set by the first :meth:`set_from_xyz`, or explicitly with ``reset_bearing``).

    Anchored positions are in the anchor CAMERA frame (``anchor_cam_id`` at
    ``anchor_clone_timestamp``), global ones in the global frame.
    """

    def __init__(self, feat_representation="GLOBAL_3D", featid=-1):
        if isinstance(feat_representation, (int, np.integer)) and \
                not isinstance(feat_representation, Representation):
            dim = int(feat_representation)
            if dim not in (1, 3):
                raise ValueError(f"Landmark: dimension must be 1 or 3, got {dim}")
            feat_representation = _SINGLE if dim == 1 else Representation.GLOBAL_3D
        rep = _parse(feat_representation)
        super().__init__(rep.size)
        self._rep = rep
        self.featid = int(featid)
        self.unique_camera_id = -1
        self.anchor_cam_id = -1
        self.anchor_clone_timestamp = -1.0
        self.should_marg = False
        self.update_fail_count = 0
        self.uv_zero = np.zeros(2)
        self.uv_norm_zero = np.zeros(2)
        self.bearing_single = None

    @property
    def rep(self):
        """The :class:`~openvins_py.types.representation.Representation` member."""
        return self._rep

    @property
    def feat_representation(self):
        """The representation's name (the ``feat_rep_*`` config value)."""
        return self._rep.name

    @feat_representation.setter
    def feat_representation(self, rep):
        rep = _parse(rep)
        if rep.size != self._size:
            raise ValueError(f"Landmark {self.featid}: representation {rep.name!r} needs size "
                             f"{rep.size}, this landmark has size {self._size}")
        self._rep = rep

    # ------------------------------------------------------------------ conversions
    def get_xyz(self, getfej=False):
        """3D position in the representation's own frame (global or anchor camera)."""
        lam = self._fej if getfej else self._value
        rep = self._rep
        if rep in _XYZ:
            return np.array(lam, dtype=np.float64)
        if rep in _FULL_ID:
            theta, phi, rho = lam
            return np.array([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi),
                             np.cos(phi)]) / rho
        if rep == Representation.ANCHORED_MSCKF_INVERSE_DEPTH:
            alpha, beta, rho = lam
            return np.array([alpha, beta, 1.0]) / rho
        if self.bearing_single is None:
            raise RuntimeError(f"Landmark {self.featid}: single-depth landmark has no bearing "
                               "yet (call set_from_xyz first)")
        return self.bearing_single / lam[0]

    def set_from_xyz(self, p_FinX, isfej=False, reset_bearing=False):
        """Set the value (or fej when ``isfej``) from a 3D position in the representation's frame.

        For the single-depth representation the unit bearing is fixed the first time (or when
        ``reset_bearing``); afterwards ``rho = 1 / (bearing . p)`` (exact along the bearing).
        """
        p = np.asarray(p_FinX, dtype=np.float64).reshape(-1)
        if p.shape[0] != 3 or not np.all(np.isfinite(p)):
            raise ValueError(f"Landmark {self.featid}: set_from_xyz needs a finite 3-vector, "
                             f"got {p_FinX!r}")
        rep = self._rep
        if rep in _XYZ:
            lam = p
        elif rep in _FULL_ID:
            norm = np.linalg.norm(p)
            if norm <= 0.0:
                raise ValueError(f"Landmark {self.featid}: zero position has no inverse depth")
            lam = np.array([np.arctan2(p[1], p[0]), np.arctan2(np.hypot(p[0], p[1]), p[2]),
                            1.0 / norm])
        elif rep == Representation.ANCHORED_MSCKF_INVERSE_DEPTH:
            if p[2] == 0.0:
                raise ValueError(f"Landmark {self.featid}: MSCKF inverse depth needs z != 0")
            lam = np.array([p[0] / p[2], p[1] / p[2], 1.0 / p[2]])
        else:
            norm = np.linalg.norm(p)
            if norm <= 0.0:
                raise ValueError(f"Landmark {self.featid}: zero position has no inverse depth")
            if self.bearing_single is None or reset_bearing:
                self.bearing_single = p / norm
                self.bearing_single.setflags(write=False)
            depth = float(self.bearing_single @ p)
            if depth == 0.0:
                raise ValueError(f"Landmark {self.featid}: position is orthogonal to the bearing")
            lam = np.array([1.0 / depth])
        if isfej:
            self.set_fej(lam)
        else:
            self.set_value(lam)

    def clone(self):
        out = Landmark(self._rep, self.featid)
        out.set_value(self._value)
        out.set_fej(self._fej)
        out.set_local_id(self._id)
        out.unique_camera_id = self.unique_camera_id
        out.anchor_cam_id = self.anchor_cam_id
        out.anchor_clone_timestamp = self.anchor_clone_timestamp
        out.should_marg = self.should_marg
        out.update_fail_count = self.update_fail_count
        out.uv_zero = np.array(self.uv_zero, dtype=np.float64)
        out.uv_norm_zero = np.array(self.uv_norm_zero, dtype=np.float64)
        out.bearing_single = self.bearing_single
        return out
