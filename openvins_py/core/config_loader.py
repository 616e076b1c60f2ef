"""Deprecated name of :mod:`openvins_py.core.config` (the loader became a package); re-exports it."""
from .config import *  # noqa: F401,F403
from .config import __all__  # noqa: F401
