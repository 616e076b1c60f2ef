"""The key tables of ``docs/configuration.md``, rendered from :mod:`.schema`.

``python -m openvins_py.core.config.docs [FILE]`` rewrites the generated part of FILE
(default ``docs/configuration.md``) between the two marker lines; ``--check`` only reports
(exit 1) when the file differs from the schema. ``tests/core/test_config_docs.py`` runs the check.
"""
import argparse
import sys
from pathlib import Path

from .schema import (FILE_KEY_DEFAULTS, FILE_KEY_DOCS, FILE_KEYS, KALIBR_CAM_KEYS, KALIBR_IMU_KEYS, KEYS)
from .yaml_io import plain

BEGIN = "<!-- BEGIN GENERATED KEY TABLES (python -m openvins_py.core.config.docs) -->"
END = "<!-- END GENERATED KEY TABLES -->"
GROUP_TITLES = (("estimator", "Estimator and state"), ("inputs", "Input ranges (IMU readings)"),
                ("priors", "Calibration priors"), ("updaters", "Updaters"), ("zupt", "Zero-velocity update"),
                ("init", "Initialization"), ("tracker", "Visual front-end (tracker)"),
                ("featinit", "Feature triangulation"), ("faults", "Fault handling (docs/faults.md)"),
                ("sim", "Simulator"), ("sim_render", "Photometric renderer (docs/renderer.md)"),
                ("output", "Output"))


def _type(kind, rng):
    if isinstance(kind, tuple):
        return "one of " + ", ".join(kind)
    name = {"bool": "bool", "int": "int", "float": "number", "str": "string", "vec3": "3 numbers",
            "matrix": "matrix", "list": "list"}[kind]
    if rng is not None and kind != "bool":
        name += f" ({rng.describe()})"
    return name


def _cell(text):
    return str(text).replace("|", "\\|")


def _default(v):
    """A default as it is written in YAML."""
    v = plain(v)
    if isinstance(v, bool):
        return f"`{str(v).lower()}`"
    return f'`"{v}"`' if isinstance(v, str) else f"`{v}`"


def key_tables():
    """The generated markdown (without the marker lines)."""
    out = []
    groups = {g for g, _ in GROUP_TITLES}
    unknown = sorted({k.group for k in KEYS} - groups)
    if unknown:
        raise ValueError(f"schema groups without a title: {unknown}")
    for group, title in GROUP_TITLES:
        out += [f"### {title}", "", "| key | type | default | meaning | consumer |", "|---|---|---|---|---|"]
        for k in KEYS:
            if k.group == group:
                out.append(f"| `{k.name}` | {_cell(_type(k.kind, k.range))} | {_default(k.default)} | "
                           f"{_cell(k.doc)} | {_cell(k.consumer)} |")
        out.append("")
    out += ["### Kalibr file names", "", "| key | type | default | meaning |", "|---|---|---|---|"]
    for key in FILE_KEYS:
        out.append(f"| `{key}` | string | {_default(FILE_KEY_DEFAULTS[key])} | {FILE_KEY_DOCS[key]} |")
    out.append("")
    for title, keys in (("kalibr_imu_chain.yaml (`imu0`)", KALIBR_IMU_KEYS),
                        ("kalibr_imucam_chain.yaml (`camK`)", KALIBR_CAM_KEYS)):
        out += [f"### {title}", "", "| key | type | required | meaning |", "|---|---|---|---|"]
        for k in keys:
            out.append(f"| `{k.name}` | {_cell(_type(k.kind, k.range))} | {k.required} | {_cell(k.doc)} |")
        out.append("")
    return "\n".join(out)


def render(text):
    """``text`` with the part between the markers replaced by :func:`key_tables`."""
    if BEGIN not in text or END not in text:
        raise ValueError(f"the markers are missing:\n{BEGIN}\n{END}")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n\n{key_tables()}\n{END}{tail}"


def main(argv=None):
    repo = Path(__file__).resolve().parents[3]
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file", nargs="?", default=str(repo / "docs" / "configuration.md"))
    ap.add_argument("--check", action="store_true", help="report a difference (exit 1), do not write")
    args = ap.parse_args(argv)
    path = Path(args.file)
    text = path.read_text(encoding="utf-8")
    new = render(text)
    if args.check:
        if new != text:
            print(f"{path}: the key tables differ from the schema; run python -m openvins_py.core.config.docs",
                  file=sys.stderr)
            return 1
        return 0
    if new != text:
        path.write_text(new, encoding="utf-8")
        print(f"{path}: key tables regenerated")
    return 0


if __name__ == "__main__":
    sys.exit(main())
