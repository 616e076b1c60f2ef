"""ArUco tags in the filter: on a short rendered sequence facing a tag wall, the tag corners
become SLAM landmarks that are never marginalized, the MSCKF never sees a tag id, natural ids
stay above the tag range, and the tag updates use up_aruco_*."""
import warnings
from pathlib import Path

import numpy as np

from openvins_py.cli.render_sequence import main as render_main
from openvins_py.core import vio_manager as vm
from openvins_py.core.options import load_config, save_config
from openvins_py.runs.dataset_run import open_euroc, prepare_options, run_euroc
from openvins_py.state.state_helper import StateHelper
from openvins_py.update.updater_msckf import UpdaterMSCKF

REPO = Path(__file__).resolve().parents[2]
EUROC_CFG = REPO / "configs" / "euroc_mav" / "estimator_config.yaml"
# drone_figure8 faces the wall at the room's largest x during its first ~5 s
TRAJ = REPO / "data" / "trajectories" / "drone_figure8.txt"
NUM_ARUCO = 64


def _config(tmp_path):
    """The EuRoC config, cam0 only, images halved (intrinsics and resolution)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        opts = load_config(EUROC_CFG)
    for c in opts.cameras:
        c.intrinsics = np.asarray(c.intrinsics) * 0.5
        c.resolution = (int(c.resolution[0] * 0.5), int(c.resolution[1] * 0.5))
    opts.max_cameras = 1
    opts.sim.sim_traj_path = str(TRAJ)
    return save_config(opts, tmp_path / "cfg")


def test_tag_corners_become_slam_landmarks_that_stay(tmp_path, monkeypatch):
    """4 s of half-resolution (376x240) mono at 10 Hz: ~40 images to render (~10-30 s on a
    loaded 2-core machine), then the filter with KLT + ArUco."""
    cfg = _config(tmp_path)
    seq = tmp_path / "seq"
    assert render_main([str(cfg), "--out", str(seq), "-q", "--duration", "4", "--seed", "2",
                        "--set", "sim_render_aruco_tags=8", "--set", "sim_render_aruco_size=0.5"]) == 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        opts = load_config(Path(cfg) / "estimator_config.yaml" if Path(cfg).is_dir() else cfg,
                           overrides={"use_aruco": True, "num_aruco": NUM_ARUCO,
                                      "downsize_aruco": False, "use_stereo": False,
                                      "max_slam": 10, "up_aruco_sigma_px": 0.7})
        ds = open_euroc(str(seq), opts)
    opts = prepare_options(opts)

    history = []      # per image: the tag corner ids in the state
    msckf_ids = []    # every feature id the MSCKF update was given
    sigmas = []       # pixel variances of the tag corners in the SLAM updates
    orig_cleanup = vm.VioManager._aruco_cleanup
    orig_msckf = UpdaterMSCKF.update

    def cleanup(self):
        st = self.state
        history.append({f for f in st.features_SLAM if StateHelper.is_aruco_feature(st, f, True)})
        orig_cleanup(self)

    def msckf(self, state, feats):
        msckf_ids.extend(f.featid for f in feats)
        return orig_msckf(self, state, feats)
    monkeypatch.setattr(vm.VioManager, "_aruco_cleanup", cleanup)
    monkeypatch.setattr(UpdaterMSCKF, "update", msckf)
    s = run_euroc(opts, ds, str(tmp_path / "run"), None, None, "groundtruth", quiet=True)
    assert not s.error and s.frames >= 30
    vio = s.extra["vio"]
    st = vio.state
    for f in st.features_SLAM:
        sigmas.append(vio.updater_slam._opts(st, f).sigma_pix if f < 4 * NUM_ARUCO else None)

    # tag corners entered the state and none ever left it (they are kept when out of view)
    assert history and len(history[-1]) >= 8
    for before, after in zip(history, history[1:]):
        assert before <= after
    # they do not count against max_slam: the natural landmarks still fill their 10 places
    natural = [f for f in st.features_SLAM if f >= 4 * NUM_ARUCO]
    assert 0 < len(natural) <= 10
    assert len(st.features_SLAM) > 10
    # ids: tags below 4 num_aruco, KLT from 4 num_aruco + 10; the MSCKF only sees KLT tracks
    assert all(f < 4 * NUM_ARUCO for f in history[-1])
    assert msckf_ids and min(msckf_ids) >= 4 * NUM_ARUCO + 10
    # the tag landmarks use the up_aruco_* options
    assert {x for x in sigmas if x is not None} == {0.7}
    # started from the truth, 4 s keep the pose within centimetres (a smoke bound: it fails on
    # a broken tag path, e.g. corners initialized at wrong depths)
    assert s.ate_pos < 0.1 and s.ate_ori < 2.0


def test_feature_tracks_refuse_use_aruco(capsys, tmp_path):
    """The simulator gives tracks, not images: with use_aruco it is refused in one line."""
    from openvins_py.cli.run_simulation import main as sim_main
    rc = sim_main([str(EUROC_CFG), "--traj", str(TRAJ), "--duration", "0.5", "--out", str(tmp_path / "x"),
                   "--set", "use_aruco=true", "-q"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("run_simulation: use_aruco:")
    assert not (tmp_path / "x" / "estimate.txt").exists()
