"""Photometric renderer: grayscale image sequences of a textured room along a trajectory.

A ray caster (kernels in :mod:`openvins_py.sim.render_kernels`) over a static scene of planar
rectangles (quads):

- Scene (:func:`build_scene`): a closed box room around the trajectory's bounding box plus
  ``sim_render_room_margin`` (at least ``sim_render_room_size``; floor ``sim_render_floor_below``
  under the lowest pose), ``sim_render_num_boxes`` axis-aligned boxes/pillars kept
  ``sim_render_clearance`` away from the trajectory, and optionally ``sim_render_aruco_tags``
  ArUco posters (``DICT_6X6_1000``, ids ``0..N-1``) on one wall.
- Every surface has its own deterministic procedural texture (seed ``[sim_render_seed,
  surface index]``): multi-octave value noise, high-contrast disks/ellipses, strokes and
  rectangular posters of random binary blocks, checkers or stripes, at
  ``sim_render_texel_size`` metres per texel, with a mip-map pyramid (trilinear sampling at a
  footprint-dependent level of detail).
- Shading: Lambertian from one point light below the ceiling plus ambient; per-frame
  exposure/gain drift; vignetting; Gaussian read noise and shot noise from a seeded generator
  (``[sim_seed_measurements, camera]``); optional motion blur (``sim_render_exposure_time``:
  average of ``sim_render_blur_samples`` sub-exposures).
- Cameras: the project's own models (:mod:`openvins_py.cam`), every pixel centre ``(col, row)``
  undistorted to a ray once, global shutter, the true Kalibr extrinsics and time offset (an
  image stamped ``t_cam`` shows the pose at IMU time ``t_cam + timeshift_cam_imu``).

The IMU readings, the image times and the ground truth come from :class:`~.simulator.Simulator`
(same spline, same IMU noise as the feature-level simulation with the same seed);
:func:`write_asl` writes them as a EuRoC ASL folder.
"""
import csv
import json
import math
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..cam.models import make_camera
from ..utils.quat_ops import quat_2_rot
from . import render_kernels as _rk

__all__ = ["RenderError", "Scene", "TextureAtlas", "build_scene", "make_texture", "RenderCamera",
           "Renderer", "write_asl", "prepare_output", "ARUCO_DICT", "RENDER_INFO"]

ARUCO_DICT = cv2.aruco.DICT_6X6_1000
# Marker file beside mav0/: marks a folder written by the renderer (safe to clear).
RENDER_INFO = "render_info.json"
MAX_TEXTURE = 2048            # texels per side
MIN_TEXTURE = 16
PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1]
# The ArUco marker bitmap: 6x6 data bits + 1 black border bit per side, plus 1 white cell.
_ARUCO_CELLS = 8
_ARUCO_QUIET = 1
_ARUCO_CELL_PX = 8


class RenderError(ValueError):
    """Bad renderer options or inputs; the message names the key or file."""


# ------------------------------------------------------------------------------ textures
def _pow2(n):
    n = max(MIN_TEXTURE, min(MAX_TEXTURE, int(round(n))))
    return 1 << int(round(math.log2(n)))


def make_texture(rng, width, height, texel):
    """Procedural albedo ``(height, width)`` float32 in [0, 1] of a surface whose texels are
    ``texel`` metres: value noise + disks/ellipses + strokes + posters (sizes in metres, so
    every surface has the same statistics per square metre)."""
    w, h = int(width), int(height)
    img = np.zeros((h, w), np.float32)
    size_m = (w * texel, h * texel)
    for cell, amp in ((1.2, 1.0), (0.45, 0.6), (0.16, 0.45), (0.06, 0.3), (0.025, 0.2)):
        gw = max(2, int(math.ceil(size_m[0] / cell)) + 2)
        gh = max(2, int(math.ceil(size_m[1] / cell)) + 2)
        grid = rng.random((gh, gw)).astype(np.float32)
        img += amp * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
    img -= img.mean()
    img *= 0.22 / max(float(img.std()), 1e-6)
    img += 0.5
    area = size_m[0] * size_m[1]
    px = 1.0 / texel                                   # texels per metre

    def value():
        return float(rng.choice([rng.uniform(0.02, 0.18), rng.uniform(0.82, 0.98)]))

    for _ in range(int(rng.poisson(4.0 * area))):       # disks and ellipses
        c = (int(rng.uniform(0, w)), int(rng.uniform(0, h)))
        ax = (max(2, int(rng.uniform(0.02, 0.2) * px)), max(2, int(rng.uniform(0.02, 0.2) * px)))
        cv2.ellipse(img, c, ax, float(rng.uniform(0, 180)), 0, 360, value(), -1, cv2.LINE_AA)
    for _ in range(int(rng.poisson(2.0 * area))):       # strokes (edges, L-corners)
        p0 = np.array([rng.uniform(0, w), rng.uniform(0, h)])
        length = rng.uniform(0.1, 0.6) * px
        a0 = rng.uniform(0, 2 * math.pi)
        p1 = p0 + length * np.array([math.cos(a0), math.sin(a0)])
        a1 = a0 + rng.choice([-1.0, 1.0]) * rng.uniform(0.6, 2.0)
        p2 = p1 + 0.5 * length * np.array([math.cos(a1), math.sin(a1)])
        pts = np.round(np.stack([p0, p1, p2])).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], False, value(), max(1, int(rng.uniform(0.01, 0.04) * px)), cv2.LINE_AA)
    for _ in range(int(rng.poisson(0.35 * area))):      # posters
        pw = max(4, int(rng.uniform(0.25, 0.9) * px))
        ph = max(4, int(rng.uniform(0.25, 0.9) * px))
        x0 = int(rng.uniform(0, max(1, w - pw)))
        y0 = int(rng.uniform(0, max(1, h - ph)))
        pw, ph = min(pw, w - x0), min(ph, h - y0)
        if pw < 4 or ph < 4:
            continue
        kind = int(rng.integers(3))
        nx, ny = int(rng.integers(3, 9)), int(rng.integers(3, 9))
        if kind == 0:       # random binary blocks
            cells = (rng.random((ny, nx)) < 0.5).astype(np.float32)
        elif kind == 1:     # checkerboard
            cells = ((np.arange(ny)[:, None] + np.arange(nx)[None, :]) % 2).astype(np.float32)
        else:               # stripes
            cells = np.tile((np.arange(nx) % 2).astype(np.float32), (ny, 1))
        lo, hi = rng.uniform(0.03, 0.2), rng.uniform(0.8, 0.97)
        patch = cv2.resize(lo + (hi - lo) * cells, (pw, ph), interpolation=cv2.INTER_NEAREST)
        img[y0:y0 + ph, x0:x0 + pw] = patch
    np.clip(img, 0.0, 1.0, out=img)
    return img


class TextureAtlas:
    """Textures with their mip pyramids in one flat float32 array (see render_kernels)."""

    def __init__(self):
        self._levels = []      # per texture: list of (offset, w, h)
        self._chunks = []
        self._size = 0
        self.images = []       # level-0 images (for inspection and tests)

    def add(self, img):
        """Add a level-0 image ``(h, w)`` (power-of-two sides not required); returns its id."""
        img = np.ascontiguousarray(img, dtype=np.float32)
        if img.ndim != 2 or min(img.shape) < 1:
            raise RenderError(f"texture must be a 2-D image, got shape {img.shape}")
        levels = []
        cur = img
        while True:
            levels.append((self._size, cur.shape[1], cur.shape[0]))
            self._chunks.append(cur.reshape(-1))
            self._size += cur.size
            if (cur.shape[0] == 1 and cur.shape[1] == 1) or len(levels) == _rk.MAX_LEVELS:
                break
            h2, w2 = max(1, cur.shape[0] // 2), max(1, cur.shape[1] // 2)
            c = cur[: 2 * h2 if cur.shape[0] > 1 else 1, : 2 * w2 if cur.shape[1] > 1 else 1]
            if c.shape[0] > 1:
                c = 0.5 * (c[0::2] + c[1::2])
            if c.shape[1] > 1:
                c = 0.5 * (c[:, 0::2] + c[:, 1::2])
            cur = np.ascontiguousarray(c, dtype=np.float32)
        self._levels.append(levels)
        self.images.append(img)
        return len(self._levels) - 1

    def arrays(self):
        """``(texdata, tex_levels, tex_nlev)`` for the kernels."""
        n = len(self._levels)
        lev = np.zeros((max(n, 1), _rk.MAX_LEVELS, 3), np.int64)
        nlev = np.zeros(max(n, 1), np.int64)
        for i, levels in enumerate(self._levels):
            nlev[i] = len(levels)
            for j, l in enumerate(levels):
                lev[i, j] = l
        data = np.concatenate(self._chunks) if self._chunks else np.zeros(1, np.float32)
        return np.ascontiguousarray(data, dtype=np.float32), lev, nlev


# ------------------------------------------------------------------------------ scene
@dataclass
class Scene:
    """Quads + bounding groups + textures + light (see render_kernels for the layout)."""
    quads: np.ndarray
    groups: np.ndarray
    texdata: np.ndarray
    tex_levels: np.ndarray
    tex_nlev: np.ndarray
    light: np.ndarray
    ambient: float = 0.35
    diffuse: float = 0.65
    room: np.ndarray = None                      # [xmin, ymin, zmin, xmax, ymax, zmax]
    boxes: list = field(default_factory=list)    # [xmin, ymin, zmin, xmax, ymax, zmax] each
    tags: list = field(default_factory=list)     # (id, corners (4,3)) ArUco tags
    names: list = field(default_factory=list)    # surface name per quad

    def cast(self, origins, dirs):
        """Nearest hits of rays ``(N,3)``: ``(t (N,), quad index (N,))`` (inf / -1: no hit)."""
        o = np.ascontiguousarray(np.atleast_2d(origins), dtype=np.float64)
        d = np.ascontiguousarray(np.atleast_2d(dirs), dtype=np.float64)
        if o.shape[0] == 1 and d.shape[0] > 1:
            o = np.ascontiguousarray(np.repeat(o, d.shape[0], axis=0))
        t = np.empty(d.shape[0])
        q = np.empty(d.shape[0], np.int64)
        _rk.cast_rays(self.quads, self.groups, o, d, t, q)
        return t, q


class SceneBuilder:
    """Collects quads (with their textures) into bounding groups."""

    def __init__(self):
        self.atlas = TextureAtlas()
        self.quads = []
        self.groups = []
        self.names = []

    def quad(self, origin, a, b, ext_a, ext_b, texture, name=""):
        a = np.asarray(a, float) / np.linalg.norm(a)
        b = np.asarray(b, float) / np.linalg.norm(b)
        if abs(float(a @ b)) > 1e-9:
            raise RenderError("quad edges must be orthogonal")
        n = np.cross(a, b)
        tex = texture if isinstance(texture, (int, np.integer)) else self.atlas.add(texture)
        self.quads.append(np.concatenate([origin, a, b, n, [ext_a, ext_b, tex]]).astype(np.float64))
        self.names.append(name)
        return len(self.quads) - 1

    def group(self, first, box=None, kind=_rk.GROUP_QUADS):
        """Close a group of the quads added since index ``first`` (``box`` None: always tested;
        ``kind`` see :func:`render_kernels.cast_ray`)."""
        if box is None:
            box = [-np.inf] * 3 + [np.inf] * 3
        self.groups.append(np.array(list(box) + [first, len(self.quads) - first, kind], np.float64))

    def build(self, light, ambient, diffuse, **info):
        texdata, lev, nlev = self.atlas.arrays()
        quads = np.ascontiguousarray(np.array(self.quads, np.float64).reshape(-1, _rk.QUAD_COLS))
        groups = np.ascontiguousarray(np.array(self.groups, np.float64).reshape(-1, _rk.GROUP_COLS))
        return Scene(quads, groups, texdata, lev, nlev, np.asarray(light, np.float64), float(ambient),
                     float(diffuse), names=list(self.names), **info)


def _surface_texture(seed, index, ext_a, ext_b, texel):
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))
    w, h = _pow2(ext_a / texel), _pow2(ext_b / texel)
    return make_texture(rng, w, h, max(ext_a / w, ext_b / h))


def _box_faces(lo, hi, top=True):
    """(origin, a, b, ext_a, ext_b, name) of the faces of an axis-aligned box."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    X, Y, Z = x1 - x0, y1 - y0, z1 - z0
    ex, ey, ez = np.eye(3)
    faces = [((x0, y0, z1), ex, -ez, X, Z, "y-"), ((x1, y1, z1), -ex, -ez, X, Z, "y+"),
             ((x0, y1, z1), -ey, -ez, Y, Z, "x-"), ((x1, y0, z1), ey, -ez, Y, Z, "x+")]
    if top:
        faces.append(((x0, y0, z1), ex, ey, X, Y, "top"))
    return faces


def _aruco_texture(tag_id):
    d = cv2.aruco.getPredefinedDictionary(ARUCO_DICT)
    side = _ARUCO_CELLS * _ARUCO_CELL_PX
    marker = cv2.aruco.generateImageMarker(d, int(tag_id), side)
    q = _ARUCO_QUIET * _ARUCO_CELL_PX
    img = np.full((side + 2 * q, side + 2 * q), 0.95, np.float32)
    img[q:q + side, q:q + side] = np.where(marker > 127, 0.95, 0.04)
    return img


def build_scene(opts, positions):
    """The scene of ``opts`` (SimOptions with ``sim_render_*``) around trajectory positions
    ``(N,3)`` (the poses the cameras will take)."""
    o = opts
    if o.sim_render_box_max_size < o.sim_render_box_min_size:
        raise RenderError(f"sim_render_box_max_size ({o.sim_render_box_max_size}) must be >= "
                          f"sim_render_box_min_size ({o.sim_render_box_min_size})")
    pos = np.asarray(positions, float)
    lo, hi = pos.min(axis=0), pos.max(axis=0)
    size = np.asarray(o.sim_render_room_size, float)
    centre = 0.5 * (lo + hi)
    half = 0.5 * np.maximum(size[:2], (hi - lo)[:2] + 2.0 * o.sim_render_room_margin)
    z0 = lo[2] - o.sim_render_floor_below
    z1 = max(z0 + size[2], hi[2] + o.sim_render_room_margin)
    room = np.array([centre[0] - half[0], centre[1] - half[1], z0, centre[0] + half[0],
                     centre[1] + half[1], z1])
    texel = float(o.sim_render_texel_size)
    seed = int(o.sim_render_seed)
    sb = SceneBuilder()
    index = 0
    # Room: walls, floor, ceiling (one always-tested group).
    first = len(sb.quads)
    rlo, rhi = room[:3], room[3:]
    X, Y = rhi[0] - rlo[0], rhi[1] - rlo[1]
    ex, ey = np.eye(3)[0], np.eye(3)[1]
    faces = _box_faces(rlo, rhi, top=False) + [((rlo[0], rlo[1], rlo[2]), ex, ey, X, Y, "floor"),
                                               ((rlo[0], rlo[1], rhi[2]), ex, ey, X, Y, "ceiling")]
    for org, a, b, ea, eb, name in faces:
        sb.quad(org, a, b, ea, eb, _surface_texture(seed, index, ea, eb, texel), "room " + name)
        index += 1
    sb.group(first, room, _rk.GROUP_ROOM)
    # Boxes and pillars away from the trajectory.
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1_000_000]))
    boxes = []
    sub = pos[:: max(1, pos.shape[0] // 2000)]
    for _attempt in range(200 * max(1, o.sim_render_num_boxes)):
        if len(boxes) >= o.sim_render_num_boxes:
            break
        sx, sy = rng.uniform(o.sim_render_box_min_size, o.sim_render_box_max_size, 2)
        pillar = rng.random() < 0.3
        height = (rhi[2] - rlo[2]) if pillar else rng.uniform(0.4, 0.8) * (rhi[2] - rlo[2])
        x = rng.uniform(rlo[0] + 0.3, rhi[0] - 0.3 - sx)
        y = rng.uniform(rlo[1] + 0.3, rhi[1] - 0.3 - sy)
        blo = np.array([x, y, rlo[2]])
        bhi = np.array([x + sx, y + sy, rlo[2] + height])
        gap = np.maximum(np.maximum(blo - sub, sub - bhi), 0.0)
        if np.min(np.linalg.norm(gap, axis=1)) < o.sim_render_clearance:
            continue
        if any(np.all(blo < b[3:]) and np.all(bhi > b[:3]) for b in boxes):
            continue
        boxes.append(np.concatenate([blo, bhi]))
        first = len(sb.quads)
        for org, a, b, ea, eb, name in _box_faces(blo, bhi, top=not pillar):
            sb.quad(org, a, b, ea, eb, _surface_texture(seed, index, ea, eb, texel),
                    f"box{len(boxes) - 1} {name}")
            index += 1
        sb.group(first, np.concatenate([blo, bhi]), _rk.GROUP_SOLID)
    # ArUco posters on the wall x = xmax, 1 mm in front of it, facing the room.
    tags = []
    n_tags = int(o.sim_render_aruco_tags)
    if n_tags > 0:
        s = float(o.sim_render_aruco_size)
        full = s * (_ARUCO_CELLS + 2 * _ARUCO_QUIET) / _ARUCO_CELLS
        pitch = 1.6 * full
        cols = max(1, min(n_tags, int((Y - 0.4) // pitch)))
        rows = int(math.ceil(n_tags / cols))
        if rows * pitch > (rhi[2] - rlo[2]) - 0.2:
            raise RenderError(f"sim_render_aruco_tags: {n_tags} tags of {s} m do not fit on a "
                              f"{Y:.1f} x {rhi[2] - rlo[2]:.1f} m wall")
        zc = float(np.clip(centre[2], rlo[2] + 0.5 * rows * pitch, rhi[2] - 0.5 * rows * pitch))
        a, b = -ey, -np.eye(3)[2]          # right and down seen from the room: a x b = +x (into the wall)
        xw = rhi[0] - 1e-3
        first = len(sb.quads)
        q_m = s * _ARUCO_QUIET / _ARUCO_CELLS
        for k in range(n_tags):
            r, c = divmod(k, cols)
            yl = centre[1] + 0.5 * cols * pitch - c * pitch - 0.5 * (pitch - full)
            zt = zc + 0.5 * rows * pitch - r * pitch - 0.5 * (pitch - full)
            org = np.array([xw, yl, zt])
            sb.quad(org, a, b, full, full, _aruco_texture(k), f"aruco{k}")
            tl = org + q_m * a + q_m * b
            corners = np.stack([tl, tl + s * a, tl + s * a + s * b, tl + s * b])
            tags.append((k, corners))
        pad = 0.01
        allc = np.concatenate([c for _, c in tags])
        sb.group(first, np.concatenate([allc.min(0) - full - pad, allc.max(0) + full + pad]))
    light = np.array([centre[0], centre[1], rhi[2] - 0.3])
    return sb.build(light, o.sim_render_ambient, o.sim_render_diffuse, room=room, boxes=boxes,
                    tags=tags)


# ------------------------------------------------------------------------------ cameras
_MODEL_CODES = {"radtan": 0, "equidistant": 1, "fisheye": 1}


class RenderCamera:
    """One camera: model, extrinsics, per-pixel rays, pixel angles, vignetting."""

    def __init__(self, calib, vignetting=0.0):
        key = str(calib.model).strip().lower()
        if key not in _MODEL_CODES:
            raise RenderError(f"camera {calib.cam_id}: unknown model {calib.model!r}")
        self.calib = calib
        self.width, self.height = int(calib.resolution[0]), int(calib.resolution[1])
        self.model = make_camera(key, calib.intrinsics, calib.distortion, (self.width, self.height))
        self.model_code = _MODEL_CODES[key]
        self.R_ItoC = quat_2_rot(np.ascontiguousarray(calib.q_ItoC, dtype=np.float64))
        self.p_IinC = np.asarray(calib.p_IinC, np.float64)
        self.rays = np.empty((self.height, self.width, 3))
        _rk.pixel_rays(self.model_code, np.ascontiguousarray(calib.calib8, dtype=np.float64),
                       self.width, self.height, self.rays)
        self.ang = np.empty((self.height, self.width))
        _rk.pixel_angles(self.rays, self.ang)
        cx, cy = float(calib.intrinsics[2]), float(calib.intrinsics[3])
        yy, xx = np.mgrid[0:self.height, 0:self.width]
        rho2 = ((xx - cx) ** 2 + (yy - cy) ** 2) / (0.25 * (self.width ** 2 + self.height ** 2))
        self.vig = np.ascontiguousarray(np.clip(1.0 - vignetting * rho2, 0.0, 1.0), dtype=np.float32)

    def pose(self, R_ItoG, p_IinG):
        """Camera pose ``(R_CtoG, p_CinG)`` from the IMU pose."""
        R_CtoG = R_ItoG @ self.R_ItoC.T
        p_CinG = p_IinG - R_CtoG @ self.p_IinC
        return R_CtoG, p_CinG

    def project(self, p_G, R_CtoG, p_CinG):
        """Pixels ``(N,2)`` of world points (NaN behind the camera)."""
        p_C = (np.atleast_2d(p_G) - p_CinG) @ R_CtoG
        uv = np.full((p_C.shape[0], 2), np.nan)
        ok = p_C[:, 2] > 1e-6
        if ok.any():
            uv[ok] = self.model.distort(np.ascontiguousarray(p_C[ok, :2] / p_C[ok, 2:3]))
        return uv

    def pixel_dirs(self, uv):
        """World-independent unit rays (camera frame) of pixels ``(N,2)`` (NaN: none)."""
        n = self.model.undistort(np.ascontiguousarray(np.atleast_2d(uv), dtype=np.float64))
        d = np.column_stack([n, np.ones(n.shape[0])])
        return d / np.linalg.norm(d, axis=1, keepdims=True)


# ------------------------------------------------------------------------------ renderer
class Renderer:
    """Renders the frames of a :class:`~.simulator.Simulator` (its spline, cameras and times)."""

    def __init__(self, sim, scene=None):
        self.sim = sim
        o = sim.options
        self.options = o
        if scene is None:
            t = np.linspace(sim.start_time, sim.end_time, max(2, int((sim.end_time - sim.start_time) * 50)))
            scene = build_scene(o, sim.spline.evaluate(t)["p_IinG"])
        self.scene = scene
        self.cameras = [RenderCamera(c, o.sim_render_vignetting) for c in sim.true_cameras]
        seed = int(o.sim_seed_measurements)
        self._rngs = [np.random.default_rng(np.random.SeedSequence([seed, 0x52454E44, i]))
                      for i in range(len(self.cameras))]
        drift = np.random.default_rng(np.random.SeedSequence([int(o.sim_render_seed), 2_000_000]))
        self._phase = drift.uniform(0, 2 * math.pi, 2)
        self._cam_gain = 1.0 + drift.uniform(-0.03, 0.03, len(self.cameras))
        self.timing = {"render_s": 0.0, "finish_s": 0.0, "images": 0}

    def gain(self, t, cam_index):
        """Exposure/gain factor of camera ``cam_index`` at IMU time ``t`` (smooth drift)."""
        a = self.options.sim_render_exposure_drift
        d = 0.7 * math.sin(2 * math.pi * t / 9.1 + self._phase[0]) + \
            0.3 * math.sin(2 * math.pi * t / 2.3 + self._phase[1])
        return float(self._cam_gain[cam_index] * (1.0 + a * d))

    def sub_exposure_times(self, t_imu):
        o = self.options
        sp = self.sim.spline
        if o.sim_render_exposure_time <= 0 or o.sim_render_blur_samples <= 1:
            return np.array([t_imu])
        k = int(o.sim_render_blur_samples)
        ts = t_imu + (np.arange(k) / (k - 1) - 0.5) * o.sim_render_exposure_time
        return np.clip(ts, sp.start_time, sp.end_time)

    def camera_poses(self, cam_index, times):
        kin = self.sim.spline.evaluate(np.atleast_1d(times))
        cam = self.cameras[cam_index]
        R = np.empty((len(kin["R_ItoG"]), 3, 3))
        p = np.empty((len(kin["R_ItoG"]), 3))
        for k in range(R.shape[0]):
            R[k], p[k] = cam.pose(kin["R_ItoG"][k], kin["p_IinG"][k])
        return np.ascontiguousarray(R), np.ascontiguousarray(p)

    def radiance(self, cam_index, t_imu):
        """Noise-free radiance ``(H, W)`` float32 of camera ``cam_index`` at IMU time ``t_imu``."""
        cam = self.cameras[cam_index]
        R, p = self.camera_poses(cam_index, self.sub_exposure_times(t_imu))
        out = np.empty((cam.height, cam.width), np.float32)
        s = self.scene
        _rk.render_radiance(cam.rays, cam.ang, cam.vig, R, p, s.quads, s.groups, s.texdata,
                            s.tex_levels, s.tex_nlev, s.light, s.ambient, s.diffuse, out)
        return out

    def image(self, cam_index, t_imu):
        """8-bit image of camera ``cam_index`` at IMU time ``t_imu`` (draws this camera's noise:
        call in frame order for reproducible sequences)."""
        t0 = time.perf_counter()
        rad = self.radiance(cam_index, t_imu)
        t1 = time.perf_counter()
        o = self.options
        noise = self._rngs[cam_index].standard_normal((2,) + rad.shape, dtype=np.float32)
        img = np.empty(rad.shape, np.uint8)
        _rk.finish_image(rad, self.gain(t_imu, cam_index), noise[0], noise[1],
                         float(o.sim_render_shot_noise), float(o.sim_render_read_noise), img)
        t2 = time.perf_counter()
        self.timing["render_s"] += t1 - t0
        self.timing["finish_s"] += t2 - t1
        self.timing["images"] += 1
        return img

    def surface_points(self, cam_index, t_imu, uv):
        """World points ``(N,3)`` of the surfaces seen at pixels ``uv (N,2)`` of camera
        ``cam_index`` at IMU time ``t_imu`` (the renderer's depth; NaN rows: no surface)."""
        cam = self.cameras[cam_index]
        R, p = self.camera_poses(cam_index, [t_imu])
        d = cam.pixel_dirs(uv) @ R[0].T
        ok = np.isfinite(d).all(axis=1)
        out = np.full((d.shape[0], 3), np.nan)
        if ok.any():
            t, q = self.scene.cast(p[0][None, :], d[ok])
            hit = q >= 0
            pts = p[0] + t[:, None] * d[ok]
            pts[~hit] = np.nan
            out[ok] = pts
        return out

    def project(self, cam_index, t_imu, p_G):
        cam = self.cameras[cam_index]
        R, p = self.camera_poses(cam_index, [t_imu])
        return cam.project(p_G, R[0], p[0])


# ------------------------------------------------------------------------------ ASL output
def _ns(t):
    return int(round(float(t) * 1e9))


def _matrix_yaml(T):
    rows = ",\n         ".join(", ".join(f"{v:.17g}" for v in T[r]) for r in range(4))
    return f"  cols: 4\n  rows: 4\n  data: [{rows}]\n"


def _camera_sensor_yaml(cam, rate, comment):
    c = cam.calib
    T_CtoI = np.eye(4)
    T_CtoI[:3, :3] = cam.R_ItoC.T
    T_CtoI[:3, 3] = -cam.R_ItoC.T @ cam.p_IinC
    model = "equidistant" if cam.model_code == 1 else "radial-tangential"
    vals = lambda a: ", ".join(f"{float(v):.17g}" for v in a)  # noqa: E731
    return ("%YAML:1.0\n# General sensor definitions.\nsensor_type: camera\n"
            f"comment: {comment}\n\n# Sensor extrinsics wrt. the body-frame (the IMU).\nT_BS:\n"
            f"{_matrix_yaml(T_CtoI)}\n# Camera specific definitions.\nrate_hz: {rate:g}\n"
            f"resolution: [{cam.width}, {cam.height}]\ncamera_model: pinhole\n"
            f"intrinsics: [{vals(c.intrinsics)}] #fu, fv, cu, cv\n"
            f"distortion_model: {model}\ndistortion_coefficients: [{vals(c.distortion)}]\n")


def _imu_sensor_yaml(noises, rate):
    return ("%YAML:1.0\n#Default imu sensor yaml file\nsensor_type: imu\n"
            "comment: rendered by openvins_py (IMU simulator noises)\n\n"
            f"# Sensor extrinsics wrt. the body-frame.\nT_BS:\n{_matrix_yaml(np.eye(4))}\n"
            f"rate_hz: {rate:g}\n\n# inertial sensor noise model parameters (static)\n"
            f"gyroscope_noise_density: {noises.sigma_w:.10g}     # [ rad / s / sqrt(Hz) ]\n"
            f"gyroscope_random_walk: {noises.sigma_wb:.10g}       # [ rad / s^2 / sqrt(Hz) ]\n"
            f"accelerometer_noise_density: {noises.sigma_a:.10g}  # [ m / s^2 / sqrt(Hz) ]\n"
            f"accelerometer_random_walk: {noises.sigma_ab:.10g}    # [ m / s^3 / sqrt(Hz) ]\n")


def prepare_output(out):
    """Make ``out`` ready for a new rendering: create it, or clear a previous rendering there
    (a folder holding :data:`RENDER_INFO`); refuse a non-empty folder of anything else."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise RenderError(f"--out {out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not (out / RENDER_INFO).is_file():
            raise RenderError(f"--out {out}: folder is not empty and holds no earlier rendering "
                              f"({RENDER_INFO}); give an empty or new folder")
        for p in out.iterdir():
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
    out.mkdir(parents=True, exist_ok=True)
    return out


def write_asl(renderer, out, info=None, progress=None):
    """Render every frame of ``renderer.sim`` and write the EuRoC ASL folder ``out/mav0``;
    plus ``out/aruco_tags.csv`` (true tag corners), ``out/scene.json`` and
    ``out/render_info.json`` (:data:`RENDER_INFO`, written last). Returns the info dict.

    The caller prepares ``out`` (:func:`prepare_output`) and writes the Kalibr files."""
    sim = renderer.sim
    o = sim.options
    out = Path(out)
    mav0 = out / "mav0"
    ncam = len(renderer.cameras)
    # IMU: exact simulator readings, stamped in ns.
    imu_dir = mav0 / "imu0"
    imu_dir.mkdir(parents=True, exist_ok=True)
    t, w, a = sim.generate_imu()
    with open(imu_dir / "data.csv", "w", newline="") as fh:
        fh.write("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
                 "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]\n")
        for k in range(t.shape[0]):
            fh.write(f"{_ns(t[k])}," + ",".join(repr(float(v)) for v in (*w[k], *a[k])) + "\n")
    (imu_dir / "sensor.yaml").write_text(_imu_sensor_yaml(o.imu_noises, o.sim_freq_imu))
    # Ground truth in the IMU frame at the IMU times (EuRoC columns).
    gt_dir = mav0 / "state_groundtruth_estimate0"
    gt_dir.mkdir(parents=True, exist_ok=True)
    gt = sim.get_states(t)
    with open(gt_dir / "data.csv", "w", newline="") as fh:
        fh.write("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], "
                 "q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], "
                 "b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], "
                 "b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]\n")
        for k in range(gt.shape[0]):
            row = [gt[k, 5], gt[k, 6], gt[k, 7], gt[k, 4], gt[k, 1], gt[k, 2], gt[k, 3]] + \
                list(gt[k, 8:17])
            fh.write(f"{_ns(gt[k, 0])}," + ",".join(repr(float(v)) for v in row) + "\n")
    (gt_dir / "sensor.yaml").write_text(
        "%YAML:1.0\nsensor_type: visual-inertial\ncomment: true IMU state of the renderer\n"
        f"T_BS:\n{_matrix_yaml(np.eye(4))}")
    (mav0 / "body.yaml").write_text("%YAML:1.0\ncomment: 'body frame = imu0 (rendered by openvins_py)'\n")
    # Cameras.
    cam_dirs = []
    for ci, cam in enumerate(renderer.cameras):
        d = mav0 / f"cam{ci}"
        (d / "data").mkdir(parents=True, exist_ok=True)
        (d / "sensor.yaml").write_text(_camera_sensor_yaml(
            cam, o.sim_freq_cam, f"rendered cam{ci} ({cam.calib.model}), true calibration"))
        cam_dirs.append(d)
    csv_fh = [open(d / "data.csv", "w", newline="") for d in cam_dirs]
    write_s = 0.0
    cpu0 = time.process_time()   # CPU of every thread: the cost on a loaded machine
    images0 = renderer.timing["images"]
    try:
        for fh in csv_fh:
            fh.write("#timestamp [ns],filename\n")
        n = sim.num_frames
        for k in range(n):
            t_cam, t_imu, _ = sim.camera_frame(k)
            ns = _ns(t_cam)
            for ci in range(ncam):
                img = renderer.image(ci, t_imu)
                w0 = time.perf_counter()
                name = f"{ns}.png"
                if not cv2.imwrite(str(cam_dirs[ci] / "data" / name), img, PNG_PARAMS):
                    raise RenderError(f"cannot write {cam_dirs[ci] / 'data' / name}")
                csv_fh[ci].write(f"{ns},{name}\n")
                write_s += time.perf_counter() - w0
            if progress is not None:
                progress(k + 1, n)
    finally:
        for fh in csv_fh:
            fh.close()
    cpu_s = time.process_time() - cpu0
    scene = renderer.scene
    with open(out / "aruco_tags.csv", "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["# id", "corner (0 top-left, 1 top-right, 2 bottom-right, 3 bottom-left, "
                     "OpenCV ArUco order)", "x [m]", "y [m]", "z [m]"])
        for tag_id, corners in scene.tags:
            for j in range(4):
                wr.writerow([tag_id, j] + [repr(float(v)) for v in corners[j]])
    (out / "scene.json").write_text(json.dumps({
        "room": scene.room.tolist(), "boxes": [b.tolist() for b in scene.boxes],
        "light": scene.light.tolist(), "num_quads": int(scene.quads.shape[0]),
        "num_textures": int(scene.tex_nlev.shape[0]), "aruco_dictionary": "DICT_6X6_1000",
        "aruco_tag_size_m": float(o.sim_render_aruco_size) if scene.tags else None,
        "surfaces": scene.names}, indent=1))
    tm = renderer.timing
    meta = {
        "frames": int(sim.num_frames), "cameras": ncam, "imu_readings": int(t.shape[0]),
        "start_time": float(sim.start_time), "end_time": float(sim.end_time),
        "trajectory": str(sim.spline.source), "sim_seed_measurements": int(o.sim_seed_measurements),
        "sim_render_seed": int(o.sim_render_seed), "sim_freq_cam": float(o.sim_freq_cam),
        "sim_freq_imu": float(o.sim_freq_imu),
        "ms_per_image_render": 1e3 * tm["render_s"] / max(1, tm["images"]),
        "ms_per_image_noise": 1e3 * tm["finish_s"] / max(1, tm["images"]),
        "ms_per_image_png": 1e3 * write_s / max(1, tm["images"]),
        # process CPU time (all threads) per image, rendering + noise + PNG
        "cpu_ms_per_image": 1e3 * cpu_s / max(1, tm["images"] - images0),
    }
    if info:
        meta.update(info)
    (out / RENDER_INFO).write_text(json.dumps(meta, indent=1))
    return meta
