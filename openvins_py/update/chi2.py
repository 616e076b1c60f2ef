"""Chi-squared thresholds of the updaters: the package's one table lives in
:mod:`openvins_py.utils.chi2` (filled at import, shared with the state's delayed
initialization); this module only names it for the update layer."""
from ..utils.chi2 import (  # noqa: F401
    CHI2_PERCENTILE,
    CHI2_TABLE_MAX_DOF,
    chi2_table,
    chi2_threshold,
    chi2_thresholds,
)
