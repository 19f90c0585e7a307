"""Test doubles and reference numbers that several test files share."""

from __future__ import annotations

import numpy as np

from hardware.interfaces import DeviceState, Robot

#: j2mp from the Barrett WAM manual / libbarrett (motor angle = j2mp · joint angle), typed here and not
#: imported from the model, so the tests compare the model against the fact.
J2MP_REF = np.array(
    [[-42.0, 0, 0, 0], [0, 28.25, -16.8155, 0], [0, -28.25, -16.8155, 0], [0, 0, 0, -18.0]]
)


class LifecycleRobot(Robot):
    """The device lifecycle of a Robot double: configure → INACTIVE, activate → ACTIVE,
    deactivate → INACTIVE, close → CLOSED. Subclasses give ``read`` and ``write``."""

    def configure(self) -> None:
        self.state = DeviceState.INACTIVE

    def activate(self) -> None:
        self.state = DeviceState.ACTIVE

    def deactivate(self) -> None:
        self.state = DeviceState.INACTIVE

    def close(self) -> None:
        self.state = DeviceState.CLOSED


def started_sim_rig(fused: bool, seed: int, **kw: object) -> object:
    """The simulated rig (``make_sim_rig(seed=seed, **kw)``) built with its fused period on or off
    (``hardware.sim.rig.FUSED``, restored after), its robot configured and active and its EMG
    started: what the fused-period tests compare."""
    from hardware.sim import rig as rigmod

    old = rigmod.FUSED
    rigmod.FUSED = fused
    try:
        rig = rigmod.make_sim_rig(seed=seed, **kw)
    finally:
        rigmod.FUSED = old
    rig.robot.configure()
    rig.robot.activate()
    rig.emg.start()
    return rig
