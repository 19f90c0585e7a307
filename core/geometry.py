"""The display plane: where the screen's 2-D coordinates sit in the robot's world frame.

Display coordinates ``(u, v)`` in metres (docs/INTERFACES.md): ``u`` to the subject's right
(world ``+y``), ``v`` up (world ``+z``), origin at the ellipse centre. Both sides need the
mapping: the tick projects the end-effector into the plane, the simulated rig and subject put
the cursor back into the world. The ellipse and cursor motion on the plane are
:mod:`backend.control.trajectory`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.errors import InputError

__all__ = ["DisplayPlane", "TrajectoryError"]


class TrajectoryError(InputError, ValueError):
    """Bad ellipse, trajectory or display-plane parameters, or a badly shaped point array."""


def _unit3(vec: object, name: str) -> np.ndarray:
    arr = np.array(vec, dtype=np.float64).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise TrajectoryError(f"{name} must be 3 finite numbers (world frame), got {vec!r}")
    norm = float(np.linalg.norm(arr))
    if norm < 1e-12:
        raise TrajectoryError(f"{name} must not be the zero vector")
    return arr / norm


@dataclass(frozen=True, eq=False)
class DisplayPlane:
    """Where the display plane sits in the world frame (WAM frame 0, metres).

    ``center_w``: the ellipse centre; ``u_w``: the subject's right (default world +y); ``v_w``:
    up (default world +z). The axes are normalised and must be orthogonal.
    """

    center_w: np.ndarray
    u_w: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    v_w: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    _basis: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        center = np.array(self.center_w, dtype=np.float64).reshape(-1)
        if center.shape != (3,) or not np.all(np.isfinite(center)):
            raise TrajectoryError(
                f"center_w must be 3 finite numbers (m, world frame), got {self.center_w!r}"
            )
        u = _unit3(self.u_w, "u_w")
        v = _unit3(self.v_w, "v_w")
        if abs(float(u @ v)) > 1e-6:
            raise TrajectoryError(
                f"u_w and v_w must be orthogonal, their normalised dot product is {float(u @ v):g}"
            )
        basis = np.vstack([u, v])  # (2, 3)
        for arr in (center, u, v, basis):
            arr.flags.writeable = False
        object.__setattr__(self, "center_w", center)
        object.__setattr__(self, "u_w", u)
        object.__setattr__(self, "v_w", v)
        object.__setattr__(self, "_basis", basis)

    @property
    def normal_w(self) -> np.ndarray:
        """Plane normal u × v (world; +x, towards the subject, for the default axes)."""
        return np.cross(self.u_w, self.v_w)

    def to_world(self, p_uv: np.ndarray) -> np.ndarray:
        """Display ``(2,)`` or ``(n, 2)`` metres -> world ``(3,)`` or ``(n, 3)`` metres."""
        p = np.asarray(p_uv, dtype=np.float64)
        if p.shape[-1:] != (2,) or p.ndim not in (1, 2):
            raise TrajectoryError(f"p_uv must have shape (2,) or (n, 2), got {p.shape}")
        return self.center_w + p @ self._basis

    def to_display(self, p_w: np.ndarray) -> np.ndarray:
        """World ``(3,)`` or ``(n, 3)`` metres -> display ``(2,)`` or ``(n, 2)`` (orthogonal projection)."""
        p = np.asarray(p_w, dtype=np.float64)
        if p.shape[-1:] != (3,) or p.ndim not in (1, 2):
            raise TrajectoryError(f"p_w must have shape (3,) or (n, 3), got {p.shape}")
        return (p - self.center_w) @ self._basis.T

    def velocity_to_world(self, v_uv: np.ndarray) -> np.ndarray:
        """A display-plane velocity ``(2,)``/``(n, 2)`` m/s -> world ``(3,)``/``(n, 3)`` m/s."""
        v = np.asarray(v_uv, dtype=np.float64)
        if v.shape[-1:] != (2,) or v.ndim not in (1, 2):
            raise TrajectoryError(f"v_uv must have shape (2,) or (n, 2), got {v.shape}")
        return v @ self._basis
