"""Experiment files: algorithms x datasets x seeds, validated into :class:`ExperimentSpec`.

An experiment YAML (all relative paths are relative to the YAML file's folder)::

    name: fej_study
    output: ../../output/experiments/fej_study
    algorithms:
      fej_on:  {config: ../sim_default/estimator_config.yaml, set: {use_fej: true}}
      fej_off: {config: ../sim_default/estimator_config.yaml, set: {use_fej: false}}
    datasets:
      walk:  {type: simulation, traj: ../../data/trajectories/handheld_walk.txt, duration: 30}
      rec:   {type: recording, path: ../../output/some_recording}
      v101:  {type: euroc, path: /data/euroc/V1_01_easy, start: 0, end: 60}
    seeds: [1, 2, 3]
    parallel: {backend: local, workers: 2}           # or {backend: dask, scheduler: tcp://...}
    evaluation: {align: se3, segments: [8, 16, 24, 32, 40, 48], max_diff: 0.02}

Every mistake raises :class:`ExperimentError` naming the file, the line and the dotted key;
an unknown key names the closest known one. The YAML reading (line numbers, duplicate keys)
and the known estimator keys come from the config loader.
"""
from __future__ import annotations

import difflib
import math
import os
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path

from ..core.config import KNOWN_KEYS, MASK_KEY_PATTERN, ConfigError, YamlMapping, describe_value, read_yaml
from ..eval.alignment import ALIGN_MODES

DATASET_TYPES = ("simulation", "recording", "euroc")
BACKENDS = ("local", "dask")
INIT_MODES = ("groundtruth", "auto")
DEFAULT_SEGMENTS = (8.0, 16.0, 24.0, 32.0, 40.0, 48.0)
# Names become folder and file names (and ov_eval dataset keys).
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*")

_TOP_KEYS = ("name", "output", "algorithms", "datasets", "seeds", "parallel", "evaluation")
_REQUIRED_TOP = ("name", "output", "algorithms", "datasets", "seeds")
_ALGORITHM_KEYS = ("config", "set", "init")
_DATASET_KEYS = {"simulation": ("type", "traj", "duration"),
                 "recording": ("type", "path"),
                 "euroc": ("type", "path", "start", "end")}
_PARALLEL_KEYS = ("backend", "workers", "scheduler")
_EVALUATION_KEYS = ("align", "segments", "max_diff")


class ExperimentError(ConfigError):
    """A problem in an experiment file: the message names the file, line and key."""


@dataclass
class AlgorithmSpec:
    """One estimator setting: a config file plus key overrides (``set``)."""
    name: str
    config: str                       # absolute path of the estimator_config.yaml
    overrides: dict = field(default_factory=dict)
    init: str = "groundtruth"         # groundtruth: true start state; auto: the initializers


@dataclass
class DatasetSpec:
    """A simulated trajectory, a measurement recording or a EuRoC sequence."""
    name: str
    type: str
    traj: str | None = None           # simulation: trajectory file (None: the config's)
    duration: float | None = None     # simulation: seconds simulated
    path: str | None = None           # recording / euroc folder
    start: float | None = None        # euroc: seconds after the first image
    end: float | None = None


@dataclass
class ParallelSpec:
    backend: str = "local"
    workers: int | None = None        # None: min(cpu count, jobs)
    scheduler: str | None = None      # dask scheduler address (None: a local dask cluster)


@dataclass
class EvaluationSpec:
    align: str = "se3"
    segments: tuple = DEFAULT_SEGMENTS
    max_diff: float = 0.02


@dataclass
class ExperimentSpec:
    """A validated experiment (paths absolute)."""
    name: str
    output: str
    algorithms: dict                  # name -> AlgorithmSpec (file order)
    datasets: dict                    # name -> DatasetSpec (file order)
    seeds: list
    parallel: ParallelSpec = field(default_factory=ParallelSpec)
    evaluation: EvaluationSpec = field(default_factory=EvaluationSpec)
    source: str = ""                  # the YAML file

    def as_dict(self):
        """Plain, YAML/JSON-dumpable form (for the provenance copy and summary.json)."""
        d = asdict(self)
        d["evaluation"]["segments"] = list(self.evaluation.segments)
        return d


# ----------------------------------------------------------------------------------------------
# Helpers on the config loader's entries
# ----------------------------------------------------------------------------------------------
def _where(entry, dotted):
    return entry.where(dotted)


def _plain(value):
    """An entry value with nested mappings turned into plain dicts."""
    if isinstance(value, YamlMapping):
        return {k: _plain(e.value) for k, e in value.items()}
    return value


def _closest_hint(key, known):
    match = difflib.get_close_matches(key, list(known), n=1, cutoff=0.6)
    return f" (did you mean '{match[0]}'?)" if match else f" (known keys: {', '.join(known)})"


def _check_keys(mapping, known, prefix):
    """Reject keys of ``mapping`` not in ``known``, naming the closest known key."""
    for key, entry in mapping.items():
        if key not in known:
            raise ExperimentError(f"{entry.place()}: unknown key '{prefix}{key}'"
                                  f"{_closest_hint(key, known)}")


def _mapping(entry, dotted):
    if not isinstance(entry.value, YamlMapping):
        raise ExperimentError(f"{_where(entry, dotted)}: expected a mapping, got "
                              f"{describe_value(entry.value)}")
    return entry.value


def _string(entry, dotted):
    if not isinstance(entry.value, str) or not entry.value.strip():
        raise ExperimentError(f"{_where(entry, dotted)}: expected a non-empty string, got "
                              f"{describe_value(entry.value)}")
    return entry.value


def _number(entry, dotted, positive=False, nonneg=False):
    v = entry.value
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ExperimentError(f"{_where(entry, dotted)}: expected a number, got {describe_value(v)}")
    if not math.isfinite(v):
        raise ExperimentError(f"{_where(entry, dotted)}: {v!r} is not a finite number")
    if positive and not v > 0:
        raise ExperimentError(f"{_where(entry, dotted)}: must be > 0, got {v}")
    if nonneg and not v >= 0:
        raise ExperimentError(f"{_where(entry, dotted)}: must be >= 0, got {v}")
    return float(v)


def _choice(entry, dotted, allowed):
    if entry.value not in allowed:
        raise ExperimentError(f"{_where(entry, dotted)}: {describe_value(entry.value)} is not valid; "
                              f"valid values: {', '.join(allowed)}")
    return entry.value


def _name(key, entry, dotted):
    if not _NAME.fullmatch(key):
        raise ExperimentError(f"{entry.place()}: the name '{dotted}' must be letters, digits, "
                              f"'_', '.', '+' or '-' (it becomes a folder name)")
    return key


def _path(entry, dotted, base, kind):
    """Absolute path of a string entry (relative to ``base``), which must exist as ``kind``."""
    p = Path(os.path.expanduser(_string(entry, dotted)))
    p = (p if p.is_absolute() else Path(base) / p).resolve()
    if kind == "file" and not p.is_file():
        raise ExperimentError(f"{_where(entry, dotted)}: file not found: {p}")
    if kind == "dir" and not p.is_dir():
        raise ExperimentError(f"{_where(entry, dotted)}: folder not found: {p}")
    return str(p)


# ----------------------------------------------------------------------------------------------
# Sections
# ----------------------------------------------------------------------------------------------
def _algorithm(name, entry, base):
    dotted = f"algorithms.{name}"
    _name(name, entry, dotted)
    m = _mapping(entry, dotted)
    _check_keys(m, _ALGORITHM_KEYS, dotted + ".")
    if "config" not in m:
        raise ExperimentError(f"{entry.where(dotted)}: missing key 'config' (the "
                              f"estimator_config.yaml of this algorithm)")
    cfg_entry = m["config"]
    p = Path(os.path.expanduser(_string(cfg_entry, dotted + ".config")))
    p = (p if p.is_absolute() else Path(base) / p).resolve()
    if p.is_dir():
        p = p / "estimator_config.yaml"
    if not p.is_file():
        raise ExperimentError(f"{_where(cfg_entry, dotted + '.config')}: config file not "
                              f"found: {p}")
    overrides = {}
    if "set" in m and m["set"].value is not None:
        for key, e in _mapping(m["set"], dotted + ".set").items():
            if key not in KNOWN_KEYS and not MASK_KEY_PATTERN.fullmatch(key):
                raise ExperimentError(f"{e.place()}: unknown estimator key '{dotted}.set.{key}'"
                                      f"{_closest_hint(key, KNOWN_KEYS)}")
            overrides[key] = _plain(e.value)
    init = _choice(m["init"], dotted + ".init", INIT_MODES) if "init" in m else "groundtruth"
    return AlgorithmSpec(name, str(p), overrides, init)


def _dataset(name, entry, base):
    dotted = f"datasets.{name}"
    _name(name, entry, dotted)
    m = _mapping(entry, dotted)
    if "type" not in m:
        raise ExperimentError(f"{entry.where(dotted)}: missing key 'type' "
                              f"({', '.join(DATASET_TYPES)})")
    kind = _choice(m["type"], dotted + ".type", DATASET_TYPES)
    _check_keys(m, _DATASET_KEYS[kind], dotted + ".")
    ds = DatasetSpec(name, kind)
    if kind == "simulation":
        if "traj" in m:
            ds.traj = _path(m["traj"], dotted + ".traj", base, "file")
        if "duration" in m:
            ds.duration = _number(m["duration"], dotted + ".duration", positive=True)
    else:
        if "path" not in m:
            raise ExperimentError(f"{entry.where(dotted)}: missing key 'path' (the {kind} "
                                  f"folder)")
        ds.path = _path(m["path"], dotted + ".path", base, "dir")
        if kind == "euroc":
            if "start" in m:
                ds.start = _number(m["start"], dotted + ".start", nonneg=True)
            if "end" in m:
                ds.end = _number(m["end"], dotted + ".end", positive=True)
            if ds.start is not None and ds.end is not None and ds.end <= ds.start:
                raise ExperimentError(f"{_where(m['end'], dotted + '.end')}: end ({ds.end:g}) "
                                      f"must be after start ({ds.start:g})")
    return ds


def _seeds(entry):
    v = entry.value
    if not isinstance(v, list) or not v:
        raise ExperimentError(f"{_where(entry, 'seeds')}: expected a non-empty list of "
                              f"integers, got {describe_value(v)}")
    for s in v:
        if isinstance(s, bool) or not isinstance(s, int) or s < 0:
            raise ExperimentError(f"{_where(entry, 'seeds')}: every seed must be an integer "
                                  f">= 0, got {describe_value(s)}")
    dup = sorted({s for s in v if v.count(s) > 1})
    if dup:
        raise ExperimentError(f"{_where(entry, 'seeds')}: seeds given twice: {dup}")
    return [int(s) for s in v]


def _parallel(entry):
    m = _mapping(entry, "parallel")
    _check_keys(m, _PARALLEL_KEYS, "parallel.")
    p = ParallelSpec()
    if "backend" in m:
        p.backend = _choice(m["backend"], "parallel.backend", BACKENDS)
    if "workers" in m:
        w = m["workers"].value
        if isinstance(w, bool) or not isinstance(w, int) or w < 1:
            raise ExperimentError(f"{_where(m['workers'], 'parallel.workers')}: expected an "
                                  f"integer >= 1, got {describe_value(w)}")
        p.workers = int(w)
    if "scheduler" in m:
        p.scheduler = _string(m["scheduler"], "parallel.scheduler")
        if p.backend != "dask":
            raise ExperimentError(f"{_where(m['scheduler'], 'parallel.scheduler')}: a "
                                  f"scheduler address needs backend: dask")
    return p


def _evaluation(entry):
    m = _mapping(entry, "evaluation")
    _check_keys(m, _EVALUATION_KEYS, "evaluation.")
    ev = EvaluationSpec()
    if "align" in m:
        ev.align = _choice(m["align"], "evaluation.align", ALIGN_MODES)
    if "segments" in m:
        segs = m["segments"].value
        if (not isinstance(segs, list) or not segs
                or any(isinstance(s, bool) or not isinstance(s, (int, float)) or not math.isfinite(s)
                       or s <= 0 for s in segs)):
            raise ExperimentError(f"{_where(m['segments'], 'evaluation.segments')}: expected a "
                                  f"non-empty list of positive numbers (metres, finite), got "
                                  f"{describe_value(segs)}")
        ev.segments = tuple(float(s) for s in segs)
    if "max_diff" in m:
        ev.max_diff = _number(m["max_diff"], "evaluation.max_diff", positive=True)
    return ev


def load_experiment(path) -> ExperimentSpec:
    """Read and validate an experiment YAML; raises :class:`ExperimentError`."""
    path = Path(os.path.expanduser(str(path))).resolve()
    try:
        top = read_yaml(path)
    except ExperimentError:
        raise
    except ConfigError as exc:  # missing file, malformed YAML, duplicate key
        raise ExperimentError(str(exc)) from None
    base = path.parent
    _check_keys(top, _TOP_KEYS, "")
    for key in _REQUIRED_TOP:
        if key not in top:
            raise ExperimentError(f"{path}: missing key '{key}'")
    name = _string(top["name"], "name")
    _name(name, top["name"], "name")
    output = Path(os.path.expanduser(_string(top["output"], "output")))
    output = str((output if output.is_absolute() else base / output).resolve())
    if Path(output).is_file():
        raise ExperimentError(f"{_where(top['output'], 'output')}: {output} is a file, not a "
                              f"folder")
    algorithms = {}
    for key, e in _mapping(top["algorithms"], "algorithms").items():
        algorithms[key] = _algorithm(key, e, base)
    datasets = {}
    for key, e in _mapping(top["datasets"], "datasets").items():
        datasets[key] = _dataset(key, e, base)
    if not algorithms:
        raise ExperimentError(f"{_where(top['algorithms'], 'algorithms')}: no algorithm given")
    if not datasets:
        raise ExperimentError(f"{_where(top['datasets'], 'datasets')}: no dataset given")
    for a in algorithms.values():
        if a.init == "auto":
            for d in datasets.values():
                if d.type == "recording":
                    raise ExperimentError(
                        f"{path}: key 'algorithms.{a.name}.init': recordings always start from "
                        f"their ground truth; 'auto' cannot run on dataset '{d.name}'")
    seeds = _seeds(top["seeds"])
    parallel = _parallel(top["parallel"]) if "parallel" in top else ParallelSpec()
    evaluation = _evaluation(top["evaluation"]) if "evaluation" in top else EvaluationSpec()
    return ExperimentSpec(name, output, algorithms, datasets, seeds, parallel, evaluation,
                          str(path))


__all__ = ["ExperimentError", "ExperimentSpec", "AlgorithmSpec", "DatasetSpec", "ParallelSpec",
           "EvaluationSpec", "load_experiment", "DATASET_TYPES", "BACKENDS", "INIT_MODES"]
