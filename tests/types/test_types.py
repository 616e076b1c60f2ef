"""Estimator variables: updates, sub-variable consistency, landmark representations."""
import numpy as np
import pytest

from openvins_py.state.options import FEATURE_REPRESENTATIONS
from openvins_py.types import IMU, JPLQuat, Landmark, PoseJPL, Vec
from openvins_py.utils.quat_ops import exp_so3, quat_2_rot, quat_from_small_angle, \
    quat_multiply, rot_2_quat, skew_x


def _rand_quat(rng):
    return rot_2_quat(exp_so3(rng.normal(size=3)))


def test_vec_update_clone_and_readonly():
    v = Vec(4)
    v.set_value([1, 2, 3, 4])
    v.update(np.array([0.5, 0, 0, -1]))
    np.testing.assert_array_equal(v.value, [1.5, 2, 3, 3])
    np.testing.assert_array_equal(v.fej, [0, 0, 0, 0])  # update never touches fej
    v.set_local_id(7)
    c = v.clone()
    assert c.id == 7 and c is not v
    c.update(np.ones(4))
    np.testing.assert_array_equal(v.value, [1.5, 2, 3, 3])
    with pytest.raises(ValueError):
        v.value[0] = 3.0  # read-only: changes must go through set_value/update
    with pytest.raises(ValueError, match="dx must have 4"):
        v.update(np.ones(3))
    with pytest.raises(ValueError, match="expected 4"):
        v.set_value(np.ones(5))


def test_jplquat_left_update_and_rot():
    rng = np.random.default_rng(1)
    q = JPLQuat()
    q0 = _rand_quat(rng)
    q.set_value(q0)
    q.set_fej(q0)
    dtheta = np.array([1e-4, -2e-4, 3e-4])
    q.update(dtheta)
    # update() calls these same two functions on the same inputs: equal to the last bit
    np.testing.assert_allclose(q.value, quat_multiply(quat_from_small_angle(dtheta), q0), atol=1e-15)
    # Left error: R = (I - [dtheta]x) R_hat to first order.
    np.testing.assert_allclose(q.Rot(), (np.eye(3) - skew_x(dtheta)) @ quat_2_rot(q0), atol=1e-7)
    np.testing.assert_allclose(q.Rot_fej(), quat_2_rot(q0), atol=1e-15)
    np.testing.assert_allclose(q.Rot(), quat_2_rot(q.value), atol=1e-15)


def test_pose_subvariables_consistent():
    rng = np.random.default_rng(2)
    pose = PoseJPL()
    val = np.concatenate([_rand_quat(rng), rng.normal(size=3)])
    pose.set_value(val)
    pose.set_fej(val)
    pose.set_local_id(10)
    assert (pose.q().id, pose.p().id) == (10, 13)
    dx = 1e-3 * rng.normal(size=6)
    pose.update(dx)
    np.testing.assert_allclose(pose.quat(), quat_multiply(quat_from_small_angle(dx[:3]), val[:4]))
    np.testing.assert_allclose(pose.pos(), val[4:] + dx[3:])
    np.testing.assert_array_equal(pose.value, np.concatenate([pose.q().value, pose.p().value]))
    np.testing.assert_allclose(pose.fej, val)
    assert pose.check_if_subvariable(pose.q()) is pose.q()
    assert pose.check_if_subvariable(pose.p()) is pose.p()
    assert pose.check_if_subvariable(PoseJPL().q()) is None
    c = pose.clone()
    assert c.id == 10 and c.q().id == 10 and c.p().id == 13 and c.q() is not pose.q()
    np.testing.assert_array_equal(c.value, pose.value)
    pose.set_local_id(-1)
    assert pose.q().id == -1 and pose.p().id == -1


def test_imu_subvariables_consistent():
    rng = np.random.default_rng(3)
    imu = IMU()
    val = np.concatenate([_rand_quat(rng), rng.normal(size=12)])
    imu.set_value(val)
    imu.set_fej(val)
    imu.set_local_id(0)
    ids = [imu.pose().id, imu.q().id, imu.p().id, imu.v().id, imu.bg().id, imu.ba().id]
    assert ids == [0, 0, 3, 6, 9, 12]
    dx = 1e-3 * rng.normal(size=15)
    imu.update(dx)
    np.testing.assert_allclose(imu.quat(), quat_multiply(quat_from_small_angle(dx[:3]), val[:4]))
    np.testing.assert_allclose(imu.value[4:], val[4:] + dx[3:])
    parts = np.concatenate([imu.pose().value, imu.v().value, imu.bg().value, imu.ba().value])
    np.testing.assert_array_equal(imu.value, parts)
    np.testing.assert_array_equal(imu.pose().value, np.concatenate([imu.q().value, imu.p().value]))
    np.testing.assert_array_equal(imu.vel(), imu.value[7:10])
    np.testing.assert_array_equal(imu.bias_g(), imu.value[10:13])
    np.testing.assert_array_equal(imu.bias_a(), imu.value[13:16])
    np.testing.assert_allclose(imu.fej, val)
    np.testing.assert_allclose(imu.Rot(), quat_2_rot(imu.quat()))
    np.testing.assert_allclose(imu.Rot_fej(), quat_2_rot(val[:4]))
    for sub in (imu.pose(), imu.q(), imu.p(), imu.v(), imu.bg(), imu.ba()):
        assert imu.check_if_subvariable(sub) is sub
    assert imu.check_if_subvariable(Vec(3)) is None
    c = imu.clone()
    c.update(np.ones(15) * 1e-2)
    np.testing.assert_array_equal(imu.value, parts)  # deep copy
    assert c.ba().id == 12
    imu.set_local_id(30)
    assert [imu.p().id, imu.v().id, imu.bg().id, imu.ba().id] == [33, 36, 39, 42]


@pytest.mark.parametrize("rep", FEATURE_REPRESENTATIONS)
def test_landmark_round_trip(rep):
    rng = np.random.default_rng(4)
    for _ in range(50):
        p = rng.normal(size=3) * 3.0
        if rep.startswith("ANCHORED"):
            p[2] = abs(p[2]) + 0.5  # in front of the anchor camera
        lm = Landmark(rep, featid=5)
        assert lm.size == (1 if rep == "ANCHORED_INVERSE_DEPTH_SINGLE" else 3)
        lm.set_from_xyz(p, isfej=False)
        lm.set_from_xyz(p, isfej=True)
        np.testing.assert_allclose(lm.get_xyz(False), p, rtol=0, atol=1e-9 * np.linalg.norm(p))
        np.testing.assert_allclose(lm.get_xyz(True), p, rtol=0, atol=1e-9 * np.linalg.norm(p))


def test_landmark_parameter_formulas():
    lm = Landmark("GLOBAL_FULL_INVERSE_DEPTH")
    theta, phi, rho = 0.3, 1.1, 0.25
    lm.set_value([theta, phi, rho])
    expect = np.array([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)]) / rho
    np.testing.assert_allclose(lm.get_xyz(), expect, rtol=1e-14)
    lm = Landmark("ANCHORED_MSCKF_INVERSE_DEPTH")
    lm.set_value([0.2, -0.1, 0.5])
    np.testing.assert_allclose(lm.get_xyz(), [0.4, -0.2, 2.0], rtol=1e-14)
    lm = Landmark(1)
    assert lm.feat_representation == "ANCHORED_INVERSE_DEPTH_SINGLE"
    lm.set_from_xyz([1.0, 2.0, 2.0])
    np.testing.assert_allclose(lm.bearing_single, [1 / 3, 2 / 3, 2 / 3])
    np.testing.assert_allclose(lm.value, [1 / 3])
    lm.update(np.array([1 / 6]))  # depth 3 -> 2 along the fixed bearing
    np.testing.assert_allclose(lm.get_xyz(), np.array([1.0, 2.0, 2.0]) * 2 / 3)


def test_landmark_validation():
    with pytest.raises(ValueError, match="unknown feature representation"):
        Landmark("GLOBAL_XYZ")
    lm = Landmark("GLOBAL_3D")
    lm.feat_representation = "ANCHORED_3D"
    with pytest.raises(ValueError, match="needs size 1"):
        lm.feat_representation = "ANCHORED_INVERSE_DEPTH_SINGLE"
    with pytest.raises(ValueError, match="finite"):
        lm.set_from_xyz([np.nan, 0, 1])
    lm.uv_zero[:] = [3, 4]
    lm.should_marg = True
    c = lm.clone()
    assert c.feat_representation == "ANCHORED_3D" and c.should_marg
    c.uv_zero[0] = 0
    assert lm.uv_zero[0] == 3
