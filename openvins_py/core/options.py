"""The estimator's options and the config API, re-exported from :mod:`openvins_py.core.config`.

Kept so that ``from openvins_py.core.options import load_config, VioManagerOptions`` keeps
working; new code imports from ``openvins_py.core.config``. This module only imports the
package (no cycle: the package never imports this module).
"""
from .config import *  # noqa: F401,F403
from .config import __all__  # noqa: F401
