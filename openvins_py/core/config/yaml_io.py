"""OpenCV-flavoured YAML: reading with file and line of every key, and writing."""
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from .errors import ConfigError

OVERRIDES = "overrides"


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e-12`` (no dot) as a float, like OpenCV, and OpenCV matrices."""


# Copy the resolver lists: add_implicit_resolver would otherwise append to SafeLoader's own.
_Loader.yaml_implicit_resolvers = {k: list(v) for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"))


def load_yaml_value(text):
    """One YAML scalar or flow value (a ``--set KEY=VALUE`` value) read as the config files
    are: ``1e9`` is a number, as OpenCV reads it."""
    return yaml.load(text, Loader=_Loader)


def _construct_opencv_matrix(loader, node):
    m = loader.construct_mapping(node, deep=True)
    rows, cols, data = m.get("rows"), m.get("cols"), m.get("data")
    if not (isinstance(rows, int) and isinstance(cols, int) and isinstance(data, list)
            and len(data) == rows * cols):
        raise yaml.constructor.ConstructorError(
            None, None, "opencv-matrix needs integer rows, cols and rows*cols data values", node.start_mark)
    return [list(data[r * cols:(r + 1) * cols]) for r in range(rows)]


_Loader.add_constructor("tag:yaml.org,2002:opencv-matrix", _construct_opencv_matrix)


class YamlMapping(dict):
    """A YAML mapping as read by :func:`read_yaml`: key -> :class:`YamlEntry`.

    Its own type tells a mapping read from a file apart from a plain ``dict`` value.
    """


@dataclass
class YamlEntry:
    """One value of a YAML mapping with where it came from (for error messages)."""

    value: object        # a YamlMapping for a nested mapping
    source: str          # file path, or OVERRIDES
    line: int = None     # 1-based line of the key in ``source``

    def place(self):
        """``"<source>, line <n>"`` (just the source when the line is unknown)."""
        return self.source if self.line is None else f"{self.source}, line {self.line}"

    def where(self, key):
        """``"<source>, line <n>: key '<key>'"``: the prefix of an error message."""
        return f"{self.place()}: key '{key}'"


def _strip_opencv_header(text):
    """Blank the ``%YAML:1.0`` directive line and a following ``---`` (line numbers kept)."""
    lines = text.split("\n")
    i = 0
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i < len(lines) and lines[i].lstrip().startswith("%YAML"):
        lines[i] = ""
        j = i + 1
        while j < len(lines) and (not lines[j].strip() or lines[j].lstrip().startswith("#")):
            j += 1
        if j < len(lines) and lines[j].split("#")[0].strip() == "---":
            lines[j] = ""
    return "\n".join(lines)


def _mapping_entries(node, loader, source):
    out = YamlMapping()
    for key_node, value_node in node.value:
        line = key_node.start_mark.line + 1
        if not isinstance(key_node, yaml.ScalarNode):
            raise ConfigError(f"{source}, line {line}: keys must be plain names")
        key = str(loader.construct_object(key_node))
        if key in out:
            raise ConfigError(f"{source}, line {line}: key '{key}' given twice (first on line {out[key].line})")
        if isinstance(value_node, yaml.MappingNode) and value_node.tag == "tag:yaml.org,2002:map":
            value = _mapping_entries(value_node, loader, source)
        else:
            value = loader.construct_object(value_node, deep=True)
        out[key] = YamlEntry(value, source, line)
    return out


def read_yaml(path):
    """Top-level entries of an (OpenCV-flavoured) YAML file as a :class:`YamlMapping`.

    Nested mappings are :class:`YamlMapping` too; every :class:`YamlEntry` keeps its file and
    line. Raises :class:`ConfigError` (naming the file and line) for a missing or unreadable
    file, malformed YAML, a duplicate key or a top level that is not a mapping.
    """
    path = str(path)
    if not os.path.isfile(path):
        raise ConfigError(f"{path}: file not found")
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read the file ({exc})") from None
    loader = _Loader(_strip_opencv_header(text))
    try:
        root = loader.get_single_node()
        if root is None:
            return YamlMapping()
        if not isinstance(root, yaml.MappingNode):
            raise ConfigError(f"{path}, line {root.start_mark.line + 1}: the top level must be a mapping "
                              "of keys to values")
        return _mapping_entries(root, loader, path)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else "?"
        raise ConfigError(f"{path}, line {line}: malformed YAML: {exc.problem or exc.context}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: malformed YAML: {exc}") from None
    finally:
        loader.dispose()


def plain(v):
    """YAML-dumpable Python value (numpy scalars/arrays to float/int/list)."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    if isinstance(v, (np.ndarray, list, tuple)):
        return [plain(x) for x in v]
    return v


def _plain_tree(d):
    if isinstance(d, dict):
        return {str(k): _plain_tree(v) for k, v in d.items()}
    return plain(d)


def write_yaml(path, data, header=""):
    """Write ``data`` as an OpenVINS-style YAML file (``%YAML:1.0`` first line)."""
    lines = ["%YAML:1.0"] + [f"# {h}" for h in header.splitlines()] + [""]
    text = "\n".join(lines) + yaml.safe_dump(_plain_tree(data), sort_keys=False, default_flow_style=None,
                                             width=120)
    Path(path).write_text(text, encoding="utf-8")
    return Path(path)
