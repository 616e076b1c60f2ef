"""One job = one algorithm on one dataset with one seed, run in a worker process.

:func:`execute_job` is what the local process pool and the Dask workers call: it runs the
estimator into the job's run folder (outputs as described in README "Outputs", plus
``log.txt`` with everything the run printed and ``job.json`` with its status) and returns the
job record. It never raises for a failing run: the error text is in the record. The runs
themselves are ``runs.simulation_run``, ``runs.recording_run`` and ``runs.dataset_run``.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import os
import shutil
import time
import traceback
from dataclasses import asdict, dataclass
from pathlib import Path

from .spec import AlgorithmSpec, DatasetSpec, ExperimentSpec

JOB_FILE = "job.json"
LOG_FILE = "log.txt"
STATUS_OK, STATUS_FAILED = "ok", "failed"


@dataclass(frozen=True)
class Job:
    algorithm: AlgorithmSpec
    dataset: DatasetSpec
    seed: int
    run_dir: str

    @property
    def key(self):
        return f"{self.algorithm.name}/{self.dataset.name}/run{self.seed}"

    def fingerprint(self):
        """Hash of what determines the run's result: the settings, the seed, the config
        folder's YAML files (config + Kalibr) and a simulated trajectory's file. The content of
        recording / EuRoC folders is not hashed (use --force after changing one)."""
        files = sorted(Path(self.algorithm.config).parent.glob("*.yaml"))
        if self.dataset.traj:
            files.append(Path(self.dataset.traj))
        data = {"algorithm": asdict(self.algorithm), "dataset": asdict(self.dataset),
                "seed": self.seed, "files": _files_digest(files)}
        text = json.dumps(data, sort_keys=True, default=str)
        return hashlib.sha1(text.encode("utf-8")).hexdigest()[:16]


def _files_digest(paths):
    h = hashlib.sha1()
    for p in paths:
        h.update(str(p).encode("utf-8"))
        try:
            h.update(Path(p).read_bytes())
        except OSError:
            h.update(b"<missing>")
    return h.hexdigest()


def run_folder(output, algorithm, dataset, seed):
    return str(Path(output) / "runs" / algorithm / dataset / f"run{seed}")


def expand_jobs(spec: ExperimentSpec) -> list[Job]:
    """algorithms x datasets x seeds, in file order (the order of the report)."""
    return [Job(a, d, s, run_folder(spec.output, a.name, d.name, s))
            for a in spec.algorithms.values() for d in spec.datasets.values()
            for s in spec.seeds]


def read_record(job: Job):
    """The job's ``job.json`` record, or None when it has not run (or the file is unreadable)."""
    path = Path(job.run_dir) / JOB_FILE
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except (OSError, ValueError):
        return None


def is_complete(job: Job, record=None):
    """True when the job ran successfully with the same settings and its outputs exist."""
    record = read_record(job) if record is None else record
    return (record is not None and record.get("status") == STATUS_OK
            and record.get("fingerprint") == job.fingerprint()
            and (Path(job.run_dir) / "estimate.txt").is_file())


# ----------------------------------------------------------------------------------------------
# The runs
# ----------------------------------------------------------------------------------------------
def _summary_dict(summary):
    return {k: v for k, v in summary.as_dict().items() if k != "vio"}


def _run_simulation(job: Job, out: Path):
    from ..core.config import save_config
    from ..runs.simulation_run import build_simulation, run_estimator_on_simulation
    alg, ds = job.algorithm, job.dataset
    est_opts, sim = build_simulation(alg.config, ds.traj, job.seed, ds.duration, alg.overrides)
    kwargs = {}
    if alg.init == "auto":
        # the filter's own initializer: dynamic if the config says so, else static
        mode = "dynamic" if est_opts.init.init_dyn_use else "static"
        kwargs["init"] = mode
        est_opts.init.init_dyn_use = mode == "dynamic"
    save_config(est_opts, out / "config")
    return _summary_dict(run_estimator_on_simulation(est_opts, sim, str(out), **kwargs))


def _run_euroc(job: Job, out: Path):
    import warnings
    from ..runs.dataset_run import is_bag, open_bag, open_euroc, prepare_options, run_euroc
    from ..core.config import load_config, save_config
    alg, ds = job.algorithm, job.dataset
    opts = load_config(alg.config, overrides=alg.overrides)
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        dataset = (open_bag(ds.path, opts, ds.gt) if is_bag(ds.path) else open_euroc(ds.path, opts))
    save_config(opts, out / "config")
    opts = prepare_options(opts)
    summary = _summary_dict(run_euroc(opts, dataset, str(out), ds.start, ds.end, alg.init))
    from ..runs.plots import write_run_plots
    try:
        write_run_plots(out)
    except Exception as exc:  # noqa: BLE001 - a plot never fails the run
        logging.getLogger("openvins_py").warning("plots of %s not written: %s", out, exc)
    return summary


def _run_recording(job: Job, out: Path):
    from ..core.config import load_config, save_config
    from ..runs.recording_run import prepare_recording_options, run_on_recording
    from ..datasets.recording import load_recording
    alg, ds = job.algorithm, job.dataset
    opts = load_config(alg.config, overrides=alg.overrides)
    rec = load_recording(ds.path, imu_max_gyro=opts.imu_max_gyro, imu_max_accel=opts.imu_max_accel,
                         imu_max_gap=opts.state.imu_max_gap)
    prepare_recording_options(opts, rec, "recording")
    save_config(opts, out / "config")
    return _summary_dict(run_on_recording(opts, rec, str(out)))


_RUNNERS = {"simulation": _run_simulation, "recording": _run_recording, "euroc": _run_euroc}


# ----------------------------------------------------------------------------------------------
# Worker entry point
# ----------------------------------------------------------------------------------------------
@contextlib.contextmanager
def _captured_output(log_path):
    """stdout, stderr, warnings and logging of the run into ``log_path``."""
    root = logging.getLogger()
    saved_handlers, saved_level = root.handlers[:], root.level
    with open(log_path, "w", encoding="utf-8") as fh:
        handler = logging.StreamHandler(fh)
        handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
        root.handlers = [handler]
        root.setLevel(logging.INFO)
        try:
            with contextlib.redirect_stdout(fh), contextlib.redirect_stderr(fh):
                yield fh
        finally:
            root.handlers, root.level = saved_handlers, saved_level


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if hasattr(v, "item") and not isinstance(v, (str, bytes)):  # numpy scalar
        try:
            v = v.item()
        except (TypeError, ValueError):
            return str(v)
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    return str(v)


def _error_text(exc):
    """The project's own errors already name the file and key: keep their message as is."""
    text = str(exc).strip()
    if text and (type(exc).__module__.startswith("openvins_py")
                 or isinstance(exc, (FileNotFoundError, SystemExit))):
        return text
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def write_record(job: Job, record):
    path = Path(job.run_dir) / JOB_FILE
    tmp = path.with_suffix(".json.tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(_jsonable(record), fh, indent=2, sort_keys=True)
    os.replace(tmp, path)


def execute_job(job: Job) -> dict:
    """Run ``job`` into a fresh ``job.run_dir``; return (and write) its record.

    Record: ``algorithm, dataset, seed, run_dir, fingerprint, status ('ok' | 'failed'),
    error (text or None), summary (the run's numbers: frames, ate_pos, ...), wall_s``.
    A run that stopped part-way is 'failed' (its outputs up to then stay in the folder).
    """
    from ..utils.threads import limit_blas_threads
    limit_blas_threads()
    out = Path(job.run_dir)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    record = {"algorithm": job.algorithm.name, "dataset": job.dataset.name, "seed": job.seed,
              "run_dir": str(out), "fingerprint": job.fingerprint(), "status": STATUS_FAILED,
              "error": None, "summary": {}}
    t0 = time.perf_counter()
    with _captured_output(out / LOG_FILE) as log:
        try:
            summary = _RUNNERS[job.dataset.type](job, out)
            record["summary"] = summary
            if summary.get("error"):
                record["error"] = f"stopped early: {summary['error']}"
            elif not summary.get("frames"):
                record["error"] = "no frame was estimated (the filter never initialized)"
            elif not (out / "estimate.txt").is_file():
                record["error"] = "the run wrote no estimate.txt"
            else:
                record["status"] = STATUS_OK
        except BaseException as exc:  # noqa: BLE001 - every failure becomes the record's error
            if isinstance(exc, KeyboardInterrupt):
                raise
            record["error"] = _error_text(exc)
            traceback.print_exc(file=log)
    record["wall_s"] = time.perf_counter() - t0
    write_record(job, record)
    return _jsonable(record)
