"""Device interfaces shared by the real drivers and their simulated twins.

Lifecycle (after ros2_control): ``configure()`` -> ``activate()`` -> read/write ->
``deactivate()`` -> ``close()``.

What each state allows:

* ``UNCONFIGURED``: nothing but ``configure()`` and ``close()``.
* ``INACTIVE`` (configured): ``read()`` works (positions, EMG); ``write()`` of torques is refused
  with ``IoStatus.ERROR`` (a robot only applies gravity support / idles).
* ``ACTIVE``: reads and torque writes.
* ``FAULT``: reads may still work; writes are refused; ``deactivate()`` then ``configure()``
  again (after the cause is gone) is the only way back.
* ``CLOSED``: nothing.

Errors are values: ``read``/``write`` return an :class:`IoStatus`; they never raise into the
real-time tick. Configuration errors (bad parameters, device absent) raise
:class:`core.errors.DeviceError` from ``configure()``/``activate()``, outside the tick.
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from core.geometry import DisplayPlane


class IoStatus(enum.IntEnum):
    """Outcome of one read or write inside the tick."""

    OK = 0
    ERROR = 1  # transient / refused; the sample is missing, the rig may continue or go safe
    FAULT = 2  # the device is in a fault state; the safety supervisor must go safe


# read_into's test (an Enum member looked up on its class costs ~0.2 us on Python 3.11)
_IO_OK = IoStatus.OK


class DeviceState(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FAULT = "fault"
    CLOSED = "closed"


@dataclass(slots=True)
class RobotState:
    """Joint state read from the robot: angles (rad), velocities (rad/s), time stamp (s)."""

    q_rad: np.ndarray
    dq_rad_s: np.ndarray
    t_s: float = 0.0


class Robot(ABC):
    """A torque-controlled arm (the WAM, its CAN twin, or the simulated WAM)."""

    n_joints: int = 4
    rate_hz: float = 500.0
    state: DeviceState = DeviceState.UNCONFIGURED

    @abstractmethod
    def configure(self) -> None: ...

    @abstractmethod
    def activate(self) -> None: ...

    @abstractmethod
    def deactivate(self) -> None: ...

    @abstractmethod
    def close(self) -> None: ...

    @abstractmethod
    def read(self) -> tuple[IoStatus, RobotState]:
        """Latest joint state. Non-blocking."""

    def read_into(self, q: np.ndarray, dq: np.ndarray) -> IoStatus:
        """:meth:`read` into the caller's arrays: on OK the state's angles and velocities are
        copied into ``q`` and ``dq`` (arrays of ``n_joints``, left as they were otherwise), and
        the status is returned. The same reads, statuses and bookkeeping as :meth:`read` (this
        default calls it); a driver may override it to skip making the :class:`RobotState` in
        its common case (the tick calls this once per robot period). Non-blocking."""
        status, st = self.read()
        if status is _IO_OK:
            # [...] rather than [:]: the same copy, a cheaper index
            q[...] = st.q_rad
            dq[...] = st.dq_rad_s
        return status

    @abstractmethod
    def write(self, tau_nm: np.ndarray) -> IoStatus:
        """Command joint torques (N·m) for the next robot period. Non-blocking."""

    def fault_reason(self) -> str | None:
        """Human-readable reason of the current fault, if any."""
        return None


class EmgSource(ABC):
    """A multichannel EMG amplifier delivering volts (Trigno, LSL inlet, or the simulated subject)."""

    n_channels: int = 4
    sample_rate_hz: float = 2000.0
    state: DeviceState = DeviceState.UNCONFIGURED

    @abstractmethod
    def start(self) -> None: ...

    @abstractmethod
    def stop(self) -> None: ...

    @abstractmethod
    def read(self, max_samples: int | None = None) -> tuple[IoStatus, np.ndarray]:
        """Whatever samples have arrived, shape (n_samples, n_channels), volts. Non-blocking;
        (OK, empty array) when nothing is new."""

    def fault_reason(self) -> str | None:
        return None


class Display(ABC):
    """Where the subject's view goes: the viser scene on the real rig, the simulated subject's eyes
    in simulation. Positions are in the display plane (m)."""

    @abstractmethod
    def show(self, t_s: float, p_des_m: np.ndarray, theta_rad: float) -> None: ...


@runtime_checkable
class RobotModel(Protocol):
    """The robot's kinematics and gravity as the tick uses them: joint angles ``q`` (rad,
    ``(n_joints,)``) -> tool position (m, world frame ``(3,)``), its Jacobian ``(3, n_joints)``,
    gravity torques (N·m, ``(n_joints,)``). :class:`hardware.wam.model.WamModel` is one."""

    n_joints: int

    def fk(self, q: np.ndarray) -> np.ndarray: ...

    def jacobian(self, q: np.ndarray) -> np.ndarray: ...

    def gravity(self, q: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class SubjectHooks(Protocol):
    """What the backend may ask of a simulated subject (a real person is asked in words): contract
    a muscle for an MVC capture, rest, come back rested, freeze fatigue for a measurement. A rig
    with a simulated subject offers it as :attr:`Rig.subject`; the full model the simulated rig
    drives is :class:`hardware.sim.protocol.SubjectModel`."""

    def set_effort_override(self, muscle: str | None, level: float = 1.0) -> None: ...

    def set_fatigue_enabled(self, enabled: bool) -> None: ...

    def rest(self, duration_s: float) -> None: ...

    def clear_fatigue(self) -> None: ...


@dataclass
class Rig:
    """A robot, an EMG source and (optionally) a display sink, chosen by a config string.

    Typed members the tick reads once, when it is built: ``robot_model`` (kinematics and gravity
    of ``robot``; None: the WAM's, :class:`hardware.wam.model.WamModel` with its default tool),
    ``display_plane`` (None: centred on the WAM's end-effector at NOMINAL_Q), ``q_des`` (the pose
    the PD holds, rad; None: NOMINAL_Q) and ``subject`` (the simulated subject's hooks; None on a
    real rig). ``info`` is description only (for status pages and tests), never read by the tick.
    """

    name: str
    robot: Robot
    emg: EmgSource
    display: Display | None = None
    simulated: bool = True
    robot_model: RobotModel | None = None
    display_plane: DisplayPlane | None = None
    q_des: np.ndarray | None = None
    subject: SubjectHooks | None = None
    info: dict[str, object] = field(default_factory=dict)
