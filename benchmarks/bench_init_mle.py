"""Where the dynamic initializer's MLE spends its time, and what Numba threads
(``init_dyn_mle_max_threads``) change, with and without ``init_dyn_mle_opt_calib``.

    PYTHONPATH=$PWD python benchmarks/bench_init_mle.py [--features 50] [--poses 6] [--stereo]
    PYTHONPATH=$PWD python benchmarks/bench_init_mle.py --sweep   # camera factors vs size

On a simulated window (analytic trajectory, rpng_sim noises, 1 px) it runs the initializer
once (compiles), then times each part of one LM iteration on the final state (best of
``--trials`` of ``--reps`` calls, wall clock, one BLAS thread) and the whole MLE with 1 and N
Numba threads (the parallel camera-factor kernels forced, whatever ``MLE_OBS_PER_THREAD``
says), alternating A/B. ``--features`` / ``--poses`` / ``--stereo`` set the window size. The per-part figures are wall time: on a shared machine
read them as ratios measured side by side. ``--sweep`` times only the camera-factor kernel,
serial against parallel on all Numba threads, for 300 to 30000 observations (8 clones, one
camera): where threads start to pay (``MLE_OBS_PER_THREAD`` in ``init/dynamic_init.py``).
"""
import argparse
import time

import numba
import numpy as np

from openvins_py.init import kernels as K
from openvins_py.init.dynamic_init import DynamicInitializer
from openvins_py.init.mle import _scaled_solve, levenberg_marquardt
from openvins_py.init.options import InitializerOptions
from openvins_py.init.synthetic import default_camera, make_scenario, truncate_features
from openvins_py.utils.sensor_calib import ImuNoises
from openvins_py.utils.threads import limit_blas_threads


def best(fn, reps, trials):
    out = []
    for _ in range(trials):
        t0 = time.perf_counter()
        for _ in range(reps):
            fn()
        out.append((time.perf_counter() - t0) / reps)
    return min(out)


def sweep(trials):
    from openvins_py.utils.quat_ops import exp_so3, quat_2_rot
    rng = np.random.default_rng(0)
    cam = default_camera()
    R_ItoC = quat_2_rot(cam.q_ItoC)[None].copy()
    p_IinC = np.asarray(cam.p_IinC, float)[None].copy()
    calibs, codes = cam.calib8[None].copy(), np.array([0])
    C = 8
    R = np.array([exp_so3(rng.normal(0, 0.1, 3)) for _ in range(C)])
    p = rng.normal(0, 0.1, (C, 3))
    nmax = numba.config.NUMBA_NUM_THREADS
    for n_obs in (300, 1000, 3000, 10000, 30000):
        N = n_obs // C
        p_C = np.column_stack([rng.uniform(-1, 1, (N, 2)), np.full(N, 4.0)])
        pf = (p_C - p_IinC[0]) @ R_ItoC[0] @ R[0] + p[0]
        oc = np.repeat(np.arange(C), N).astype(np.int64)
        of = np.tile(np.arange(N), C).astype(np.int64)
        ocam = np.zeros(oc.size, dtype=np.int64)
        uv = rng.uniform(100, 400, (oc.size, 2))
        Jac = np.zeros((2 * oc.size, 15 * C + 3 * N))
        res = np.zeros(2 * oc.size)
        args = (oc, of, ocam, uv, R, p, pf, R_ItoC, p_IinC, codes, calibs, 1.0,
                15 * np.arange(C), 15 * C + 3 * np.arange(N), 0, Jac, res)
        reps = max(1, 3000 // n_obs)
        out = {}
        for n, kern in ((1, K.camera_factors), (nmax, K.camera_factors_parallel)):
            numba.set_num_threads(n)
            kern(*args)
            out[n] = []
        for _ in range(trials):
            for n, kern in ((1, K.camera_factors), (nmax, K.camera_factors_parallel)):
                numba.set_num_threads(n)
                t0 = time.perf_counter()
                for _ in range(reps):
                    kern(*args)
                out[n].append((time.perf_counter() - t0) / reps)
        print(f"{oc.size:6d} observations: serial best {1e3 * min(out[1]):8.3f} ms median "
              f"{1e3 * float(np.median(out[1])):8.3f} | parallel {nmax} threads best "
              f"{1e3 * min(out[nmax]):8.3f} median {1e3 * float(np.median(out[nmax])):8.3f} ms",
              flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--features", type=int, default=50)
    ap.add_argument("--poses", type=int, default=6)
    ap.add_argument("--stereo", action="store_true")
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--sweep", action="store_true")
    a = ap.parse_args()
    limit_blas_threads()
    if a.sweep:
        sweep(max(a.trials, 7))
        return
    cams = [default_camera(0)]
    if a.stereo:
        cams.append(default_camera(1, baseline=0.11))
        cams[1].cam_id = 1
    sc = make_scenario(t_end=2.6, imu_rate=200.0, n_landmarks=max(150, 3 * a.features), seed=0, imu_noises=ImuNoises(),
                       sigma_pix=1.0, cameras=cams, bias_g=(0.01, -0.005, 0.0),
                       bias_a=(0.02, 0.0, -0.01))
    feats = truncate_features(sc.features, 2.5)
    nmax = numba.config.NUMBA_NUM_THREADS
    print(f"Numba threads available: {nmax}; layer: ", end="")
    for opt_calib in (False, True):
        opt = InitializerOptions(init_window_time=2.0, init_max_features=a.features,
                                 init_dyn_num_pose=a.poses, init_dyn_mle_max_iter=50,
                                 cameras=cams, sigma_pix=1.0, imu_noises=ImuNoises(),
                                 init_dyn_mle_opt_calib=opt_calib)
        init = DynamicInitializer(opt)
        res = init.initialize(sc.imu, feats, time_offset=0.0)
        if opt_calib is False:
            print(numba.threading_layer())
        assert res is not None, init.reason
        prob, x = init.last_problem, init.last_solution
        info = res.linear_result["mle"]
        r, J = prob.evaluate(x)
        print(f"\nopt_calib={opt_calib}: Jacobian {J.shape[0]} x {J.shape[1]}, "
              f"{prob.obs_clone.size} observations, {info['iterations']} iterations, "
              f"{info['evaluations']} evaluations")
        Jac = np.zeros_like(J)
        res_v = np.zeros(J.shape[0])

        def cam_kernel():
            par = numba.get_num_threads() > 1
            if prob.calib is None:
                (K.camera_factors_parallel if par else K.camera_factors)(prob.obs_clone, prob.obs_feat, prob.obs_cam, prob.uv_raw,
                                 x["R"], x["p"], x["pf"], prob.R_ItoC, prob.p_IinC,
                                 prob.model_codes, prob.calibs, prob.inv_sigma_pix,
                                 prob.clone_col, prob.feat_col, prob.n_inertial, Jac, res_v)
            else:
                (K.camera_factors_calib_parallel if par else K.camera_factors_calib)(prob.obs_clone, prob.obs_feat, prob.obs_cam, prob.uv_raw,
                                       x["R"], x["p"], x["v"], prob.w_I, x["pf"], x["R_ItoC"],
                                       x["p_IinC"], prob.model_codes, x["calibs"], 0.0,
                                       prob.inv_sigma_pix, prob.clone_col, prob.feat_col,
                                       prob.ext_col, prob.intr_col, prob.td_col,
                                       prob.n_inertial, Jac, res_v)

        H = J.T @ J
        g = J.T @ r
        parts = {}
        for n in sorted({1, nmax}):
            numba.set_num_threads(n)
            parts[f"camera factors ({n} thr{', parallel kernel' if n > 1 else ''})"] = best(
                cam_kernel, a.reps, a.trials)
        numba.set_num_threads(1)
        parts["evaluate (all factors, 1 thr)"] = best(lambda: prob.evaluate(x), a.reps, a.trials)
        parts["J^T J"] = best(lambda: J.T @ J, a.reps, a.trials)
        parts["J^T r"] = best(lambda: J.T @ r, a.reps, a.trials)
        parts["scaled Cholesky solve"] = best(lambda: _scaled_solve(H, g, 1e-4), a.reps, a.trials)
        parts["retract"] = best(lambda: prob.retract(x, np.zeros(prob.n_x)), a.reps, a.trials)
        for k, v in parts.items():
            print(f"  {k:44s} {1e3 * v:8.3f} ms")
        # whole MLE, A/B alternating
        x0 = {key: val.copy() for key, val in x.items()}
        wall = {1: [], nmax: []}
        for _ in range(a.trials):
            for n in wall:
                numba.set_num_threads(n)
                prob.n_threads = n
                t0 = time.perf_counter()
                levenberg_marquardt(prob, x0, 20, float("inf"), ftol=0.0, xtol=0.0)
                wall[n].append(time.perf_counter() - t0)
        numba.set_num_threads(nmax)
        for n, v in wall.items():
            print(f"  20 LM iterations, {n} Numba thread(s): best {1e3 * min(v):7.1f} ms, "
                  f"median {1e3 * float(np.median(v)):7.1f} ms")


if __name__ == "__main__":
    main()
