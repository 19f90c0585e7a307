"""The paper's objective: ``J = W_m · mean(M over one revolution)`` (:mod:`backend.control.objective`).

Registered as ``weighted``, the default. It takes no settings: the weights are the trial's
``weights`` (therapist priorities 1 / 3 / 5), the window is one revolution, and the output filter
is the tick's (a 2nd-order Butterworth low-pass, 1 Hz by default).
"""

from __future__ import annotations

from typing import Any

from backend.control.objective import Objective
from backend.control.objectives import ObjectiveContext, ObjectiveSpec, register


def build(ctx: ObjectiveContext, params: dict[str, Any]) -> Objective:
    return Objective(ctx.weights, fs_hz=ctx.fs_hz, t_rev_s=ctx.t_rev_s, output_cutoff_hz=ctx.output_cutoff_hz)


register(ObjectiveSpec("weighted", build, description="the paper's EMG-weighted muscle performance",
                       formula="J = W·mean(M over one revolution)"))
