"""Front-end drift on a rendered sequence: the tracker alone (no filter) on cam0 of a
``scripts/render_sequence.py`` folder, each track's pixels against the true projection of the
surface point seen at its first observation (the renderer's depth), after 1, 2, 5, 10 and 20
frames. The acceptance's "pix err @10" (``benchmarks/acceptance_render.py``) is the median at 10.

    nice -n 5 python benchmarks/klt_drift.py RENDER_DIR [--config configs/tum_vi] [--frames N]
                                             [--set KEY=VALUE ...] [--json OUT]

Prints the medians / 90th percentiles per lag, by distance from the principal point (fisheye
periphery), the share of observations more than 2 px off, the track lengths and the tracker's
CPU ms per frame (process time: compare settings back to back on a loaded machine).
"""
import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from openvins_py.core.config import load_config  # noqa: E402
from openvins_py.runs import dataset_run  # noqa: E402
from openvins_py.runs.simulation_run import build_simulation  # noqa: E402
from openvins_py.sim.render import RENDER_INFO, Renderer  # noqa: E402
from openvins_py.cam import make_camera  # noqa: E402
from openvins_py.track import make_tracker  # noqa: E402

LAGS = (1, 2, 5, 10, 20)
LK_CRITERIA = None      # --lk-criteria ITERS EPS: the KLT's LK termination (default 30, 0.01)
RADII = (0, 100, 200, 250, 400)


def run_tracker(folder, opts, frames):
    """cam0 images of ``folder`` through ``make_tracker``: per frame ``{id: uv}``, times, CPU s."""
    c = opts.cameras[0]
    cams = {0: make_camera(c.model, c.intrinsics, c.distortion, c.resolution)}
    tr = make_tracker(cams, opts.tracker)
    if LK_CRITERIA is not None and hasattr(tr, "_criteria"):
        tr._criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, LK_CRITERIA[0], LK_CRITERIA[1])
    rows = [ln.split(",") for ln in (folder / "mav0/cam0/data.csv").read_text().splitlines()
            if ln and not ln.startswith("#")]
    rows = rows[:frames] if frames else rows
    obs, times, cpu = [], [], 0.0
    for ns, name in rows:
        img = cv2.imread(str(folder / "mav0/cam0/data" / name.strip()), cv2.IMREAD_GRAYSCALE)
        t = int(ns) * 1e-9
        c0 = time.process_time()
        tr.feed(t, {0: img}, stereo=False)
        cpu += time.process_time() - c0
        ids, uv = tr.last_observations()[0][:2]
        obs.append(dict(zip(np.asarray(ids).tolist(), np.asarray(uv, np.float64))))
        times.append(t)
    anchor = getattr(tr, "_anchor", None)
    return obs, np.array(times), cpu / max(1, len(rows)), (anchor.stats if anchor is not None else None)


def drift_stats(obs, times_imu, renderer, centre):
    """Errors per lag against the true projection of each track's first surface point."""
    first = {}
    for k, o in enumerate(obs):
        for i, uv in o.items():
            first.setdefault(i, (k, uv))
    by_start = {}
    for i, (k0, uv) in first.items():
        by_start.setdefault(k0, []).append((i, uv))
    errs = {L: [] for L in LAGS}
    rad = {L: [] for L in LAGS}
    for k0, items in by_start.items():
        ids = [i for i, _ in items]
        uv0 = np.array([u for _, u in items])
        pts = renderer.surface_points(0, times_imu[k0], uv0)
        for L in LAGS:
            k1 = k0 + L
            if k1 >= len(obs):
                continue
            sel = [j for j, i in enumerate(ids) if i in obs[k1]]
            if not sel:
                continue
            proj = renderer.project(0, times_imu[k1], pts[sel])
            got = np.array([obs[k1][ids[j]] for j in sel])
            e = np.linalg.norm(proj - got, axis=1)
            ok = np.isfinite(e)
            errs[L].extend(e[ok].tolist())
            rad[L].extend(np.linalg.norm(uv0[sel][ok] - centre, axis=1).tolist())
    count = {}
    for o in obs:
        for i in o:
            count[i] = count.get(i, 0) + 1
    lens = np.array(list(count.values()))
    out = {"tracks": int(lens.size), "median_len": float(np.median(lens)),
           "median_len_per_obs": float(np.median(np.repeat(lens, lens))),
           "feats_per_frame": float(np.mean([len(o) for o in obs]))}
    for L in LAGS:
        e, r = np.array(errs[L]), np.array(rad[L])
        if e.size == 0:
            continue
        out[f"n@{L}"] = int(e.size)
        out[f"med@{L}"] = float(np.median(e))
        out[f"p90@{L}"] = float(np.percentile(e, 90))
        out[f"gt2@{L}"] = float(np.mean(e > 2.0))
        for lo, hi in zip(RADII[:-1], RADII[1:]):
            m = (r >= lo) & (r < hi)
            if m.any():
                out[f"med@{L}_r{lo}-{hi}"] = float(np.median(e[m]))
                out[f"n@{L}_r{lo}-{hi}"] = int(m.sum())
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("render")
    ap.add_argument("--config", default=None, help="default: the render's estimator_config.yaml")
    ap.add_argument("--frames", type=int, default=0, help="first N frames (default: all)")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", default=None)
    ap.add_argument("--lk-criteria", nargs=2, type=float, default=None, metavar=("ITERS", "EPS"),
                    help="KLT: LK termination (TrackKLT's 30 iterations, 0.01 px)")
    ap.add_argument("--traj", default=None, help="without render_info.json (rendering in progress)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=60.0)
    a = ap.parse_args(argv)
    folder = Path(a.render)
    global LK_CRITERIA
    if a.lk_criteria:
        LK_CRITERIA = (int(a.lk_criteria[0]), float(a.lk_criteria[1]))
    info = folder / RENDER_INFO
    # a rendering still in progress: pass its --traj, --seed, --duration (the scene depends on them)
    cmd = json.loads(info.read_text())["command"] if info.is_file() else [
        "--traj", a.traj, "--seed", str(a.seed), "--duration", str(a.duration)]
    cfg = Path(a.config) if a.config else folder / "estimator_config.yaml"
    if cfg.is_dir():
        cfg = cfg / "estimator_config.yaml"
    ov = {"max_cameras": 1, "use_stereo": False, "num_opencv_threads": 1}
    for kv in a.set:
        k, v = kv.split("=", 1)
        ov[k] = yaml.safe_load(v)
    opts = dataset_run.prepare_options(load_config(cfg, overrides=ov))
    traj = cmd[cmd.index("--traj") + 1]
    dur = float(cmd[cmd.index("--duration") + 1])
    seed = int(cmd[cmd.index("--seed") + 1])
    _, sim = build_simulation(cfg, traj if Path(traj).is_absolute() else REPO / traj, seed, dur,
                              {"max_cameras": 1})
    renderer = Renderer(sim)
    obs, times, cpu, astats = run_tracker(folder, opts, a.frames)
    c = opts.cameras[0]
    st = drift_stats(obs, times + opts.calib_camimu_dt, renderer, np.asarray(c.intrinsics[2:4], float))
    st["tracker_cpu_ms"] = 1e3 * cpu
    st["set"] = a.set
    if astats is not None:
        st["anchor"] = astats
    line = " ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in st.items()
                    if "_r" not in k)
    print(line)
    print("  by radius @10: " + " ".join(f"{k[6:]}={st[k]:.2f}(n={st['n' + k[3:]]})"
                                          for k in st if k.startswith("med@10_r")))
    if a.json:
        Path(a.json).write_text(json.dumps(st, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
