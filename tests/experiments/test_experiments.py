"""Experiment sweeps: YAML validation, the local pool, reuse, failures, --only-eval, Dask.

One tiny experiment (2 algorithms x 1 simulated dataset x 2 seeds, 8 s, 2 local workers) is run
once per module and reused by the tests that follow it.
"""
import json
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import yaml

from openvins_py.experiments import ExperimentError, load_experiment, run_experiment
from openvins_py.experiments.cli import main as cli_main
from openvins_py.experiments.jobs import execute_job, expand_jobs

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "sim_default" / "estimator_config.yaml"
TRAJ = REPO / "data" / "trajectories" / "handheld_walk.txt"
ALGS = {"fej_on": {"config": str(CONFIG), "set": {"use_fej": True}},
        "fej_off": {"config": str(CONFIG), "set": {"use_fej": False}}}
DATASETS = {"walk": {"type": "simulation", "traj": str(TRAJ), "duration": 8}}


def write_yaml(path, data):
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def tiny(out, **extra):
    d = {"name": "tiny", "output": str(out), "algorithms": dict(ALGS), "datasets": DATASETS,
         "seeds": [1, 2], "parallel": {"backend": "local", "workers": 2},
         "evaluation": {"align": "se3", "segments": [1, 2]}}
    d.update(extra)
    return d


def read_rows(path):
    return np.loadtxt(path, comments="#", ndmin=2)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    base = tmp_path_factory.mktemp("exp")
    yml = write_yaml(base / "tiny.yaml", tiny(base / "out"))
    lines = []
    summary = run_experiment(load_experiment(yml), log=lines.append)
    return {"base": base, "yaml": yml, "out": base / "out", "summary": summary,
            "printed": "\n".join(lines)}


# ----------------------------------------------------------------------------------------------
# The tiny experiment
# ----------------------------------------------------------------------------------------------
def test_tiny_experiment_layout_summary_and_tables(tiny_run):
    out, summary = tiny_run["out"], tiny_run["summary"]
    assert summary["counts"] == {"jobs": 4, "ok": 4, "failed": 0, "reused": 0, "ran": 4}
    for alg in ("fej_on", "fej_off"):
        for seed in (1, 2):
            run = out / "runs" / alg / "walk" / f"run{seed}"
            for f in ("estimate.txt", "groundtruth.txt", "state_estimate.txt", "state_std.txt",
                      "state_groundtruth.txt", "timing.csv", "job.json", "log.txt",
                      "config/estimator_config.yaml"):
                assert (run / f).is_file(), run / f
            copy = out / "algorithms" / alg / "walk" / f"run{seed}.txt"
            assert copy.read_bytes() == (run / "estimate.txt").read_bytes()
            assert ((out / "timing" / alg / "walk" / f"run{seed}.csv").read_bytes()
                    == (run / "timing.csv").read_bytes())
            saved = yaml.safe_load((run / "config" / "estimator_config.yaml").read_text()
                                   .replace("%YAML:1.0", ""))
            assert saved["use_fej"] is (alg == "fej_on")  # the override reached the run
    assert (out / "truth" / "walk.txt").is_file()
    assert len(read_rows(out / "truth" / "walk.txt")) == len(
        read_rows(out / "runs" / "fej_on" / "walk" / "run1" / "groundtruth.txt"))

    # seeds and overrides change the estimate; nothing else does
    est = {(a, s): read_rows(out / "algorithms" / a / "walk" / f"run{s}.txt")
           for a in ("fej_on", "fej_off") for s in (1, 2)}
    assert not np.array_equal(est["fej_on", 1], est["fej_on", 2])
    assert not np.array_equal(est["fej_on", 1], est["fej_off", 1])

    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["counts"] == summary["counts"]
    ate = on_disk["errors"]["ate"]
    for alg in ("fej_on", "fej_off"):
        assert ate[alg]["walk"]["runs"] == 2
        assert 0.0 < ate[alg]["walk"]["mean_pos"] < 0.3  # an 8 s simulated run: centimetres
        assert 0.0 < ate[alg]["walk"]["mean_ori"] < 3.0
        assert on_disk["timing"][alg]["walk"]["runs"] == 2
        assert on_disk["timing"][alg]["walk"]["total_ms"] > 0
    assert set(on_disk["errors"]["rpe"]["fej_on"]) == {"1", "2"}
    for job in on_disk["jobs"]:
        assert job["status"] == "ok" and job["error"] is None and job["frames"] > 50

    printed = tiny_run["printed"]
    for table in ("ate", "rpe", "timing"):
        lines = on_disk["latex"][table]
        assert any(ln.startswith("fej\\_on & ") for ln in lines), lines
        for ln in lines:
            assert ln in printed
    assert "4/4 jobs ok" in printed


def test_job_is_deterministic_in_another_process(tiny_run, tmp_path):
    """The same job run here (not in a pool worker) writes the same estimate."""
    spec = load_experiment(tiny_run["yaml"])
    spec.output = str(tmp_path)
    job = [j for j in expand_jobs(spec) if j.algorithm.name == "fej_off" and j.seed == 2][0]
    record = execute_job(job)
    assert record["status"] == "ok", record["error"]
    ref = tiny_run["out"] / "runs" / "fej_off" / "walk" / "run2" / "estimate.txt"
    assert (Path(job.run_dir) / "estimate.txt").read_bytes() == ref.read_bytes()


def test_failing_job_reported_while_others_run_and_done_jobs_reused(tiny_run, capsys):
    base = tiny_run["base"]
    algs = dict(ALGS)
    algs["bad"] = {"config": str(CONFIG), "set": {"max_clones": 1}}       # out of range
    algs["slam"] = {"config": str(CONFIG), "set": {"max_slam": 15}}
    yml = write_yaml(base / "more.yaml", tiny(tiny_run["out"], algorithms=algs))
    before = (tiny_run["out"] / "runs" / "fej_on" / "walk" / "run1" / "job.json").stat().st_mtime_ns
    rc = cli_main([str(yml)])
    printed = capsys.readouterr().out
    assert rc == 1
    summary = json.loads((tiny_run["out"] / "summary.json").read_text())
    assert summary["counts"] == {"jobs": 8, "ok": 6, "failed": 2, "reused": 4, "ran": 4}
    failed = {f["key"]: f["error"] for f in summary["failed"]}
    assert set(failed) == {"bad/walk/run1", "bad/walk/run2"}
    for err in failed.values():
        assert "max_clones" in err and ">= 2" in err, err
        assert f"failed bad/walk/run1: {err}" in printed
    # the good new algorithm ran and is evaluated; the failed one is not in the layout
    assert summary["errors"]["ate"]["slam"]["walk"]["runs"] == 2
    assert "bad" not in summary["errors"]["ate"]
    assert not (tiny_run["out"] / "algorithms" / "bad").exists()
    # reused, not rerun
    after = (tiny_run["out"] / "runs" / "fej_on" / "walk" / "run1" / "job.json").stat().st_mtime_ns
    assert after == before


def test_only_eval_reuses_outputs(tiny_run, capsys):
    out = tiny_run["out"]
    stamp = (out / "runs" / "fej_on" / "walk" / "run2" / "estimate.txt").stat().st_mtime_ns
    (out / "summary.json").unlink()
    rc = cli_main([str(tiny_run["yaml"]), "--only-eval"])
    printed = capsys.readouterr().out
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["counts"]["ran"] == 0 and summary["counts"]["ok"] == 4
    assert set(summary["errors"]["ate"]) == {"fej_on", "fej_off"}  # layout rebuilt for this spec
    assert "ATE (se3 alignment" in printed and "fej\\_off & " in printed
    assert (out / "runs" / "fej_on" / "walk" / "run2" / "estimate.txt").stat().st_mtime_ns == stamp
    # a changed setting is not silently reused
    algs = dict(ALGS)
    algs["fej_on"] = {"config": str(CONFIG), "set": {"use_fej": True, "max_clones": 9}}
    changed = write_yaml(tiny_run["base"] / "changed.yaml", tiny(out, algorithms=algs))
    summary = run_experiment(changed, only_eval=True, log=lambda s: None)
    assert summary["counts"]["failed"] == 2
    assert all("outdated" in f["error"] for f in summary["failed"])


def test_changed_settings_are_not_reused(tiny_run):
    from openvins_py.experiments.jobs import is_complete
    spec = load_experiment(tiny_run["yaml"])
    assert all(is_complete(j) for j in expand_jobs(spec))
    spec.algorithms["fej_on"].overrides["max_clones"] = 9
    spec.datasets["walk"].duration = 7.0
    assert not any(is_complete(j) for j in expand_jobs(spec))


def test_edited_input_files_are_not_reused(tiny_run, tmp_path):
    """A job's identity includes its config folder's YAML files and the trajectory."""
    import shutil
    from openvins_py.experiments.jobs import Job
    cfg = tmp_path / "cfg"
    shutil.copytree(CONFIG.parent, cfg)
    traj = tmp_path / "traj.txt"
    shutil.copyfile(TRAJ, traj)
    spec = load_experiment(write_yaml(tmp_path / "e.yaml", tiny(
        tmp_path / "o", algorithms={"a": {"config": str(cfg)}},
        datasets={"w": {"type": "simulation", "traj": str(traj)}})))
    job = expand_jobs(spec)[0]
    ref = job.fingerprint()
    assert Job(job.algorithm, job.dataset, job.seed, "elsewhere").fingerprint() == ref
    with open(cfg / "kalibr_imu_chain.yaml", "a") as fh:
        fh.write("\n# edited\n")
    assert job.fingerprint() != ref
    ref = job.fingerprint()
    with open(traj, "a") as fh:
        fh.write("# edited\n")
    assert job.fingerprint() != ref


def test_only_eval_without_outputs_reports_missing(tmp_path, capsys):
    yml = write_yaml(tmp_path / "e.yaml", tiny(tmp_path / "out"))
    assert cli_main([str(yml), "--only-eval"]) == 1
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["counts"]["ok"] == 0 and summary["counts"]["failed"] == 4
    assert summary["evaluation_error"]
    assert all(j["status"] == "missing" for j in summary["jobs"])


# ----------------------------------------------------------------------------------------------
# Recordings and EuRoC sequences
# ----------------------------------------------------------------------------------------------
def test_recording_dataset_overrides_and_repeats(tmp_path, capsys):
    from openvins_py.cli.run_simulation import main as run_simulation
    rec = tmp_path / "rec"
    assert run_simulation([str(CONFIG), "--traj", str(TRAJ), "--duration", "5", "--seed", "4",
                           "--export", str(rec), "--no-estimate"]) == 0
    capsys.readouterr()
    algs = {"short": {"config": str(CONFIG.parent),  # a folder: its estimator_config.yaml
                      "set": {"max_clones": 8, "init_dyn_bias_g": [0.0, 0.001, 0.0]}},
            "bad": {"config": str(CONFIG), "set": {"feat_rep_msckf": "GLOBAL_4D"}}}
    yml = write_yaml(tmp_path / "e.yaml", tiny(tmp_path / "out", algorithms=algs,
                                               datasets={"rec": {"type": "recording",
                                                                 "path": str(rec)}}))
    summary = run_experiment(yml, log=lambda s: None)
    assert summary["counts"]["ok"] == 2 and summary["counts"]["failed"] == 2, summary["failed"]
    for f in summary["failed"]:
        assert "feat_rep_msckf" in f["error"] and "GLOBAL_4D" in f["error"], f["error"]
    run1 = tmp_path / "out" / "runs" / "short" / "rec" / "run1"
    saved = yaml.safe_load((run1 / "config" / "estimator_config.yaml").read_text()
                           .replace("%YAML:1.0", ""))
    assert saved["max_clones"] == 8 and saved["init_dyn_bias_g"] == [0.0, 0.001, 0.0]
    # a recording's "seeds" are repeats of the same input: the same estimate
    run2 = run1.parent / "run2"
    assert (run1 / "estimate.txt").read_bytes() == (run2 / "estimate.txt").read_bytes()
    assert summary["errors"]["ate"]["short"]["rec"]["mean_pos"] < 0.3


EUROC = REPO.parent / "shared" / "data" / "euroc_micro"


@pytest.mark.skipif(not (EUROC / "mav0").is_dir(), reason="workspace EuRoC snippet absent")
def test_euroc_dataset_window(tmp_path):
    algs = {"mono": {"config": str(REPO / "configs" / "euroc_mav"), "set": {"max_cameras": 1}}}
    yml = write_yaml(tmp_path / "e.yaml", tiny(
        tmp_path / "out", algorithms=algs, seeds=[1], parallel={"workers": 1},
        datasets={"v101": {"type": "euroc", "path": str(EUROC), "start": 0.5, "end": 1.5}}))
    summary = run_experiment(yml, log=lambda s: None)
    assert summary["counts"]["ok"] == 1, summary["failed"]
    job = summary["jobs"][0]
    assert 15 <= job["frames"] <= 25  # 1 s of 20 Hz images
    est = read_rows(tmp_path / "out" / "algorithms" / "mono" / "v101" / "run1.txt")
    assert est[-1, 0] - est[0, 0] == pytest.approx(1.0, abs=0.1)
    assert (tmp_path / "out" / "truth" / "v101.txt").is_file()
    # the platform is at rest: a whole-trajectory se3 alignment is flagged
    assert any("v101" in w and "se3single" in w for w in summary["warnings"])


# ----------------------------------------------------------------------------------------------
# Dask (optional)
# ----------------------------------------------------------------------------------------------
def test_dask_missing_gives_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "dask", None)
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    yml = write_yaml(tmp_path / "e.yaml", tiny(tmp_path / "out", parallel={"backend": "dask"}))
    with pytest.raises(ExperimentError, match=r"dask\.distributed.*backend: local"):
        run_experiment(yml, log=lambda s: None)
    assert not (tmp_path / "out" / "runs").exists()  # nothing ran


def test_dask_is_not_required():
    import configparser
    cfg = configparser.ConfigParser()
    cfg.read(REPO / "setup.cfg")
    assert "dask" not in cfg["options"]["install_requires"]
    assert "dask" not in sys.modules or sys.modules["dask"] is None


class _FakeFuture:
    def __init__(self, key, fn, args):
        self.key = key
        try:
            self._value, self._exc = fn(*args), None
        except Exception as exc:  # noqa: BLE001
            self._value, self._exc = None, exc

    def result(self):
        if self._exc is not None:
            raise self._exc
        return self._value


def _fake_dask(calls):
    class Client:
        def __init__(self, target):
            calls.append(("client", target))

        def submit(self, fn, *args, pure=True):
            assert pure is False
            calls.append(("submit", args[0].key))
            return _FakeFuture(f"k{len(calls)}", fn, args)

        def close(self):
            calls.append(("close",))

    class LocalCluster:
        def __init__(self, n_workers, threads_per_worker, processes):
            calls.append(("cluster", n_workers, threads_per_worker, processes))

        def close(self):
            calls.append(("cluster_close",))

    mod = types.ModuleType("dask.distributed")
    mod.Client, mod.LocalCluster = Client, LocalCluster
    mod.as_completed = lambda futures: iter(reversed(list(futures)))
    pkg = types.ModuleType("dask")
    pkg.distributed = mod
    return pkg, mod


def test_dask_backend_path(tiny_run, tmp_path, monkeypatch):
    """The dask code path with a stand-in Client (runs the jobs here): records, a failing
    job, and the same estimate as the local pool."""
    calls = []
    pkg, mod = _fake_dask(calls)
    monkeypatch.setitem(sys.modules, "dask", pkg)
    monkeypatch.setitem(sys.modules, "dask.distributed", mod)
    algs = {"fej_on": ALGS["fej_on"], "bad": {"config": str(CONFIG), "set": {"use_fej": "yes"}}}
    yml = write_yaml(tmp_path / "e.yaml", tiny(tmp_path / "out", algorithms=algs, seeds=[1],
                                               parallel={"backend": "dask", "workers": 3}))
    summary = run_experiment(yml, log=lambda s: None)
    assert ("cluster", 3, 1, True) in calls and ("close",) in calls and ("cluster_close",) in calls
    assert sorted(c[1] for c in calls if c[0] == "submit") == ["bad/walk/run1", "fej_on/walk/run1"]
    assert summary["counts"]["ok"] == 1 and summary["counts"]["failed"] == 1
    assert "use_fej" in summary["failed"][0]["error"]
    ref = tiny_run["out"] / "runs" / "fej_on" / "walk" / "run1" / "estimate.txt"
    got = tmp_path / "out" / "runs" / "fej_on" / "walk" / "run1" / "estimate.txt"
    assert got.read_bytes() == ref.read_bytes()


# ----------------------------------------------------------------------------------------------
# Validation
# ----------------------------------------------------------------------------------------------
def _error(tmp_path, data, name="bad.yaml"):
    yml = write_yaml(tmp_path / name, data)
    with pytest.raises(ExperimentError) as info:
        load_experiment(yml)
    msg = str(info.value)
    assert str(yml) in msg, msg  # the file is always named
    return msg


def test_unknown_keys_suggest_the_closest(tmp_path):
    d = tiny(tmp_path / "o")
    d["seed"] = d.pop("seeds")
    assert "unknown key 'seed'" in _error(tmp_path, d) and "did you mean 'seeds'" in \
        _error(tmp_path, d)
    d = tiny(tmp_path / "o", algorithms={"a": {"config": str(CONFIG), "sett": {}}})
    msg = _error(tmp_path, d)
    assert "'algorithms.a.sett'" in msg and "did you mean 'set'" in msg and "line" in msg
    d = tiny(tmp_path / "o", algorithms={"a": {"config": str(CONFIG), "set": {"use_fejj": 1}}})
    msg = _error(tmp_path, d)
    assert "'algorithms.a.set.use_fejj'" in msg and "did you mean 'use_fej'" in msg
    d = tiny(tmp_path / "o", parallel={"backend": "local", "worker": 2})
    assert "did you mean 'workers'" in _error(tmp_path, d)
    d = tiny(tmp_path / "o", datasets={"w": {"type": "simulation", "traj": str(TRAJ),
                                             "durration": 3}})
    assert "did you mean 'duration'" in _error(tmp_path, d)
    d = tiny(tmp_path / "o", datasets={"w": {"type": "euroc", "path": str(tmp_path),
                                             "stat": 3}})
    assert "did you mean 'start'" in _error(tmp_path, d)


def test_missing_files_are_named(tmp_path):
    d = tiny(tmp_path / "o", algorithms={"a": {"config": "nowhere/estimator_config.yaml"}})
    msg = _error(tmp_path, d)
    assert "'algorithms.a.config'" in msg and str(tmp_path / "nowhere" /
                                                   "estimator_config.yaml") in msg
    lines = (tmp_path / "bad.yaml").read_text().splitlines()
    line = next(i for i, ln in enumerate(lines, 1) if "config: nowhere" in ln)
    assert f"line {line}:" in msg  # the key's line in the file
    d = tiny(tmp_path / "o", datasets={"w": {"type": "simulation", "traj": "missing.txt"}})
    msg = _error(tmp_path, d)
    assert "'datasets.w.traj'" in msg and str(tmp_path / "missing.txt") in msg
    d = tiny(tmp_path / "o", datasets={"r": {"type": "recording", "path": "no_rec"}})
    assert "folder not found" in _error(tmp_path, d)
    d = tiny(tmp_path / "o", algorithms={"a": {"set": {"use_fej": True}}})
    assert "missing key 'config'" in _error(tmp_path, d)
    with pytest.raises(ExperimentError, match="file not found"):
        load_experiment(tmp_path / "absent.yaml")


def test_bad_values(tmp_path):
    cases = [
        (tiny(tmp_path / "o", seeds=[1, 1]), "seeds given twice"),
        (tiny(tmp_path / "o", seeds=3), "non-empty list of integers"),
        (tiny(tmp_path / "o", seeds=[1, -2]), ">= 0"),
        (tiny(tmp_path / "o", datasets={"w": {"type": "simulaton"}}), "valid values: simulation"),
        (tiny(tmp_path / "o", datasets={"w": {"traj": str(TRAJ)}}), "missing key 'type'"),
        (tiny(tmp_path / "o", datasets={"w": {"type": "simulation", "duration": -1}}), "> 0"),
        (tiny(tmp_path / "o", datasets={"w": {"type": "euroc", "path": str(tmp_path),
                                              "start": 5, "end": 2}}), "must be after start"),
        (tiny(tmp_path / "o", datasets={"a/b": DATASETS["walk"]}), "folder name"),
        (tiny(tmp_path / "o", parallel={"backend": "slurm"}), "valid values: local, dask"),
        (tiny(tmp_path / "o", parallel={"workers": 0}), "integer >= 1"),
        (tiny(tmp_path / "o", parallel={"scheduler": "tcp://x:8786"}), "needs backend: dask"),
        (tiny(tmp_path / "o", evaluation={"align": "sim4"}), "valid values"),
        (tiny(tmp_path / "o", evaluation={"segments": [0]}), "positive numbers"),
        (tiny(tmp_path / "o", algorithms={"a": {"config": str(CONFIG), "init": "static"}}),
         "valid values: groundtruth, auto"),
        (tiny(tmp_path / "o", algorithms={}), "no algorithm"),
    ]
    for data, expected in cases:
        msg = _error(tmp_path, data)
        assert expected in msg, (expected, msg)
    d = tiny(tmp_path / "o")
    del d["output"]
    assert "missing key 'output'" in _error(tmp_path, d)
    (tmp_path / "dup.yaml").write_text("name: a\nname: b\n")
    with pytest.raises(ExperimentError, match="line 2.*given twice"):
        load_experiment(tmp_path / "dup.yaml")


def test_cli_bad_file_exit_2(tmp_path, capsys):
    yml = write_yaml(tmp_path / "e.yaml", tiny(tmp_path / "o", sedes=[1]))
    assert cli_main([str(yml)]) == 2
    err = capsys.readouterr().err
    assert "unknown key 'sedes'" in err and "did you mean 'seeds'" in err


def test_example_experiment_is_valid():
    spec = load_experiment(REPO / "configs" / "experiments" / "example_sim.yaml")
    assert list(spec.algorithms) == ["fej_on", "fej_off"]
    assert spec.algorithms["fej_off"].overrides == {"use_fej": False}
    assert spec.algorithms["fej_on"].config == str(CONFIG)
    assert spec.datasets["drone_figure8"].traj == str(REPO / "data" / "trajectories" /
                                                      "drone_figure8.txt")
    assert spec.datasets["handheld_walk"].duration == 30.0 and spec.seeds == [1, 2, 3]
    assert spec.output == str(REPO / "output" / "experiments" / "example_sim")
    assert len(expand_jobs(spec)) == 12
