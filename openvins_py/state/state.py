"""The filter state: all variables and one dense covariance."""
import numpy as np

from ..types import IMU, JPLQuat, PoseJPL, Vec
from ..utils.sensor_calib import CameraCalib, ImuIntrinsics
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

    IMU intrinsics (``imu_intrinsics``, an :class:`ImuIntrinsics`): ``calib_imu_dw``,
    ``calib_imu_da`` (6 each), ``calib_imu_tg`` (9), ``calib_imu_GYROtoIMU`` and
    ``calib_imu_ACCtoIMU`` (JPL quaternions). With ``do_calib_imu_intrinsics`` they follow the IMU
    in the covariance, as in OpenVINS: dw, da, [tg with ``do_calib_imu_g_sensitivity``], then
    R_GYROtoIMU (kalibr model) or R_ACCtoIMU (rpng model); the others keep their values with id -1.
    """

    def __init__(self, options=None, cameras=None, calib_camimu_dt=0.0, imu_intrinsics=None):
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
        intr = imu_intrinsics.copy() if imu_intrinsics is not None else ImuIntrinsics.identity()
        self.imu_model = intr.model
        self.calib_imu_dw = Vec(6)
        self.calib_imu_da = Vec(6)
        self.calib_imu_tg = Vec(9)
        self.calib_imu_GYROtoIMU = JPLQuat()
        self.calib_imu_ACCtoIMU = JPLQuat()
        for var, val in ((self.calib_imu_dw, intr.dw), (self.calib_imu_da, intr.da),
                         (self.calib_imu_tg, intr.tg), (self.calib_imu_GYROtoIMU, intr.q_GYROtoIMU),
                         (self.calib_imu_ACCtoIMU, intr.q_ACCtoIMU)):
            var.set_value(val)
            var.set_fej(val)
        if opt.do_calib_imu_g_sensitivity and not opt.do_calib_imu_intrinsics:
            raise ValueError("State: do_calib_imu_g_sensitivity needs do_calib_imu_intrinsics "
                             "(T_g is calibrated with the intrinsics, as in OpenVINS)")
        # The readings go through the intrinsics unless they are ideal and fixed (the plain,
        # cheaper propagation is then the same map).
        self.use_imu_intrinsics = bool(opt.do_calib_imu_intrinsics) or not intr.is_ideal()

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
        if opt.do_calib_imu_intrinsics:
            add(self.calib_imu_dw, [opt.prior_std_imu_dw] * 6)
            add(self.calib_imu_da, [opt.prior_std_imu_da] * 6)
            if opt.do_calib_imu_g_sensitivity:
                add(self.calib_imu_tg, [opt.prior_std_imu_tg] * 9)
            add(self.imu_rotation_calibrated(), [opt.prior_std_imu_rot] * 3)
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
    def imu_rotation_calibrated(self):
        """The IMU rotation the model estimates: R_GYROtoIMU (kalibr) or R_ACCtoIMU (rpng)."""
        return self.calib_imu_GYROtoIMU if self.imu_model == "kalibr" else self.calib_imu_ACCtoIMU

    def imu_intrinsic_variables(self):
        """The IMU intrinsic variables in the covariance, in order (empty when not calibrated)."""
        return [v for v in (self.calib_imu_dw, self.calib_imu_da, self.calib_imu_tg,
                            self.calib_imu_GYROtoIMU, self.calib_imu_ACCtoIMU) if v.id >= 0]

    def imu_intrinsics(self):
        """The current IMU intrinsics as an :class:`ImuIntrinsics`."""
        return ImuIntrinsics(self.imu_model, np.array(self.calib_imu_dw.value),
                             np.array(self.calib_imu_da.value), np.array(self.calib_imu_tg.value),
                             np.array(self.calib_imu_GYROtoIMU.value),
                             np.array(self.calib_imu_ACCtoIMU.value))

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
        for name in ("calib_imu_dw", "calib_imu_da", "calib_imu_tg", "calib_imu_GYROtoIMU",
                     "calib_imu_ACCtoIMU"):
            if var is getattr(self, name):
                return name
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
