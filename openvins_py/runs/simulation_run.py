"""Runs of the estimator on the simulator (shared by the command-line tools, the experiment
sweeps, the benchmarks and the tests)."""
import copy
import dataclasses
from pathlib import Path

import numpy as np

from ..core.config import load_config, resolve_path, sync_shared_options
from ..core.vio_manager import GT_INIT_STD, VioManager
from ..sim.simulator import Simulator
from ..utils.quat_ops import exp_so3, quat_2_rot, rot_2_quat
from .progress import Progress
from .run_loop import gauge_transform, run_stream
from .streams import ns_time, simulation_stream
from .writers import clear_config_outputs

INIT_MODES = ("groundtruth", "static", "dynamic", "oracle")


def build_simulation(config, traj=None, seed=None, duration=None, overrides=None, clear_outputs=False):
    """``(options, simulator)``: options carry the estimator's (possibly perturbed) calibration.

    ``clear_outputs``: remove the files the config names (``filepath_*``, the timing file) as
    soon as it is read, before the simulator can fail (a run's start)."""
    overrides = dict(overrides or {})
    if seed is not None:
        overrides["sim_seed_measurements"] = int(seed)
    opts = load_config(config, overrides=overrides)
    if clear_outputs:
        clear_config_outputs(opts)
    traj_path = str(Path(traj).resolve()) if traj else str(resolve_path(opts, opts.sim.sim_traj_path))
    opts.sim.sim_traj_path = traj_path
    sim = Simulator(opts.sim, traj_path=traj_path, duration=duration)
    est_opts = copy.deepcopy(opts)
    est_opts.cameras = [c.copy() for c in sim.perturbed_cameras]
    for c in est_opts.cameras:
        c.timeshift_cam_imu = sim.perturbed_calib_dt
    est_opts.calib_camimu_dt = sim.perturbed_calib_dt
    est_opts.imu_intrinsics = sim.perturbed_imu_intrinsics.copy()
    sync_shared_options(est_opts)
    return est_opts, sim


def true_handover(res, truth_fn):
    """``res`` with the true IMU state (``truth_fn(t_imu)`` -> 17-vector ``[t, q, p, v, bg, ba]``)
    at ``res.timestamp`` in place of the estimate. The initializer's covariance is kept but
    moved into the true frame: its yaw and position gauge is the anchor pose (the oldest clone
    of a dynamic init), so its position and velocity blocks are rotated by that gauge's yaw
    (:func:`~openvins_py.runs.run_loop.gauge_transform`); the orientation and bias errors are in
    the IMU frame and stay. The clone estimates are dropped (the hand-over state is then the
    exact gauge anchor)."""
    t_a, q_a, p_a = res.gauge_anchor()
    anchor_true = truth_fn(t_a)
    Rz, _ = gauge_transform((q_a, p_a), (anchor_true[1:5], anchor_true[5:8]))
    T = np.eye(15)
    T[3:6, 3:6] = Rz
    T[6:9, 6:9] = Rz

    def moved(P):
        return None if P is None else T @ P @ T.T

    return dataclasses.replace(res, imu_state=np.array(truth_fn(res.timestamp)[1:17], dtype=np.float64),
                               covariance=moved(res.covariance),
                               covariance_raw=moved(res.covariance_raw),
                               clones={}, clone_states={}, clone_covariance=None,
                               clone_covariance_order=[], method=res.method + "+truth")


def perturbed_start(x_true, std, rng):
    """The 17-vector start ``[t, q_GtoI (JPL), p, v, bg, ba]`` moved by one draw from the
    diagonal initial covariance ``std`` (``{"ori", "pos", "vel", "bg", "ba"}``; left
    orientation error ``R = exp(-[dtheta]x) R_true``). A filter started exactly at the truth
    under a non-zero covariance has no error along its unobservable directions (global
    position and yaw) but keeps their prior variance: it looks conservative."""
    x = np.array(x_true, dtype=np.float64)
    dth = rng.normal(0.0, std["ori"], 3)
    R = exp_so3(-dth) @ quat_2_rot(x[1:5])
    x[1:5] = rot_2_quat(np.ascontiguousarray(R))
    for sl, key in ((slice(5, 8), "pos"), (slice(8, 11), "vel"), (slice(11, 14), "bg"),
                    (slice(14, 17), "ba")):
        x[sl] += rng.normal(0.0, std[key], 3)
    return x


def run_estimator_on_simulation(est_opts, sim, out_dir, init="groundtruth", quiet=True,
                                start_error_seed=None):
    """Run the estimator on the simulation; ``init`` is one of :data:`INIT_MODES`
    (``static`` / ``dynamic`` set ``init_dyn_use`` of ``est_opts`` accordingly). ``oracle``
    runs the config's initializer (``init_dyn_use`` as given) for the hand-over time and
    covariance, then starts the filter from the true state at that time with that covariance:
    it separates the initializer's error from the filter's behaviour after a cold start.
    ``start_error_seed`` (``groundtruth`` only): the start is moved by one draw from the start
    covariance (:data:`GT_INIT_STD`, :func:`perturbed_start` with
    ``default_rng(start_error_seed)``), so the NEES also covers the start error."""
    if init not in INIT_MODES:
        raise ValueError(f"run_estimator_on_simulation: init must be one of {INIT_MODES}, "
                         f"got {init!r}")
    stream = simulation_stream(sim, est_opts.calib_camimu_dt)
    init_state = None
    vio = None
    if init == "groundtruth":
        # The true state at the first reading as a recording stores it (evaluated at the exact
        # time, stamped with the ns-rounded one), so recordings start identically.
        init_state = sim.get_state(float(sim.imu_times[0]))
        init_state[0] = float(ns_time(sim.imu_times[0]))
        if start_error_seed is not None:
            init_state = perturbed_start(init_state, GT_INIT_STD,
                                         np.random.default_rng(int(start_error_seed)))
    elif init == "oracle":
        vio = VioManager(est_opts)
        vio.handover_hook = lambda res: true_handover(res, sim.get_state)
    else:
        est_opts.init.init_dyn_use = init == "dynamic"
    progress = Progress(sim.num_frames, desc="simulation", quiet=quiet)
    return run_stream(est_opts, stream, sim.get_state, (sim.true_calib_dt, sim.true_cameras, sim.true_imu_intrinsics),
                      out_dir, init_state=init_state, vio=vio, progress=progress)
