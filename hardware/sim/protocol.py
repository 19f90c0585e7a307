"""The subject protocol the simulated rig, the tick and the landscape tools call (docs/INTERFACES.md
``SubjectModel``), as a :class:`typing.Protocol`. Both :class:`~hardware.sim.subject.SimSubject`
and :class:`~hardware.sim.myoarm.MyoArmSubject` satisfy it (``tests/hardware/test_myoarm.py``)."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from hardware.interfaces import SubjectHooks


@runtime_checkable
class SubjectModel(SubjectHooks, Protocol):
    """A simulated person holding the robot's handle: what the simulated rig drives (``reset``,
    ``see``, ``step``, ``emg``) plus the hooks the backend may call (:class:`SubjectHooks`)."""

    #: All modelled muscles; the first four are the measured ones, in ``MUSCLES`` order.
    muscle_names: tuple[str, ...]
    #: The validated profile (EMG gains and amplitude law are read from it).
    profile: Any
    #: Ellipse centre and the display axes, world frame.
    center_w: np.ndarray
    u_w: np.ndarray
    v_w: np.ndarray

    def reset(self, hand_w: np.ndarray, seed: int, *, clear_fatigue: bool = False) -> None: ...

    def see(self, t_s: float, p_des_uv: np.ndarray, theta_rad: float) -> None: ...

    def step(
        self, t_s: float, dt_s: float, hand_w: np.ndarray, hand_vel_w: np.ndarray
    ) -> np.ndarray: ...

    def emg(self, n_samples: int) -> np.ndarray: ...

    @property
    def activations(self) -> np.ndarray: ...

    def fatigue_state(self) -> dict[str, Any]: ...
