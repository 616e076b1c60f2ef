"""The two exceptions of the configuration package and its warning helpers."""
import difflib
import os
import sys
import warnings


class ConfigError(ValueError):
    """A configuration problem; the message names the file, the key and (if known) the line."""


class ConfigWarning(UserWarning):
    """A configuration oddity that does not stop loading (unknown key, unsupported option)."""


_PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))


def warn(message):
    """ConfigWarning attributed to the first caller outside this package."""
    frame, level = sys._getframe(0), 1
    while frame is not None and os.path.dirname(os.path.abspath(frame.f_code.co_filename)) == _PACKAGE_DIR:
        frame, level = frame.f_back, level + 1
    warnings.warn(message, ConfigWarning, stacklevel=level)


def warn_unknown(key, entry, known, what="key"):
    """ConfigWarning for an unknown key, with the closest known key as a hint."""
    match = difflib.get_close_matches(key, list(known), n=1, cutoff=0.6)
    hint = f" (did you mean '{match[0]}'?)" if match else ""
    warn(f"{entry.place()}: unknown {what} '{key}' ignored{hint}")
