"""The muscle-name check every per-muscle mapping (profiles, rig files) uses."""

from __future__ import annotations

from core.constants import MUSCLES, muscle_mismatch


def test_exactly_the_four_muscles_match_in_any_order() -> None:
    assert muscle_mismatch(MUSCLES) == ""
    assert muscle_mismatch(reversed(MUSCLES)) == ""
    assert muscle_mismatch({m: 1 for m in MUSCLES}) == ""


def test_unknown_and_missing_names_are_both_reported() -> None:
    msg = muscle_mismatch(["lateral_deltoid", "triceps", "anterior_deltoid", "biceps_brachii"])
    assert msg == "; unknown: ['triceps']; missing: ['pectoralis_major']"
    assert muscle_mismatch([]) == f"; missing: {list(MUSCLES)}"
