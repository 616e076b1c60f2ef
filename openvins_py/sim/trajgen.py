"""Synthetic motion profiles for the simulator (the project's default trajectories).

Each generator returns ``(times, p_IinG (N,3), q_GtoI (N,4) JPL)`` sampled at ``rate`` Hz,
deterministic for a given seed. Motions are smooth sums of sinusoids (analytic derivatives), so
the spline built on them has bounded, continuous accelerations.

Body frame: as the EuRoC / rpng_sim IMUs, with the camera looking along the IMU z axis and the
image "up" along IMU x: body x = up, body z = forward, body y = right.

Both profiles start with ``rest`` seconds at rest, then speed up along a smooth (C^3) time warp
over ``ramp`` seconds, which gives a stationary stretch for static initialization while the
simulator's ``sim_distance_threshold`` skips it.
"""
import numpy as np

from ..utils.quat_ops import rot_2_quat

__all__ = ["handheld_walk", "drone_figure8", "motion_stats"]

# Body axes expressed in the navigation frame (x forward, y left, z up): columns x_b, y_b, z_b.
_NAV_TO_BODY = np.array([[0.0, 0.0, 1.0],
                         [0.0, -1.0, 0.0],
                         [1.0, 0.0, 0.0]])
_G_UP = np.array([0.0, 0.0, 9.81])


class _Harmonics:
    """``f(s) = sum_k amp_k sin(2 pi freq_k s + phase_k)`` with its first two derivatives."""

    def __init__(self, amp, freq, phase, offset=0.0):
        self.amp = np.atleast_1d(np.asarray(amp, float))
        self.omega = 2.0 * np.pi * np.atleast_1d(np.asarray(freq, float))
        self.phase = np.atleast_1d(np.asarray(phase, float))
        self.offset = float(offset)

    def __call__(self, s, order=0):
        arg = np.outer(s, self.omega) + self.phase
        if order == 0:
            return self.offset + np.sin(arg) @ self.amp
        if order == 1:
            return np.cos(arg) @ (self.amp * self.omega)
        return -np.sin(arg) @ (self.amp * self.omega ** 2)


def _time_warp(t, rest, ramp):
    """Warped time ``s(t)`` with ``s' = 0`` during ``rest``, smootherstep up to 1 over ``ramp``.
    Returns ``(s, ds/dt, d2s/dt2)``."""
    tau = np.clip((t - rest) / ramp, 0.0, 1.0)
    s = np.where(t < rest + ramp, ramp * (tau ** 6 - 3 * tau ** 5 + 2.5 * tau ** 4),
                 0.5 * ramp + (t - rest - ramp))
    ds = 6 * tau ** 5 - 15 * tau ** 4 + 10 * tau ** 3
    dds = np.where((t > rest) & (t < rest + ramp), 30 * tau ** 2 * (1 - tau) ** 2 / ramp, 0.0)
    return s, ds, dds


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((a.size, 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return R


def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((a.size, 3, 3))
    R[:, 0, 0], R[:, 0, 2], R[:, 2, 0], R[:, 2, 2], R[:, 1, 1] = c, s, -s, c, 1.0
    return R


def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((a.size, 3, 3))
    R[:, 1, 1], R[:, 1, 2], R[:, 2, 1], R[:, 2, 2], R[:, 0, 0] = c, -s, s, c, 1.0
    return R


def _to_quats(R_ItoG):
    return np.array([rot_2_quat(np.ascontiguousarray(R.T)) for R in R_ItoG])


def _random_harmonics(rng, n, amp_range, period_range):
    amp = rng.uniform(*amp_range, n)
    freq = 1.0 / rng.uniform(*period_range, n)
    phase = rng.uniform(0.0, 2 * np.pi, n)
    return amp, freq, phase


def handheld_walk(seed=1, duration=100.0, rate=20.0, rest=1.0, ramp=3.0):
    """Handheld-like walk: a wandering loop (wobbly ellipse with a drifting centre), heading
    following the walking direction plus look-around yaw, pitch and roll, height changes
    (stairs-like swells) and a small step bob."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(duration * rate)) + 1) / rate
    s, _, _ = _time_warp(t, rest, ramp)
    lap = 40.0
    a, f, ph = _random_harmonics(rng, 3, (0.2, 0.5), (7.0, 16.0))
    b, g, ps = _random_harmonics(rng, 3, (0.2, 0.5), (7.0, 16.0))
    phi0 = rng.uniform(0, 2 * np.pi)
    # Ellipse (6.5 m x 4.5 m, one lap per `lap` s) + slow centre drift + faster wiggles.
    px = _Harmonics(np.r_[6.5, 1.5, a], np.r_[1 / lap, 1 / 110.0, f],
                    np.r_[phi0 + np.pi / 2, rng.uniform(0, 2 * np.pi), ph])
    py = _Harmonics(np.r_[4.5, 1.5, b], np.r_[1 / lap, 1 / 95.0, g],
                    np.r_[phi0, rng.uniform(0, 2 * np.pi), ps])
    pz = _Harmonics([0.3, 0.12, 0.008], [1 / 23.0, 1 / 9.7, 1.8],
                    [rng.uniform(0, 6.28), rng.uniform(0, 6.28), 0.0], offset=1.4)
    pos = np.column_stack([px(s), py(s), pz(s)])
    pos -= pos[0]
    # Look along the loop direction (ellipse + drift), not along each wiggle.
    main_x = _Harmonics(px.amp[:2], px.omega[:2] / (2 * np.pi), px.phase[:2])
    main_y = _Harmonics(py.amp[:2], py.omega[:2] / (2 * np.pi), py.phase[:2])
    heading = np.unwrap(np.arctan2(main_y(s, 1), main_x(s, 1)))
    look_yaw = _Harmonics(*_random_harmonics(rng, 2, (0.15, 0.3), (3.5, 9.0)))(s)
    pitch = _Harmonics(*_random_harmonics(rng, 2, (0.06, 0.12), (2.5, 7.0)), offset=0.08)(s)
    roll = _Harmonics(*_random_harmonics(rng, 2, (0.03, 0.06), (3.0, 8.0)))(s)
    sway = _Harmonics([0.012], [0.9], [0.0])(s)  # side-to-side with each stride
    R_nav = _rot_z(heading + look_yaw) @ _rot_y(pitch) @ _rot_x(roll + sway)
    return t, pos, _to_quats(R_nav @ _NAV_TO_BODY)


def drone_figure8(seed=2, duration=100.0, rate=20.0, rest=1.0, ramp=3.0):
    """Drone figure-eight (Lissajous 1:2) with altitude changes; yaw follows the flight direction
    with an added oscillation; roll/pitch tilt the thrust axis along the acceleration (plus a
    small attitude wobble), as a multirotor does."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(duration * rate)) + 1) / rate
    s, ds, dds = _time_warp(t, rest, ramp)
    period = 25.0
    px = _Harmonics([4.5, 0.4], [1 / period, 1 / 61.0], [0.0, rng.uniform(0, 6.28)])
    py = _Harmonics([2.0, 0.4], [2 / period, 1 / 47.0], [0.0, rng.uniform(0, 6.28)])
    pz = _Harmonics([0.5, 0.2], [1 / 17.0, 1 / 6.5], [rng.uniform(0, 6.28), rng.uniform(0, 6.28)],
                    offset=1.5)
    comps = (px, py, pz)
    pos = np.column_stack([c(s) for c in comps])
    pos -= pos[0]
    d1 = np.column_stack([c(s, 1) for c in comps])
    d2 = np.column_stack([c(s, 2) for c in comps])
    acc = d2 * (ds ** 2)[:, None] + d1 * dds[:, None]
    thrust = acc + _G_UP
    thrust /= np.linalg.norm(thrust, axis=1, keepdims=True)
    yaw = np.unwrap(np.arctan2(d1[:, 1], d1[:, 0]))
    yaw += _Harmonics(*_random_harmonics(rng, 2, (0.15, 0.25), (5.0, 11.0)))(s)
    fwd = np.column_stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)])
    x_nav = fwd - np.sum(fwd * thrust, axis=1, keepdims=True) * thrust
    x_nav /= np.linalg.norm(x_nav, axis=1, keepdims=True)
    y_nav = np.cross(thrust, x_nav)
    R_nav = np.stack([x_nav, y_nav, thrust], axis=2)
    wob_p = _Harmonics(*_random_harmonics(rng, 2, (0.02, 0.04), (2.0, 5.0)))(s)
    wob_r = _Harmonics(*_random_harmonics(rng, 2, (0.02, 0.04), (2.0, 5.0)))(s)
    R_nav = R_nav @ _rot_y(wob_p) @ _rot_x(wob_r)
    return t, pos, _to_quats(R_nav @ _NAV_TO_BODY)


def motion_stats(spline, step=0.01):
    """Speed, angular-rate, acceleration and extent figures of a spline (for reports)."""
    ts = np.arange(spline.start_time, spline.end_time, step)
    k = spline.evaluate(ts)
    speed = np.linalg.norm(k["v_IinG"], axis=1)
    rate = np.linalg.norm(k["w_IinI"], axis=1)
    acc = np.linalg.norm(k["a_IinG"], axis=1)
    p = k["p_IinG"]
    moving = speed > 0.05
    return {
        "duration_s": float(ts[-1] - ts[0]),
        "path_length_m": float(np.sum(speed) * step),
        "speed_mean": float(speed[moving].mean()) if moving.any() else 0.0,
        "speed_p05": float(np.percentile(speed[moving], 5)) if moving.any() else 0.0,
        "speed_max": float(speed.max()),
        "angrate_rms": float(np.sqrt(np.mean(rate ** 2))),
        "angrate_max": float(rate.max()),
        "acc_rms": float(np.sqrt(np.mean(acc ** 2))),
        "acc_max": float(acc.max()),
        "extent_m": [float(x) for x in (p.max(0) - p.min(0))],
    }
