"""The package's one chi-squared table against scipy.stats (an independent evaluation path)."""
import subprocess
import sys

import numpy as np
import pytest
from scipy.stats import chi2 as scipy_chi2

from openvins_py.utils import chi2 as c2


@pytest.mark.parametrize("percentile", [0.95, 0.9999])
def test_table_matches_scipy_stats(percentile):
    table = c2.chi2_table(percentile)
    dof = np.arange(1, c2.CHI2_TABLE_MAX_DOF + 1)
    # A smooth special function evaluated by two routes: a few ulps apart on any CPU.
    np.testing.assert_allclose(table[1:], scipy_chi2.ppf(percentile, dof), rtol=1e-12)
    assert np.isnan(table[0]) and not table.flags.writeable
    assert c2.chi2_table(percentile) is table  # filled once, shared


def test_threshold_lookup_beyond_the_table_and_errors():
    assert c2.chi2_threshold(1) == pytest.approx(3.841458820694124, rel=1e-12)
    assert c2.chi2_threshold(2000) == pytest.approx(scipy_chi2.ppf(0.95, 2000), rel=1e-12)
    t = c2.chi2_thresholds(1600)
    assert t.shape == (1601,)
    np.testing.assert_allclose(t[1:], scipy_chi2.ppf(0.95, np.arange(1, 1601)), rtol=1e-12)
    for bad in (0, -3, 1.5, True):
        with pytest.raises(ValueError):
            c2.chi2_threshold(bad)
    with pytest.raises(ValueError):
        c2.chi2_table(1.0)


def test_one_table_for_every_user_and_no_scipy_stats():
    """State, MSCKF, SLAM and ZUPT thresholds are the same object; a lookup after importing the
    estimator never pulls in scipy.stats (about 0.6 s, formerly inside the first update)."""
    code = (
        "import sys\n"
        "import openvins_py.core.vio_manager\n"
        "from openvins_py.state import state_helper\n"
        "from openvins_py.update import chi2, updater_msckf, updater_slam, updater_zupt\n"
        "from openvins_py.utils import chi2 as base\n"
        "assert chi2.chi2_table is base.chi2_table\n"
        "assert state_helper.chi2_threshold is base.chi2_threshold\n"
        "assert updater_msckf.chi2_thresholds is base.chi2_thresholds\n"
        "base.chi2_threshold(40); base.chi2_threshold(40, updater_zupt.REST_CONTINUE_PERCENTILE)\n"
        "assert updater_zupt.REST_CONTINUE_PERCENTILE in base._tables\n"
        "print('scipy.stats' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
