"""The paper's classic sinusoidal-perturbation ESC (:mod:`backend.control.esc`) as a seeker.

A thin adapter: the numbers are exactly those of :class:`~backend.control.esc.ExtremumSeeker`
fed the output-filtered ``J_f`` (the applied orientation is not used). Its settings are the
trial's ``esc`` block (a, omega, omega_l, omega_h, k, phase); ``seeker_params`` takes none.
"""

from __future__ import annotations

from typing import Any, ClassVar

from backend.control.esc import EscParams, ExtremumSeeker
from backend.control.seekers import SeekerContext, SeekerParamError, SeekerSpec, register


class ClassicSeeker:
    """The classic ESC behind the :class:`~backend.control.seekers.Seeker` protocol."""

    uses_filtered_j: ClassVar[bool] = True
    __slots__ = ("esc", "_step")

    def __init__(self, esc: ExtremumSeeker) -> None:
        self.esc = esc
        self._step = esc.step

    def step(self, j: float, theta_applied_rad: float) -> float:
        return self._step(j)  # type: ignore[no-any-return]

    def step_block(self, j: Any, theta_applied_rad: Any) -> Any:
        """:func:`backend.control.seekers.step_block` (the applied orientation is not used):
        :meth:`ExtremumSeeker.process`."""
        return self.esc.process(j)

    @property
    def theta_hat(self) -> float:
        return float(self.esc.theta_hat)

    @property
    def holding(self) -> bool:
        return self.esc.holding

    def estimate(self) -> dict[str, Any] | None:
        return None  # the classic scheme has a gradient, not a model of the landscape


def build(ctx: SeekerContext, params: dict[str, Any]) -> ClassicSeeker:
    e = ctx.esc
    try:
        p = EscParams(a=e["a"], omega=e["omega"], omega_l=e["omega_l"], omega_h=e["omega_h"],
                      k=e["k"], dt=ctx.dt_s, theta0=ctx.theta0_rad, phase=e.get("phase", 0.0),
                      warmup_s=0.0)
    except (KeyError, ValueError) as exc:
        raise SeekerParamError("esc", str(exc)) from exc
    return ClassicSeeker(ExtremumSeeker(p))


register(SeekerSpec("classic", build, description="the paper's sinusoidal-perturbation ESC (esc block)",
                    arm_delay_s=lambda esc, params: 1.0 / esc["omega_l"]))
