"""Every key an OpenVINS config sets acts, or is refused, never silently ignored (issue 17 item 3).

Static check (documented in docs/configuration.md): for each key in the shared OpenVINS configs
(``../shared/data/openvins_configs/{euroc_mav,rpng_sim,tum_vi}``), each option field the schema
maps it to must be read (``.<field>``) by some module of ``openvins_py/`` outside the config
package and the option records (``*/options.py``), which only declare and copy fields. A key
whose values the project cannot honour is listed in ``schema.REFUSED_VALUES`` (then loading with
that value must fail); ``schema.NO_OP_KEYS`` are deliberate no-ops whose doc says why. The same check runs
over every schema key and the repo's own configs. The mapping from key to field is the schema's, so a key set by no field, or a field
nobody reads, fails here.
"""
import re
import warnings
from pathlib import Path

import pytest

from openvins_py.core.config import ConfigError, ConfigWarning, load_config
from openvins_py.core.config.schema import FILE_KEYS, KEY_BY_NAME, KEYS, MASK_KEY_PATTERN, NO_OP_KEYS, REFUSED_VALUES
from openvins_py.core.config.yaml_io import read_yaml

REPO = Path(__file__).resolve().parents[2]
PACKAGE = REPO / "openvins_py"
SHARED_CONFIGS = REPO.parent / "shared" / "data" / "openvins_configs"
NAMES = ("euroc_mav", "rpng_sim", "tum_vi")
# Accepted with a ConfigWarning when true (none left: the IMU intrinsics act, issue 17 item 1).
WARNED_KEYS = ()
# Keys read by the config loader itself, not through an option field.
LOADER_KEYS = set(FILE_KEYS)
# Keys that act only with use_aruco, exempt while the project refuses use_aruco: true (the
# tracker raises "ArUco tracking is not implemented"; issue 17 item 2, on the aruco branch).
ARUCO_KEYS = ("num_aruco", "downsize_aruco")
ARUCO_REFUSED = "ArUco tracking is not implemented"


REFUSED = {key for key, _, _ in REFUSED_VALUES}


def _sources():
    out = []
    for p in sorted(PACKAGE.rglob("*.py")):
        rel = p.relative_to(PACKAGE).as_posix()
        if rel.startswith("core/config/") or p.name == "options.py":
            continue
        out.append(p.read_text(encoding="utf-8"))
    return "\n".join(out)


def unused_keys(config_path, sources):
    """Keys of ``config_path`` that map to no field read outside the config package."""
    return unused(read_yaml(str(config_path)), sources)


def unused(keys, sources):
    bad = []
    for key in keys:
        if key in LOADER_KEYS or key in WARNED_KEYS or key in REFUSED or MASK_KEY_PATTERN.fullmatch(key):
            continue   # read by the loader / warned / its other value refused (the kept one acts)
        if key in NO_OP_KEYS:
            continue   # documented no-op (test_no_op_keys_say_so)
        if key in ARUCO_KEYS and ARUCO_REFUSED in sources:
            continue
        spec = KEY_BY_NAME.get(key)
        if spec is None:
            bad.append(f"{key}: not in the schema")
            continue
        for target in spec.targets:
            field = target.split(".")[-1]
            if not re.search(r"\." + re.escape(field) + r"\b", sources):
                bad.append(f"{key}: field {target} is read nowhere")
    return bad


@pytest.fixture(scope="module")
def sources():
    return _sources()


def test_no_op_keys_say_so(sources):
    for key in NO_OP_KEYS:
        assert "no-op" in KEY_BY_NAME[key].doc and KEY_BY_NAME[key].consumer.startswith("(no-op")
        field = KEY_BY_NAME[key].targets[0].split(".")[-1]
        assert not re.search(r"\." + field + r"\b", sources), f"{key} is read now: drop it from NO_OP_KEYS"


def test_the_static_check_can_fail(sources):
    # a field nobody reads is caught (the check is not vacuous)
    assert not re.search(r"\.no_such_field_anywhere\b", sources)
    assert re.search(r"\.record_timing_filepath\b", sources)


def test_every_schema_key_acts(sources):
    # beyond the shared configs: no key of the schema (ours included) is accepted and unread
    assert unused([k.name for k in KEYS], sources) == []


@pytest.mark.parametrize("name", ("sim_default", "sim_stereo", "euroc_mav", "tum_vi"))
def test_every_own_config_key_acts(name, sources):
    assert unused_keys(REPO / "configs" / name / "estimator_config.yaml", sources) == []


@pytest.mark.parametrize("name", NAMES)
def test_every_shared_config_key_acts(name, sources):
    path = SHARED_CONFIGS / name / "estimator_config.yaml"
    if not path.is_file():
        pytest.skip(f"shared OpenVINS config absent: {path}")
    assert unused_keys(path, sources) == []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConfigWarning)
        opts = load_config(path)   # loads: none of its values is a refused one
    for key in WARNED_KEYS:
        if getattr(opts, KEY_BY_NAME[key].targets[0]):
            with pytest.warns(ConfigWarning, match="not supported"):
                load_config(path)


@pytest.mark.parametrize("name", NAMES)
def test_refused_values_are_refused(name):
    path = SHARED_CONFIGS / name / "estimator_config.yaml"
    if not path.is_file():
        pytest.skip(f"shared OpenVINS config absent: {path}")
    for key, value, _ in REFUSED_VALUES:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConfigWarning)
            with pytest.raises(ConfigError, match=f"'{key}'.*not supported"):
                load_config(path, {key: value})
