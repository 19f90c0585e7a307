"""The RT process's slow-pass record: keeps the worst passes, publishes and decodes them."""

from __future__ import annotations

from backend.rt.process import SLOW_FIELDS, SLOW_PASSES, SLOW_RECORD_FIELDS, SlowPasses
from backend.rt.ring import SharedRecord


def _row(pass_: int, compute_us: float, lateness_us: float = 0.0, **kw: float) -> tuple[float, ...]:
    vals = dict.fromkeys(SLOW_FIELDS, 0.0)
    vals.update({"pass": pass_, "compute_us": compute_us, "lateness_us": lateness_us}, **kw)
    return tuple(float(vals[f]) for f in SLOW_FIELDS)


def test_keeps_the_worst_passes_ranked_by_compute_plus_lateness() -> None:
    slow = SlowPasses(n=3, floor_us=100.0)
    for i, (c, late) in enumerate([(200, 0), (150, 0), (120, 900), (500, 0), (110, 0), (130, 0)]):
        slow.offer(_row(i, c, late))
    assert slow.over_floor == 6 and slow.rows == 3
    rec = SharedRecord(SLOW_RECORD_FIELDS)
    try:
        # unused slots of a full-size record are zero: decode reads only the rows in use
        flat = SlowPasses(floor_us=100.0)
        for i in range(3):
            flat.table[i] = slow.table[i]
        flat.flat[:3] = (slow.over_floor, slow.rows, slow.floor_us)
        rec.write_array(flat.flat)
        out = SlowPasses.decode(rec.read())
    finally:
        rec.close()
    assert [r["pass"] for r in out["slow_passes"]] == [2, 3, 0]  # 1020, 500, 200 µs
    assert out["slow_over_floor"] == 6 and out["slow_floor_us"] == 100.0


def test_decodes_commands_events_and_what_the_pass_did() -> None:
    slow = SlowPasses(floor_us=0.0)
    slow.offer(_row(7, 3000.0, command=1, commands=1, event_bits=1 | 4, pass_bits=1 | 2, threads=2,
                    faults=3))
    snap = dict(zip(SLOW_RECORD_FIELDS, slow.flat.tolist(), strict=True))
    (row,) = SlowPasses.decode(snap)["slow_passes"]
    assert row["command"] == "start_trial" and row["commands"] == 1
    assert row["events"] == ["trial_started", "trial_ended"]
    assert row["what"] == ["service", "publish"]
    assert row["threads"] == 2 and row["faults"] == 3
    assert SlowPasses.decode(None) == {"slow_passes": [], "slow_over_floor": 0, "slow_floor_us": None}
    assert len(SLOW_RECORD_FIELDS) == 3 + SLOW_PASSES * len(SLOW_FIELDS)
