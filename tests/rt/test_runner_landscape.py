"""``landscape_detail``: the one steady-state landscape measurement (through the tick)."""

from __future__ import annotations

import numpy as np
import pytest

from backend.rt.runner import landscape, landscape_detail


def test_detail_rows_are_linear_in_the_weights_and_the_first_is_the_ticks_own_j() -> None:
    # J = w · (mean activation over a revolution) is linear in w, so the row for w1 + w2 is the
    # sum of the rows for w1 and w2, and the first row is what landscape() reports for it.
    w = np.array([[1.0, 5.0, 3.0, 5.0], [3.0, 5.0, 1.0, 1.0], [4.0, 10.0, 4.0, 6.0]])
    th = np.radians([0.0, 40.0])
    r = landscape_detail(w, th, measure_revolutions=1)
    assert r["J"].shape == (3, 2) and r["mean_activation"].shape == (2, 4)
    np.testing.assert_allclose(r["J"][2], r["J"][0] + r["J"][1], rtol=1e-9)
    assert np.all((r["J"] > 1e-4) & (r["J"] < 5e-3))  # volts, the ESC's scale
    assert np.all((r["rms_tracking_error_m"] > 0.005) & (r["rms_tracking_error_m"] < 0.05))
    direct = landscape(tuple(w[0]), th, measure_revolutions=1)
    np.testing.assert_allclose(direct, r["J"][0], rtol=1e-12)
    with pytest.raises(ValueError):
        landscape_detail(np.ones((2, 3)), th, measure_revolutions=1)
