"""``scripts/make_trajectories.py``: the shipped files and ``--seed K`` (unseen trajectories)."""
import hashlib
import importlib.util
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]


def _script():
    spec = importlib.util.spec_from_file_location("make_trajectories",
                                                  REPO / "scripts" / "make_trajectories.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _digest(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def test_default_rewrites_the_shipped_files_and_seeds_give_new_deterministic_ones(tmp_path):
    mt = _script()
    mt.main(["--out", str(tmp_path / "shipped"), "--profiles", "handheld_walk"])
    shipped = REPO / "data" / "trajectories" / "handheld_walk.txt"
    assert _digest(tmp_path / "shipped" / "handheld_walk.txt") == _digest(shipped)
    for run in ("a", "b"):
        mt.main(["--out", str(tmp_path / run), "--seed", "100", "101",
                 "--profiles", "handheld_walk", "drone_figure8"])
    names = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert names == ["drone_figure8_s100.txt", "drone_figure8_s101.txt",
                     "handheld_walk_s100.txt", "handheld_walk_s101.txt"]
    for n in names:  # deterministic
        assert _digest(tmp_path / "a" / n) == _digest(tmp_path / "b" / n)
    a = np.loadtxt(tmp_path / "a" / "handheld_walk_s100.txt")
    b = np.loadtxt(tmp_path / "a" / "handheld_walk_s101.txt")
    s = np.loadtxt(shipped)
    assert a.shape == s.shape  # same duration and rate
    # another motion: positions differ by metres, not by rounding
    assert np.abs(a[:, 1:4] - b[:, 1:4]).max() > 1.0 and np.abs(a[:, 1:4] - s[:, 1:4]).max() > 1.0
    assert "seed 100" in (tmp_path / "a" / "handheld_walk_s100.txt").read_text().splitlines()[1]
