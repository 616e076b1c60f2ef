"""TUM-VI sequences in their ASL export (``dataset-<name>_512_16/mav0/``: ``cam0``, ``cam1``,
``imu0``, ``mocap0``).

Same layout as EuRoC for the cameras and the IMU (:class:`~openvins_py.datasets.euroc.EurocDataset`
reads them); the ground truth is the motion-capture pose in ``mocap0/data.csv``
(``#timestamp [ns], p_RS_R_x, p_RS_R_y, p_RS_R_z [m], q_RS_w, q_RS_x, q_RS_y, q_RS_z``): pose
only, no velocity or biases.

Frame conversion: the mocap pose is of the mocap frame S (the marker body). It is moved to the
IMU frame I with ``T_W_I = T_W_S * T_S_I``, ``T_S_I = T_BS^-1 T_BI``, where ``T_BS`` is the
``mocap0/sensor.yaml`` transform and ``T_BI`` the ``imu0/sensor.yaml`` one (ASL convention: a
sensor's pose in the body frame). So the calibration comes from the sequence's own files, as the
TUM-VI export ships them; without a ``mocap0/sensor.yaml`` the marker frame is taken as the IMU
frame. Velocities are central differences of the positions (for a ground-truth start; biases
zero), which a ground-truth start then corrects through the filter's prior.
"""
import numpy as np

from ..utils.quat_ops import quat_2_rot, rot_2_quat
from .euroc import EurocDataset, EurocError, EurocGroundTruth, _read_csv, _yaml_numbers, read_sensor_yaml

__all__ = ["TumViDataset", "is_tumvi", "mocap_to_imu"]


def is_tumvi(root):
    """True for an ASL folder with ``mocap0/`` and no EuRoC ``state_groundtruth_estimate0/``."""
    from pathlib import Path
    root = Path(root)
    mav0 = root if root.name == "mav0" else root / "mav0"
    return (mav0 / "mocap0").is_dir() and not (mav0 / "state_groundtruth_estimate0").is_dir()


def mocap_to_imu(p_WS, q_WS_wxyz, T_S_I):
    """Poses of frame S in W (positions, Hamilton ``wxyz``) -> poses of I: ``T_W_I = T_W_S T_S_I``."""
    # Hamilton body-in-world xyzw components = JPL q_GtoI components (R_GtoI = R_WS^T)
    R_SI, p_SI = T_S_I[:3, :3], T_S_I[:3, 3]
    n = p_WS.shape[0]
    p, q = np.empty((n, 3)), np.empty((n, 4))
    for k in range(n):
        R_WS = quat_2_rot(np.ascontiguousarray(q_WS_wxyz[k, [1, 2, 3, 0]])).T
        p[k] = p_WS[k] + R_WS @ p_SI
        q_jpl = rot_2_quat(np.ascontiguousarray((R_WS @ R_SI).T))
        q_jpl = q_jpl if q_jpl[3] >= 0 else -q_jpl
        q[k] = q_jpl[[3, 0, 1, 2]]
    return p, q


class TumViDataset(EurocDataset):
    """A TUM-VI sequence (ASL export); ``groundtruth`` from ``mocap0`` in the IMU frame."""

    groundtruth_in_imu_frame = True   # converted here: runs/dataset_run.euroc_truth keeps it

    def _load_groundtruth(self, folder):
        mocap = self.root / "mocap0"
        if not mocap.is_dir():
            return None
        csv = mocap / "data.csv"
        t_ns, v, lines = _read_csv(csv, 8)
        if t_ns.size < 3:
            raise EurocError(f"{csv}: need at least three mocap poses, got {t_ns.size}")
        if np.any(np.diff(t_ns) <= 0):
            k = int(np.flatnonzero(np.diff(t_ns) <= 0)[0]) + 1
            raise EurocError(f"{csv}:{lines[k]}: timestamps must increase")
        qn = np.linalg.norm(v[:, 3:7], axis=1)
        bad = np.flatnonzero(np.abs(qn - 1.0) > 1e-2)
        if bad.size:
            raise EurocError(f"{csv}:{lines[bad[0]]}: quaternion norm {qn[bad[0]]:.4f} is not 1")
        q = v[:, 3:7] / qn[:, None]
        T_B_S = np.eye(4)
        ypath = mocap / "sensor.yaml"
        if ypath.is_file():
            y = read_sensor_yaml(ypath)
            if "T_BS" in y:
                T_B_S = _yaml_numbers(y, "T_BS", 16, ypath).reshape(4, 4)
        T_B_I = np.eye(4)
        if "T_BS" in self.imu_sensor:
            T_B_I = _yaml_numbers(self.imu_sensor, "T_BS", 16, self.root / "imu0" / "sensor.yaml").reshape(4, 4)
        self.T_S_I = np.linalg.solve(T_B_S, T_B_I)
        p, q = mocap_to_imu(v[:, 0:3], q, self.T_S_I)
        vel = np.gradient(p, t_ns * 1e-9, axis=0)
        zeros = np.zeros_like(p)
        return EurocGroundTruth(t_ns, p, q, vel, zeros, zeros.copy())
