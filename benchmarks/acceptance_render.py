"""Acceptance of the photometric renderer (issue 12): the image pipeline on long rendered
sequences with truth, against the feature-level simulation of the same trajectory, seed and noise.

    nice -n 10 python benchmarks/acceptance_render.py [--out DIR] [--duration 60] [--seed 0]
                                                       [--cases NAME ...] [--renders DIR] [--list]
                                                       [--set KEY=VALUE ...] [--decompose]

Cases (``--list``): ``{handheld_walk, drone_figure8} x {mono, stereo} x {klt, orb}`` with the
EuRoC cameras (``configs/euroc_mav``, 752x480 radtan) and ``tumvi_handheld_walk_mono_klt``
(``configs/tum_vi``, 512x512 equidistant, cam0 only). Every case:

1. renders the sequence once per (config, trajectory) with ``scripts/render_sequence.py``'s code
   into ``DIR/render_<config>_<traj>`` (kept; a folder whose ``render_info.json`` has the seed
   and at least the duration is reused, the image run then stops at ``--duration``; mono cases
   use cam0 of the stereo rendering);
2. runs ``run_euroc`` (``--init groundtruth``) on it, in process, with the tracker's epipolar
   RANSAC calls and published tracks recorded (no tracker code changed);
3. runs ``run_simulation`` (``--init groundtruth``) on the same config, trajectory, seed and
   duration (the IMU readings are identical; the feature-level front-end is exact association
   with ``up_msckf_sigma_px`` noise);
4. reports: ATE (position, orientation) of both and their ratio (criterion <= 2.0), NEES
   (criterion [0.5, 6]), median track length [frames] (over tracks, and over observations:
   the length of the track a typical observation belongs to), fraction of temporal-RANSAC-rejected
   tracks, stereo match rate (fraction of cam0 features with a cam1 match), median pixel error
   of tracks 10 frames after their first observation against the true projection of the surface
   point seen at that first observation (ray cast in the scene: the renderer's depth; KLT
   criterion < 0.5 px), and ms per frame of rendering, tracking and filter;
5. with ``--decompose``: the image run once more on the front-end's own tracks with their pixels
   replaced by the true projections plus ``up_msckf_sigma_px`` white noise (``TruePixels``):
   its ATE against the image run's is the share of the front-end's pixel error, against the
   simulation's the share of the track structure (counts, lengths, depths). ``--truepx-sigma S``
   sets that white noise (0: the true pixels alone); ``--drop-px D`` instead keeps the measured
   pixels and cuts each track at its first observation more than D px from the truth (an oracle
   of the gross failures). ``--set KEY=VALUE``: config overrides of every run (e.g.
   ``klt_max_err=0`` for OpenVINS's KLT, ``desc_pool_factor=1`` for its ORB matching).

Results: ``DIR/results.json`` and a markdown table ``DIR/results.md`` (printed).
"""
import argparse
import copy
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from openvins_py.cli.render_sequence import main as render_main  # noqa: E402
from openvins_py.core.config import load_config  # noqa: E402
from openvins_py.datasets.euroc import EurocDataset  # noqa: E402
from openvins_py.core import vio_manager  # noqa: E402
from openvins_py.runs import dataset_run  # noqa: E402
from openvins_py.runs.simulation_run import build_simulation, run_estimator_on_simulation  # noqa: E402
from openvins_py.sim.render import RENDER_INFO, Renderer  # noqa: E402
from openvins_py.utils.threads import limit_blas_threads  # noqa: E402

TRAJS = ("handheld_walk", "drone_figure8")
PIX_ERR_AFTER = 10
KLT_PIX_LIMIT = 0.5
ATE_RATIO_LIMIT = 2.0
NEES_RANGE = (0.5, 6.0)


def all_cases():
    cases = []
    for traj in TRAJS:
        for mode in ("mono", "stereo"):
            for trk in ("klt", "orb"):
                cases.append(dict(name=f"{traj}_{mode}_{trk}", config="euroc_mav", traj=traj,
                                  stereo=mode == "stereo", klt=trk == "klt"))
    cases.append(dict(name="tumvi_handheld_walk_mono_klt", config="tum_vi", traj="handheld_walk",
                      stereo=False, klt=True))
    return cases


def config_path(name):
    return REPO / "configs" / name / "estimator_config.yaml"


RENDERS = None   # --renders: folder of the renderings (default: --out)


def render_dir(out, case):
    return (RENDERS or out) / f"render_{case['config']}_{case['traj']}"


def ensure_render(out, case, duration, seed):
    d = render_dir(out, case)
    info = d / RENDER_INFO
    if info.is_file():
        meta = json.loads(info.read_text())
        cmd = meta.get("command", [])
        # A longer rendering of the same seed is reused (the run stops at ``duration``): a
        # shorter --duration never overwrites the shared 60 s folders.
        if (meta.get("sim_seed_measurements") == seed and "--duration" in cmd
                and float(cmd[cmd.index("--duration") + 1]) >= duration):
            return meta
    argv = [str(config_path(case["config"])), "--traj", str(REPO / "data" / "trajectories" / f"{case['traj']}.txt"),
            "--seed", str(seed), "--duration", str(duration), "--out", str(d)]
    if case["config"] == "tum_vi":
        argv += ["--set", "max_cameras=1"]
    rc = render_main(argv)
    if rc != 0:
        raise RuntimeError(f"render_sequence failed for {case['name']} ({rc})")
    return json.loads(info.read_text())


EXTRA = {}      # --set KEY=VALUE: config overrides of every run (image and simulation)
IMAGE_EXTRA = {}  # --image-set KEY=VALUE: overrides of the image run only (e.g. the filter's
                  # pixel sigma for refined tracks; the reference keeps its noise)


def overrides(case):
    return {"max_cameras": 2 if case["stereo"] else 1, "use_stereo": bool(case["stereo"]),
            "use_klt": bool(case["klt"]), **EXTRA}


class Recorder:
    """Records the tracker's epipolar RANSAC calls and published observations (the manager
    builds its tracker with ``vio_manager.make_tracker``: patched while the run lasts)."""

    def __init__(self):
        self.ransac = {"temporal": [0, 0], "stereo": [0, 0]}   # [points in, points rejected]
        self.frames = []                                       # {cam: (ids, uv)} per frame
        self.times = []                                        # tracker time of each frame
        self.tracker = None

    def make_tracker(self, cameras, options=None, **kw):
        from openvins_py.track import make_tracker
        tr = make_tracker(cameras, options, **kw)
        orig_ransac = tr._ransac_inliers
        orig_feed = tr.feed
        rec = self

        def feed(t, images, masks=None, stereo=True):
            out = orig_feed(t, images, masks, stereo=stereo)
            rec.frames.append({c: (np.array(o[0]), np.array(o[1])) for c, o in tr.last_observations().items()})
            rec.times.append(float(t))
            return out

        def ransac(uvn0, uvn1, cam_id0, cam_id1, scale=1.0):
            inl = orig_ransac(uvn0, uvn1, cam_id0, cam_id1, scale)
            key = "temporal" if cam_id0 == cam_id1 else "stereo"
            rec.ransac[key][0] += int(inl.shape[0])
            rec.ransac[key][1] += int(inl.shape[0] - np.count_nonzero(inl))
            return inl
        tr._ransac_inliers = ransac
        tr.feed = feed
        self.tracker = tr
        return tr


class TruePixels:
    """Decomposition of the image run's error: the front-end's tracks (ids, lifetimes, which
    camera) with their pixels replaced by the true projection of the surface point seen at each
    track's first observation (the renderer's depth) plus white Gaussian noise of ``sigma`` px,
    the feature-level simulation's noise model. Same data association, perfect pixels: the gap
    to the image run is the front-end's pixel error, the gap to the simulation the track
    structure (counts, lengths, depths)."""

    def __init__(self, renderer, calib_dt, sigma, seed):
        self.renderer = renderer
        self.calib_dt = float(calib_dt)
        self.sigma = float(sigma)
        self.rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x54525545]))
        self.points = {}
        self.cut = set()

    def rewrite(self, vio, t, obs):
        if DROP_PX is not None:
            return self.drop_far(vio, t, obs)
        return self.replace(vio, t, obs)

    def true_pixels(self, c, t_imu, ids, uv):
        """True projections at ``t_imu`` of the surface points the tracks ``ids`` started on
        (a new id's point is the surface seen at its first pixel ``uv``)."""
        new = [j for j, i in enumerate(ids.tolist()) if i not in self.points]
        if new:
            for j, p in zip(new, self.renderer.surface_points(c, t_imu, uv[new])):
                self.points[int(ids[j])] = p
        P = np.array([self.points[i] for i in ids.tolist()]).reshape(-1, 3)
        return self.renderer.project(c, t_imu, P)

    def drop_far(self, vio, t, obs):
        """``--drop-px``: the measured pixels, but a track is cut (for good) at its first
        observation more than ``DROP_PX`` from the truth (an oracle of gross failures)."""
        t_imu = t + self.calib_dt
        out = {}
        for c in sorted(obs):
            ids, uv, uvn = obs[c]
            ids = np.asarray(ids, np.int64)
            uv = np.asarray(uv, np.float64)
            e = np.linalg.norm(self.true_pixels(c, t_imu, ids, uv) - uv, axis=1)
            bad = ~(e <= DROP_PX)
            self.cut.update(ids[bad].tolist())
            keep = ~np.isin(ids, list(self.cut)) if self.cut else np.ones(ids.size, bool)
            out[c] = (ids[keep], np.ascontiguousarray(uv[keep]), np.ascontiguousarray(np.asarray(uvn)[keep]))
        return out

    def replace(self, vio, t, obs):
        t_imu = t + self.calib_dt
        out = {}
        for c in sorted(obs):
            ids, uv, _ = obs[c]
            ids = np.asarray(ids, np.int64)
            uv = np.asarray(uv, np.float64)
            uvt = self.true_pixels(c, t_imu, ids, uv) + self.sigma * self.rng.standard_normal((ids.size, 2))
            ok = np.isfinite(uvt).all(axis=1)
            uvn = np.asarray(vio.tracker.cameras[c].undistort(np.ascontiguousarray(uvt[ok])), np.float64)
            good = np.isfinite(uvn).all(axis=1)
            out[c] = (ids[ok][good], np.ascontiguousarray(uvt[ok][good]), np.ascontiguousarray(uvn[good]))
        return out


def save_tracks(path, rec, times_imu):
    """The recorded tracks (per frame and camera ids and pixels) and RANSAC counts."""
    arrays = {"times_imu": np.asarray(times_imu), "ransac": np.array(
        [rec.ransac["temporal"], rec.ransac["stereo"]], dtype=np.int64)}
    for k, obs in enumerate(rec.frames):
        for c, (ids, uv) in obs.items():
            arrays[f"f{k}_c{c}_ids"] = ids
            arrays[f"f{k}_c{c}_uv"] = uv
    np.savez_compressed(path, **arrays)


def frontend_stats(rec, frame_times_imu, renderer, stereo):
    """Track length, stereo rate and the 10-frame pixel error of cam0 tracks."""
    n = len(rec.frames)
    first = {}        # id -> (frame index, uv)
    count = {}
    pos = [dict() for _ in range(n)]
    stereo_rates = []
    for k, obs in enumerate(rec.frames):
        ids0, uv0 = obs.get(0, (np.zeros(0, np.int64), np.zeros((0, 2))))
        for i, uv in zip(ids0.tolist(), uv0):
            count[i] = count.get(i, 0) + 1
            first.setdefault(i, (k, uv.copy()))
            pos[k][i] = uv
        if stereo and ids0.size:
            ids1 = obs.get(1, (np.zeros(0, np.int64), None))[0]
            stereo_rates.append(np.isin(ids0, ids1).mean())
    L = np.array(list(count.values()), dtype=np.int64)
    errs = []
    by_start = {}
    for i, (k0, uv) in first.items():
        if k0 + PIX_ERR_AFTER < n and i in pos[k0 + PIX_ERR_AFTER]:
            by_start.setdefault(k0, []).append((i, uv))
    for k0, items in by_start.items():
        uv0 = np.array([u for _, u in items])
        pts = renderer.surface_points(0, frame_times_imu[k0], uv0)
        k1 = k0 + PIX_ERR_AFTER
        proj = renderer.project(0, frame_times_imu[k1], pts)
        got = np.array([pos[k1][i] for i, _ in items])
        e = np.linalg.norm(proj - got, axis=1)
        errs.extend(e[np.isfinite(e)].tolist())
    t_in, t_rej = rec.ransac["temporal"]
    s_in, s_rej = rec.ransac["stereo"]
    return {
        "tracks": len(count),
        "median_track_length": float(np.median(list(count.values()))) if count else float("nan"),
        # the length of the track a typical observation belongs to (what the filter sees)
        "median_track_length_per_obs": float(np.median(np.repeat(L, L))) if count else float("nan"),
        "ransac_temporal_rejected": t_rej / t_in if t_in else float("nan"),
        "ransac_stereo_rejected": s_rej / s_in if s_in else float("nan"),
        "stereo_match_rate": float(np.mean(stereo_rates)) if stereo_rates else float("nan"),
        "pix_err_tracks": len(errs),
        "median_pix_err_10": float(np.median(errs)) if errs else float("nan"),
        "p90_pix_err_10": float(np.percentile(errs, 90)) if errs else float("nan"),
    }


DROP_PX = None        # --drop-px: the decomposition run cuts tracks once this far from the truth
TRUEPX_SIGMA = None   # --truepx-sigma: white noise of the TruePixels run (default up_msckf_sigma_px)


def run_true_pixels(cfg, ov, folder, renderer, seed, out_dir, duration=None):
    """The image run again with :class:`TruePixels` (sigma = ``--truepx-sigma``, default
    ``up_msckf_sigma_px``)."""
    opts = load_config(cfg, overrides=ov)
    ds = dataset_run.open_euroc(folder, opts)
    opts = dataset_run.prepare_options(opts)
    sigma = opts.msckf.sigma_pix if TRUEPX_SIGMA is None else TRUEPX_SIGMA
    tp = TruePixels(renderer, opts.calib_camimu_dt, sigma, seed)

    class TruePixelVio(vio_manager.VioManager):
        def _feed_observations(self, t, obs, t0):
            return super()._feed_observations(t, tp.rewrite(self, t, obs), t0)
    orig = dataset_run.VioManager
    dataset_run.VioManager = TruePixelVio
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return dataset_run.run_euroc(opts, ds, out_dir, end=duration, init="groundtruth")
    finally:
        dataset_run.VioManager = orig


def run_case(case, out, duration, seed, decompose=False):
    meta = ensure_render(out, case, duration, seed)
    folder = render_dir(out, case)
    cfg = config_path(case["config"])
    ov = overrides(case)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # --- image pipeline
        opts = load_config(cfg, overrides={**ov, **IMAGE_EXTRA})
        ds = dataset_run.open_euroc(folder, opts)
        opts = dataset_run.prepare_options(opts)
        rec = Recorder()
        orig = vio_manager.make_tracker
        vio_manager.make_tracker = rec.make_tracker
        try:
            t0 = time.perf_counter()
            img = dataset_run.run_euroc(opts, ds, out / f"run_{case['name']}", end=duration, init="groundtruth")
            wall_img = time.perf_counter() - t0
        finally:
            vio_manager.make_tracker = orig
        # --- feature-level reference, same trajectory, seed, duration, noise
        sim_ov = dict(ov)
        est_opts, sim = build_simulation(cfg, REPO / "data" / "trajectories" / f"{case['traj']}.txt",
                                         seed, duration, sim_ov)
        t0 = time.perf_counter()
        ref = run_estimator_on_simulation(est_opts, sim, out / f"sim_{case['name']}", init="groundtruth")
        wall_sim = time.perf_counter() - t0
    # frames the tracker saw, in the IMU clock
    tracked_t = np.array(rec.times) + opts.calib_camimu_dt
    save_tracks(out / f"tracks_{case['name']}.npz", rec, tracked_t)
    # The scene is deterministic from sim_render_seed and the trajectory span of the rendering:
    # a longer rendering reused for a shorter run needs the simulator of its own span.
    cmd = meta.get("command", [])
    rendered = float(cmd[cmd.index("--duration") + 1]) if "--duration" in cmd else duration
    if rendered > duration:
        _, sim = build_simulation(cfg, REPO / "data" / "trajectories" / f"{case['traj']}.txt",
                                  seed, rendered, sim_ov)
    renderer = Renderer(sim)
    fe = frontend_stats(rec, tracked_t, renderer, case["stereo"])
    true_px = None
    if decompose:
        true_px = run_true_pixels(cfg, ov, folder, renderer, seed, out / f"truepx_{case['name']}", duration)
    comps = img.extra.get("ms_components", {})
    track_ms = comps.get("tracking", float("nan"))
    ncam = 2 if case["stereo"] else 1
    render_ms = (meta["ms_per_image_render"] + meta["ms_per_image_noise"]) * ncam
    res = {
        "case": case["name"], "frames": img.frames, "error": img.error or ref.error,
        "ate_pos": img.ate_pos, "ate_ori": img.ate_ori, "nees_pos": img.nees_pos, "nees_ori": img.nees_ori,
        "sim_ate_pos": ref.ate_pos, "sim_ate_ori": ref.ate_ori, "sim_nees_pos": ref.nees_pos,
        "sim_nees_ori": ref.nees_ori,
        "ate_pos_ratio": img.ate_pos / ref.ate_pos, "ate_ori_ratio": img.ate_ori / ref.ate_ori,
        "render_ms_per_frame": render_ms, "png_ms_per_frame": meta["ms_per_image_png"] * ncam,
        "tracking_ms_per_frame": track_ms, "filter_ms_per_frame": img.ms_per_frame - track_ms,
        "sim_filter_ms_per_frame": ref.ms_per_frame, "wall_image_run_s": wall_img, "wall_sim_run_s": wall_sim,
        **fe,
    }
    if true_px is not None:
        res.update(truepx_ate_pos=true_px.ate_pos, truepx_ate_ori=true_px.ate_ori,
                   truepx_nees_pos=true_px.nees_pos, truepx_nees_ori=true_px.nees_ori,
                   truepx_error=true_px.error)
    res["ate_ok"] = bool(res["ate_pos_ratio"] <= ATE_RATIO_LIMIT and res["ate_ori_ratio"] <= ATE_RATIO_LIMIT)
    res["nees_ok"] = bool(NEES_RANGE[0] <= img.nees_pos <= NEES_RANGE[1]
                          and NEES_RANGE[0] <= img.nees_ori <= NEES_RANGE[1])
    res["pix_ok"] = bool(res["median_pix_err_10"] < KLT_PIX_LIMIT) if case["klt"] else None
    return res


def table(results):
    head = ("| case | ATE pos img / sim [m] (ratio) | ATE ori img / sim [deg] (ratio) | NEES pos / ori | "
            "true-pixel ATE pos / ori | track len (per obs) | RANSAC rej | stereo rate | pix err @10 med / p90 | "
            "render / track / filter ms |")
    lines = [head, "|" + "---|" * 10]
    for r in results:
        if "skipped" in r:
            lines.append(f"| {r['case']} | not run: {r['skipped']} |" + " |" * 8)
            continue
        lines.append(
            f"| {r['case']} | {r['ate_pos']:.3f} / {r['sim_ate_pos']:.3f} ({r['ate_pos_ratio']:.2f}) | "
            f"{r['ate_ori']:.2f} / {r['sim_ate_ori']:.2f} ({r['ate_ori_ratio']:.2f}) | "
            f"{r['nees_pos']:.2f} / {r['nees_ori']:.2f} | "
            f"{r.get('truepx_ate_pos', float('nan')):.3f} / {r.get('truepx_ate_ori', float('nan')):.2f} | "
            f"{r['median_track_length']:.0f} "
            f"({r.get('median_track_length_per_obs', float('nan')):.0f}) | "
            f"{r['ransac_temporal_rejected']:.3f} | {r['stereo_match_rate']:.2f} | "
            f"{r['median_pix_err_10']:.2f} / {r['p90_pix_err_10']:.2f} | "
            f"{r['render_ms_per_frame']:.0f} / {r['tracking_ms_per_frame']:.0f} / {r['filter_ms_per_frame']:.0f} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="output/acceptance_render")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cases", nargs="*", help="case names (default: all)")
    ap.add_argument("--renders", help="folder of the renderings (default: --out); lets several "
                    "processes with different --cases and --out share them")
    ap.add_argument("--collect", nargs="+", metavar="DIR",
                    help="only merge the results.json of these --out folders into --out")
    ap.add_argument("--decompose", action="store_true",
                    help="also run the image pipeline's tracks with true pixels + white noise "
                         "(TruePixels): separates pixel error from track structure")
    ap.add_argument("--drop-px", type=float, default=None,
                    help="--decompose variant: keep the measured pixels but cut each track at its "
                         "first observation this far from the truth [px] (oracle of gross failures)")
    ap.add_argument("--truepx-sigma", type=float, default=None,
                    help="white pixel noise of the --decompose run [px] (default: up_msckf_sigma_px)")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="config overrides of every run (values parsed as YAML), e.g. desc_pool_factor=3")
    ap.add_argument("--image-set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="config overrides of the image run only, after --set (the feature-level "
                         "reference keeps the config's noise), e.g. up_msckf_sigma_px=0.3")
    ap.add_argument("--list", action="store_true")
    args = ap.parse_args(argv)
    global RENDERS, TRUEPX_SIGMA, DROP_PX
    RENDERS = Path(args.renders) if args.renders else None
    TRUEPX_SIGMA = args.truepx_sigma
    DROP_PX = args.drop_px
    import yaml
    for kv in args.set:
        k, _, v = kv.partition("=")
        EXTRA[k.strip()] = yaml.safe_load(v)
    for kv in args.image_set:
        k, _, v = kv.partition("=")
        IMAGE_EXTRA[k.strip()] = yaml.safe_load(v)
    limit_blas_threads()
    cases = all_cases()
    if args.list:
        print("\n".join(c["name"] for c in cases))
        return 0
    if args.cases:
        unknown = set(args.cases) - {c["name"] for c in cases}
        if unknown:
            print(f"acceptance_render: unknown case(s) {sorted(unknown)}; see --list", file=sys.stderr)
            return 2
        cases = [c for c in cases if c["name"] in args.cases]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    res_path = out / "results.json"
    results = json.loads(res_path.read_text()) if res_path.is_file() else {}
    if args.collect:
        for d in args.collect:
            results.update(json.loads((Path(d) / "results.json").read_text()))
        res_path.write_text(json.dumps(results, indent=1))
        cases = []
    for case in cases:
        print(f"acceptance_render: {case['name']} ...", flush=True)
        r = run_case(case, out, args.duration, args.seed, args.decompose)
        r["duration_s"] = args.duration
        r["seed"] = args.seed
        results[case["name"]] = r
        res_path.write_text(json.dumps(results, indent=1))
        print(table([r]), flush=True)
    ordered = [results[c["name"]] for c in all_cases() if c["name"] in results]
    text = table(ordered)
    (out / "results.md").write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
