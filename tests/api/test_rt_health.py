"""RT health over a recent window: start-up misses age out, new misses show, a restart of the
RT process (counters back to 0) starts the window again."""

from __future__ import annotations

import pytest

from backend.api.rt_health import MissWindow

RATE = 2000  # ticks per second


def _t(ticks: int, misses: int, p99: float = 40.0) -> dict[str, float | int]:
    return {"ticks": ticks, "misses": misses, "recent_lateness_p99_us": p99}


def test_start_up_misses_leave_the_window_and_new_ones_count() -> None:
    w = MissWindow(window_s=60.0)
    # 30 misses in the first second (start-up), then a clean loop for two minutes
    out = w.update(0.0, _t(0, 0, p99=5000.0))
    assert out["window_miss_rate"] is None  # one sample: no rate yet
    out = w.update(1.0, _t(RATE, 30, p99=5000.0))
    assert out["window_misses"] == 30 and out["window_lateness_p99_us"] == 5000.0
    for s in range(2, 121):
        out = w.update(float(s), _t(RATE * s, 30))
    assert out["misses"] == 30, "the cumulative counter is passed through"
    assert out["window_misses"] == 0 and out["window_miss_rate"] == 0.0
    assert out["window_ticks"] == pytest.approx(60 * RATE, rel=0.02)
    assert out["window_s"] == pytest.approx(60.0, abs=1.0)
    assert out["window_lateness_p99_us"] == 40.0, "the start-up lateness has aged out"
    # a burst of 12 misses now is seen at once, as a rate over the window
    out = w.update(121.0, _t(RATE * 121, 42, p99=900.0))
    assert out["window_misses"] == 12
    assert out["window_miss_rate"] == pytest.approx(12 / (60 * RATE), rel=0.03)
    assert out["window_lateness_p99_us"] == 900.0


def test_restarted_rt_process_starts_a_new_window() -> None:
    w = MissWindow(window_s=60.0)
    w.update(0.0, _t(10 * RATE, 5))
    w.update(1.0, _t(11 * RATE, 7))
    out = w.update(2.0, _t(RATE, 1))  # counters began again
    assert out["window_misses"] == 0 and out["window_ticks"] == 0 and out["window_miss_rate"] is None
    out = w.update(3.0, _t(2 * RATE, 3))
    assert out["window_misses"] == 2 and out["window_miss_rate"] == pytest.approx(2 / RATE)


def test_timing_without_counters_and_bad_windows() -> None:
    out = MissWindow().update(0.0, {"alive": False})
    assert out["window_miss_rate"] is None and out["alive"] is False
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="window_s"):
            MissWindow(window_s=bad)
