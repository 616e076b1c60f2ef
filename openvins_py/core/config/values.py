"""Checking one config value: its type, that it is finite, and its range."""
import math
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError
from .yaml_io import YamlMapping

# Kalibr prints ~12 digits; a real rotation is orthonormal far below this.
ORTHONORMAL_TOL = 1e-6


def is_number(v):
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _is_int(v):
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def describe_value(v):
    """A value as error messages name it, e.g. ``the string 'abc'``, ``a mapping``."""
    if v is None:
        return "an empty value"
    if isinstance(v, YamlMapping):
        return "a mapping"
    if isinstance(v, (bool, np.bool_)):
        return f"the boolean {str(bool(v)).lower()}"
    if isinstance(v, str):
        return f"the string {v!r}"
    if is_number(v):
        return f"the number {v!r}"
    if isinstance(v, (list, tuple, np.ndarray)):
        return f"the list {list(v)!r}"
    return f"{type(v).__name__} {v!r}"


def _fmt(x):
    return f"{x:g}" if isinstance(x, float) else str(x)


@dataclass(frozen=True)
class Range:
    """Allowed interval of a number; ``None`` is unbounded. Every number must also be finite."""
    lo: float = None
    hi: float = None
    lo_open: bool = False
    hi_open: bool = False

    def contains(self, v):
        v = float(v)
        if not math.isfinite(v):
            return False
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            return False
        if self.hi is not None and (v >= self.hi if self.hi_open else v > self.hi):
            return False
        return True

    def describe(self):
        """``"> 0"``, ``">= 0, <= 10"``, ``"in (0, 1]"`` or ``"finite"``."""
        if self.lo is not None and self.hi is not None:
            return f"in {'(' if self.lo_open else '['}{_fmt(self.lo)}, {_fmt(self.hi)}{')' if self.hi_open else ']'}"
        if self.lo is not None:
            return f"{'>' if self.lo_open else '>='} {_fmt(self.lo)}"
        if self.hi is not None:
            return f"{'<' if self.hi_open else '<='} {_fmt(self.hi)}"
        return "finite"


def gt(lo, hi=None):
    """``(lo, hi]`` (``> lo`` without ``hi``)."""
    return Range(lo, hi, lo_open=True)


def ge(lo, hi=None):
    """``[lo, hi]`` (``>= lo`` without ``hi``)."""
    return Range(lo, hi)


FINITE = Range()
EXPECTED = {"bool": "a boolean (true or false)", "int": "an integer", "float": "a number",
            "str": "a string", "vec3": "a list of 3 numbers"}


def check_range(value, rng, where):
    """Raise ConfigError ``"<where>: <value> is out of range (must be ...)"`` unless finite and in ``rng``."""
    values = np.atleast_1d(np.asarray(value, dtype=float))
    for v in values:
        if not math.isfinite(v):
            raise ConfigError(f"{where}: {_show(value)} is not a finite number")
        if rng is not None and not rng.contains(v):
            raise ConfigError(f"{where}: {_show(value)} is out of range (must be {rng.describe()})")


def _show(value):
    if isinstance(value, np.ndarray):
        return repr(value.tolist())
    return repr(value)


def convert(entry, key, kind):
    """Value of ``entry`` as ``kind`` (bool/int/float/str/vec3 or a tuple of allowed strings)."""
    v = entry.value
    if kind == "bool":
        if isinstance(v, (bool, np.bool_)):
            return bool(v)
    elif kind == "int":
        if _is_int(v):
            return int(v)
    elif kind == "float":
        if is_number(v):
            return float(v)
    elif kind == "str":
        if isinstance(v, str):
            return v
    elif kind == "vec3":
        if isinstance(v, (list, tuple, np.ndarray)) and len(v) == 3 and all(is_number(x) for x in v):
            return np.array(v, dtype=float)
    else:
        if isinstance(v, str) and v in kind:
            return v
        raise ConfigError(f"{entry.where(key)}: {describe_value(v)} is not valid; valid values: {', '.join(kind)}")
    raise ConfigError(f"{entry.where(key)}: expected {EXPECTED[kind]}, got {describe_value(v)}")


def checked(entry, key, kind, rng=None):
    """:func:`convert`, then numbers (int, float, vec3 elements) checked finite and in ``rng``."""
    value = convert(entry, key, kind)
    if kind in ("int", "float", "vec3"):
        check_range(value, rng, entry.where(key))
    return value


def matrix(entry, key, rows, cols):
    """A ``rows x cols`` matrix of finite numbers."""
    v = entry.value
    ok = (isinstance(v, (list, tuple, np.ndarray)) and len(v) == rows
          and all(isinstance(r, (list, tuple, np.ndarray)) and len(r) == cols
                  and all(is_number(x) for x in r) for r in v))
    if not ok:
        raise ConfigError(f"{entry.where(key)}: expected a {rows}x{cols} matrix (a list of {rows} rows of "
                          f"{cols} numbers), got {describe_value(v) if not isinstance(v, list) else 'a different shape'}")
    M = np.array(v, dtype=float)
    if not np.isfinite(M).all():
        r, c = np.argwhere(~np.isfinite(M))[0]
        raise ConfigError(f"{entry.where(key)}: element [{r}][{c}] is {float(M[r, c])!r}, not a finite number")
    return M


def numbers(entry, key, n, kind="float", rng=None):
    """A list of ``n`` finite numbers (``kind="int"``: integers), each in ``rng``."""
    v = entry.value
    test = is_number if kind == "float" else _is_int
    if not (isinstance(v, (list, tuple, np.ndarray)) and len(v) == n and all(test(x) for x in v)):
        what = "numbers" if kind == "float" else "integers"
        raise ConfigError(f"{entry.where(key)}: expected a list of {n} {what}, got {describe_value(v)}")
    out = np.array(v, dtype=float if kind == "float" else int)
    check_range(out, rng, entry.where(key))
    return out


def check_rotation(R, entry, key):
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    det = float(np.linalg.det(R))
    if not np.isfinite(err) or err > ORTHONORMAL_TOL or det <= 0.0:
        raise ConfigError(f"{entry.where(key)}: the rotation is not orthonormal "
                          f"(max |R^T R - I| = {err:.3g}, det = {det:.6g}; tolerance {ORTHONORMAL_TOL:g})")


def check_transform(T, entry, key, max_translation=None):
    """A 4x4 rigid transform: last row [0, 0, 0, 1], orthonormal rotation, |translation| bounded."""
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9, rtol=0.0):
        raise ConfigError(f"{entry.where(key)}: the last row of a 4x4 transform must be [0, 0, 0, 1], "
                          f"got {T[3].tolist()}")
    check_rotation(T[:3, :3], entry, key)
    if max_translation is not None:
        norm = float(np.linalg.norm(T[:3, 3]))
        if norm > max_translation:
            raise ConfigError(f"{entry.where(key)}: the translation {T[:3, 3].tolist()} is {norm:.3g} m long; "
                              f"more than {max_translation:g} m is not a rigid sensor mount")
