"""Why ORB tracks end (docs/renderer.md, "KLT drift ... ORB"): frames 100-300 of cam0 of the
drone_figure8 rendering; every feature of a frame is classified in the next frame as matched
(and whether more than 2 px from its true projection), out of view / occluded, re-detected in the
match pool within 2 px but not matched, or not in the pool.

    nice -n 5 python benchmarks/orb_losses.py [KEY=VALUE ...]     # e.g. desc_pool_factor=1

Expects the rendering in /tmp/render12/render_euroc_mav_drone_figure8 (RENDER=... to change).
"""
import os
import sys
from pathlib import Path
import cv2
import numpy as np
import yaml
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from openvins_py.core.config import load_config
from openvins_py.runs import dataset_run
from openvins_py.runs.simulation_run import build_simulation
from openvins_py.sim.render import Renderer
from openvins_py.cam import make_camera
from openvins_py.track import make_tracker

folder = Path(os.environ.get("RENDER", "/tmp/render12/render_euroc_mav_drone_figure8"))
cfg = str(REPO / "configs/euroc_mav/estimator_config.yaml")
ov = {"max_cameras": 1, "use_stereo": False, "use_klt": False, "num_opencv_threads": 1}
for kv in sys.argv[1:]:
    k, v = kv.split("="); ov[k] = yaml.safe_load(v)
opts = dataset_run.prepare_options(load_config(cfg, overrides=ov))
_, sim = build_simulation(cfg, str(REPO / "data/trajectories/drone_figure8.txt"), 0, 60.0, {"max_cameras": 1})
ren = Renderer(sim)
c = opts.cameras[0]
tr = make_tracker({0: make_camera(c.model, c.intrinsics, c.distortion, c.resolution)}, opts.tracker)
pools = []
orig = tr._detect_describe
def dd(img, cam_id, num=None):
    out = orig(img, cam_id, num); pools.append(out[0].copy()); return out
tr._detect_describe = dd
rows = [l.split(",") for l in (folder / "mav0/cam0/data.csv").read_text().splitlines() if l and l[0] != "#"]
K0, K1 = 100, 300
obs, ts = [], []
for ns, name in rows[K0:K1]:
    img = cv2.imread(str(folder / "mav0/cam0/data" / name.strip()), 0)
    t = int(ns) * 1e-9
    tr.feed(t, {0: img}, stereo=False)
    ids, uv = tr.last_observations()[0][:2]
    obs.append((np.asarray(ids), np.asarray(uv, float))); ts.append(t + opts.calib_camimu_dt)
cnt = dict(n=0, matched=0, matched_gt2=0, out_or_occl=0, in_pool_2px=0, in_pool_not_matched=0,
           not_in_pool=0, resp=[])
W, H = c.resolution
for k in range(len(obs) - 1):
    ids0, uv0 = obs[k]; ids1, uv1 = obs[k + 1]
    P = ren.surface_points(0, ts[k], uv0)
    proj = ren.project(0, ts[k + 1], P)
    # visibility: the surface seen at proj in k+1 is the same point
    vis = np.isfinite(proj).all(1) & (proj[:, 0] >= 0) & (proj[:, 1] >= 0) & (proj[:, 0] < W - 1) & (proj[:, 1] < H - 1)
    Q = np.full_like(P, np.nan)
    if vis.any():
        Q[vis] = ren.surface_points(0, ts[k + 1], proj[vis])
    vis &= np.linalg.norm(Q - P, axis=1) < 0.02
    pos1 = dict(zip(ids1.tolist(), uv1))
    pool = pools[k + 1]
    for j, i in enumerate(ids0.tolist()):
        cnt["n"] += 1
        if i in pos1:
            cnt["matched"] += 1
            if not vis[j] or np.linalg.norm(pos1[i] - proj[j]) > 2: cnt["matched_gt2"] += 1
            continue
        if not vis[j]:
            cnt["out_or_occl"] += 1; continue
        d = np.linalg.norm(pool - proj[j], axis=1).min() if pool.shape[0] else np.inf
        if d < 2: cnt["in_pool_not_matched"] += 1
        else: cnt["not_in_pool"] += 1
# FAST repeatability at the full (no-budget) level: all FAST corners of next frame
n = cnt.pop("n"); cnt.pop("resp"); cnt.pop("in_pool_2px")
print(ov, "features", n, {k: round(v / n, 3) for k, v in cnt.items()})
