"""docs/configuration.md agrees with the key schema; the config package has no import cycle."""
import ast
from pathlib import Path

import pytest

from openvins_py.core.config import KEYS, KNOWN_KEYS, docs, load_config
from openvins_py.core.config.options import VioManagerOptions

REPO = Path(__file__).resolve().parents[2]
DOC = REPO / "docs" / "configuration.md"


def test_generated_key_tables_match_the_file():
    text = DOC.read_text(encoding="utf-8")
    assert docs.render(text) == text, "run: python -m openvins_py.core.config.docs"
    assert docs.main([str(DOC), "--check"]) == 0


def test_check_detects_a_stale_table(tmp_path):
    stale = tmp_path / "configuration.md"
    stale.write_text(DOC.read_text(encoding="utf-8").replace("| `max_clones` | int (>= 2) | `11` |",
                                                             "| `max_clones` | int (>= 2) | `12` |"))
    assert docs.main([str(stale), "--check"]) == 1


def test_every_key_is_in_the_table_with_its_default():
    table = docs.key_tables()
    for key in KEYS:
        assert f"| `{key.name}` |" in table
    # defaults come from the option record: one source of truth
    assert "| `max_clones` | int (>= 2) | `11` |" in table and VioManagerOptions().state.max_clone_size == 11


def test_every_schema_key_loads(tmp_path):
    """Each key of the schema is accepted by the loader with its own default value."""
    import shutil
    import warnings
    from openvins_py.core.config import options_to_dict
    src = REPO / "configs" / "sim_default"
    for f in src.iterdir():
        shutil.copy(f, tmp_path / f.name)
    defaults = options_to_dict(VioManagerOptions())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        opts = load_config(tmp_path / "estimator_config.yaml",
                           {k.name: defaults[k.name] for k in KEYS if k.name != "sim_traj_path"})
    assert opts.state.max_clone_size == 11 and set(KNOWN_KEYS) >= {k.name for k in KEYS}


def _imports(path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 1 and node.module:
            out.add(node.module.split(".")[0])
    return out


def test_config_package_imports_form_no_cycle():
    pkg = REPO / "openvins_py" / "core" / "config"
    graph = {p.stem: _imports(p) for p in pkg.glob("*.py")}
    state = {}

    def visit(n, stack):
        state[n] = 1
        for m in graph.get(n, ()):
            if state.get(m) == 1:
                pytest.fail(f"import cycle: {' -> '.join(stack + [m])}")
            if m in graph and not state.get(m):
                visit(m, stack + [m])
        state[n] = 2

    for n in graph:
        if not state.get(n):
            visit(n, [n])
    # the package never imports the compatibility module core/options.py
    for p in pkg.glob("*.py"):
        tree = ast.parse(p.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level == 2:
                assert node.module not in ("options", "config_loader"), p
