"""The camera-loop example of docs/camera_api.md runs as written, on the EuRoC snippet."""
import re
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
DATA = REPO.parent / "shared" / "data" / "euroc_micro"
DOC = REPO / "docs" / "camera_api.md"
needs_data = pytest.mark.skipif(not (DATA / "mav0").is_dir(), reason="workspace EuRoC snippet not available")


def _example():
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
    assert len(blocks) == 1, "docs/camera_api.md must hold one python example"
    return blocks[0]


@needs_data
def test_camera_api_example_runs(capsys, monkeypatch):
    monkeypatch.chdir(REPO)        # the example names the config relative to the repository
    scope = {"DATA": DATA}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        exec(compile(_example(), str(DOC), "exec"), scope)
    out = capsys.readouterr().out
    vio, imu, j = scope["vio"], scope["imu"], scope["j"]
    assert vio.is_initialized
    rows = [ln for ln in out.splitlines() if " p = " in ln]
    assert len(rows) >= 10, out                 # initialized after the 2 s window
    state = vio.get_state()
    assert state.covariance.shape == (15, 15) and state.initialized
    # at rest: the estimate stays within a few cm of where it started
    assert np.linalg.norm(state.p_IinG) < 0.05

    # predict() leaves the filter as it was and extrapolates the IMU (at rest: ~ no motion)
    x0, P0, t0 = vio.state.imu.value.copy(), vio.state.Cov.copy(), vio.state.timestamp
    pred = scope["pred"]
    assert pred.timestamp == pytest.approx(imu[j - 1, 0])
    again = vio.predict(imu[j - 1, 0])
    np.testing.assert_array_equal(vio.state.imu.value, x0)
    np.testing.assert_array_equal(vio.state.Cov, P0)
    assert vio.state.timestamp == t0
    np.testing.assert_array_equal(again.p_IinG, pred.p_IinG)
    dt = pred.timestamp - vio.imu_time()
    assert 0 < dt < 0.1
    # at rest the predicted motion is what the velocity estimate gives, to the IMU noise
    assert np.linalg.norm(pred.p_IinG - (state.p_IinG + state.v_IinG * dt)) < 0.01
    assert pred.covariance.shape == (12, 12)
    np.testing.assert_array_equal(pred.covariance, pred.covariance.T)
    ev = np.linalg.eigvalsh(pred.covariance)
    assert ev.min() > -1e-12 * ev.max()        # a covariance (rounding aside)
    assert vio.predict(vio.imu_time() - 0.01) is None


@needs_data
def test_tracker_normalized_coordinates_reach_the_database():
    """The feature database holds the tracker's normalized coordinates: equal to OpenCV's
    undistortPoints of the raw pixels (radtan) with the filter's current intrinsics."""
    from openvins_py.core.config import load_config
    from openvins_py.core.vio_manager import VioManager
    from openvins_py.datasets.euroc import EurocDataset
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        opts = load_config(REPO / "configs" / "euroc_mav" / "estimator_config.yaml",
                           overrides={"max_cameras": 1})
        ds = EurocDataset(DATA, cameras=[0])
    vio = VioManager(opts)
    t_img = ds.image_times(0)
    for k in range(3):
        assert vio.feed_measurement_camera(t_img[k], {0: ds.load_image(0, k)}) is False
    ids, uv, uvn = vio.tracker.last_observations()[0]
    assert ids.shape[0] > 100
    calib = vio.state.cam_intrinsics[0].value
    fx, fy, cx, cy = calib[0:4]
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, np.asarray(calib[4:8]),
                              criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
                              ).reshape(-1, 2)
    # OpenCV iterates to its own tolerance; 1e-7 normalized ~ 5e-5 px at f = 458 px
    np.testing.assert_allclose(uvn, ref, atol=1e-7)
    db = vio.featdb.get_internal_data()
    for fid, un in zip(ids[:20].tolist(), uvn[:20]):
        f = db[fid]
        np.testing.assert_array_equal(np.asarray(f.uvs_norm[0])[-1], un)
