"""Zero-velocity updater: detection on synthetic IMU windows, the update against a dense EKF
reference, covariance health, disparity / only-at-beginning logic, and a simulated run on a
stretch of ``udel_gore_zupt.txt`` with a stationary period."""
import copy
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from openvins_py.feat.feature_database import FeatureDatabase
from openvins_py.state.state import State
from openvins_py.state.state_helper import StateHelper
from openvins_py.update import kernels as kn
from openvins_py.update.options import ZuptOptions
from openvins_py.update.updater_zupt import UpdaterZeroVelocity, mean_last_disparity
from openvins_py.utils.quat_ops import rot_2_quat
from openvins_py.utils.sensor_calib import ImuNoises

DATA = Path(__file__).resolve().parents[3] / "shared" / "data"
G = np.array([0.0, 0.0, 9.81])
NOISES = ImuNoises()
RATE = 400.0
FRAME_DT = 0.1


def _options(**kw):
    base = dict(try_zupt=True, zupt_chi2_multipler=1.0, zupt_max_velocity=0.1,
                zupt_noise_multiplier=1.0, zupt_max_disparity=0.0)
    base.update(kw)
    return ZuptOptions(**base)


class Scene:
    """A state at rest (estimate near the truth, realistic covariance) and an IMU generator."""

    def __init__(self, seed=0, v_est=(0.0, 0.0, 0.0)):
        rng = np.random.default_rng(seed)
        self.rng = rng
        self.R_GtoI = Rotation.from_rotvec(rng.normal(0, 0.5, 3)).as_matrix()
        self.bg = rng.normal(0, 2e-3, 3)
        self.ba = rng.normal(0, 2e-2, 3)
        st = State()
        est_R = Rotation.from_rotvec(rng.normal(0, 2e-3, 3)).as_matrix() @ self.R_GtoI
        x = np.concatenate([rot_2_quat(est_R), [1.0, 2.0, 0.5], v_est,
                            self.bg + rng.normal(0, 5e-4, 3), self.ba + rng.normal(0, 5e-3, 3)])
        st.imu.set_value(x)
        st.imu.set_fej(x)
        std = np.concatenate([[3e-3] * 3, [0.05] * 3, [0.01] * 3, [1e-3] * 3, [1e-2] * 3])
        P = np.diag(std ** 2)
        P[0, 12] = P[12, 0] = 0.3 * std[0] * std[12]  # some correlation to propagate
        st.Cov[:15, :15] = P
        st.timestamp = 0.0
        self.state = st
        self.t = 0.0

    def feed(self, updater, duration, accel_G=(0, 0, 0), omega=(0, 0, 0), jitter=0.0):
        """Readings over ``(t, t + duration]`` (the first call also gives the reading at t=0);
        ``jitter``: extra white acceleration [m/s^2 per reading] (vibration)."""
        dt = 1.0 / RATE
        n = int(round(duration * RATE))
        start = 0 if self.t == 0.0 else 1
        for k in range(start, n + 1):
            t = self.t + k * dt
            w = np.asarray(omega, float) + self.bg + NOISES.sigma_w / np.sqrt(dt) * self.rng.standard_normal(3)
            a = (self.R_GtoI @ (np.asarray(accel_G, float) + G) + self.ba
                 + (NOISES.sigma_a / np.sqrt(dt) + jitter) * self.rng.standard_normal(3))
            updater.feed_imu(t, w, a)
        self.t += n * dt
        return self.t


def _updater(**kw):
    velocity_sigma = kw.pop("velocity_sigma", 1e-3)
    propagation = kw.pop("propagation", "imu")
    consider = kw.pop("consider", None)
    onset = kw.pop("onset", True)
    return UpdaterZeroVelocity(_options(**kw), NOISES, 9.81, velocity_sigma=velocity_sigma,
                               propagation=propagation, onset=onset, consider=consider)


def _snapshot(state):
    return state.imu.value.copy(), state.Cov.copy(), state.timestamp


# ---------------------------------------------------------------------------- detection
def test_stationary_window_is_detected_and_updated():
    sc = Scene(1, v_est=(0.01, -0.005, 0.003))
    upd = _updater()
    t1 = sc.feed(upd, FRAME_DT)
    st = sc.state
    P0 = st.Cov.copy()
    assert upd.try_update(st, t1)
    d = upd.last_decision
    assert d.stationary and d.imu_passed and d.velocity_passed and d.chi2 < d.chi2_limit
    assert st.timestamp == t1 and not st.clones_IMU
    assert np.linalg.norm(st.imu.vel()) < 1e-3           # zero-velocity constraint applied
    var = np.diag(st.Cov)
    assert var[6:9].max() < (1.5e-3) ** 2
    assert var[0] < P0[0, 0] and var[1] < P0[1, 1]       # roll/pitch observed
    assert np.all(var[9:12] < P0.diagonal()[9:12])       # gyro bias observed
    StateHelper.check_covariance(st, "test", full=True)


# A constant acceleration is partly explained by accelerometer bias and tilt (their prior
# std here: 0.01 m/s^2 and 3 mrad), so the walking-like levels below are used.
@pytest.mark.parametrize("accel_G, omega", [((2.0, 0.0, 0.0), (0, 0, 0)),
                                            ((0, 0, 0), (0.0, 0.05, 0.0)),
                                            ((0.0, 0.0, -0.2), (0.02, 0.0, 0.02))])
def test_moving_windows_are_rejected_and_state_untouched(accel_G, omega):
    sc = Scene(2)
    upd = _updater()
    t1 = sc.feed(upd, FRAME_DT, accel_G, omega)
    before = _snapshot(sc.state)
    assert not upd.try_update(sc.state, t1)
    d = upd.last_decision
    assert not d.imu_passed and d.chi2 > 3 * d.chi2_limit
    after = _snapshot(sc.state)
    assert np.array_equal(before[0], after[0]) and np.array_equal(before[1], after[1])
    assert before[2] == after[2]


def test_speed_check_rejects_constant_velocity():
    sc = Scene(3, v_est=(0.15, 0.0, 0.0))  # IMU says rest, estimate says 0.15 m/s
    upd = _updater()
    t1 = sc.feed(upd, FRAME_DT)
    assert not upd.try_update(sc.state, t1)
    d = upd.last_decision
    assert d.imu_passed and not d.velocity_passed and d.speed == pytest.approx(0.15)


def test_noise_multiplier_scales_the_test():
    sc = Scene(4)
    strict, loose = _updater(), _updater(zupt_noise_multiplier=100.0)
    for upd in (strict, loose):
        sc.t = 0.0
        sc.rng = np.random.default_rng(44)
        sc.feed(upd, FRAME_DT, jitter=0.04)  # doubles the accelerometer noise std
    assert not strict.try_update(copy.deepcopy(sc.state), FRAME_DT)
    assert loose.try_update(copy.deepcopy(sc.state), FRAME_DT)
    # chi2 scales (nearly) as 1 / multiplier when the measurement noise dominates
    assert strict.last_decision.chi2 / loose.last_decision.chi2 == pytest.approx(100.0, rel=0.1)


def test_detection_rate_at_rest_and_in_motion():
    """95 % test plus hysteresis: nearly every window at rest is accepted, none in motion."""
    sc = Scene(5)
    upd = _updater()
    accepted = 0
    for _ in range(40):
        t1 = sc.feed(upd, FRAME_DT)
        accepted += upd.try_update(sc.state, t1)
    assert accepted >= 38
    moving = 0
    for k in range(20):
        t1 = sc.feed(upd, FRAME_DT, accel_G=(0.0, np.sin(k) + 0.5, 0.5))
        moving += upd.try_update(copy.deepcopy(sc.state), t1)
        sc.state.timestamp = t1  # skip the window (the state is not propagated here)
        upd.was_at_rest = False
    assert moving == 0


# ---------------------------------------------------------------------------- numerics
def _window(sc, upd):
    return upd._imu_window(sc.state, sc.t)


def test_chi2_matches_dense_reference():
    sc = Scene(6)
    upd = _updater(zupt_noise_multiplier=3.0)
    sc.feed(upd, FRAME_DT, accel_G=(0.004, 0.0, 0.0))
    data = _window(sc, upd)
    chi2, dof = upd.chi2_distance(sc.state, data)
    imu = sc.state.imu
    res, H = kn.zupt_jacobian_kernel(imu.Rot(), imu.Rot_fej(), imu.vel(), imu.bias_g(),
                                     imu.bias_a(), G, data.t, data.wm, data.am,
                                     NOISES.sigma_w, NOISES.sigma_a, False, False)
    idx = np.r_[0:3, 9:15]
    P = sc.state.Cov[np.ix_(idx, idx)].copy()
    T = data.t[-1] - data.t[0]
    P[3:6, 3:6] += T * NOISES.sigma_wb ** 2 * np.eye(3)
    P[6:9, 6:9] += T * NOISES.sigma_ab ** 2 * np.eye(3)
    S = H @ P @ H.T + 3.0 * np.eye(len(res))
    ref = res @ np.linalg.solve(S, res)
    assert dof == len(res) == 6 * (len(data.t) - 1)
    assert chi2 == pytest.approx(ref, rel=1e-9)


@pytest.mark.parametrize("velocity_sigma", [1e-3, None])
def test_update_matches_dense_ekf(velocity_sigma):
    sc = Scene(7, v_est=(0.004, 0.002, -0.003))
    upd = _updater(velocity_sigma=velocity_sigma, zupt_noise_multiplier=2.0)
    sc.feed(upd, FRAME_DT)
    data = _window(sc, upd)
    ref_state = copy.deepcopy(sc.state)
    upd._update_at_rest(sc.state, data)

    # dense reference: all rows, 15 IMU columns, plain Kalman gain
    imu = ref_state.imu
    res, H9 = kn.zupt_jacobian_kernel(imu.Rot(), imu.Rot_fej(), imu.vel(), imu.bias_g(),
                                      imu.bias_a(), G, data.t, data.wm, data.am,
                                      NOISES.sigma_w, NOISES.sigma_a, False, False)
    H = np.zeros((len(res), 15))
    H[:, 0:3], H[:, 9:15] = H9[:, 0:3], H9[:, 3:9]
    R = 2.0 * np.eye(len(res))
    if velocity_sigma is not None:
        Hv = np.zeros((3, 15))
        Hv[:, 6:9] = np.eye(3)
        H = np.vstack([H, Hv])
        res = np.concatenate([res, -imu.vel()])
        R = np.block([[R, np.zeros((len(R), 3))],
                      [np.zeros((3, len(R))), velocity_sigma ** 2 * np.eye(3)]])
    P = ref_state.Cov
    K = P[:, :15] @ H.T @ np.linalg.inv(H @ P[:15, :15] @ H.T + R)
    P_ref = P - K @ H @ P[:15, :]
    imu.update((K @ res)[:15])
    np.testing.assert_allclose(sc.state.Cov, P_ref, rtol=1e-6, atol=1e-14)
    np.testing.assert_allclose(sc.state.imu.value, imu.value, rtol=0, atol=1e-10)


@pytest.mark.parametrize("propagation, consider", [("imu", None), ("static", None),
                                                   ("static", "poses")])
def test_repeated_updates_keep_covariance_healthy(propagation, consider):
    sc = Scene(8, v_est=(0.02, 0.0, -0.01))
    upd = _updater(propagation=propagation, consider=consider)
    p0 = sc.state.imu.pos().copy()
    for _ in range(50):  # 5 s at rest
        t1 = sc.feed(upd, FRAME_DT)
        assert upd.try_update(sc.state, t1)
        StateHelper.check_covariance(sc.state, "repeated ZUPT", full=True)
    P = sc.state.Cov
    assert np.min(np.linalg.eigvalsh(0.5 * (P + P.T))) > -1e-15
    assert np.linalg.norm(sc.state.imu.vel()) < 2e-3
    assert np.linalg.norm(sc.state.imu.bias_g() - sc.bg) < 2e-4
    # the position moves only through its correlation with the corrected velocity, tilt and
    # biases: bounded by a few prior sigmas of those times the correlations set up in Scene
    assert np.linalg.norm(sc.state.imu.pos() - p0) < 0.05


@pytest.mark.parametrize("onset", [True, False])
def test_onset_starts_zupt_at_first_image_at_rest(onset):
    # decelerate from 5 cm/s to rest in the first half of the window, then stand still
    sc = Scene(11, v_est=(0.05, 0.0, 0.0))
    upd = _updater(onset=onset)
    sc.feed(upd, 0.5 * FRAME_DT, accel_G=(-1.0, 0.0, 0.0))
    t1 = sc.feed(upd, 0.5 * FRAME_DT)
    p0 = sc.state.imu.pos().copy()
    assert upd.try_update(sc.state, t1) == onset
    assert upd.last_decision.onset == onset
    if onset:
        assert sc.state.timestamp == t1
        assert np.linalg.norm(sc.state.imu.vel()) < 1e-3
        # the deceleration was integrated: moved ~ v^2 / (2 a) = 1.25 mm plus the rest window
        assert 5e-4 < np.linalg.norm(sc.state.imu.pos() - p0) < 5e-3
    # while moving (constant 0.5 m/s^2 over the window) the onset test must not fire
    sc2 = Scene(12, v_est=(0.05, 0.0, 0.0))
    upd2 = _updater(onset=True)
    t1 = sc2.feed(upd2, FRAME_DT, accel_G=(0.5, 0.0, 0.0))
    assert not upd2.try_update(sc2.state, t1) and not upd2.last_decision.onset


def _dense_rows(ref, data, n, c=2.0, velocity_sigma=1e-3):
    """Stacked synthetic-measurement rows plus ``v = 0`` over the ``n`` state columns (IMU
    first), at the state ``ref``: ``(H, res, R)`` for a dense NumPy EKF reference."""
    imu = ref.imu
    res, H9 = kn.zupt_jacobian_kernel(imu.Rot(), imu.Rot_fej(), imu.vel(), imu.bias_g(),
                                      imu.bias_a(), G, data.t, data.wm, data.am,
                                      NOISES.sigma_w, NOISES.sigma_a, False, False)
    H = np.zeros((len(res) + 3, n))
    H[:len(res), 0:3], H[:len(res), 9:15] = H9[:, 0:3], H9[:, 3:9]
    H[len(res):, 6:9] = np.eye(3)
    R = np.diag(np.r_[c * np.ones(len(res)), velocity_sigma ** 2 * np.ones(3)])
    return H, np.concatenate([res, -imu.vel()]), R


@pytest.mark.parametrize("consider", ["position", "poses"])
def test_schmidt_update_matches_joseph_reference(consider):
    sc = Scene(13, v_est=(0.004, 0.002, -0.003))
    st = sc.state
    StateHelper.augment_clone(st, np.zeros(3))  # one clone (at t=0), correlated with the IMU
    n = st.Cov.shape[0]
    rng = np.random.default_rng(3)
    A = rng.normal(0, 1, (n, n)) * 0.02
    st.Cov[:] = st.Cov + A @ A.T * 1e-2  # dense correlations, e.g. position with tilt/biases
    upd = _updater(consider=consider, zupt_noise_multiplier=2.0)
    sc.feed(upd, FRAME_DT)
    data = _window(sc, upd)
    ref = copy.deepcopy(st)
    clone = next(iter(st.clones_IMU.values()))
    clone_before = clone.value.copy()
    upd._update_at_rest(st, data)

    # reference: stacked rows, plain gain with the consider rows zeroed, Joseph form
    imu = ref.imu
    H, res, R = _dense_rows(ref, data, n)
    P = ref.Cov
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    cons = list(range(3, 6)) + (list(range(15, n)) if consider == "poses" else [])
    K[cons, :] = 0.0
    IKH = np.eye(n) - K @ H
    P_ref = IKH @ P @ IKH.T + K @ R @ K.T
    dx = K @ res
    imu.update(dx[:15])
    np.testing.assert_allclose(st.Cov, P_ref, rtol=1e-6, atol=1e-13)
    np.testing.assert_allclose(st.imu.value, imu.value, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(st.imu.pos(), ref.imu.pos())  # position held exactly
    if consider == "poses":
        np.testing.assert_array_equal(clone.value, clone_before)
    else:
        assert not np.array_equal(clone.value, clone_before)
    StateHelper.check_covariance(st, "Schmidt ZUPT", full=True)


def test_deferred_position_matches_dense_ekf_once_moving():
    """``zupt_mode ekf_deferred``: over several windows at rest every state variable but the
    IMU position follows a dense NumPy EKF (all rows, full gain) and the covariance is that
    EKF's; the position stays where it was; at the first window in motion ``try_update``
    refuses the ZUPT and adds the summed correction, so the position is the EKF's too."""
    sc = Scene(14, v_est=(0.004, 0.002, -0.003))
    st = sc.state
    StateHelper.augment_clone(st, np.zeros(3))
    n = st.Cov.shape[0]
    rng = np.random.default_rng(4)
    A = rng.normal(0, 1, (n, n)) * 0.02
    st.Cov[:] = st.Cov + A @ A.T * 1e-2  # position correlated with tilt, velocity, biases
    upd = UpdaterZeroVelocity(_options(zupt_mode="ekf_deferred", zupt_noise_multiplier=2.0),
                              NOISES, 9.81)
    assert upd.defer_position and upd.consider is None
    ref = copy.deepcopy(st)
    p_rest = st.imu.pos().copy()
    for _ in range(3):
        sc.feed(upd, FRAME_DT)
        data = _window(sc, upd)
        imu = ref.imu
        H, res, R = _dense_rows(ref, data, n)
        P = ref.Cov
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
        dx = K @ res
        ref.Cov[:] = P - K @ H @ P
        imu.update(dx[:15])
        next(iter(ref.clones_IMU.values())).update(dx[15:21])
        upd._update_at_rest(st, data)
        st.timestamp = ref.timestamp = sc.t
        np.testing.assert_allclose(st.Cov, ref.Cov, rtol=1e-6, atol=1e-13)
        np.testing.assert_array_equal(st.imu.pos(), p_rest)  # held while at rest
        np.testing.assert_allclose(st.imu.value[np.r_[0:4, 7:16]],
                                   ref.imu.value[np.r_[0:4, 7:16]], rtol=0, atol=1e-10)
    assert np.linalg.norm(ref.imu.pos() - p_rest) > 1e-4  # the EKF did move the position
    t1 = sc.feed(upd, FRAME_DT, accel_G=(2.0, 0.0, 0.0))
    assert not upd.try_update(st, t1)
    np.testing.assert_allclose(st.imu.pos(), ref.imu.pos(), rtol=0, atol=1e-10)
    np.testing.assert_allclose(st.Cov, ref.Cov, rtol=1e-6, atol=1e-13)
    assert not np.any(upd.pending_position)


# ---------------------------------------------------------------------------- what the ZUPT must do
class _Tee:
    """Feeds the same readings to a ZUPT updater and to a plain propagator (the no-ZUPT run)."""

    def __init__(self, *sinks):
        self.sinks = sinks

    def feed_imu(self, t, w, a):
        for s in self.sinks:
            s.feed_imu(t, w, a)


def _rest_vs_no_zupt(seed, frames=20):
    """A state near rest with errors drawn from its covariance; ``frames`` windows at rest with
    the default ZUPT (``zupt_mode hold_position``) and, on a copy, plain IMU propagation over the same
    readings. Returns (scene, state before, ZUPT state, no-ZUPT state, accepted count)."""
    from openvins_py.state.propagator import Propagator
    rng = np.random.default_rng(100 + seed)
    sc = Scene(seed, v_est=rng.normal(0.0, 0.01, 3))  # v prior std 1 cm/s (Scene)
    # bias errors drawn from the prior std (Scene: 1e-3 rad/s, 1e-2 m/s^2)
    x = sc.state.imu.value.copy()
    x[10:13] = sc.bg + rng.normal(0.0, 1e-3, 3)
    x[13:16] = sc.ba + rng.normal(0.0, 1e-2, 3)
    sc.state.imu.set_value(x)
    sc.state.imu.set_fej(x)
    before = copy.deepcopy(sc.state)
    ref = copy.deepcopy(sc.state)
    upd = UpdaterZeroVelocity(_options(), NOISES, 9.81)
    prop = Propagator(NOISES, 9.81, "rk4", True)
    tee = _Tee(upd, prop)
    accepted = 0
    for _ in range(frames):
        t1 = sc.feed(tee, FRAME_DT)
        accepted += upd.try_update(sc.state, t1)
        prop.propagate(ref, t1)
    return sc, before, sc.state, ref, accepted


def test_rest_informs_velocity_and_biases_against_truth():
    """At rest the ZUPT must shrink the velocity, gyro-bias and along-gravity accel-bias
    covariance and bring those estimates closer to the truth than a run without it (which
    keeps the bias error and lets the velocity error grow with the tilt error). The gyro-bias
    posterior must be consistent with the true errors: its NEES summed over the seeds is chi2
    with 3 * seeds dof (99.9 % two-sided bounds). The velocity is pinned by ``v = 0`` with the
    tolerance ``velocity_sigma`` (1 mm/s) while the true velocity is exactly 0, so its error
    is only bounded by 3 sigma (conservative by design)."""
    from scipy.stats import chi2 as chi2_dist
    seeds = range(6)
    e_zupt, e_ref, e_before, nees = [], [], [], []
    for seed in seeds:
        sc, b, z, r, accepted = _rest_vs_no_zupt(seed)
        assert accepted == 20
        u = sc.R_GtoI @ np.array([0.0, 0.0, 1.0])  # gravity direction in the IMU frame

        def errors(st):
            return np.concatenate([st.imu.vel(), st.imu.bias_g() - sc.bg,
                                   [u @ (st.imu.bias_a() - sc.ba)]])

        def stds(st):
            P = st.Cov
            return np.concatenate([np.sqrt(np.diag(P)[6:12]), [np.sqrt(u @ P[12:15, 12:15] @ u)]])
        # information gained: velocity and gyro-bias std at least 5x smaller, b_a along g 2x
        shrink = stds(b) / stds(z)
        assert np.all(shrink[0:6] > 5.0) and shrink[6] > 2.0, shrink
        e_zupt.append(errors(z))
        e_ref.append(errors(r))
        e_before.append(errors(b))
        x = np.r_[9:12]
        nees.append(float(errors(z)[3:6] @ np.linalg.solve(z.Cov[np.ix_(x, x)], errors(z)[3:6])))
        assert np.all(np.abs(errors(z)[0:3]) < 3 * stds(z)[0:3])
    e_zupt, e_ref, e_before = map(np.array, (e_zupt, e_ref, e_before))
    rms = lambda e: np.sqrt(np.mean(e ** 2, axis=0))
    # velocity: the no-ZUPT run drifts (tilt error x g), the ZUPT pins it to the mm/s level
    assert rms(e_zupt[:, 0:3]).max() < 0.1 * rms(e_ref[:, 0:3]).min()
    # gyro bias: not observed without the ZUPT (error unchanged), observed with it
    np.testing.assert_allclose(e_ref[:, 3:6], e_before[:, 3:6], rtol=0, atol=1e-12)
    assert rms(e_zupt[:, 3:6]).max() < 0.5 * rms(e_before[:, 3:6]).min()
    assert rms(e_zupt[:, 6]) < 0.5 * rms(e_before[:, 6])
    dof = 3 * len(seeds)
    lo, hi = chi2_dist.ppf([0.0005, 0.9995], dof)
    assert lo < sum(nees) < hi, (sum(nees), lo, hi)


CREEP_SPEEDS = (0.02, 0.03, 0.04, 0.05)
CREEP_TRIALS = 40
CREEP_V_STD = 5e-3  # filter velocity std while moving (3-12 mm/s in the udel_gore_zupt runs)


def _creep_detections(speed, velocity_test):
    """Windows of constant velocity ``speed`` (the IMU sees no motion at all) with the
    estimate's velocity off by N(0, CREEP_V_STD) and that covariance: how many are taken for
    rest (each trial a fresh state, so no hysteresis)."""
    hits = 0
    for k in range(CREEP_TRIALS):
        rng = np.random.default_rng(1000 * k + int(speed * 1000))
        d = rng.normal(size=3)
        v_true = speed * d / np.linalg.norm(d)
        sc = Scene(200 + k, v_est=v_true + rng.normal(0.0, CREEP_V_STD, 3))
        sc.state.Cov[6:9, :] = 0.0
        sc.state.Cov[:, 6:9] = 0.0
        sc.state.Cov[6:9, 6:9] = CREEP_V_STD ** 2 * np.eye(3)
        upd = UpdaterZeroVelocity(_options(), NOISES, 9.81, velocity_test=velocity_test)
        t1 = sc.feed(upd, FRAME_DT)
        hits += upd.try_update(sc.state, t1)
    return hits / CREEP_TRIALS


def test_creeping_motion_is_not_frozen():
    """Constant creeping at 2-5 cm/s is invisible to the IMU, and the speed check
    (``zupt_max_velocity`` 0.1) lets it through: without the velocity chi2 test nearly every
    window would be frozen. With it, a window is taken for rest only when ``v = 0`` is
    consistent with the filter's velocity estimate: noncentral chi2(3, (v / sigma)^2) below
    the 95 % threshold 7.81, i.e. about 9 % at 2 cm/s (4 sigma) and < 0.3 % from 3 cm/s
    (6 sigma). Bounds: those rates plus 3 binomial sigmas over CREEP_TRIALS trials."""
    rates = {v: _creep_detections(v, True) for v in CREEP_SPEEDS}
    print("creeping false-positive rate (velocity std 5 mm/s): "
          + ", ".join(f"{100 * v:.0f} cm/s {100 * r:.0f} %" for v, r in rates.items()))
    assert rates[0.02] <= 0.09 + 3 * np.sqrt(0.09 * 0.91 / CREEP_TRIALS)
    for v in CREEP_SPEEDS[1:]:
        assert rates[v] <= 0.05
    # without the velocity test (OpenVINS's detector) the same windows are frozen
    assert _creep_detections(0.03, False) >= 0.9


def _np_measurement(imu_value, data, with_velocity):
    """The whitened synthetic measurement ``h(x)`` in plain NumPy (see the kernel's docstring:
    ``[w_m - b_g, a_m - b_a - R g]`` per reading, optionally ``v - g dt + R^T a dt``)."""
    from openvins_py.utils.quat_ops import quat_2_rot
    R = quat_2_rot(imu_value[0:4])
    v, bg, ba = imu_value[7:10], imu_value[10:13], imu_value[13:16]
    out = []
    for i in range(len(data.t) - 1):
        dt = data.t[i + 1] - data.t[i]
        w = data.wm[i] - bg
        a = data.am[i] - ba
        out.append(np.sqrt(dt) / NOISES.sigma_w * w)
        out.append(np.sqrt(dt) / NOISES.sigma_a * (a - R @ G))
        if with_velocity:
            out.append((v - G * dt + R.T @ a * dt) / (np.sqrt(dt) * NOISES.sigma_a))
    return np.concatenate(out)


@pytest.mark.parametrize("with_velocity", [False, True])
def test_zupt_jacobian_against_finite_differences(with_velocity):
    """``H`` of the kernel against central differences of the NumPy measurement, perturbing the
    state through the IMU type's own error-state update (JPL quaternion, left error), so the
    columns are checked in the order and convention the updater hands them to the EKF
    (``tests/update/test_zupt_jacobian.py`` checks the kernel's modes with SciPy rotations). Step 1e-6:
    the truncation error is ~|h''| eps^2 (|h''| ~ 250 |g| whitened) ~ 1e-9, the rounding error
    ~ 1e-16 |h| / eps ~ 1e-8 with |h| ~ 250; atol 1e-5 relative to max |H| ~ 250 leaves margin."""
    sc = Scene(21, v_est=(0.01, -0.02, 0.005))
    upd = _updater()
    sc.feed(upd, 0.02, accel_G=(0.05, 0.0, 0.0), omega=(0.01, 0.0, 0.0))
    data = _window(sc, upd)
    imu = sc.state.imu
    res, H = kn.zupt_jacobian_kernel(imu.Rot(), imu.Rot(), imu.vel(), imu.bias_g(), imu.bias_a(),
                                     G, data.t, data.wm, data.am, NOISES.sigma_w, NOISES.sigma_a,
                                     with_velocity, False)
    np.testing.assert_allclose(res, -_np_measurement(imu.value, data, with_velocity),
                               rtol=1e-12, atol=1e-9)
    cols = {0: 0, 1: 1, 2: 2, 3: 9, 4: 10, 5: 11, 6: 12, 7: 13, 8: 14}  # H column -> IMU dx
    if with_velocity:
        cols.update({9: 6, 10: 7, 11: 8})
    eps = 1e-6
    H_fd = np.zeros_like(H)
    for c, j in cols.items():
        hs = []
        for sgn in (1.0, -1.0):
            pert = imu.clone()
            dx = np.zeros(15)
            dx[j] = sgn * eps
            pert.update(dx)
            hs.append(_np_measurement(pert.value, data, with_velocity))
        H_fd[:, c] = (hs[0] - hs[1]) / (2 * eps)
    np.testing.assert_allclose(H, H_fd, rtol=0, atol=1e-5 * np.abs(H).max())


def test_ekf_mode_holds_still_and_hold_mode_is_an_option():
    """``zupt_mode``: ``ekf`` updates every variable, the pose only through its
    correlations; repeated windows at rest move the position by less than 1 cm after the
    first one (the stationary motion model does not integrate the mean), and the estimate
    does not walk away from the truth. ``hold_position`` (default) keeps the IMU position,
    ``hold`` the IMU position and clone poses as consider states."""
    assert UpdaterZeroVelocity(_options(), NOISES, 9.81).consider == "position"  # default
    assert UpdaterZeroVelocity(_options(zupt_mode="ekf"), NOISES, 9.81).consider is None
    assert UpdaterZeroVelocity(_options(zupt_mode="hold"), NOISES, 9.81).consider == "poses"
    assert (UpdaterZeroVelocity(_options(zupt_mode="hold_position"), NOISES, 9.81).consider
            == "position")
    with pytest.raises(ValueError, match="zupt_mode"):
        UpdaterZeroVelocity(_options(zupt_mode="freeze"), NOISES, 9.81)
    sc = Scene(31, v_est=(0.01, -0.005, 0.0))
    upd = UpdaterZeroVelocity(_options(zupt_mode="ekf"), NOISES, 9.81)
    p_true = sc.state.imu.pos().copy() + 0.0  # Scene's truth: at rest where the estimate starts
    t1 = sc.feed(upd, FRAME_DT)
    assert upd.try_update(sc.state, t1)
    p_first = sc.state.imu.pos().copy()
    for _ in range(30):
        t1 = sc.feed(upd, FRAME_DT)
        assert upd.try_update(sc.state, t1)
    assert np.linalg.norm(sc.state.imu.pos() - p_first) < 0.01
    assert np.linalg.norm(sc.state.imu.pos() - p_true) < 0.05


# ---------------------------------------------------------------------------- images / modes
def _featdb_with_motion(n_feats, shift_px, t_prev=0.0, t_now=FRAME_DT):
    db = FeatureDatabase()
    rng = np.random.default_rng(9)
    uv = rng.uniform(50, 600, (n_feats, 2))
    ids = np.arange(n_feats)
    db.update_features(t_prev, 0, ids, uv, uv * 1e-3)
    moved = uv + shift_px * np.array([0.6, 0.8])
    db.update_features(t_now, 0, ids, moved, moved * 1e-3)
    return db


def test_mean_disparity_reference():
    db = _featdb_with_motion(30, 2.5)
    disp, n = mean_last_disparity(db, FRAME_DT)
    assert n == 30 and disp == pytest.approx(2.5)
    assert mean_last_disparity(db, 0.05) == (pytest.approx(np.nan, nan_ok=True), 0)


def test_disparity_only_detection_and_frame_cleanup():
    upd = _updater(zupt_chi2_multipler=0.0, zupt_max_disparity=1.0)
    sc = Scene(10)
    sc.feed(upd, FRAME_DT, accel_G=(0.3, 0, 0))  # IMU test is off: motion in the IMU is ignored
    db = _featdb_with_motion(30, 0.3)
    assert upd.try_update(sc.state, FRAME_DT, db)
    d = upd.last_decision
    assert d.disparity_passed and not d.imu_passed and np.isnan(d.chi2)
    # the stationary frame's measurements are gone, the earlier ones stay
    for feat in db.get_internal_data().values():
        assert list(feat.timestamps[0]) == [0.0]

    sc2 = Scene(10)
    upd2 = _updater(zupt_chi2_multipler=0.0, zupt_max_disparity=1.0)
    sc2.feed(upd2, FRAME_DT)
    assert not upd2.try_update(sc2.state, FRAME_DT, _featdb_with_motion(30, 3.0))
    sc3 = Scene(10)
    upd3 = _updater(zupt_chi2_multipler=0.0, zupt_max_disparity=1.0)
    sc3.feed(upd3, FRAME_DT)
    assert not upd3.try_update(sc3.state, FRAME_DT, _featdb_with_motion(10, 0.1))  # too few


def test_only_at_beginning_stops_after_first_motion():
    upd = _updater(zupt_only_at_beginning=True)
    sc = Scene(11)
    assert upd.try_update(sc.state, sc.feed(upd, FRAME_DT))
    t = sc.feed(upd, FRAME_DT, accel_G=(0.5, 0, 0))
    assert not upd.try_update(copy.deepcopy(sc.state), t)
    sc.state.timestamp = t
    t = sc.feed(upd, FRAME_DT)
    assert not upd.try_update(sc.state, t)
    assert "zupt_only_at_beginning" in upd.last_decision.skipped


def test_options_are_validated():
    with pytest.raises(ValueError, match="no detector"):
        UpdaterZeroVelocity(_options(zupt_chi2_multipler=0.0, zupt_max_disparity=0.0))
    with pytest.raises(ValueError, match="zupt_noise_multiplier"):
        UpdaterZeroVelocity(_options(zupt_noise_multiplier=0.0))
    with pytest.raises(ValueError, match="velocity_sigma"):
        UpdaterZeroVelocity(_options(), velocity_sigma=-1.0)
    with pytest.raises(ValueError, match="propagation"):
        UpdaterZeroVelocity(_options(), propagation="euler")
    with pytest.raises(ValueError, match="consider"):
        UpdaterZeroVelocity(_options(), consider="velocity")


# ---------------------------------------------------------------------------- simulation
def _run_crop(tmp_path, try_zupt, t_from=20.0, t_to=45.0):
    from openvins_py.cli.run_simulation import build_simulation
    from openvins_py.runs.streams import simulation_stream
    from openvins_py.core.vio_manager import VioManager

    rows = np.loadtxt(DATA / "trajectories" / "udel_gore_zupt.txt")
    rel = rows[:, 0] - rows[0, 0]
    crop = tmp_path / "crop.txt"
    np.savetxt(crop, rows[(rel >= t_from) & (rel <= t_to)], fmt="%.9f",
               header="timestamp tx ty tz qx qy qz qw")
    config = Path(__file__).resolve().parents[2] / "configs" / "sim_default" / "estimator_config.yaml"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        opts, sim = build_simulation(config, crop, overrides={"try_zupt": try_zupt})
        vio = VioManager(opts)
        vio.initialize_with_gt(sim.get_state(float(sim.imu_times[0])))
        out = []
        for msg in simulation_stream(sim, opts.calib_camimu_dt):
            if msg[0] == "imu":
                vio.feed_measurement_imu(*msg[1:])
            elif vio.feed_measurement_simulation(*msg[1:]):
                imu, P = vio.state.imu, vio.state.Cov
                ig, iv = imu.bg().id, imu.v().id
                out.append((msg[1] + sim.true_calib_dt, *imu.value[4:7], vio.last_zupt,
                            *imu.vel(), *imu.bias_g(), *P[ig:ig + 3, ig:ig + 3].ravel(),
                            *np.diag(P)[iv:iv + 3]))
    out = np.array(out)
    t_imu = sim.imu_times
    still = np.linalg.norm(sim.get_states(t_imu)[:, 8:11], axis=1) < 1e-3
    return out, t_imu, still, vio, sim


# columns of _run_crop's rows: t, p(3), zupt, v(3), b_g(3), P_bg (3x3 row-major), P_vv diagonal
CROP_V, CROP_BG, CROP_PBG, CROP_PVV = slice(5, 8), slice(8, 11), slice(11, 20), slice(20, 23)


@pytest.fixture(scope="module")
def crop_runs(tmp_path_factory):
    """The crop of udel_gore_zupt.txt with the default ZUPT and without it (run once)."""
    if not (DATA / "trajectories" / "udel_gore_zupt.txt").exists():
        pytest.skip("workspace data (udel_gore_zupt.txt) not available")
    d = tmp_path_factory.mktemp("zupt_crop")
    return _run_crop(d, True), _run_crop(d, False)


def _stretch(still, t_imu):
    edges = np.flatnonzero(np.diff(still.astype(int)))
    assert len(edges) == 2  # the crop holds one stationary stretch
    return t_imu[edges[0] + 1], t_imu[edges[1]]


def test_simulated_stationary_stretch(crop_runs):
    (on, t_imu, still, vio, _), (off, *_) = crop_runs
    # the crop holds one stationary stretch of about 10 s
    edges = np.flatnonzero(np.diff(still.astype(int)))
    assert len(edges) == 2
    t0, t1 = t_imu[edges[0] + 1], t_imu[edges[1]]
    assert 9.0 < t1 - t0 < 11.5
    inside = (on[:, 0] >= t0) & (on[:, 0] <= t1)
    zupt = on[:, 4].astype(bool)
    assert zupt[inside].mean() > 0.9
    assert not zupt[~inside].any()
    first = np.flatnonzero(inside & zupt)[0]
    k = np.flatnonzero(inside)
    # held at rest: after the first ZUPT the estimate moves less than 1 cm
    held = np.linalg.norm(on[first:k[-1] + 1, 1:4] - on[first, 1:4], axis=1).max()
    assert held < 0.01
    # over the whole stretch (with the one-off correction when the stop is first seen)
    whole = np.linalg.norm(on[k, 1:4] - on[k[0], 1:4], axis=1).max()
    StateHelper.check_covariance(vio.state, "after the run", full=True)
    k_off = np.flatnonzero((off[:, 0] >= t0) & (off[:, 0] <= t1))
    drift_off = np.linalg.norm(off[k_off[-1], 1:4] - off[k_off[0], 1:4])
    assert whole < 0.03 and drift_off > 0.05 > 2 * whole


def test_simulated_stretch_informs_the_state(crop_runs):
    """What a stationary stretch must teach the filter (issue 17 item 4), on the same crop:

    - gyro bias: at the end of the stretch its covariance is at most what the gyro readings
      alone give (reference: a 3x3 Kalman filter on b_g only, plain NumPy, from the filter's
      covariance after the first ZUPT image: per image the bias random walk over the window,
      then the readings' information ``T_w / sigma_w^2 I``; the other rows can only add), and
      the true error is consistent with it (NEES below the 99.9 % chi2(3) bound);
    - velocity: std at most ``velocity_sigma`` (1 mm/s), error within 4 std;
    - the whole crop: position RMSE against the truth below the run without ZUPT (both start
      from the true state), and the estimate does not walk away from the truth at rest (error
      at the last rest image at most the one at the first + 1 cm).
    """
    from scipy.stats import chi2 as chi2_dist
    from openvins_py.update.updater_zupt import DEFAULT_VELOCITY_SIGMA
    (on, t_imu, still, vio, sim), (off, *_) = crop_runs
    t0, t1 = _stretch(still, t_imu)
    zupt = on[:, 4].astype(bool)
    k = np.flatnonzero(zupt & (on[:, 0] >= t0) & (on[:, 0] <= t1))
    assert k.size > 80 and np.all(np.diff(k) == 1)
    noises = vio.options.imu_noises
    P = on[k[0], CROP_PBG].reshape(3, 3)
    for j in k[1:]:
        T_w = on[j, 0] - on[j - 1, 0]
        P = P + noises.sigma_wb ** 2 * T_w * np.eye(3)
        P = np.linalg.inv(np.linalg.inv(P) + T_w / noises.sigma_w ** 2 * np.eye(3))
    P_end = on[k[-1], CROP_PBG].reshape(3, 3)
    assert np.all(np.diag(P_end) <= 1.05 * np.diag(P)), (np.diag(P_end), np.diag(P))
    truth = sim.get_states(on[k[-1]:k[-1] + 1, 0])[0]
    e_bg = on[k[-1], CROP_BG] - truth[11:14]
    assert float(e_bg @ np.linalg.solve(P_end, e_bg)) < chi2_dist.ppf(0.999, 3)
    v_std = np.sqrt(on[k[-1], CROP_PVV])
    assert np.all(v_std <= DEFAULT_VELOCITY_SIGMA)
    assert np.all(np.abs(on[k[-1], CROP_V] - truth[8:11]) < 4 * v_std)
    p_true_on = sim.get_states(on[:, 0])[:, 5:8]
    p_true_off = sim.get_states(off[:, 0])[:, 5:8]
    rmse = lambda rows, p_true: np.sqrt(np.mean(np.sum((rows[:, 1:4] - p_true) ** 2, axis=1)))
    assert rmse(on, p_true_on) < rmse(off, p_true_off)
    err = np.linalg.norm(on[k, 1:4] - p_true_on[k], axis=1)
    assert err[-1] <= err[0] + 0.01
