"""Names and numbers shared by every layer: the measured muscles and the priority gains."""

from __future__ import annotations

from collections.abc import Iterable

#: The four measured muscles, in the paper's order (index = EMG channel = weight slot).
MUSCLES: tuple[str, ...] = (
    "lateral_deltoid",
    "anterior_deltoid",
    "biceps_brachii",
    "pectoralis_major",
)



def muscle_mismatch(names: Iterable[object]) -> str:
    """How ``names`` (e.g. a mapping's keys) differ from exactly :data:`MUSCLES`, as the tail of an
    error message (``"; unknown: [...]; missing: [...]"``), or ``""`` when they match."""
    given = set(names)
    unknown = sorted(str(n) for n in given - set(MUSCLES))
    missing = [m for m in MUSCLES if m not in given]
    return (f"; unknown: {unknown}" if unknown else "") + (f"; missing: {missing}" if missing else "")


#: Human-readable muscle names, same order as :data:`MUSCLES`.
MUSCLE_LABELS: dict[str, str] = {
    "lateral_deltoid": "Lateral deltoid",
    "anterior_deltoid": "Anterior deltoid",
    "biceps_brachii": "Biceps brachii",
    "pectoralis_major": "Pectoralis major",
}

#: Therapist priorities and their gains in W_m (paper: low / medium / high = 1 / 3 / 5).
PRIORITY_GAINS: dict[str, float] = {"low": 1.0, "medium": 3.0, "high": 5.0}

#: Paper defaults.
EMG_RATE_HZ: float = 2000.0
ROBOT_RATE_HZ: float = 500.0
T_REV_S: float = 2.0
