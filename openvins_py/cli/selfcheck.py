"""Self-check of the numerical foundation: quaternion/Lie kernels and camera models
against independent references (SciPy rotations, OpenCV projections)."""
import argparse
import sys

import numpy as np

from ..utils.cli_guard import run_guarded
from .common import add_debug_arg


def check_quaternions(rng, n=200):
    from scipy.spatial.transform import Rotation

    from ..utils import quat_ops as qo

    worst = 0.0
    for _ in range(n):
        q = qo.quat_normalize(rng.normal(size=4))
        # JPL q has the components of the Hamilton quaternion of R^T.
        R_ref = Rotation.from_quat(q).as_matrix().T
        worst = max(worst, np.abs(qo.quat_2_rot(q) - R_ref).max())
        w = rng.normal(size=3)
        w *= rng.uniform(0.0, np.pi - 1e-6) / np.linalg.norm(w)
        worst = max(worst, np.abs(qo.log_so3(qo.exp_so3(w)) - w).max())
    return worst


def check_cameras(rng, n=2000):
    import cv2

    from ..cam import make_camera

    cams = [
        ("radtan", [458.654, 457.296, 367.215, 248.375],
         [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05], (752, 480)),
        ("equidistant", [190.978, 190.973, 254.932, 256.897],
         [0.0034824, 0.00071503, -0.00205324, 0.00020294], (512, 512)),
    ]
    worst = {}
    for model, K4, D, res in cams:
        cam = make_camera(model, K4, D, res)
        uvn = rng.uniform(-0.6, 0.6, size=(n, 2))
        pts = np.hstack([uvn, np.ones((n, 1))]).reshape(-1, 1, 3)
        K = np.array([[K4[0], 0, K4[2]], [0, K4[1], K4[3]], [0, 0, 1.0]])
        if model == "radtan":
            ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, np.array(D, float))
        else:
            ref, _ = cv2.fisheye.projectPoints(pts, np.zeros(3), np.zeros(3), K, np.array(D, float))
        uv = cam.distort(uvn)
        err_proj = np.abs(uv - ref.reshape(-1, 2)).max()
        err_round = np.abs(cam.undistort(uv) - uvn).max() * K4[0]
        worst[model] = (err_proj, err_round)
    return worst


def _body(argv):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seed", type=int, default=0, help="seed of the random test points")
    add_debug_arg(ap)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    ok = True
    q_err = check_quaternions(rng)
    print(f"quaternions vs SciPy: max error {q_err:.2e}")
    ok &= q_err < 1e-9
    for model, (e_proj, e_round) in check_cameras(rng).items():
        print(f"camera {model:12s} vs OpenCV: projection {e_proj:.2e} px, round trip {e_round:.2e} px")
        ok &= e_proj < 1e-6 and e_round < 1e-6
    print("self-check", "passed" if ok else "FAILED")
    return 0 if ok else 1


def main(argv=None):
    return run_guarded("ov_selfcheck", _body, argv)


if __name__ == "__main__":
    sys.exit(main())
