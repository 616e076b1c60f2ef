"""The package's one chi-squared table (OpenVINS's ``chi_squared_table``), filled at import.

``table[dof]`` is the 95th percentile of the chi-squared distribution for ``1 <= dof <= 1500``
(``table[0]`` NaN); other percentiles (the ZUPT's hysteresis) get their own table, built once
on first request. The values come from ``2 * scipy.special.gammaincinv(dof / 2, p)``, the
formula ``scipy.stats.chi2.ppf`` evaluates. ``scipy.special`` is a light import (tens of ms
once ``scipy.linalg`` is loaded, which the state needs anyway) and filling the 95th table takes
a few ms; ``scipy.stats`` (about 0.6 s to import) is never imported, and no lookup inside an
update computes anything.
"""
import numpy as np
from scipy.special import gammaincinv

CHI2_TABLE_MAX_DOF = 1500
CHI2_PERCENTILE = 0.95

_tables = {}


def _ppf(percentile, dof):
    return 2.0 * gammaincinv(np.asarray(dof, dtype=np.float64) / 2.0, percentile)


def chi2_table(percentile=CHI2_PERCENTILE):
    """Read-only array of length ``CHI2_TABLE_MAX_DOF + 1``: ``table[dof]`` = percentile of
    chi2(``dof``), ``table[0]`` NaN. Shared: do not modify it."""
    table = _tables.get(percentile)
    if table is None:
        if not 0.0 < percentile < 1.0:
            raise ValueError(f"utils.chi2.chi2_table: percentile must be in (0, 1), "
                             f"got {percentile!r}")
        table = np.full(CHI2_TABLE_MAX_DOF + 1, np.nan)
        table[1:] = _ppf(percentile, np.arange(1, CHI2_TABLE_MAX_DOF + 1))
        table.setflags(write=False)
        _tables[percentile] = table
    return table


def chi2_threshold(dof, percentile=CHI2_PERCENTILE):
    """``percentile`` of chi2(``dof``): table lookup for ``1 <= dof <= 1500``, direct
    evaluation above; ``ValueError`` for ``dof < 1`` or a non-integer."""
    if isinstance(dof, bool) or not isinstance(dof, (int, np.integer)):
        raise ValueError(f"utils.chi2.chi2_threshold: dof must be an integer, got {dof!r}")
    dof = int(dof)
    if dof < 1:
        raise ValueError(f"utils.chi2.chi2_threshold: dof must be >= 1, got {dof}")
    if dof <= CHI2_TABLE_MAX_DOF:
        return float(chi2_table(percentile)[dof])
    return float(_ppf(percentile, dof))


def chi2_thresholds(max_dof, percentile=CHI2_PERCENTILE):
    """``t[dof] = chi2_threshold(dof)`` for ``dof <= max_dof`` (``t[0]`` NaN); the shared
    table itself when it is long enough."""
    table = chi2_table(percentile)
    if max_dof <= CHI2_TABLE_MAX_DOF:
        return table
    return np.concatenate([table, _ppf(percentile, np.arange(CHI2_TABLE_MAX_DOF + 1,
                                                              max_dof + 1))])


chi2_table()  # filled at import: no update pays for it
