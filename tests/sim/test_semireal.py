"""Semi-real recordings (issue 14): the real euroc_micro IMU and ground truth with simulated
tracks, and SLAM consistency on them."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from openvins_py.cli.make_semireal import main as make_main
from openvins_py.datasets.euroc import EurocDataset
from openvins_py.datasets.recording import load_recording
from openvins_py.sim.semireal import SemirealError, SemirealOptions, make_semireal
from openvins_py.utils.quat_ops import quat_2_rot

DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
EUROC = DATA / "euroc_micro"
CONFIG = DATA / "openvins_configs" / "euroc_mav" / "estimator_config.yaml"

pytestmark = pytest.mark.skipif(not (EUROC / "mav0").is_dir() or not CONFIG.is_file(),
                                reason="workspace data (../shared/data) not present")


@pytest.fixture(scope="module")
def stereo_rec(tmp_path_factory):
    out = tmp_path_factory.mktemp("semireal") / "rec"
    info = make_semireal(EUROC, out, SemirealOptions(cams=2, seed=3, duration=3.0))
    return load_recording(out), info


def _frames_of_ids(tracks):
    """``{feature id: sorted frame indices}`` of one camera."""
    out = {}
    for k in range(len(tracks)):
        _, ids, _ = tracks.frame(k)
        for i in ids.tolist():
            out.setdefault(i, []).append(k)
    return out


def test_recording_has_the_real_imu_and_ground_truth(stereo_rec):
    rec, info = stereo_rec
    ds = EurocDataset(EUROC, cameras=[0])
    t0 = ds.groundtruth.timestamps_ns[0]
    # frames at the ground-truth rows from 6 s on (euroc_micro's ground truth is 20 Hz)
    assert rec.tracks[0].timestamps_ns[0] == rec.imu_ns[0] == rec.gt_ns[0]
    assert abs((rec.imu_ns[0] - t0) * 1e-9 - 6.0) < 0.05
    # the recording keeps the ground truth's own nanosecond stamps (50 ms +- jitter)
    assert np.all(np.abs(np.diff(rec.tracks[0].timestamps_ns) - 50_000_000) < 1_000_000)
    # the recording stores float64 seconds rounded to ns: at 1.4e9 s that is exact to
    # ~0.25 us, far below the 5 ms IMU period
    rows = np.searchsorted(ds.imu_timestamps_ns, rec.imu_ns - 1000)
    assert np.abs(ds.imu_timestamps_ns[rows] - rec.imu_ns).max() < 1000
    assert np.all(np.diff(rows) == 1)
    np.testing.assert_allclose(rec.imu_w, ds.imu[rows, 1:4], rtol=0, atol=1e-15)
    np.testing.assert_allclose(rec.imu_a, ds.imu[rows, 4:7], rtol=0, atol=1e-13)
    g = np.searchsorted(ds.groundtruth.timestamps_ns, rec.gt_ns - 1000)
    np.testing.assert_allclose(rec.gt_p, ds.groundtruth.p[g], rtol=0, atol=1e-12)
    assert info["num_cameras"] == 2 and rec.num_cameras == 2


def test_pixels_are_the_cv2_projection_of_the_map_plus_1px_noise(stereo_rec):
    """Independent reference: OpenCV's radtan projection of each observation's map point from
    the ground-truth pose; the difference is the added noise (sigma 1 px)."""
    rec, _ = stereo_rec
    pts = rec.feature_map
    gt_by_ns = {int(t): k for k, t in enumerate(rec.gt_ns)}
    for cam, tr in zip(rec.calib_true, rec.tracks):
        R_ItoC = quat_2_rot(np.asarray(cam.q_ItoC, float))
        K = np.array([[cam.intrinsics[0], 0, cam.intrinsics[2]],
                      [0, cam.intrinsics[1], cam.intrinsics[3]], [0, 0, 1.0]])
        err = []
        for k in range(len(tr)):
            _, ids, uv = tr.frame(k)
            g = gt_by_ns[int(tr.timestamps_ns[k])]   # no time shift in the EuRoC files
            R_GtoI = quat_2_rot(rec.gt_q_GtoI[g])
            P = np.array([pts[int(i)] for i in ids])
            p_C = (R_ItoC @ (R_GtoI @ (P - rec.gt_p[g]).T)).T + cam.p_IinC
            assert np.all(p_C[:, 2] > 0.1)
            proj, _ = cv2.projectPoints(p_C, np.zeros(3), np.zeros(3), K,
                                        np.asarray(cam.distortion, float))
            err.append(uv - proj[:, 0, :])
        e = np.concatenate(err)
        # > 3000 samples: the sample std of N(0, 1) is within 0.05 of 1 at far beyond 3 sigma
        assert e.shape[0] > 3000
        assert abs(e.std() - 1.0) < 0.05 and np.abs(e.mean(axis=0)).max() < 0.05


def test_tracks_are_unbroken_runs_and_cam0_keeps_150(stereo_rec):
    rec, info = stereo_rec
    # union over cameras: a track is one run of consecutive frames
    union = {}   # a track id is shared by the cameras
    for tr in rec.tracks:
        for fid, frames in _frames_of_ids(tr).items():
            union.setdefault(fid, set()).update(frames)
    for fid, frames in union.items():
        f = sorted(frames)
        assert f[-1] - f[0] + 1 == len(f), f"track {fid} has a gap"
    counts = [len(rec.tracks[0].frame(k)[1]) for k in range(len(rec.tracks[0]))]
    # new points fill cam0 up to 150; a track cam1 saw first may enter cam0 on top of them
    assert min(counts) >= 150 and 150 <= np.mean(counts) < 153
    assert set(rec.map_ids.tolist()) == set(union) == set(range(info["num_tracks"]))


def test_point_seen_again_gets_a_new_id(tmp_path):
    """Over 40 s the camera comes back to points it has tracked: the same map point then
    appears under a second id, whose frames start after the first id's end."""
    rec_dir = tmp_path / "rec"
    make_semireal(EUROC, rec_dir, SemirealOptions(cams=1, seed=1, duration=40.0, tracks=60))
    rec = load_recording(rec_dir)
    frames = _frames_of_ids(rec.tracks[0])
    _, inv, counts = np.unique(rec.map_points, axis=0, return_inverse=True, return_counts=True)
    again = np.nonzero(counts[inv.reshape(-1)] > 1)[0]
    assert again.size > 0
    by_point = {}
    for j in again:
        by_point.setdefault(int(inv.reshape(-1)[j]), []).append(int(rec.map_ids[j]))
    for ids in by_point.values():
        spans = sorted((frames[i][0], frames[i][-1]) for i in ids)
        for (a0, a1), (b0, b1) in zip(spans, spans[1:]):
            assert b0 > a1 + 1   # it left the view in between


def test_deterministic_per_seed_and_cli(tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    assert make_main([str(EUROC), "--out", str(a), "--seed", "5", "--duration", "1"]) == 0
    assert make_main([str(EUROC), "--out", str(b), "--seed", "5", "--duration", "1"]) == 0
    assert make_main([str(EUROC), "--out", str(c), "--seed", "6", "--duration", "1"]) == 0
    assert (a / "tracks_cam0.csv").read_bytes() == (b / "tracks_cam0.csv").read_bytes()
    assert (a / "map.csv").read_bytes() == (b / "map.csv").read_bytes()
    assert (a / "tracks_cam0.csv").read_bytes() != (c / "tracks_cam0.csv").read_bytes()


def test_bad_arguments_are_one_line_errors(tmp_path, capsys):
    assert make_main([str(tmp_path / "nothing"), "--out", str(tmp_path / "o")]) == 2
    assert make_main([str(EUROC), "--out", str(tmp_path / "o"), "--cams", "3"]) == 2
    assert make_main([str(EUROC), "--out", str(tmp_path / "o"), "--start", "1000"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(e.startswith("make_semireal: ") for e in err)
    with pytest.raises(SemirealError):
        SemirealOptions(tracks=0).check()


def _run(rec_dir, out, settings):
    from openvins_py.cli.common import parse_overrides
    from openvins_py.core.config import load_config
    from openvins_py.runs.recording_run import prepare_recording_options, run_on_recording
    opts = load_config(str(CONFIG), overrides=parse_overrides(settings))
    rec = load_recording(rec_dir)
    prepare_recording_options(opts, rec, "recording")
    s = run_on_recording(opts, rec, str(out))
    assert not s.error
    return s


def test_slam_orientation_nees_stays_near_the_msckf_only_run(tmp_path):
    """Issue 14 regression: 20 s of the real V1_01 IMU (map seed 1), mono, calibration off.
    SLAM landmarks must not make the orientation more overconfident than the MSCKF alone on
    the same recording. Measured: MSCKF-only 10.9, SLAM 14.0 (1.29x); before the fix of the
    anchor-change linearization 17.6 (1.62x). OpenVINS itself gets up to 1.9x with SLAM on
    its full-length runs; the bound 1.5x sits between the fixed and the broken filter."""
    rec_dir = tmp_path / "rec"
    make_semireal(EUROC, rec_dir, SemirealOptions(cams=1, seed=1, duration=20.0))
    # The defaults, innovation monitor on: this recording's real IMU / ground-truth
    # disagreement (the truth's attitude wanders ~1e-3 rad/s about the gyro-integrated one)
    # is no fault, and an alarm's covariance inflation would hide the landmark linearization
    # this test is about.
    base = ["max_cameras=1", "use_stereo=false", "calib_cam_extrinsics=false",
            "calib_cam_intrinsics=false", "calib_cam_timeoffset=false"]
    msckf = _run(rec_dir, tmp_path / "msckf", base + ["max_slam=0"])
    slam = _run(rec_dir, tmp_path / "slam", base + ["max_slam=50"])
    assert msckf.extra["monitor"]["alarms"] == 0 and slam.extra["monitor"]["alarms"] == 0
    assert np.isfinite(msckf.nees_ori) and np.isfinite(slam.nees_ori)
    assert slam.nees_ori <= 1.5 * msckf.nees_ori
    assert slam.nees_pos <= 2.0 * msckf.nees_pos
    assert slam.ate_ori <= msckf.ate_ori   # SLAM helps orientation here (0.54 vs 0.85 deg)


def test_perturbed_start_is_one_draw_from_the_start_covariance(stereo_rec, tmp_path, monkeypatch):
    """``run_on_recording(start_error_seed=s)`` starts from the truth moved by one draw of
    ``GT_INIT_STD`` from ``default_rng(s)``: orientation (left error), position, velocity and
    biases, drawn in that order (checked against the draws themselves, not the helper);
    without a seed the start is the truth."""
    import openvins_py.runs.recording_run as rr
    from openvins_py.core.config import load_config
    from openvins_py.core.vio_manager import GT_INIT_STD
    rec, _ = stereo_rec
    starts = []
    monkeypatch.setattr(rr, "run_stream", lambda *a, init_state=None, **k: starts.append(init_state))
    opts = rr.prepare_recording_options(load_config(str(CONFIG)), rec, "recording")
    rr.run_on_recording(opts, rec, str(tmp_path / "a"))
    rr.run_on_recording(opts, rec, str(tmp_path / "b"), start_error_seed=1002)
    truth, moved = starts
    np.testing.assert_allclose(truth[1:17], rr.interpolated_truth(rec.gt_states)(float(rec.imu_t[0]))[1:17])
    rng = np.random.default_rng(1002)
    draws = [rng.normal(0.0, GT_INIT_STD[k], 3) for k in ("ori", "pos", "vel", "bg", "ba")]
    # R_moved = exp(-[dtheta]x) R_true (left error), dtheta the rotation draw (to round-off)
    from scipy.spatial.transform import Rotation
    R_rel = quat_2_rot(moved[1:5]) @ quat_2_rot(truth[1:5]).T
    np.testing.assert_allclose(-Rotation.from_matrix(R_rel).as_rotvec(), draws[0], atol=1e-12)
    np.testing.assert_allclose(moved[5:17] - truth[5:17], np.concatenate(draws[1:]), atol=1e-12)


def test_mono_msckf_recovers_from_a_perturbed_start(tmp_path):
    """Issue 14 regression (session 8): map seed 2, mono MSCKF, started from the draw
    ``default_rng(1002)`` of the start covariance (tilt 1.6 / 1.3 sigma, gyro bias ~1 sigma).
    The first window's tracks all reach the oldest clone together; with more of them than
    ``max_msckf_in_update`` (40 of 150), the ones not used must stay for the next images
    (OpenVINS). When they were deleted, the filter dead-reckoned to the next batch, a
    2-feature update moved the gyro bias the wrong way and the run diverged (4 s: ATE
    0.31 m / 6.3 deg; 14 m after 20 s). Measured now: 0.064 m / 2.6 deg (truth start 0.018 m /
    0.39 deg). The bounds sit between the two."""
    rec_dir = tmp_path / "rec"
    make_semireal(EUROC, rec_dir, SemirealOptions(cams=1, seed=2, duration=4.0))
    from openvins_py.cli.common import parse_overrides
    from openvins_py.core.config import load_config
    from openvins_py.runs.recording_run import prepare_recording_options, run_on_recording
    opts = load_config(str(CONFIG), overrides=parse_overrides(
        ["max_cameras=1", "use_stereo=false", "max_slam=0", "calib_cam_extrinsics=false",
         "calib_cam_intrinsics=false", "calib_cam_timeoffset=false"]))
    rec = load_recording(rec_dir)
    prepare_recording_options(opts, rec, "recording")
    s = run_on_recording(opts, rec, str(tmp_path / "run"), start_error_seed=1002)
    assert not s.error
    assert s.ate_pos < 0.15 and s.ate_ori < 4.0
