"""The filter state: all variables and one dense covariance."""
import numpy as np

from ..types import IMU, PoseJPL, Vec
from ..utils.sensor_calib import CameraCalib
from .options import FEATURE_REPRESENTATIONS, INTEGRATION_METHODS, StateOptions


class State:
    """Variables of the estimator and their joint covariance ``Cov``.

    ``timestamp`` is the state time on the CAMERA clock (IMU time minus the time offset used
    by the last propagation), as the clones are keyed by camera timestamps.

    The IMU is always in the covariance at id 0. The calibration variables
    (``calib_dt_CAMtoIMU``, ``calib_IMUtoCAM[i]`` = [q_ItoC, p_IinC], ``cam_intrinsics[i]`` =
    [fx fy cx cy d0..d3]) are in the covariance only when their ``do_calib_*`` option is on,
    otherwise they exist with id -1. ``variables`` lists the variables in the covariance in
    order; ``Cov`` is a dense float64 matrix of size ``max_covariance_size()``.
    """

    def __init__(self, options=None, cameras=None, calib_camimu_dt=0.0):
        self.options = options if options is not None else StateOptions()
        opt = self.options
        if opt.integration not in INTEGRATION_METHODS:
            raise ValueError(f"StateOptions.integration: {opt.integration!r} not in "
                             f"{INTEGRATION_METHODS}")
        for key in ("feat_rep_msckf", "feat_rep_slam", "feat_rep_aruco"):
            if getattr(opt, key) not in FEATURE_REPRESENTATIONS:
                raise ValueError(f"StateOptions.{key}: {getattr(opt, key)!r} not in "
                                 f"{FEATURE_REPRESENTATIONS}")
        if cameras is None:
            cameras = [CameraCalib(cam_id=i) for i in range(opt.num_cameras)]
        cameras = list(cameras)
        if len(cameras) != opt.num_cameras:
            raise ValueError(f"State: options.num_cameras={opt.num_cameras} but "
                             f"{len(cameras)} camera calibrations were given")
        if not np.isfinite(calib_camimu_dt):
            raise ValueError(f"State: calib_camimu_dt must be finite, got {calib_camimu_dt}")

        self.timestamp = -1.0
        self.imu = IMU()
        self.clones_IMU = {}
        self.features_SLAM = {}
        self.calib_dt_CAMtoIMU = Vec(1)
        self.calib_dt_CAMtoIMU.set_value([calib_camimu_dt])
        self.calib_dt_CAMtoIMU.set_fej([calib_camimu_dt])
        self.calib_IMUtoCAM = {}
        self.cam_intrinsics = {}
        self.cam_intrinsics_cameras = {}
        self.cameras = {}

        from ..cam import make_camera  # lazy: cam/ is built in parallel

        for cam in cameras:
            cid = int(cam.cam_id)
            if cid in self.cameras:
                raise ValueError(f"State: duplicate camera id {cid}")
            self.cameras[cid] = cam
            pose = PoseJPL()
            ext = np.concatenate([np.asarray(cam.q_ItoC, float), np.asarray(cam.p_IinC, float)])
            pose.set_value(ext)
            pose.set_fej(ext)
            self.calib_IMUtoCAM[cid] = pose
            intr = Vec(8)
            intr.set_value(cam.calib8)
            intr.set_fej(cam.calib8)
            self.cam_intrinsics[cid] = intr
            self.cam_intrinsics_cameras[cid] = make_camera(cam.model, cam.intrinsics,
                                                           cam.distortion, cam.resolution)

        # Covariance layout: IMU, [dt], then per camera [extrinsics], [intrinsics].
        self.variables = []
        prior = []
        current = 0

        def add(var, stds):
            nonlocal current
            var.set_local_id(current)
            self.variables.append(var)
            current += var.size
            prior.extend(stds)

        add(self.imu, [1e-3] * 15)
        if opt.do_calib_camera_timeoffset:
            add(self.calib_dt_CAMtoIMU, [opt.prior_std_timeoffset])
        for cid in sorted(self.cameras):
            if opt.do_calib_camera_pose:
                add(self.calib_IMUtoCAM[cid], [opt.prior_std_ext_ori] * 3 + [opt.prior_std_ext_pos] * 3)
            if opt.do_calib_camera_intrinsics:
                add(self.cam_intrinsics[cid], [opt.prior_std_focal_center] * 4
                    + [opt.prior_std_distortion] * 4)
        self.Cov = np.diag(np.square(np.asarray(prior, dtype=np.float64)))

    # ------------------------------------------------------------------ queries
    def max_covariance_size(self):
        """Current size of the covariance."""
        return int(self.Cov.shape[0])

    def margtimestep(self):
        """Timestamp of the oldest clone (``inf`` when there is none)."""
        return min(self.clones_IMU) if self.clones_IMU else float("inf")

    def num_clones(self):
        return len(self.clones_IMU)

    def variable_name(self, var):
        """Readable name of a variable of this state (for error messages)."""
        if var is self.imu:
            return "IMU"
        if var is self.calib_dt_CAMtoIMU:
            return "calib_dt_CAMtoIMU"
        for t, c in self.clones_IMU.items():
            if c is var:
                return f"clone@{t:.6f}"
        for fid, f in self.features_SLAM.items():
            if f is var:
                return f"SLAM feature {fid}"
        for cid, p in self.calib_IMUtoCAM.items():
            if p is var:
                return f"calib_IMUtoCAM[{cid}]"
        for cid, p in self.cam_intrinsics.items():
            if p is var:
                return f"cam_intrinsics[{cid}]"
        return f"{type(var).__name__}(id={var.id})"

    def variable_at_row(self, row):
        """The variable of ``variables`` whose covariance block contains ``row`` (or None)."""
        for var in self.variables:
            if var.id <= row < var.id + var.size:
                return var
        return None
