"""Monte Carlo consistency checks of the filter (not a test module).

A consistent filter's NEES of a ``d``-dof block at a fixed time, averaged over ``N``
independent runs, is ``chi2(d N) / N`` (Bar-Shalom, Li, Kirubarajan, "Estimation with
Applications to Tracking and Navigation", 5.4.2). The runs differ in their measurement noise
(seed) and, where the filter starts from the truth, in an initial error drawn from the initial
covariance: an error of exactly zero under a non-zero covariance would make the filter look
conservative. Samples of one run at different times are correlated, so each epoch is a
separate test, with a Bonferroni share of the stated miss probability.
"""
import numpy as np
from scipy.stats import chi2

from openvins_py.eval.metrics import left_orientation_errors
from openvins_py.runs.simulation_run import perturbed_start  # noqa: F401 (used by the tests)
from openvins_py.utils.quat_ops import quat_2_rot, rot_2_quat


def mean_nees_bounds(dof, runs, alpha, tests=1):
    """Two-sided interval of the mean NEES over ``runs`` runs at confidence
    ``1 - alpha / tests`` (per test)."""
    a = alpha / tests
    return chi2.ppf([a / 2, 1 - a / 2], dof * runs) / runs


def epoch_nees(out_dir, epochs, gauge=None):
    """``(E, 2)`` NEES ``[position, orientation]`` (3 dof each) at the frames nearest to
    ``epochs`` (seconds after the first output), from a run's ``state_estimate.txt``,
    ``state_groundtruth.txt`` and ``state_std.txt``. ``gauge = (Rz, t)`` moves the truth into
    the estimator's frame (true = Rz est + t) after an initializer fixed yaw and position."""
    E = np.loadtxt(out_dir / "state_estimate.txt")
    G = np.loadtxt(out_dir / "state_groundtruth.txt")
    S = np.loadtxt(out_dir / "state_std.txt")
    t = E[:, 0] - E[0, 0]
    out = []
    for T in epochs:
        k = int(np.argmin(np.abs(t - T)))
        q_gt, p_gt = G[k, 1:5], G[k, 5:8]
        if gauge is not None:
            Rz, tg = gauge
            q_gt = rot_2_quat(np.ascontiguousarray(quat_2_rot(q_gt) @ Rz))
            p_gt = Rz.T @ (p_gt - tg)
        e_th = left_orientation_errors(q_gt[None], E[k:k + 1, 1:5])[0]
        out.append([np.sum(((p_gt - E[k, 5:8]) / S[k, 4:7]) ** 2),
                    np.sum((e_th / S[k, 1:4]) ** 2)])
    return np.array(out)
