#!/usr/bin/env python
"""Fault matrix: each fault injected into one clean recording, run with ``run_recording``.

    python benchmarks/faults.py [--recording DIR] [--out DIR] [--only NAME ...] [--code REPO]

Without ``--recording`` a clean 40 s recording of the shipped ``configs/sim_default`` case
(handheld_walk, mono, MSCKF) is exported first with ``scripts/run_simulation.py --export``.
The faults (``openvins_py/sim/faults.py``) start 40 % into the recording: dropped frames 30 %,
outlier tracks 10/20/30 %, IMU dropouts 0.1/0.3/1 s, accelerometer bias steps 0.1/0.3/1 m/s^2,
gyroscope bias steps 0.005/0.02/0.05 rad/s, camera timestamp jitter 1 ms, one 1e30
accelerometer sample, a frozen camera (2 s of one repeated frame). Every run is the
command-line tool in its own process (exit status as a user sees it), from the recording's
ground-truth start, with the recording's own ``config/estimator_config.yaml``.

The table: ATE (SE(3)-aligned RMSE) and NEES (pos, ori; first 5 s skipped) as the run summary
reports them, its ratio to the clean ATE, non-finite values in ``state_estimate.txt``, the exit
status, the innovation monitor's alarms, and the kinds of WARNING/ERROR lines logged (numbers
stripped, counted). The criteria (issue 15): every bias step and outlier rate up to 30 % within
3x the clean ATE with no NaN; dropouts up to 0.3 s within 2x; a dropout beyond ``imu_max_gap``
and the 1e30 sample are refused (exit 2) or reported, never a silent wrong estimate.
``--code REPO`` runs another checkout's ``scripts/run_recording.py`` (A/B against a baseline).
"""
import argparse
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

# name, injection (rec, t_fault) -> rec, bound on ATE / clean ATE (None: no bound; "refuse":
# must be refused or reported)
FAULTS = [
    ("clean", lambda f, r, t: r, None),
    ("drop_frames_30%", lambda f, r, t: f.drop_frames(r, 0.30, seed=1), None),
    ("outliers_10%", lambda f, r, t: f.outlier_tracks(r, 0.10, seed=1), 3.0),
    ("outliers_20%", lambda f, r, t: f.outlier_tracks(r, 0.20, seed=1), 3.0),
    ("outliers_30%", lambda f, r, t: f.outlier_tracks(r, 0.30, seed=1), 3.0),
    ("imu_dropout_0.1s", lambda f, r, t: f.imu_dropout(r, t, 0.1), 2.0),
    ("imu_dropout_0.3s", lambda f, r, t: f.imu_dropout(r, t, 0.3), 2.0),
    ("imu_dropout_1s", lambda f, r, t: f.imu_dropout(r, t, 1.0), "refuse"),
    ("accel_step_0.1", lambda f, r, t: f.accel_bias_step(r, t, 0.1), 3.0),
    ("accel_step_0.3", lambda f, r, t: f.accel_bias_step(r, t, 0.3), 3.0),
    ("accel_step_1", lambda f, r, t: f.accel_bias_step(r, t, 1.0), 3.0),
    ("gyro_step_0.005", lambda f, r, t: f.gyro_bias_step(r, t, 0.005), 3.0),
    ("gyro_step_0.02", lambda f, r, t: f.gyro_bias_step(r, t, 0.02), 3.0),
    ("gyro_step_0.05", lambda f, r, t: f.gyro_bias_step(r, t, 0.05), 3.0),
    ("cam_jitter_1ms", lambda f, r, t: f.camera_time_jitter(r, 1e-3, seed=1), None),
    ("imu_sample_1e30", lambda f, r, t: f.imu_spike(r, t, 1e30), "refuse"),
    ("frozen_camera_2s", lambda f, r, t: f.frozen_camera(r, t, 2.0), None),
]


def log_kinds(text):
    """``{kind: count}`` of the WARNING/ERROR lines (numbers replaced by #)."""
    kinds = {}
    for line in text.splitlines():
        m = re.search(r"\b(WARNING|ERROR)\b[:\s]*(.*)", line)
        if not m:
            continue
        kind = re.sub(r"[-+]?\d[\d.e+-]*", "#", m.group(2)).strip()[:90]
        kinds[kind] = kinds.get(kind, 0) + 1
    return kinds


def has_nonfinite(out_dir):
    p = Path(out_dir) / "state_estimate.txt"
    if not p.is_file():
        return False
    for line in p.read_text().splitlines():
        if line.startswith("#"):
            continue
        if re.search(r"\b(nan|inf)\b", line, re.IGNORECASE):
            return True
    return False


def make_clean(root, duration):
    rec = root / "clean_recording"
    if (rec / "imu.csv").is_file():
        return rec
    cmd = [sys.executable, str(REPO / "scripts" / "run_simulation.py"),
           str(REPO / "configs" / "sim_default" / "estimator_config.yaml"), "--export", str(rec),
           "--no-estimate", "--duration", str(duration)]
    subprocess.run(cmd, check=True)
    return rec


def run_one(code, rec_dir, out_dir, extra_set=()):
    json_path = Path(str(out_dir) + ".json")
    if json_path.exists():
        json_path.unlink()
    cmd = [sys.executable, str(Path(code) / "scripts" / "run_recording.py"),
           str(Path(rec_dir) / "config" / "estimator_config.yaml"), str(rec_dir),
           "--out", str(out_dir), "--json", str(json_path)]
    for s in extra_set:
        cmd += ["--set", s]
    env = dict(__import__("os").environ, PYTHONPATH=str(code))
    p = subprocess.run(cmd, capture_output=True, text=True, env=env)
    summary = json.loads(json_path.read_text()) if json_path.is_file() else {}
    return p.returncode, summary, p.stdout + p.stderr


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recording", help="clean recording folder (default: export one)")
    ap.add_argument("--duration", type=float, default=40.0, help="length of the exported recording [s]")
    ap.add_argument("--out", default=None, help="work folder (faulty recordings, runs)")
    ap.add_argument("--only", nargs="+", help="run only these faults (clean always runs)")
    ap.add_argument("--code", default=str(REPO), help="checkout whose run_recording.py runs")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="config override for every run")
    ap.add_argument("--json", help="write the table as JSON")
    args = ap.parse_args(argv)
    from openvins_py.datasets.recording import load_recording
    from openvins_py.sim import faults as F

    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="faults_"))
    root.mkdir(parents=True, exist_ok=True)
    clean_dir = Path(args.recording) if args.recording else make_clean(root, args.duration)
    clean = load_recording(clean_dir)
    t_fault = F.default_fault_time(clean)
    print(f"recording {clean_dir}: {clean.imu_t[-1] - clean.imu_t[0]:.1f} s, fault at "
          f"t={t_fault:.3f} (IMU clock); code {args.code}", flush=True)
    hdr = (f"{'fault':<18}{'ATE m':>8}{'xclean':>8}{'ori deg':>8}{'NEES p':>8}{'NEES o':>8}"
           f"{'NaN':>5}{'exit':>5}{'alarms':>7}{'bound':>8}  logged")
    print(hdr, flush=True)
    rows = []
    clean_ate = None
    for name, inject, bound in FAULTS:
        if args.only and name != "clean" and name not in args.only:
            continue
        if name == "clean":
            rec_dir = clean_dir
        else:
            rec_dir = F.write_faulty_recording(inject(F, clean, t_fault), root / f"rec_{name}",
                                               source_dir=clean_dir)
        code, s, text = run_one(args.code, rec_dir, root / f"run_{name}", args.set)
        ate = s.get("ate_pos", float("nan"))
        if name == "clean":
            clean_ate = ate
        ratio = ate / clean_ate if clean_ate else float("nan")
        nan = has_nonfinite(root / f"run_{name}")
        mon = s.get("monitor", {})
        kinds = log_kinds(text)
        if code == 2:
            last = [ln for ln in text.strip().splitlines() if ln.strip()]
            kinds = {("refused: " + (last[-1] if last else ""))[:110]: 1}
        if bound is None:
            verdict = "-"
        elif bound == "refuse":
            verdict = "ok" if (code == 2 or kinds) and not nan else "FAIL"
        else:
            verdict = ("ok" if code == 0 and not nan and np.isfinite(ratio) and ratio <= bound
                       else "FAIL")
        b = "-" if bound is None else (bound if isinstance(bound, str) else f"{bound:g}x")
        logged = "; ".join(f"{k} (x{n})" for k, n in sorted(kinds.items(), key=lambda kv: -kv[1])[:3])
        print(f"{name:<18}{ate:8.3f}{ratio:8.2f}{s.get('ate_ori', float('nan')):8.3f}"
              f"{s.get('nees_pos', float('nan')):8.2f}{s.get('nees_ori', float('nan')):8.2f}"
              f"{'yes' if nan else 'no':>5}{code:>5}{mon.get('alarms', '-')!s:>7}"
              f"{b + ' ' + verdict:>8}  {logged or '-'}", flush=True)
        rows.append({"fault": name, "ate_pos": ate, "ratio": ratio, "ate_ori": s.get("ate_ori"),
                     "nees_pos": s.get("nees_pos"), "nees_ori": s.get("nees_ori"), "nan": nan,
                     "exit": code, "monitor": mon, "logged": kinds, "bound": bound,
                     "verdict": verdict})
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=str))
    failed = [r["fault"] for r in rows if r["verdict"] == "FAIL"]
    print(f"criteria: {'all hold' if not failed else 'FAIL: ' + ', '.join(failed)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
