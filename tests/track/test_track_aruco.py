"""ArUco tracker: rendered tags are found at the projections of their true corners (with and
without downsizing), ids are 4 t + k, masks drop corners, and natural-feature ids start above
the tag range."""
import numpy as np
import pytest

from openvins_py.cam.models import CamRadtan
from openvins_py.sim import render_kernels as rk
from openvins_py.sim.options import SimOptions
from openvins_py.sim.render import RenderCamera, build_scene
from openvins_py.track import TrackAruco, TrackerOptions, TrackKLT, aruco_feature_ids
from openvins_py.track.track_descriptor import TrackDescriptor
from openvins_py.utils.sensor_calib import CameraCalib

CALIB = CameraCalib(model="radtan", intrinsics=np.array([458.654, 457.296, 367.215, 248.375]),
                    distortion=np.array([-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]),
                    resolution=(752, 480))


# A bare room (no boxes) with six 0.25 m tags; coarse texels keep the scene build fast.
_SCENE = SimOptions(sim_render_num_boxes=0, sim_render_room_margin=1.0, sim_render_floor_below=1.5,
                    sim_render_texel_size=0.02, sim_render_seed=4, sim_render_aruco_tags=6,
                    sim_render_aruco_size=0.25, sim_render_ambient=0.4, sim_render_diffuse=0.6)


@pytest.fixture(scope="module")
def tag_views():
    return render_tag_views()


def render_tag_views():
    """Three rendered views of a wall with tags 0..5: ``(scene, camera, [(R, p, image)])``.
    Views: 2.5 m straight on, 2 m from 25 degrees to the side, 3.5 m rolled by 15 degrees."""
    sc = build_scene(_SCENE, np.zeros((2, 3)))
    cam = RenderCamera(CALIB)
    # camera looking along +x at the tag wall (x = xmax), image "down" = -z
    R0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

    def rot_z(a):  # world yaw
        c, s = np.cos(a), np.sin(a)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def rot_cam_z(a):  # roll about the optical axis (camera z)
        c, s = np.cos(a), np.sin(a)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    xw = sc.room[3]
    views = []
    for R, p in ((R0, [xw - 2.5, 0.0, 0.0]),
                 (R0 @ rot_z(np.radians(25.0)).T, [xw - 2.0, -0.9, 0.1]),
                 (rot_cam_z(np.radians(15.0)) @ R0, [xw - 3.5, 0.2, -0.1])):
        R, p = np.asarray(R, float), np.asarray(p, float)
        rad = np.empty((cam.height, cam.width), np.float32)
        rk.render_radiance(cam.rays, cam.ang, cam.vig, R[None].copy(), p[None].copy(), sc.quads,
                           sc.groups, sc.texdata, sc.tex_levels, sc.tex_nlev, sc.light, sc.ambient,
                           sc.diffuse, rad)
        img = np.clip(rad * 255.0 + 0.5, 0, 255).astype(np.uint8)
        views.append((R, p, img))
    return sc, cam, views


def _camera():
    return CamRadtan(CALIB.intrinsics, CALIB.distortion, CALIB.resolution)


def _truth(sc, cam, R, p, inside_only=False):
    """``{feature id: true pixel}`` of the tag corners (``inside_only``: of the tags whose four
    corners are at least 3 px inside the image)."""
    out = {}
    for t, corners in sc.tags:
        uv = cam.project(corners, R, p)
        if inside_only and not (np.all(uv >= 3.0) and np.all(uv[:, 0] <= CALIB.resolution[0] - 4)
                                and np.all(uv[:, 1] <= CALIB.resolution[1] - 4)):
            continue
        for k in range(4):
            out[4 * t + k] = uv[k]
    return out


@pytest.mark.parametrize("downsize", [False, True])
def test_rendered_tags_are_detected_at_their_true_corners(tag_views, downsize):
    sc, rcam, views = tag_views
    tr = TrackAruco([_camera()], TrackerOptions(use_aruco=True, num_aruco=1024,
                                                downsize_aruco=downsize, histogram_method="NONE"))
    errors = []
    for i, (R, p, img) in enumerate(views):
        tr.feed_monocular(0.1 * i, img, 0)
        ids, uv, uvn = tr.last_observations()[0]
        truth = _truth(sc, rcam, R, p)
        # every tag inside the image (28-60 px tags) must be found; 5 or 6 tags per view
        inside = _truth(sc, rcam, R, p, inside_only=True)
        assert len(inside) >= 20
        assert set(inside) <= set(ids.tolist()) <= set(truth), f"view {i}"
        err = np.array([np.linalg.norm(uv[j] - truth[int(f)]) for j, f in enumerate(ids)])
        errors.append(err)
        # normalized coordinates are the camera model's undistortion of the raw pixels
        np.testing.assert_allclose(uvn, _camera().undistort(uv), atol=1e-9)
    err = np.concatenate(errors)
    # Hard tag edges are rendered without anti-aliasing (one ray per pixel): the edge lines
    # are quantized to pixels, so a sub-pixel corner carries ~0.1-0.3 px error (measured rms
    # 0.24 px, max 0.34 px over the 68 corners, both modes); a half-pixel convention offset or
    # a wrong corner order (tens of pixels) exceeds 0.6 px, an unrefined corner ~1-3 px.
    assert err.max() < 0.6, err.max()
    assert err.mean() < 0.3, err.mean()


def test_downsized_corners_map_back_without_bias(tag_views):
    """Without refinement, the corners found on the pyrDown half image and mapped back by
    ``x_full = 2 x_half`` are unbiased (a pixel-area convention, ``2 x + 0.5``, would be off
    by half a pixel in both axes)."""
    sc, rcam, views = tag_views
    tr = TrackAruco([_camera()], TrackerOptions(use_aruco=True, downsize_aruco=True,
                                                histogram_method="NONE"), refine=False)
    d = []
    for R, p, img in views:
        ids, corners = tr.detect(img)
        truth = _truth(sc, rcam, R, p)
        uv = corners.reshape(-1, 2)
        fid = aruco_feature_ids(ids)
        d.append(np.array([truth[int(f)] for f in fid]) - uv)
    bias = np.concatenate(d).mean(axis=0)
    # mean residual over ~70 corners (each ~1.5 px rms unrefined, so the mean is good to
    # ~0.2 px): under 0.25 px, half of the 0.5 px a wrong convention would give
    assert np.all(np.abs(bias) < 0.25), bias


def test_ids_limits_and_masks(tag_views):
    sc, rcam, views = tag_views
    R, p, img = views[0]
    # tags >= num_aruco are ignored
    tr = TrackAruco([_camera()], TrackerOptions(use_aruco=True, num_aruco=3, histogram_method="NONE"))
    tr.feed_monocular(0.0, img, 0)
    ids = tr.last_observations()[0][0]
    assert sorted(ids.tolist()) == list(range(12))
    # a mask over the left half of the image removes the corners there
    mask = np.zeros(img.shape, np.uint8)
    mask[:, :376] = 255
    tr = TrackAruco([_camera()], TrackerOptions(use_aruco=True, histogram_method="NONE"))
    tr.feed(0.0, {0: img}, masks={0: mask})
    ids, uv, _ = tr.last_observations()[0]
    assert ids.size > 0 and np.all(uv[:, 0] >= 375.5)
    assert ids.size < len(_truth(sc, rcam, R, p))
    # time must increase, as for the other trackers
    with pytest.raises(ValueError):
        tr.feed_monocular(0.0, img, 0)
    # a stereo pair: each camera on its own, the tag id is the association
    tr = TrackAruco([_camera(), _camera()], TrackerOptions(use_aruco=True, histogram_method="NONE"))
    tr.feed(0.0, {0: img, 1: img}, stereo=True)
    obs = tr.last_observations()
    assert sorted(obs) == [0, 1] and obs[0][0].size >= 20
    np.testing.assert_array_equal(obs[0][0], obs[1][0])


@pytest.mark.parametrize("cls", [TrackKLT, TrackDescriptor])
def test_natural_feature_ids_start_above_the_tag_range(tag_views, cls):
    _, _, views = tag_views
    img = views[0][2]
    for num_aruco in (1, 1024):
        opts = TrackerOptions(use_aruco=True, num_aruco=num_aruco)
        tr = cls([_camera()], opts)
        tr.feed_monocular(0.0, img, 0)
        ids = tr.last_observations()[0][0]
        assert ids.size > 20
        assert ids.min() >= 4 * num_aruco  # tag corners use [0, 4 num_aruco)
    # without tags the ids start at 1 as before
    tr = cls([_camera()], TrackerOptions())
    tr.feed_monocular(0.0, img, 0)
    assert tr.last_observations()[0][0].min() == 1
