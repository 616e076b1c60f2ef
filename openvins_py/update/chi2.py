"""95th-percentile chi-squared thresholds (as OpenVINS's ``chi_squared_table``).

The table is computed lazily on first use with ``scipy.stats.chi2.ppf`` (a few ms) so that
importing the package stays cheap.
"""
import numpy as np

CHI2_TABLE_MAX_DOF = 1500
CHI2_PERCENTILE = 0.95

_table = None


def chi2_table():
    """Array of length ``CHI2_TABLE_MAX_DOF + 1`` with ``table[dof] = chi2.ppf(0.95, dof)``.

    ``table[0]`` is NaN. The array is shared: do not modify it.
    """
    global _table
    if _table is None:
        from scipy.stats import chi2

        table = np.full(CHI2_TABLE_MAX_DOF + 1, np.nan)
        table[1:] = chi2.ppf(CHI2_PERCENTILE, np.arange(1, CHI2_TABLE_MAX_DOF + 1))
        table.setflags(write=False)
        _table = table
    return _table


def chi2_threshold(dof):
    """95th percentile of the chi-squared distribution with ``dof`` degrees of freedom.

    Table lookup for ``1 <= dof <= 1500``, direct SciPy evaluation above; ``ValueError`` for
    ``dof < 1`` or a non-integer.
    """
    if isinstance(dof, bool) or not isinstance(dof, (int, np.integer)):
        raise ValueError(f"update.chi2.chi2_threshold: dof must be an integer, got {dof!r}")
    dof = int(dof)
    if dof < 1:
        raise ValueError(f"update.chi2.chi2_threshold: dof must be >= 1, got {dof}")
    if dof <= CHI2_TABLE_MAX_DOF:
        return float(chi2_table()[dof])
    from scipy.stats import chi2

    return float(chi2.ppf(CHI2_PERCENTILE, dof))
