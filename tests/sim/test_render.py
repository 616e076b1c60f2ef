"""Photometric renderer: geometry and texture kernels against closed forms, projection of a
rendered blob against the camera models, determinism, and the EuRoC folder it writes (loaded by
EurocDataset, run through run_euroc)."""
import json
import math
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from openvins_py.cam.models import CamEqui, CamRadtan
from openvins_py.cli.render_sequence import main as render_main
from openvins_py.core.options import load_config, save_config
from openvins_py.datasets.euroc import EurocDataset
from openvins_py.runs.simulation_run import build_simulation
from openvins_py.sim import render_kernels as rk
from openvins_py.sim.render import (RenderCamera, SceneBuilder, TextureAtlas, build_scene)
from openvins_py.utils.sensor_calib import CameraCalib

REPO = Path(__file__).resolve().parents[2]
EUROC_CFG = REPO / "configs" / "euroc_mav" / "estimator_config.yaml"
TRAJ = REPO / "data" / "trajectories" / "handheld_walk.txt"


# ------------------------------------------------------------------------------ geometry
def test_ray_quad_intersection_matches_closed_form():
    rng = np.random.default_rng(3)
    a = np.array([1.0, 0.0, 0.0])
    b = np.array([0.0, math.cos(0.3), math.sin(0.3)])
    n = np.cross(a, b)
    o = np.array([0.5, -1.0, 2.0])
    quad = np.concatenate([o, a, b, n, [2.0, 1.5, 0]])
    hits = 0
    for k in range(400):
        c = rng.normal(0, 1, 3)
        # half of the rays aim near the quad (hits and near misses), half anywhere
        d = (o + rng.uniform(-0.2, 2.2) * a + rng.uniform(-0.2, 1.7) * b - c) if k % 2 else rng.normal(0, 1, 3)
        d /= np.linalg.norm(d)
        t, s, r = rk.intersect_quad(quad, *c, *d)
        # closed form: plane (x - o).n = 0, t = (o - c).n / (d.n), then the edge coordinates
        t_ref = (o - c) @ n / (d @ n)
        p = c + t_ref * d - o
        inside = t_ref > 0 and 0 <= p @ a <= 2.0 and 0 <= p @ b <= 1.5
        if inside:
            hits += 1
            # relative 1e-9: a few roundings of O(1) numbers, divided by |d.n| >= ~1e-3 here
            assert t == pytest.approx(t_ref, rel=1e-9, abs=1e-9)
            assert s == pytest.approx(p @ a, abs=1e-9) and r == pytest.approx(p @ b, abs=1e-9)
        else:
            assert t == np.inf
    assert 100 < hits < 200


def test_room_and_box_casts_hit_the_planes():
    class O:  # minimal options for build_scene
        sim_render_box_min_size = 0.5
        sim_render_box_max_size = 0.5
        sim_render_room_size = np.array([10.0, 8.0, 4.0])
        sim_render_room_margin = 1.0
        sim_render_floor_below = 1.0
        sim_render_texel_size = 0.05
        sim_render_seed = 0
        sim_render_num_boxes = 0
        sim_render_clearance = 0.5
        sim_render_aruco_tags = 0
        sim_render_aruco_size = 0.2
        sim_render_ambient = 0.3
        sim_render_diffuse = 0.7
    sc = build_scene(O, np.zeros((2, 3)))
    x0, y0, z0, x1, y1, z1 = sc.room
    assert (x1 - x0, y1 - y0, z1 - z0) == pytest.approx((10.0, 8.0, 4.0))
    rng = np.random.default_rng(1)
    d = rng.normal(0, 1, (200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    c = np.array([0.3, -0.2, 0.1])
    t, q = sc.cast(c[None], d)
    # inside a box the exit distance is the smallest positive slab distance
    hi, lo = np.array([x1, y1, z1]), np.array([x0, y0, z0])
    t_ref = np.min(np.where(d > 0, (hi - c) / d, (lo - c) / d), axis=1)
    np.testing.assert_allclose(t, t_ref, rtol=1e-12)
    assert np.all(q >= 0)
    # a solid box in front: entry face of the slab test
    sb = SceneBuilder()
    tex = sb.atlas.add(np.ones((4, 4)))
    sb.quad([0, 0, 0], [1, 0, 0], [0, 1, 0], 1.0, 1.0, tex)       # 5 faces are enough here
    for _ in range(4):
        sb.quad([0, 0, 0], [1, 0, 0], [0, 1, 0], 1.0, 1.0, tex)
    sb.group(0, [2.0, -1.0, -1.0, 3.0, 1.0, 1.0], rk.GROUP_SOLID)
    box = sb.build([0, 0, 5], 0.3, 0.7)
    tt, qq = box.cast(np.zeros((1, 3)), np.array([[1.0, 0.1, 0.0], [-1.0, 0.0, 0.0]]) /
                      np.linalg.norm([[1.0, 0.1, 0.0], [1.0, 0.0, 0.0]], axis=1)[:, None])
    assert tt[0] == pytest.approx(2.0 * math.sqrt(1.01), rel=1e-12) and qq[0] == 2   # x- face
    assert qq[1] == -1


# ------------------------------------------------------------------------------ textures
def test_trilinear_lookup_of_a_linear_texture_is_the_linear_function():
    # Level-0 texel (i, j) (centre at (i + 0.5, j + 0.5)) holds f(i, j) = 0.2 + 0.003 i + 0.002 j.
    # A 2x2 box average of a linear function is the function at the new texel centre, so every
    # mip level, and the blend of two levels, reproduce f(u - 0.5, v - 0.5) exactly (away from
    # the clamped border); float32 storage limits agreement to ~1e-7 relative.
    W, H = 128, 64
    jj, ii = np.mgrid[0:H, 0:W]
    img = 0.2 + 0.003 * ii + 0.002 * jj
    atlas = TextureAtlas()
    atlas.add(img)
    data, lev, nlev = atlas.arrays()
    assert nlev[0] == 8 and tuple(lev[0, 1, 1:]) == (64, 32)
    rng = np.random.default_rng(0)
    uv = np.column_stack([rng.uniform(20, W - 20, 300), rng.uniform(20, H - 20, 300)])
    lod = rng.uniform(0.0, 3.0, 300)
    out = np.empty(300)
    rk.sample_textures(data, lev, nlev, 0, uv, lod, out)
    ref = 0.2 + 0.003 * (uv[:, 0] - 0.5) + 0.002 * (uv[:, 1] - 0.5)
    np.testing.assert_allclose(out, ref, atol=2e-6)


def test_mip_levels_average_a_checkerboard():
    # The far (coarse) levels of a 1-texel checkerboard are its mean 0.5 (no aliasing): lod 1
    # already averages every 2x2 block exactly; at lod 0 bilinear at a texel centre is the texel.
    img = ((np.arange(32)[:, None] + np.arange(32)[None, :]) % 2).astype(np.float32)
    atlas = TextureAtlas()
    atlas.add(img)
    data, lev, nlev = atlas.arrays()
    uv = np.array([[3.5, 7.5], [10.2, 4.9], [20.0, 20.0]])
    out = np.empty(3)
    rk.sample_textures(data, lev, nlev, 0, uv, np.full(3, 1.0), out)
    np.testing.assert_allclose(out, 0.5, atol=1e-7)
    rk.sample_textures(data, lev, nlev, 0, uv[:1], np.zeros(1), out[:1])
    assert out[0] == img[7, 3]


# ------------------------------------------------------------------------------ projection
def _blob_scene(p_center, normal_to_cam):
    """A black 0.3 m square facing the camera with a Gaussian blob (sigma 1.5 cm) at its centre."""
    n = normal_to_cam / np.linalg.norm(normal_to_cam)
    a = np.cross(n, [0.0, 0.0, 1.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)            # a x b = n... orientation irrelevant (two-sided)
    side, sig, res = 0.3, 0.015, 256
    x = (np.arange(res) + 0.5) / res * side - side / 2
    g = np.exp(-(x[None, :] ** 2 + x[:, None] ** 2) / (2 * sig ** 2)).astype(np.float32)
    sb = SceneBuilder()
    org = p_center - side / 2 * a - side / 2 * b
    sb.quad(org, a, b, side, side, g)
    sb.group(0)
    return sb.build([0, 0, 0], 1.0, 0.0)        # ambient 1: radiance = albedo


@pytest.mark.parametrize("model", ["radtan", "equidistant"])
def test_rendered_blob_centroid_is_the_model_projection(model):
    if model == "radtan":
        calib = CameraCalib(model="radtan", intrinsics=np.array([458.654, 457.296, 367.215, 248.375]),
                            distortion=np.array([-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]),
                            resolution=(752, 480))
        cam_ref = CamRadtan(calib.intrinsics, calib.distortion, calib.resolution)
    else:
        calib = CameraCalib(model="equidistant",
                            intrinsics=np.array([190.97847715128717, 190.9733070521226, 254.93, 256.89]),
                            distortion=np.array([0.0034823894, 0.0007150348, -0.0020532361, 0.0002029367]),
                            resolution=(512, 512))
        cam_ref = CamEqui(calib.intrinsics, calib.distortion, calib.resolution)
    cam = RenderCamera(calib, vignetting=0.0)
    R = np.eye(3)[None].copy()
    p = np.zeros((1, 3))
    for p_F in (np.array([0.55, -0.35, 2.0]), np.array([-0.2, 0.25, 1.5])):
        scene = _blob_scene(p_F, -p_F)
        rad = np.empty((cam.height, cam.width), np.float32)
        rk.render_radiance(cam.rays, cam.ang, cam.vig, R, p, scene.quads, scene.groups, scene.texdata,
                           scene.tex_levels, scene.tex_nlev, scene.light, scene.ambient, scene.diffuse, rad)
        uv_ref = cam_ref.distort(p_F[:2] / p_F[2])
        u0, v0 = int(round(uv_ref[0])), int(round(uv_ref[1]))
        win = rad[v0 - 25:v0 + 26, u0 - 25:u0 + 26].astype(np.float64)
        w = np.clip(win - 0.01, 0.0, None)        # drop the far tails (the square is finite)
        yy, xx = np.mgrid[v0 - 25:v0 + 26, u0 - 25:u0 + 26]
        cen = np.array([(w * xx).sum() / w.sum(), (w * yy).sum() / w.sum()])
        # The blob spans ~10 px: the camera model's curvature over it shifts the centroid by
        # ~1e-2 px and pixel sampling of a smooth blob by less; 0.1 px is well below a pixel.
        np.testing.assert_allclose(cen, uv_ref, atol=0.1)
        assert win.max() > 0.5                   # the blob is really there


# ------------------------------------------------------------------------------ sequences
def _small_config(tmp_path, scale=0.5, cameras=2):
    """The EuRoC config with images scaled by ``scale`` (intrinsics and resolution)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        opts = load_config(EUROC_CFG)
    for c in opts.cameras:
        c.intrinsics = np.asarray(c.intrinsics) * scale
        c.resolution = (int(c.resolution[0] * scale), int(c.resolution[1] * scale))
    opts.max_cameras = cameras
    opts.sim.sim_traj_path = str(TRAJ)
    return save_config(opts, tmp_path / "cfg")


def _render(cfg, out, *extra):
    return render_main([str(cfg), "--out", str(out), "-q", *extra])


def test_same_seed_same_pngs_other_seed_other_noise(tmp_path):
    cfg = _small_config(tmp_path, scale=0.25, cameras=1)
    args = ("--duration", "0.25", "--seed", "5")
    assert _render(cfg, tmp_path / "a", *args) == 0
    assert _render(cfg, tmp_path / "b", *args) == 0
    assert _render(cfg, tmp_path / "c", "--duration", "0.25", "--seed", "6") == 0
    files = sorted((tmp_path / "a" / "mav0" / "cam0" / "data").glob("*.png"))
    assert len(files) >= 2
    for f in files:
        assert f.read_bytes() == (tmp_path / "b" / "mav0" / "cam0" / "data" / f.name).read_bytes()
        ia = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE).astype(float)
        ic = cv2.imread(str(tmp_path / "c" / "mav0" / "cam0" / "data" / f.name), cv2.IMREAD_GRAYSCALE)
        diff = ia - ic.astype(float)
        assert np.count_nonzero(diff) > 0.5 * diff.size       # other noise everywhere
        # ... but the same scene: the difference is noise of a few DN (read 1.5, shot ~2.5)
        assert abs(diff.mean()) < 0.5 and diff.std() < 6.0


def test_render_folder_loads_and_matches_the_simulator(tmp_path):
    cfg = _small_config(tmp_path, scale=0.25, cameras=2)
    out = tmp_path / "seq"
    assert _render(cfg, out, "--duration", "0.3", "--seed", "3", "--set", "sim_render_aruco_tags=2") == 0
    ds = EurocDataset(out)
    _, sim = build_simulation(cfg, None, 3, 0.3)
    t, w, a = sim.generate_imu()
    # the same IMU readings as run_simulation with this seed (written in full precision)
    np.testing.assert_array_equal(ds.imu[:, 1:4], w)
    np.testing.assert_array_equal(ds.imu[:, 4:7], a)
    np.testing.assert_array_equal(ds.imu_timestamps_ns, np.round(t * 1e9).astype(np.int64))
    assert sorted(ds.cameras) == [0, 1]
    assert len(ds.cameras[0].filenames) == sim.num_frames
    np.testing.assert_array_equal(ds.cameras[1].timestamps_ns, np.round(sim.cam_times * 1e9).astype(np.int64))
    gt = sim.get_states(t)
    np.testing.assert_array_equal(ds.groundtruth.p, gt[:, 5:8])
    np.testing.assert_allclose(ds.groundtruth.q_xyzw, gt[:, 1:5], atol=1e-15)
    cam = ds.make_camera(1)
    np.testing.assert_allclose(cam.calib, sim.true_cameras[1].calib8)
    tags = np.loadtxt(out / "aruco_tags.csv", delimiter=",", comments="#")
    assert tags.shape == (8, 5)
    side = np.linalg.norm(tags[1, 2:] - tags[0, 2:])
    assert side == pytest.approx(0.25, abs=1e-12)
    assert json.loads((out / "render_info.json").read_text())["frames"] == sim.num_frames
    # a second rendering into the same folder replaces the first one (no stale images)
    assert _render(cfg, out, "--duration", "0.15", "--seed", "3") == 0
    assert len(list((out / "mav0" / "cam0" / "data").glob("*.png"))) == len(EurocDataset(out).cameras[0].filenames)


def test_bad_input_exits_2(tmp_path, capsys):
    cfg = _small_config(tmp_path, scale=0.25, cameras=1)
    assert _render(cfg, tmp_path / "x", "--traj", str(tmp_path / "nope.txt")) == 2
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "keep.txt").write_text("mine")
    assert _render(cfg, foreign, "--duration", "0.2") == 2
    assert (foreign / "keep.txt").read_text() == "mine"
    assert _render(cfg, tmp_path / "y", "--set", "sim_render_num_boxes=-1") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert all(line.startswith("render_sequence: ") for line in err) and len(err) == 3


def test_rendered_stereo_sequence_runs_through_run_euroc(tmp_path):
    """3 s of half-resolution (376x240) stereo at 10 Hz: ~60 images to render (~10-30 s on a
    loaded 2-core machine) and 30 stereo frames through KLT + the filter."""
    from openvins_py.cli.run_euroc import main as euroc_main
    cfg = _small_config(tmp_path, scale=0.5, cameras=2)
    out = tmp_path / "seq"
    assert _render(cfg, out, "--duration", "3", "--seed", "1") == 0
    js = tmp_path / "run.json"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = euroc_main([str(cfg), str(out), "--out", str(tmp_path / "run"), "--json", str(js)])
    assert rc == 0
    s = json.loads(js.read_text())
    assert s["frames"] >= 25 and s["stereo"]
    # Started from the truth, 3 s of tracked stereo keep the pose within centimetres (an IMU-only
    # run drifts similarly little, so this is a smoke bound: it fails on broken tracks / frames).
    assert s["ate_pos"] < 0.1 and s["ate_ori"] < 2.0


def test_rendered_aruco_tags_are_detected_at_their_true_corners():
    class O:
        sim_render_box_min_size = 0.5
        sim_render_box_max_size = 0.5
        sim_render_room_size = np.array([10.0, 8.0, 4.0])
        sim_render_room_margin = 1.0
        sim_render_floor_below = 1.5
        sim_render_texel_size = 0.02
        sim_render_seed = 4
        sim_render_num_boxes = 0
        sim_render_clearance = 0.5
        sim_render_aruco_tags = 4
        sim_render_aruco_size = 0.25
        sim_render_ambient = 0.4
        sim_render_diffuse = 0.6
    sc = build_scene(O, np.zeros((2, 3)))
    assert [t for t, _ in sc.tags] == [0, 1, 2, 3]
    calib = CameraCalib(model="radtan", intrinsics=np.array([458.654, 457.296, 367.215, 248.375]),
                        distortion=np.array([-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]),
                        resolution=(752, 480))
    cam = RenderCamera(calib)
    # camera 2.5 m in front of the tag wall (x = xmax), looking along +x, image "down" = -z
    R = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    p = np.array([sc.room[3] - 2.5, 0.0, 0.0])
    rad = np.empty((cam.height, cam.width), np.float32)
    rk.render_radiance(cam.rays, cam.ang, cam.vig, R[None].copy(), p[None].copy(), sc.quads, sc.groups,
                       sc.texdata, sc.tex_levels, sc.tex_nlev, sc.light, sc.ambient, sc.diffuse, rad)
    img = np.clip(rad * 255.0 + 0.5, 0, 255).astype(np.uint8)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_1000), params)
    corners, ids, _ = det.detectMarkers(img)
    assert ids is not None and sorted(ids.ravel().tolist()) == [0, 1, 2, 3]
    for c, i in zip(corners, ids.ravel()):
        true = dict(sc.tags)[int(i)]
        uv = cam.project(true, R, p)
        # sub-pixel refined corners of a ~45 px tag, hard geometric tag edges without
        # anti-aliasing (pixel quantization up to ~0.3 px): half a pixel separates a right
        # corner from a convention offset (0.5 px) or a wrong corner order (tens of pixels)
        np.testing.assert_allclose(c.reshape(4, 2), uv, atol=0.5)
