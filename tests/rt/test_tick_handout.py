"""What the tick hands out stays as it was handed out, on the compiled path of a headless trial
on the simulated rig: the p_des arrays the display was shown (made when read after a compiled
block, a copy of the plan's cursor slots), the act arrays read between steps (copies of a row of
the envelope array the tick writes every block), the rows' cursor equal to the p_des shown; and
the compiled robot cycle's one-vector kernel (``robot_cycle_own``) gives what
``robot_cycle_packed`` gives on the same state, bit for bit.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from backend.rt.runner import HeadlessSession
from core import jit

pytest.importorskip("numba")

TRIAL = {"weights": [1, 5, 3, 5], "theta0_rad": 0.3, "stop_on_convergence": False, "exercise": "resist",
         "max_duration_s": 3.0}


@pytest.mark.skipif(not jit.ENABLED, reason="the compiled path")
def test_handed_out_arrays_keep_their_values() -> None:
    sess = HeadlessSession(subject="default", seed=3, settle_s=0.5)
    tick = sess.tick
    disp = sess.rig.display
    assert disp is not None
    shown: list[tuple[np.ndarray, np.ndarray]] = []
    acts: list[tuple[np.ndarray, np.ndarray]] = []
    real_show = disp.show

    def show(t: float, p_des: np.ndarray, theta: float) -> Any:
        shown.append((p_des, p_des.copy()))
        a = tick.act  # between steps, as a reader outside the loop would
        acts.append((a, a.copy()))
        return real_show(t, p_des, theta)

    disp.show = show  # type: ignore[method-assign]
    try:
        run = sess.run_trial(TRIAL, record=True)
    finally:
        disp.show = real_show  # type: ignore[method-assign]
        sess.close()
    assert run.status == "completed"
    assert len(shown) > 1000
    # the compiled path ran: the cursor array was made from the plan's slots, the cycle took one vector
    assert tick._law_params is tick._cyc_rp and tick._cycle_params is tick._cyc_cp
    assert all(np.array_equal(p, c) for p, c in shown)
    assert all(np.array_equal(a, c, equal_nan=True) for a, c in acts)
    assert len({id(p) for p, _ in shown[-100:]}) == 100  # a new array every period
    # the cursor of each block's last row is what the next block's show was given
    rows = run.rows
    col = run.layout.fields["p_des_m"].start
    p_rows = rows[3::4, col:col + 2]
    p_shown = np.array([c for _, c in shown[-50:]])
    assert np.array_equal(p_rows[-51:-1], p_shown)


@pytest.mark.skipif(not jit.ENABLED, reason="the compiled path")
def test_robot_cycle_own_equals_robot_cycle_packed() -> None:
    from backend.rt import _kernels as kn

    sess = HeadlessSession(subject="default", seed=1, settle_s=0.2)
    try:
        sess.run_trial({**TRIAL, "max_duration_s": 0.5}, record=False)
        tick = sess.tick
        assert tick._cycle_params is tick._cyc_cp
        rng = np.random.default_rng(7)
        for mode in (kn.PACK_NONE, kn.PACK_TARGET, kn.PACK_NO_FADE):
            for _ in range(20):
                cyc = tick._cyc.copy()
                qdt = tick._qdt.copy()
                qdt[:8] += rng.normal(0.0, 0.05, 8)
                n = tick.n_joints
                k_jac = kn.R_SIZE + kn.O_SIZE
                k_rp = k_jac + 16 * n
                k_cp = k_rp + kn.cycle_rp_size(n)
                cyc2, qdt2 = cyc.copy(), qdt.copy()
                jac2 = cyc2[k_jac:k_jac + 3 * n].reshape(3, n)
                rp, cp = cyc[k_rp:k_cp].copy(), cyc[k_cp:].copy()
                p0, p1 = rng.normal(0.0, 0.05, 2).tolist()
                code = kn.robot_cycle_own(cyc, qdt, mode, p0, p1)
                code2 = kn.robot_cycle_packed(cyc2, rp, cp, qdt2, np.zeros(0), jac2, mode, p0, p1)
                assert code == code2
                assert np.array_equal(cyc[:k_rp], cyc2[:k_rp], equal_nan=True)
                assert np.array_equal(qdt, qdt2, equal_nan=True)
    finally:
        sess.close()
