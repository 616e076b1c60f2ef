"""Stacked feature Jacobians vs central finite differences and an OpenCV projection reference."""
import cv2
import numpy as np
import pytest

from _feature_scenario import _left_perturb, make_scenario, run

from openvins_py.update import representations as rp

ALL_REPS = list(range(6))
EPS = 1e-6


def _h(s, **over):
    """Measurement function h(x) = z - r (the residual's dependence on the state)."""
    return s["uv"].ravel() - run(s, **over).r


def _fd(fun, n, eps=EPS):
    return np.array([(fun(e) - fun(-e)) / (2 * eps) for e in np.eye(n) * eps]).T


def numeric_jacobian(s):
    """Finite-difference H_x (all flags on) and H_f, perturbing along the error conventions."""
    K = s["R_GtoI"].shape[0]
    C = s["R_ItoC"].shape[0]
    blocks = []
    for k in range(K):
        def rot_k(e, k=k):
            R = s["R_GtoI"].copy()
            R[k] = _left_perturb(R[k], e)
            return _h(s, R_GtoI=R)

        def pos_k(e, k=k):
            p = s["p_IinG"].copy()
            p[k] += e
            return _h(s, p_IinG=p)
        blocks += [_fd(rot_k, 3), _fd(pos_k, 3)]
    for c in range(C):
        def rot_c(e, c=c):
            R = s["R_ItoC"].copy()
            R[c] = _left_perturb(R[c], e)
            return _h(s, R_ItoC=R)

        def pos_c(e, c=c):
            p = s["p_IinC"].copy()
            p[c] += e
            return _h(s, p_IinC=p)

        def intr_c(e, c=c):
            cal = s["calib8"].copy()
            cal[c] += e
            return _h(s, calib8=cal)
        blocks += [_fd(rot_c, 3), _fd(pos_c, 3), _fd(intr_c, 8)]

    def time_offset(e):
        # t_d -> t_d + dt moves every clone forward by dt (first-order motion with w, v)
        dt = e[0]
        R = np.stack([_left_perturb(s["R_GtoI"][k], s["w_I"][k] * dt) for k in range(K)])
        p = s["p_IinG"] + s["v_IinG"] * dt
        return _h(s, R_GtoI=R, p_IinG=p)
    blocks.append(_fd(time_offset, 1))
    H_x = np.hstack(blocks)
    H_f = _fd(lambda e: _h(s, lam=s["lam"] + e), s["lam"].size)
    return H_x, H_f


def _assert_close(H, H_ref, rel=1e-7):
    scale = max(1.0, np.abs(H_ref).max())
    err = np.abs(H - H_ref).max()
    assert err < rel * scale, f"max error {err:.3e} vs scale {scale:.3e}"


@pytest.mark.parametrize("models", [(0, 1), (1, 0)])
@pytest.mark.parametrize("rep", ALL_REPS)
def test_full_jacobian_matches_finite_differences(rep, models):
    s = make_scenario(models=models, rep=rep)
    out = run(s)
    K, C, M = 4, 2, s["uv"].shape[0]
    assert out.H_x.shape == (2 * M, 6 * K + C * 14 + 1)
    assert out.H_f.shape == (2 * M, rp.REP_SIZES[rep])
    assert out.all_positive_depth
    H_x_fd, H_f_fd = numeric_jacobian(s)
    for blk in out.layout:
        cols = slice(blk.start, blk.start + blk.width)
        _assert_close(out.H_x[:, cols], H_x_fd[:, cols])
    _assert_close(out.H_f, H_f_fd)
    # every block is exercised (non-zero), the anchor terms included
    for blk in out.layout:
        assert np.abs(out.H_x[:, blk.start:blk.start + blk.width]).max() > 1e-3, blk


def test_residual_matches_opencv_projection():
    s = make_scenario(models=(0, 1), rep=0)
    out = run(s)
    p_FinG = s["p_FinG"]
    pred = np.empty_like(s["uv"])
    for i, (k, c) in enumerate(zip(s["obs_clone"], s["obs_cam"])):
        p_C = s["R_ItoC"][c] @ s["R_GtoI"][k] @ (p_FinG - s["p_IinG"][k]) + s["p_IinC"][c]
        fx, fy, cx, cy, *d = s["calib8"][c]
        Kmat = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
        if s["model_codes"][c] == 0:
            uv, _ = cv2.projectPoints(p_C.reshape(1, 1, 3), np.zeros(3), np.zeros(3), Kmat,
                                      np.array(d))
        else:
            uv, _ = cv2.fisheye.projectPoints(p_C.reshape(1, 1, 3), np.zeros(3), np.zeros(3),
                                              Kmat, np.array(d))
        pred[i] = uv.ravel()
    np.testing.assert_allclose(out.r, (s["uv"] - pred).ravel(), atol=1e-7, rtol=0)


@pytest.mark.parametrize("ext,intr,td", [(False, False, False), (True, False, False),
                                         (False, True, False), (False, False, True),
                                         (True, True, False)])
def test_column_layout_subsets(ext, intr, td):
    s = make_scenario(rep=rp.ANCHORED_MSCKF_INVERSE_DEPTH)
    full = run(s)
    sub = run(s, ext=ext, intr=intr, td=td)
    K, C = 4, 2
    per_cam = 6 * ext + 8 * intr
    assert sub.H_x.shape[1] == 6 * K + C * per_cam + td
    full_blocks = {(b.kind, b.index): b for b in full.layout}
    col = 0
    for b in sub.layout:
        assert b.start == col
        col += b.width
        fb = full_blocks[(b.kind, b.index)]
        np.testing.assert_array_equal(sub.H_x[:, b.start:b.start + b.width],
                                      full.H_x[:, fb.start:fb.start + fb.width])
    assert col == sub.H_x.shape[1]
    np.testing.assert_array_equal(sub.r, full.r)
    np.testing.assert_array_equal(sub.H_f, full.H_f)
    kinds = [b.kind for b in sub.layout]
    assert kinds.count("clone") == K
    assert kinds.count("extrinsic") == (C if ext else 0)
    assert kinds.count("intrinsic") == (C if intr else 0)
    assert kinds.count("timeoffset") == int(td)


def test_first_estimates_change_jacobian_not_residual():
    s = make_scenario(rep=rp.GLOBAL_3D)
    base = run(s)
    R_lin = np.stack([_left_perturb(R, [0.01, -0.02, 0.005]) for R in s["R_GtoI"]])
    p_lin = s["p_IinG"] + 0.05
    fej = run(s, R_GtoI_lin=R_lin, p_IinG_lin=p_lin)
    np.testing.assert_array_equal(fej.r, base.r)
    assert np.abs(fej.H_x[:, :24] - base.H_x[:, :24]).max() > 1e-2
    same = run(s, R_GtoI_lin=s["R_GtoI"].copy(), p_IinG_lin=s["p_IinG"].copy())
    np.testing.assert_array_equal(same.H_x, base.H_x)


def test_negative_depth_is_flagged():
    s = make_scenario(rep=rp.GLOBAL_3D)
    lam = s["lam"].copy()
    lam[2] = -5.0  # behind every camera
    assert not run(s, lam=lam).all_positive_depth


def test_bad_inputs_raise():
    s = make_scenario(rep=rp.GLOBAL_3D)
    with pytest.raises(ValueError, match="valid names"):
        run(s, rep="GLOBAL_XYZ")
    with pytest.raises(ValueError, match="obs_clone"):
        run(s, obs_clone=s["obs_clone"] + 10)
    with pytest.raises(ValueError, match="model_codes"):
        run(s, model_codes=np.array([0, 3]))
    with pytest.raises(ValueError, match="bearing"):
        run(s, rep=rp.ANCHORED_INVERSE_DEPTH_SINGLE, lam=np.array([0.2]), bearing=None)
    with pytest.raises(ValueError, match="p_IinG"):
        run(s, p_IinG=np.zeros((3, 3)))
