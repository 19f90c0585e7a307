"""The paper's J with a penalty on co-activation of the shoulder's antagonist pair.

``J_cc = W·mean(M) − λ·mean(min(M_ld, M_pm))``, both means over the last revolution, then the
tick's output low-pass. ``M_ld`` is the lateral deltoid (abducts the humerus) and ``M_pm`` the
pectoralis major (adducts it): the only agonist/antagonist pair among the four measured muscles.
``min(M_ld, M_pm)`` of one sample is the activation the two spend against each other (the common
part of both), a co-contraction index in the units of the activations; its revolution mean costs
joint compression without moving the arm. ``λ`` (``objective_params.lambda``, 0..10,
default 1) weighs it against the weighted activation; ``λ = 0`` is the paper's J exactly.
See docs/objectives.md for when a therapist would choose it.

Outputs: ``J``, ``J_f`` and ``cocontraction`` (the revolution mean of ``min(M_ld, M_pm)``).
Per sample: the paper's J from :class:`~backend.control.objective.Objective` (unfiltered) plus one
running sum over a ring of the per-sample minima, recomputed every window (no drift); O(1).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from backend.control.filters import SosFilter, butter_sos
from backend.control.objective import Objective
from backend.control.objectives import (
    J_OUTPUTS,
    ObjectiveContext,
    ObjectiveOutput,
    ObjectiveParam,
    ObjectiveSpec,
    register,
)
from core.constants import MUSCLES

#: The antagonist pair (indices into MUSCLES): lateral deltoid (abductor), pectoralis major (adductor).
PAIR = (MUSCLES.index("lateral_deltoid"), MUSCLES.index("pectoralis_major"))


class CoContractionObjective:
    """Streaming ``J_cc`` over one revolution plus the output filter (see the module docstring)."""

    __slots__ = ("_base", "_lam", "_ring", "_sum", "_pos", "_n", "_filter", "_i", "_j", "cocontraction")

    def __init__(self, weights: object, fs_hz: float, t_rev_s: float, output_cutoff_hz: float | None,
                 lam: float) -> None:
        self._base = Objective(weights, fs_hz=fs_hz, t_rev_s=t_rev_s, output_cutoff_hz=None)
        self._lam = float(lam)
        self._n = self._base.window_samples
        self._ring = [0.0] * self._n
        self._sum = 0.0
        self._pos = 0
        self._filter = None if output_cutoff_hz is None else SosFilter(butter_sos(2, output_cutoff_hz, "lowpass", fs_hz), 1)
        self._i, self._j = PAIR
        #: The revolution mean of min(M_ld, M_pm) at the last sample.
        self.cocontraction = 0.0

    @property
    def window_full(self) -> bool:
        return self._base.window_full

    @property
    def weights(self) -> Any:
        return self._base.weights

    @property
    def lam(self) -> float:
        return self._lam

    def set_weights(self, w: object) -> None:
        self._base.set_weights(w)

    def step(self, m: Sequence[float]) -> tuple[float, float]:
        x = m.tolist() if hasattr(m, "tolist") else m
        jw, _ = self._base.step(x)
        if jw != jw:  # NaN: the sample is not entered anywhere
            return math.nan, math.nan
        a, b = x[self._i], x[self._j]
        c = a if a < b else b
        pos = self._pos
        ring = self._ring
        self._sum += c - ring[pos]
        ring[pos] = c
        pos += 1
        if pos == self._n:
            pos = 0
            self._sum = math.fsum(ring)  # once per window: no drift
        self._pos = pos
        self.cocontraction = cc = self._sum / self._base.count
        j = jw - self._lam * cc
        return j, (j if self._filter is None else self._filter.step_scalar(j))


def build(ctx: ObjectiveContext, params: dict[str, Any]) -> CoContractionObjective:
    return CoContractionObjective(ctx.weights, ctx.fs_hz, ctx.t_rev_s, ctx.output_cutoff_hz, params["lambda"])


register(ObjectiveSpec(
    "cocontraction", build,
    params=(ObjectiveParam("lambda", 1.0, 0.0, 10.0, "",
                           "weight of the co-activation of lateral deltoid and pectoralis major"),),
    outputs=(*J_OUTPUTS, ObjectiveOutput("cocontraction", "{act}",
                                         "revolution mean of min(lateral deltoid, pectoralis major)")),
    description="the paper's J minus a penalty on antagonist co-activation (lateral deltoid / pectoralis major)",
    formula="J = W·mean(M) − λ·mean(min(M_lateral_deltoid, M_pectoralis_major))",
))
