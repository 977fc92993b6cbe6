"""experiments.robust_window.window_table: the re-balance rate binned by the CoM's offset from the
toe at the touchdown (the table the README quotes for the main-springs hop). Compared against
counts made by hand on a small synthetic set: every hop in exactly one bin (left-closed,
right-open, in mm), hops without a touchdown (nan) in a row of their own, empty bins left out.
Exact integers: no tolerance."""

import numpy as np

from experiments.robust_window import BINS_MM, window_table


def test_window_table_counts_each_hop_once():
    cx_mm = np.array([-25.0, -20.0, -19.9, -12.0, -5.0, -0.1, 0.0, 4.0, 12.0, np.nan])
    ok = np.array([False, True, True, True, True, True, False, True, False, False])
    rows = window_table(cx_mm * 1e-3, ok)
    got = {(lo, hi): (k, m) for lo, hi, k, m in rows if np.isfinite(lo)}
    assert got == {(-30.0, -20.0): (0, 1), (-20.0, -15.0): (2, 2), (-15.0, -10.0): (1, 1),
                   (-5.0, 0.0): (2, 2), (0.0, 10.0): (1, 2), (10.0, 60.0): (0, 1)}
    nan_rows = [r for r in rows if not np.isfinite(r[0])]
    assert len(nan_rows) == 1 and nan_rows[0][2:] == (0, 1)
    assert sum(m for *_, m in rows) == cx_mm.size
    assert BINS_MM[0] <= -30.0 and BINS_MM[-1] >= 60.0
