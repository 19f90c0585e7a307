"""The simulated human subject: sees the target, pushes the robot, and produces EMG.

``SimSubject`` implements the ``SubjectModel`` protocol of docs/INTERFACES.md. Per robot tick
(:meth:`SimSubject.step`, 500 Hz) it turns what it saw into a hand force on the robot; at a lower
rate (``muscle.update_rate_hz``, 125 Hz by default) it computes what its muscles must do to
produce that force while carrying its own arm; :meth:`SimSubject.emg` then synthesises the EMG
of the four measured muscles for the interval just stepped.

Motor behaviour (what the hand does)
------------------------------------
The subject sees the blue dot ``P_des`` (display coordinates, via :meth:`see`) with a visuomotor
delay ``d`` (``motor.delay_s``, 0.12 s; visual feedback loops in manual tracking take 100-150 ms,
Miall et al. 1993 *J. Mot. Behav.* 25:53). A predictable periodic target is anticipated (Stark
1968; Miall 1993): the subject fits a cubic to the last 80 ms of what it saw and extrapolates it
``h = prediction_fraction·d`` ahead, giving an intended position, velocity and acceleration
``x*, v*, a*``. ``prediction_fraction < 1`` leaves part of the delay uncompensated; it is the
profile's knob for the tracking error (default 0.45 → ~3 cm RMS, the paper's 2.87 cm).
What it intends is bounded by what it has seen the dot do: ``|v*| ≤ 1.25 v̂ + 0.1 m/s`` and
``|a*| ≤ 1.5 â + 0.5 m/s²``, ``v̂``, ``â`` the held peaks (decaying over 2 s) of the dot's speed
and acceleration at the centre of the fit window. On a smooth path they do not bind; at a kink
(the ellipse's rotation reversing, θ stopping at the rate limiter) the bare extrapolation asked
for 7-8 times the kink's velocity change and threw the handle (docs/cohort.md, "The joint-3
abort"). The held peaks are the only memory of views older than the delay plus 80 ms.
The hand force on the robot, in the display plane, is

    F = m̂·a* + K·(x* − x) + B·(v* − v) + n(t)

an internal-model feedforward for the mass the subject pushes (``internal_mass_kg``) plus the
arm's intrinsic/reflex impedance about the intended trajectory, with hand stiffness ``K`` and
damping ``B`` in the published range (Mussa-Ivaldi et al. 1985 *J. Neurosci.* 5:2732: 200-800
N/m; Tsuji et al. 1995 *Biol. Cybern.* 72:475: 5-25 N·s/m), and signal-dependent motor noise
``n`` (SD = floor + ``noise_fraction``·|F|, low-pass ``noise_bandwidth_hz``; Jones, Hamilton &
Wolpert 2002 *J. Neurophysiol.* 88:1533). ``x``, ``v`` are the hand's actual position and velocity
(the impedance acts without delay). Normal to the display plane the hand exerts nothing while it
is within ``DEPTH_COMFORT_M`` (8 cm) of the plane: the robot's held joints carry that direction
and the subject, who sees only the plane, does not steer it. Beyond that (the robot gone limp
after a fault, gravity support only, and the arm sagging or folding towards the robot) he brings
the handle back towards the band, ``F_n = c·(v* − v_n)``, ``v* = −sign(d)·min(0.15 m/s,
(|d| − 0.08 m)/0.7 s)``, ``c = 60 N·s/m``: a person
holding a handle that drifts 10-50 cm towards the robot notices and returns it (issue 17: without
this the simulated arm sat 0.48 m off the plane and every reset was refused). He does it at a
guided pace (normal speed ≤ 0.15 m/s, see ``_DEPTH_RETURN_*``), not with his tracking stiffness,
which would throw the limp arm's light outer links (7.5 rad/s at J4 from 0.36 m off). In a trial
the hand stays within ~2 cm of the plane, so this term is zero there.

Force-field adaptation (what the hand learns)
---------------------------------------------
When the robot resists the motion (an exercise's ``resist`` interaction, docs/exercise.md), the
subject learns it, as people learn a viscous force field within tens of movements (Shadmehr &
Mussa-Ivaldi 1994 *J. Neurosci.* 14:3208; Lackner & DiZio 1994 *J. Neurophysiol.* 72:299). Every
robot period it feels the residual ``r = m̂·a − F`` (the hand's acceleration times the mass it
expects to push, minus its own force of the last period: what the environment added) and
regresses it, with exponential forgetting over ``_ADAPT_TAU_S``, on the hand's velocity and
acceleration, ``r ≈ −B̂ v + μ a`` (``μ`` absorbs the difference between the mass it expects and
the arm's). Its feedforward adds ``B_ff v*`` (pushing through the learned damping along the
intended velocity), ``B_ff`` following ``B̂ − _ADAPT_B_DEAD_NS_M`` (clipped at 0) with the same
time constant: about three revolutions of 2 s to 95 %. The offset is the damping the subject
already expects of this robot: the gravity-compensated WAM's joint friction reads as
``B̂ ≈ 4.7–5.1 N·s/m`` in the paper's task (measured on the built-in subjects), so there
``B_ff`` stays exactly 0 and the paper's task is unchanged. Assistance (``assist``) is not
learned: the simulated subject keeps its own effort (real subjects tend to slack under
assistance, Reinkensmeyer et al. 2009 *J. Neurophysiol.* 102; not modelled).

Musculoskeletal side (what the muscles do)
------------------------------------------
Every muscle update: inverse kinematics of the actual hand position (:class:`~hardware.sim.arm.Arm`,
constant swivel), joint velocities and accelerations by filtered finite differences, joint
torques ``τ = ID(q, dq, ddq) + J_gripᵀ F`` (arm gravity and inertia plus the reaction of the
force on the robot), static optimisation over 17 muscles with each muscle's capacity scaled by
its residual capacity ``1 − M_F`` (:mod:`hardware.sim.muscles`), first-order activation dynamics,
and the three-compartment fatigue update with target load = activation × residual capacity
(:mod:`hardware.sim.fatigue`). The activation of a channel (what EMG amplitude follows) is thus
the fraction of the muscle's *current* capacity in use: the same force needs more of it as the
muscle fatigues. EMG (:mod:`hardware.sim.emg_synth`) is generated from the channel activations,
interpolated linearly between muscle updates (one update period behind), with the spectral
corners scaled by ``1 − fatigue_mdf_drop·M_F``.

Isometric maximal effort (MVC capture)
--------------------------------------
:meth:`SimSubject.set_effort_override` asks the subject for an isometric contraction of one
measured muscle, as in a manual muscle test (the limb is restrained, the subject pushes against
the restraint, not against the robot). While it lasts, the excitation of that muscle (both
compartments of the biceps or pectoralis) is raised to ``level`` and its anatomical synergists'
to ``_EFFORT_COACTIVATION·level`` (never below what holding the arm needs); the normal
activation dynamics, fatigue update and EMG synthesis follow. The hand only holds the robot
where it was when the effort began (the impedance term about that point, no tracking); on
release the excitation returns to the static optimisation's (activation dynamics) and the hand
force blends back into tracking over ``_RELEASE_BLEND_S``.

Nothing in this module, or below it, refers to the ellipse orientation: ``see()`` receives θ
because the protocol passes it, and the subject ignores it.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from core import jit
from core.constants import MUSCLES
from core.errors import ConfigurationError
from hardware.sim.arm import Arm, ArmError, segment_parameters
from hardware.sim.emg_synth import EmgSynth
from hardware.sim.fatigue import ThreeCompartmentFatigue
from hardware.sim.muscles import (
    MUSCLE_TABLE,
    N_MUSCLES,
    SOURCE_UPPER_ARM_M,
    VMAX_LOPT_PER_S,
    ActivationDynamics,
    MuscleGeometry,
    StaticOptimizer,
    channel_matrix,
    force_velocity,
    muscle_names,
)
from hardware.sim.profiles import SubjectProfile, list_profiles, load_profile

__all__ = [
    "DEPTH_COMFORT_M",
    "DEFAULT_CENTER_W",
    "SimSubject",
    "SubjectError",
    "list_subjects",
    "load_subject",
]

#: Fallback ellipse centre (m, world) if the WAM model is unavailable: 0.6 m in front of frame 0.
DEFAULT_CENTER_W = np.array([0.6, 0.0, 0.0])

# Cubic fit of the delayed target over 5 samples, 20 ms apart, evaluated ``h`` ahead.
_FIT_SPACING_S = 0.02
_FIT_N = 5
_FIT_OFFSETS_S = tuple(k * _FIT_SPACING_S for k in range(_FIT_N))
#: Views of the target kept (a ring): 8 s at the 500 Hz robot rate, far more than the fit needs
#: (delay <= 0.25 s plus 0.08 s of fit span).
_HISTORY_CAP = 4096
# Extrapolation guards (a target that jumps must not make the subject throw the robot).
_MAX_TARGET_OFFSET_M = 0.35
_MAX_TARGET_ACC_M_S2 = 15.0
_MAX_TARGET_VEL_M_S = 2.0
# The subject does not intend to move faster, or accelerate harder, than the target it has been
# watching does (docs/cohort.md, "The joint-3 abort"): the intended speed and acceleration are
# capped at ``_SEEN_VEL_GAIN · v̂ + _SEEN_VEL_MARGIN_M_S`` and ``_SEEN_ACC_GAIN · â +
# _SEEN_ACC_MARGIN_M_S2``, with v̂, â the peaks (held, decaying over ``_SEEN_HOLD_S``) of the seen
# target's speed and acceleration, estimated at the centre of the fit window, where the cubic is
# interpolating, not extrapolating. A kink in the seen path (the ellipse's rotation reversing
# when the seeker takes over) otherwise makes the cubic, extrapolated 50-110 ms beyond its 80 ms
# window, ask for 7-8 times the kink's velocity change: 1.4 m/s and 15 m/s² for a dot that never
# moved faster than 0.65 m/s, a 95 N push.
_SEEN_HOLD_S = 2.0
_SEEN_VEL_GAIN = 1.25
_SEEN_VEL_MARGIN_M_S = 0.10
_SEEN_ACC_GAIN = 1.5
_SEEN_ACC_MARGIN_M_S2 = 0.5
#: Distance (m) from the display plane within which the hand exerts no normal force (see above).
DEPTH_COMFORT_M = 0.08
# Beyond it he guides the handle back at a deliberate pace: at most 0.15 m/s (a design choice: a
# slow guided movement, a third of the cursor's peak speed of 0.47 m/s), slowing over the last
# ~0.1 m (time constant 0.7 s), servoing the hand's normal velocity with a 60 N·s/m gain (a few
# N at these speeds, enough to drag the limp, gravity-compensated arm against its ~1 N of
# friction without throwing its light outer links).
_DEPTH_RETURN_SPEED_M_S = 0.15
_DEPTH_RETURN_TAU_S = 0.7
_DEPTH_RETURN_GAIN_NS_M = 60.0
#: Force-field adaptation (module doc): forgetting time constant of the regression (s), the
#: damping already expected of the robot (N·s/m), and the largest damping the feedforward learns.
_ADAPT_TAU_S = 2.0
_ADAPT_B_DEAD_NS_M = 6.5
_ADAPT_B_MAX_NS_M = 40.0
#: Excitation of a synergist during an isometric maximal effort, as a fraction of the effort level:
#: a modest, representative co-activation (cross-talk and synergist activity between neighbouring
#: upper-limb muscles stay within 10-15 % of a muscle's own signal with standard electrode
#: placement, Konrad 2005 *ABC of EMG*; up to ~16-20 % over thick subcutaneous fat, Solomonow et
#: al. 1994 *J. Electromyogr. Kinesiol.* 4:131).
_EFFORT_COACTIVATION = 0.15
#: Synergists of each measured muscle's manual-muscle-test action (modelled muscle names).
_EFFORT_SYNERGISTS: dict[str, tuple[str, ...]] = {
    # shoulder abduction
    "lateral_deltoid": ("anterior_deltoid", "supraspinatus"),
    # shoulder flexion
    "anterior_deltoid": ("lateral_deltoid", "pectoralis_major", "coracobrachialis"),
    # elbow flexion, forearm supinated
    "biceps_brachii": ("brachialis", "brachioradialis"),
    # horizontal adduction
    "pectoralis_major": ("anterior_deltoid", "coracobrachialis"),
}
#: Compartments a measured muscle's effort drives fully (its electrode sees them all).
_EFFORT_COMPARTMENTS: dict[str, tuple[str, ...]] = {
    "biceps_brachii": ("biceps_brachii", "biceps_brachii_short"),
    "pectoralis_major": ("pectoralis_major", "pectoralis_major_sternal"),
}
#: After an effort is released, the hand force goes from holding back to tracking over this (s):
#: about three deactivation time constants, so that force and muscles settle together.
_RELEASE_BLEND_S = 0.15

#: The compiled kernels once loaded (their modules import numba): ``_subject_kernels.track_force``
#: and ``ramp_chunk``, ``_muscle_kernels.muscle_step`` and ``arm_update``.
_track_force: Any = None
_muscle_step: Any = None
_ramp_chunk: Any = None
_arm_update: Any = None
#: ``hardware.sim._rig_kernels.muscle_period`` once loaded (arm_update + muscle_step in one call).
_muscle_period: Any = None
_muscle_emg_period: Any = None
#: Their compiled entry points (_muscle_entries): only for the argument types _muscle_fused
#: checks (_entry_arrays_ok).
_muscle_period_ep: Any = None
_muscle_emg_period_ep: Any = None
_F64 = np.dtype(np.float64)
#: _muscle_fused's arrays checked for the entry points when none were yet (see _entry_arrays_ok)
_NOT_CHECKED = (None,) * 8


def _muscle_entries() -> tuple[Any, Any]:
    """The compiled entry points of ``_rig_kernels.muscle_period`` and ``muscle_emg_period`` for
    the argument types ``_rig_kernels.warm`` loads (:meth:`SimSubject._muscle_fused`'s: float64
    C-order arrays, 2-D for the arm's state rows, the noise block and floor and the chunk, else
    1-D; Python ints, floats and a bool), loaded (or compiled) now. As with
    ``_rig_kernels.rig_period_entry``, a direct call skips the dispatcher's typing of the 20 and
    36 arguments (~0.7-1.5 us of the ~12 us call with 36, timeit on the 2-core machine) and
    never compiles: the caller passes exactly these types. (Here, not in _rig_kernels: an edit
    of that module makes numba compile all its kernels again.)"""
    from hardware.sim._rig_kernels import muscle_emg_period, muscle_period

    v = np.zeros(1)
    m = np.zeros((1, 1))
    update = (v, v, m, v, v, v, v, v, v, v, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1, True)
    return (jit.entry_point(muscle_period, *update, v),
            jit.entry_point(muscle_emg_period, *update, m, m, 0, m, v, v, v, 0.0, 0.0, 0, 0, 0.0,
                            0.0, 0.0, 0, 0.0, v))


def _entry_arrays_ok(arrays: tuple[Any, ...], ndims: tuple[int, ...]) -> bool:
    """Whether each of ``arrays`` is of the one type the muscle kernels' entry points take in
    its place (what numba's dispatcher would type as a float64 C-order, aligned, writeable array
    of ``ndims``' dimension): anything else goes through the dispatcher."""
    for x, nd in zip(arrays, ndims, strict=True):
        if type(x) is not np.ndarray or x.dtype != _F64 or x.ndim != nd:
            return False
        f = x.flags
        if not (f.c_contiguous and f.aligned and f.writeable):
            return False
    return True


class SubjectError(ConfigurationError, ValueError):
    """Bad simulated-subject parameters or inputs."""


def _center_from_wam() -> np.ndarray:
    try:
        from hardware.wam.model import WamModel  # lazy: another helper's module
    except ImportError:  # pragma: no cover - only while the WAM model is missing
        return DEFAULT_CENTER_W.copy()
    return np.asarray(WamModel().ellipse_center_w(), dtype=float)


def _fit_matrix(h_s: float) -> np.ndarray:
    """(3, 5): [position, velocity, acceleration] at ``h_s`` past the newest of 5 samples taken
    every ``_FIT_SPACING_S`` (newest first), from a least-squares cubic."""
    t = -np.arange(_FIT_N) * _FIT_SPACING_S
    v = np.vander(t, 4, increasing=True)  # 1, t, t², t³
    pinv = np.linalg.pinv(v)  # coefficients = pinv @ samples
    basis = np.array(
        [
            [1.0, h_s, h_s**2, h_s**3],
            [0.0, 1.0, 2.0 * h_s, 3.0 * h_s**2],
            [0.0, 0.0, 2.0, 6.0 * h_s],
        ]
    )
    return basis @ pinv


class SimSubject:
    """A simulated subject (see the module docstring).

    Parameters
    ----------
    profile:
        The validated :class:`~hardware.sim.profiles.SubjectProfile`.
    seed:
        Seed for motor noise and EMG.
    ellipse_center_w:
        Ellipse centre in the world frame (m); default: the WAM end-effector at its exercise pose.
    display_u_w, display_v_w:
        World directions of the display axes (default +y, +z).
    emg_fs_hz:
        EMG sample rate (Hz).
    mains, motion_artefacts:
        Passed to :class:`~hardware.sim.emg_synth.EmgSynth` (off by default).
    """

    #: Synergists and compartments of each measured muscle's isometric effort (names from
    #: :attr:`muscle_names`; see :meth:`set_effort_override`).
    _intent_capped: int
    effort_synergists: dict[str, tuple[str, ...]] = _EFFORT_SYNERGISTS
    effort_compartments: dict[str, tuple[str, ...]] = _EFFORT_COMPARTMENTS

    def __init__(
        self,
        profile: SubjectProfile,
        seed: int = 0,
        ellipse_center_w: Sequence[float] | np.ndarray | None = None,
        display_u_w: Sequence[float] = (0.0, 1.0, 0.0),
        display_v_w: Sequence[float] = (0.0, 0.0, 1.0),
        emg_fs_hz: float = 2000.0,
        mains: float | tuple[float, float] | None = None,
        motion_artefacts: bool | float = False,
    ) -> None:
        if not isinstance(profile, SubjectProfile):
            raise SubjectError(f"profile must be a SubjectProfile, got {type(profile).__name__}")
        self.profile = profile
        center = (
            _center_from_wam()
            if ellipse_center_w is None
            else np.asarray(ellipse_center_w, dtype=float)
        )
        if center.shape != (3,) or not np.isfinite(center).all():
            raise SubjectError(
                f"ellipse_center_w must be 3 finite values (m, world), got {ellipse_center_w!r}"
            )
        self.center_w = center.copy()
        eu = np.asarray(display_u_w, dtype=float)
        ev = np.asarray(display_v_w, dtype=float)
        if eu.shape != (3,) or ev.shape != (3,) or abs(float(eu @ ev)) > 1e-6:
            raise SubjectError("display_u_w and display_v_w must be orthogonal 3-vectors")
        self.u_w = eu / np.linalg.norm(eu)
        self.v_w = ev / np.linalg.norm(ev)
        self._cu = [float(x) for x in self.u_w]
        self._cv = [float(x) for x in self.v_w]
        self._cn = [float(x) for x in np.cross(self.u_w, self.v_w)]
        self._c = [float(x) for x in self.center_w]

        self._build_body(profile)
        em = profile.emg
        self.emg_fs_hz = float(emg_fs_hz)
        self._emg_dt = 1.0 / self.emg_fs_hz
        self._emg = EmgSynth(
            n_channels=4,
            fs_hz=self.emg_fs_hz,
            gains_v=em.gains_v,
            noise_floor_v=em.noise_floor_v,
            seed=seed,
            f_low_hz=em.f_low_hz,
            f_high_hz=em.f_high_hz,
            mains=mains,
            motion_artefacts=motion_artefacts,
            amplitude_exponent=em.amplitude_exponent,
        )
        mo = profile.motor
        self._delay = mo.delay_s
        f0, f1, f2 = _fit_matrix(mo.prediction_fraction * mo.delay_s).tolist()
        self._fit = (tuple(f0), tuple(f1), tuple(f2))
        _c0, c1, c2 = _fit_matrix(-2.0 * _FIT_SPACING_S).tolist()  # at the window's centre
        self._fit_c = (tuple(c1), tuple(c2))
        self._k = mo.stiffness_n_m
        self._b = mo.damping_ns_m
        self._m_int = mo.internal_mass_kg
        self._noise_frac = mo.noise_fraction
        self._noise_floor = mo.noise_floor_n
        self._noise_bw = mo.noise_bandwidth_hz
        self._seed = int(seed)
        names = self.muscle_names
        self._effort_profiles: dict[str, np.ndarray] = {}
        for m in MUSCLES:
            prof = np.zeros(len(names))
            for syn in self.effort_synergists[m]:
                prof[names.index(syn)] = _EFFORT_COACTIVATION
            for comp in self.effort_compartments.get(m, (m,)):
                prof[names.index(comp)] = 1.0
            self._effort_profiles[m] = prof
        self.reset(self.center_w, seed)

    def _build_body(self, profile: SubjectProfile) -> None:
        """The musculoskeletal side: arm kinematics and dynamics (``self.arm``), muscles, static
        optimisation, activation dynamics and fatigue. A subclass with another body overrides it
        (``hardware.sim.myoarm.MyoArmSubject``); everything else — tracking, EMG — is shared."""
        an = profile.anthropometrics
        self.left_handed = an.handedness == "left"
        self.geometry = segment_parameters(an.height_cm / 100.0, an.mass_kg)
        pl = profile.placement
        shoulder = Arm.place_shoulder(
            self.center_w,
            self.geometry,
            pl.reach_fraction,
            pl.shoulder_above_hand_m,
            pl.shoulder_lateral_m,
            self.left_handed,
        )
        self.arm = Arm(
            self.geometry,
            shoulder,
            left=self.left_handed,
            swivel_rad=math.radians(pl.elbow_swivel_deg),
        )
        self.muscle_geometry = MuscleGeometry(self.geometry.upper_arm_m / SOURCE_UPPER_ARM_M)
        self.muscle_names: tuple[str, ...] = muscle_names()
        assert self.muscle_names[:4] == MUSCLES
        self._fmax = np.array([m.fmax_n for m in MUSCLE_TABLE]) * profile.strength_scale
        self._mix = channel_matrix()
        self._build_dynamics(profile, N_MUSCLES)
        self._inv_vmax = 1.0 / (VMAX_LOPT_PER_S * self.muscle_geometry.optimal_fiber_m)
        self._neg_inv_vmax = -self._inv_vmax

    def _build_dynamics(self, profile: SubjectProfile, n_muscles: int) -> None:
        """What every body shares, for its ``n_muscles`` muscles: static optimisation over the
        four joints, activation dynamics, the muscle-update period, the force-velocity switch and
        the fatigue model, all from ``profile``."""
        self._opt = StaticOptimizer(n_dof=4)
        # The compiled muscle update (_muscle_compiled) implements the built-in body's _solve only.
        self._fused_muscles = type(self)._solve is SimSubject._solve
        mu = profile.muscle
        self._act = ActivationDynamics(n_muscles, mu.activation_tau_s, mu.deactivation_tau_s)
        self._ms_period = 1.0 / mu.update_rate_hz
        self._use_fv = mu.force_velocity
        fa = profile.fatigue
        self._fatigue = ThreeCompartmentFatigue(
            n_muscles,
            fa.fatigue_rate_per_s,
            fa.recovery_rate_per_s,
            fa.develop_gain_per_s,
            fa.relax_gain_per_s,
        )

    # --- protocol -------------------------------------------------------------------------
    def reset(self, hand_w: np.ndarray, seed: int, *, clear_fatigue: bool = False) -> None:
        """Start a trial with the hand at ``hand_w`` (world, m): clears what was seen, the motor
        noise and the EMG stream (re-seeded with ``seed``); muscles start at the activations that
        hold the arm still there. Fatigue persists unless ``clear_fatigue`` (a second trial right
        after a first starts fatigued). An effort override ends (no blend: a new trial)."""
        p = np.asarray(hand_w, dtype=float)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise SubjectError(f"hand_w must be 3 finite values (m, world), got {hand_w!r}")
        if self.__dict__.get("_trk_live"):
            self._track_unpack()  # what was learned persists: take it back from the kernel state
        # The compiled per-period force (hardware.sim._subject_kernels.track_force) can run from
        # this reset on when the kernels are on (the view ring and the noise buffer are arrays
        # then, which the reference reads as well); its state is one array (see _track_pack).
        self._trk_on = jit.ENABLED
        self._trk_live = False
        self._seed = int(seed)
        self._rng = np.random.default_rng(self._seed)
        self._noise_buf: list[float] | np.ndarray = self._rng.standard_normal(4096)
        if not self._trk_on:
            self._noise_buf = self._noise_buf.tolist()
        self._noise_i = 0
        self._nu = 0.0
        self._nv = 0.0
        self._noise_dt = -1.0
        self._noise_rho = 0.0
        self._noise_in = 0.0
        # What was seen: a fixed ring of the last _HISTORY_CAP views, each slot stored twice
        # (at i and i + cap) so that the window is one contiguous, time-sorted slice for bisect.
        # Preallocated: no growth, however long the trial.
        # (Rows of one array when the kernels are on: the compiled force reads them.)
        cap = _HISTORY_CAP
        self._ht: list[float] | np.ndarray
        self._hu: list[float] | np.ndarray
        self._hv: list[float] | np.ndarray
        if self._trk_on:
            self._hist = np.zeros((3, 2 * cap))
            self._ht, self._hu, self._hv = self._hist[0], self._hist[1], self._hist[2]
            # see() stores through memoryviews of the rows: the same float64 slots, about half
            # the cost of a numpy item assignment
            self._h_put = (memoryview(self._ht), memoryview(self._hu), memoryview(self._hv))
        else:
            self._ht = [0.0] * (2 * cap)
            self._hu = [0.0] * (2 * cap)
            self._hv = [0.0] * (2 * cap)
            self._h_put = (self._ht, self._hu, self._hv)
        self._h_start = 0  # physical index of the oldest view in the window
        self._h_n = 0  # views in the window (<= cap)
        self._h_t_last = 0.0  # time of the newest view (see), when _h_n > 0
        # A view shown and not stored yet, (t, u, v) (SimDisplay.show defers see() for the
        # robot's fused period, whose compiled call stores it before the force reads the
        # ring; every other reader of the ring stores it first: _flush_view). Shown before
        # this reset: gone with the views the reset clears.
        self._pv: tuple[float, float, float] | None = None
        hold = self._to_uv(p)
        self._hold_u, self._hold_v = hold
        # Peaks of the seen target's speed and acceleration (m/s, m/s²) for the intention caps.
        self._seen_v = 0.0
        self._seen_a = 0.0
        self._seen_t = -math.inf
        self.intent_capped = 0
        self._force_w = np.zeros(3)
        self._fu = 0.0
        self._fv = 0.0
        self._t = 0.0
        self._stepped = False
        self.infeasible_count = 0
        self.ik_failures = 0
        if clear_fatigue:
            self._fatigue.reset()
        self._opt.reset()
        self._muscle_consts: np.ndarray | None = None  # _muscle_fused's, rebuilt on first use
        self._q: tuple[float, ...] = tuple(self.arm.ik(p).tolist())
        self._dq: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
        self._ddq: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
        self._fd_dt = -1.0
        self._fd_alpha = 0.0
        self._tau = self.arm.gravity_torque(np.array(self._q))
        u = self._solve(self._q, self._tau)
        self._act.reset(u)
        self._muscle_a = self._act.a.copy()
        ch = self._mix @ self._muscle_a
        self._ch_prev = ch.copy()
        self._ch_cur = ch.copy()
        self._t_ms_prev = -self._ms_period
        self._t_ms = 0.0
        self._emg_t = 0.0
        self._emg.reset(self._seed)
        self._freq_scale = self._channel_freq_scale()
        # EMG chunks (see emg()): off when mains hum or motion artefacts are simulated, since
        # those depend on each call's inputs.
        self._ck: np.ndarray | None = None
        self._ck_n = 0
        self._ck_m = 0
        self._ck_i = 0
        self._ck_t0: list[float] = []
        self._ck_calls = 1
        self._ck_dt = -1.0
        self._ck_allowed = self._emg.chunkable
        self._ramp_update()
        self._hand_prev_v = (0.0, 0.0, 0.0)
        self._hand_acc = 0.0
        if not hasattr(self, "_ad_b"):
            # Force-field adaptation: what was learned persists across trials (after-effects)
            # and is lost only with a new subject; the regression's sums likewise.
            self._ad_b = 0.0  # B_ff (N·s/m)
            # EMA of the regressors' products (v, a) and of the residual with each, started at
            # a prior of "no field" (typical tracking speed 0.2 m/s, acceleration 1 m/s², no
            # residual) so that the first seconds of data do
            # not make the estimate swing.
            self._ad_s = [0.04, 0.0, 1.0, 0.0, 0.0]
        self._ad_prev: tuple[float, float] | None = None  # the hand's velocity last period (u, v)
        # Effort override (set_effort_override): _effort_on selects the holding force law in
        # step() (during the effort and the release blend), _effort_drive is the excitation floor
        # (17,) the muscle update applies (None: none).
        self._effort_on = False
        self._effort_drive: np.ndarray | None = None
        self._effort: tuple[str, float] | None = None
        self._hold_uv: tuple[float, float] | None = None
        self._release_t: float | None = None

    def see(self, t_s: float, p_des_uv: np.ndarray, theta_rad: float) -> None:
        """What the display shows at ``t_s``: the target (u, v) in metres. ``theta_rad`` is
        accepted for the protocol and not used (the subject tracks the dot, see module doc)."""
        if self._pv is not None:
            self._flush_view()
        self._store_view(float(t_s), float(p_des_uv[0]), float(p_des_uv[1]))

    def _flush_view(self) -> None:
        """Store the view :class:`~hardware.sim.rig.SimDisplay` deferred (``_pv``), as
        :meth:`see` would have when it was shown."""
        pv = self._pv
        assert pv is not None
        self._pv = None
        self._store_view(*pv)

    def _view_slot(self, t: float) -> int:
        """The view ring's bookkeeping for a view at ``t``: the slot a later view goes into (the
        count or start advanced, ``_h_t_last`` set; time going backwards starts a new stream
        first), or -1 for the same instant again (nothing changed: the newest view is replaced,
        :meth:`_store_view`). ``SimRobot._fused_period`` uses it for the view SimDisplay
        deferred and leaves the slot's stores to its kernel."""
        n = self._h_n
        if n and t <= self._h_t_last:
            # (the newest view's time kept as a float: comparing with the ring's numpy scalar
            # costs more than the rest of the call)
            if t < self._h_t_last - 1e-9:
                # Time went backwards: a new stream.
                self._h_start = 0
                n = self._h_n = 0
            else:
                return -1
        cap = _HISTORY_CAP
        start = self._h_start
        j = start + n
        if j >= cap:
            j -= cap
        self._h_t_last = t
        if n < cap:
            self._h_n = n + 1
        else:
            self._h_start = start + 1 if start + 1 < cap else 0
        return j

    def _store_view(self, t: float, u: float, v: float) -> None:
        """:meth:`see`'s view (floats) into the ring."""
        cap = _HISTORY_CAP
        ht, hu, hv = self._h_put
        j = self._view_slot(t)
        if j < 0:
            # The same instant again: the newest view replaces it.
            last = self._h_start + self._h_n - 1
            j = last if last < cap else last - cap
        else:
            ht[j] = ht[j + cap] = t
        hu[j] = hu[j + cap] = u
        hv[j] = hv[j + cap] = v

    def step(
        self, t_s: float, dt_s: float, hand_w: np.ndarray, hand_vel_w: np.ndarray
    ) -> np.ndarray:
        """Advance to ``t_s`` (one robot period ``dt_s``) with the hand at ``hand_w``, moving at
        ``hand_vel_w`` (world, m and m/s); returns the force (3,) N the hand applies to the robot,
        world frame."""
        t = float(t_s)
        dt = float(dt_s)
        hx, hy, hz = float(hand_w[0]), float(hand_w[1]), float(hand_w[2])
        vx, vy, vz = float(hand_vel_w[0]), float(hand_vel_w[1]), float(hand_vel_w[2])
        if self._trk_on and jit.ENABLED and not self._effort_on:
            f = self._track_compiled(t, dt, hx, hy, hz, vx, vy, vz)
        else:
            f = self._track(t, dt, hx, hy, hz, vx, vy, vz)
        self._force_w = f
        if self._stepped and dt > 0.0:
            pvx, pvy, pvz = self._hand_prev_v
            ax, ay, az = (vx - pvx) / dt, (vy - pvy) / dt, (vz - pvz) / dt
            self._hand_acc = math.sqrt(ax * ax + ay * ay + az * az)
        self._hand_prev_v = (vx, vy, vz)
        if dt != self._ck_dt:
            # EMG calls per muscle update (one per robot period), for the EMG chunks.
            self._ck_dt = dt
            self._ck_calls = int(self._ms_period / dt + 1e-6) if dt > 0.0 else 1
        if not self._stepped:
            self._stepped = True
            self._t_ms = t
            self._t_ms_prev = t - self._ms_period
            self._emg_t = t - dt
            self._ramp_update()
        elif t - self._t_ms >= self._ms_period - 1e-9:
            self._muscle_update(t, (hx, hy, hz), f)
        self._t = t
        return f

    def _track(
        self, t: float, dt: float, hx: float, hy: float, hz: float, vx: float, vy: float, vz: float
    ) -> np.ndarray:
        """The hand force (3,) N, world, of one period (:meth:`step`'s force law, module doc) for
        the hand at ``(hx, hy, hz)`` moving at ``(vx, vy, vz)`` (world, m and m/s)."""
        if self._trk_live:
            self._track_unpack()
        c = self._c
        eu, ev = self._cu, self._cv
        px, py, pz = hx - c[0], hy - c[1], hz - c[2]
        pu = px * eu[0] + py * eu[1] + pz * eu[2]
        pv = px * ev[0] + py * ev[1] + pz * ev[2]
        vu = vx * eu[0] + vy * eu[1] + vz * eu[2]
        vv = vx * ev[0] + vy * ev[1] + vz * ev[2]
        if self._effort_on:
            fu, fv = self._effort_force(t, pu, pv, vu, vv)
        else:
            xu, xv, su, sv, au, av = self._intended(t)
            fu = self._m_int * au + self._k * (xu - pu) + self._b * (su - vu)
            fv = self._m_int * av + self._k * (xv - pv) + self._b * (sv - vv)
            if dt > 0.0:
                self._adapt(dt, vu, vv)
            if self._ad_b > 0.0:
                fu += self._ad_b * su
                fv += self._ad_b * sv
        nu, nv = self._motor_noise(dt)
        fu += (self._noise_floor + self._noise_frac * abs(fu)) * nu
        fv += (self._noise_floor + self._noise_frac * abs(fv)) * nv
        self._fu, self._fv = fu, fv
        f = np.array([fu * eu[0] + fv * ev[0], fu * eu[1] + fv * ev[1], fu * eu[2] + fv * ev[2]])
        en = self._cn
        pn = px * en[0] + py * en[1] + pz * en[2]
        if pn > DEPTH_COMFORT_M or pn < -DEPTH_COMFORT_M:
            # The handle drifted off the plane (the robot is limp): bring it back (module doc).
            vn = vx * en[0] + vy * en[1] + vz * en[2]
            excess = pn - math.copysign(DEPTH_COMFORT_M, pn)
            v_ret = -excess / _DEPTH_RETURN_TAU_S
            if v_ret > _DEPTH_RETURN_SPEED_M_S or v_ret < -_DEPTH_RETURN_SPEED_M_S:
                v_ret = math.copysign(_DEPTH_RETURN_SPEED_M_S, v_ret)
            f += (_DEPTH_RETURN_GAIN_NS_M * (v_ret - vn)) * np.array(en)
        return f

    def _track_compiled(
        self, t: float, dt: float, hx: float, hy: float, hz: float, vx: float, vy: float, vz: float
    ) -> np.ndarray:
        """:meth:`_track` outside an effort override through
        ``hardware.sim._subject_kernels.track_force`` (equal to rounding)."""
        if not self._trk_live:
            self._track_pack()
        if self._pv is not None:
            self._flush_view()
        i = self._noise_i
        buf = self._noise_buf
        if i + 2 > len(buf):
            buf = self._noise_buf = self._rng.standard_normal(4096)
            i = 0
        self._noise_i = i + 2
        f = np.empty(3)
        global _track_force
        if _track_force is None:
            from hardware.sim._subject_kernels import track_force

            _track_force = track_force
        _track_force(self._trk, self._hist, buf, i, self._h_start, self._h_n, t, dt,
                     hx, hy, hz, vx, vy, vz, f)
        return f

    def _track_pack(self) -> None:
        """Hand the per-period state to the compiled force: one array, layout in
        ``hardware.sim._subject_kernels``; the attributes are stale until :meth:`_track_unpack`."""
        from hardware.sim import _subject_kernels as sk

        st = np.zeros(sk.SIZE)
        st[sk.C : sk.C + 3] = self._c
        st[sk.EU : sk.EU + 3] = self._cu
        st[sk.EV : sk.EV + 3] = self._cv
        st[sk.EN : sk.EN + 3] = self._cn
        st[sk.DELAY] = self._delay
        st[sk.FIT : sk.FIT + 15] = [x for row in self._fit for x in row]
        st[sk.FIT_C : sk.FIT_C + 10] = [x for row in self._fit_c for x in row]
        st[sk.K], st[sk.B], st[sk.M_INT] = self._k, self._b, self._m_int
        st[sk.NOISE_FLOOR], st[sk.NOISE_FRAC] = self._noise_floor, self._noise_frac
        st[sk.NOISE_BW] = self._noise_bw
        st[sk.HOLD_U], st[sk.HOLD_V] = self._hold_u, self._hold_v
        st[sk.SEEN_V], st[sk.SEEN_A], st[sk.SEEN_T] = self._seen_v, self._seen_a, self._seen_t
        st[sk.AD_B] = self._ad_b
        st[sk.AD_S : sk.AD_S + 5] = self._ad_s
        if self._ad_prev is not None:
            st[sk.AD_PREV_U], st[sk.AD_PREV_V] = self._ad_prev
            st[sk.AD_PREV_SET] = 1.0
        st[sk.FU], st[sk.FV], st[sk.NU], st[sk.NV] = self._fu, self._fv, self._nu, self._nv
        st[sk.NOISE_DT], st[sk.NOISE_RHO] = self._noise_dt, self._noise_rho
        st[sk.NOISE_IN] = self._noise_in
        st[sk.INTENT_CAPPED] = self._intent_capped
        if not isinstance(self._noise_buf, np.ndarray):
            self._noise_buf = np.array(self._noise_buf, dtype=float)
        self._trk = st
        self._trk_live = True

    def _track_unpack(self) -> None:
        """Take the per-period state back from the compiled force's array (the reference path,
        the effort override and the read-outs use the attributes)."""
        from hardware.sim import _subject_kernels as sk

        st = self._trk.tolist()
        self._trk_live = False
        self._seen_v, self._seen_a, self._seen_t = st[sk.SEEN_V], st[sk.SEEN_A], st[sk.SEEN_T]
        self._ad_b = st[sk.AD_B]
        self._ad_s = st[sk.AD_S : sk.AD_S + 5]
        self._ad_prev = (st[sk.AD_PREV_U], st[sk.AD_PREV_V]) if st[sk.AD_PREV_SET] else None
        self._fu, self._fv, self._nu, self._nv = st[sk.FU], st[sk.FV], st[sk.NU], st[sk.NV]
        self._noise_dt, self._noise_rho = st[sk.NOISE_DT], st[sk.NOISE_RHO]
        self._noise_in = st[sk.NOISE_IN]
        self._intent_capped = int(st[sk.INTENT_CAPPED])

    @property
    def intent_capped(self) -> int:
        """How many times since the reset an intended speed or acceleration was capped."""
        if self._trk_live:
            self._track_unpack()
        return self._intent_capped

    @intent_capped.setter
    def intent_capped(self, n: int) -> None:
        self._intent_capped = int(n)

    def emg(self, n_samples: int) -> np.ndarray:
        """EMG (n, 4) volts of the measured muscles for the ``n_samples`` EMG samples that follow
        the previous call (the interval just stepped)."""
        n = int(n_samples)
        if n <= 0:
            return np.zeros((0, 4))
        ck = self._ck
        if ck is not None and n == self._ck_n and self._emg_t == self._ck_t0[self._ck_i]:
            # The call pattern foreseen at the last muscle update: serve from the chunk.
            i = self._ck_i
            self._ck_i = i + 1
            self._emg_t = self._ck_t0[i + 1]
            if i + 1 >= self._ck_m:
                self._ck = None
            self._emg.consume(n)
            return ck[i * n : (i + 1) * n]
        self._ck = None
        dt = self._emg_dt
        t0 = self._emg_t
        if self._ck_allowed and self._ck_calls > 1 and jit.ENABLED:
            out = self._emg_chunk_compiled(t0, n)
            if out is not None:
                return out
        frac = self._ramp_fractions(t0, n)
        if self._ck_allowed and self._ck_calls > 1:
            # Compute the EMG of this and the next calls at once (same numbers, sample by sample,
            # as one call each): the ramp only changes at the next muscle update, which ends it.
            m = self._ck_calls
            t0s = [t0]
            for _ in range(m):
                t0s.append(t0s[-1] + dt * n)
            for i in range(1, m):
                frac.extend(self._ramp_fractions(t0s[i], n))
            m = self._emg.samples_in_block(len(frac)) // n
            if m > 1:
                chunk = self._emg.peek_ramp(frac[: m * n], self._ramp_a0, self._ramp_da)
                self._ck = chunk
                self._ck_n = n
                self._ck_m = m
                self._ck_i = 1
                self._ck_t0 = t0s
                self._emg_t = t0s[1]
                self._emg.consume(n)
                return chunk[:n]
            frac = frac[:n]
        self._emg_t = t0 + dt * n
        return self._emg._generate_ramp(
            frac, self._ramp_a0, self._ramp_da, self._freq_scale, self._hand_acc
        )

    def _emg_chunk_compiled(self, t0: float, n: int) -> np.ndarray | None:
        """:meth:`emg`'s chunk through ``hardware.sim._subject_kernels.ramp_chunk``
        (bit-identical); None where the chunk would not span two calls or the amplitude exponent
        is not 1 (the reference decides)."""
        syn = self._emg
        if syn.amplitude_exponent != 1.0:
            return None
        m_calls = self._ck_calls
        m = syn.samples_in_block(m_calls * n) // n
        if m <= 1:
            return None
        global _ramp_chunk
        if _ramp_chunk is None:
            from hardware.sim._subject_kernels import ramp_chunk

            _ramp_chunk = ramp_chunk
        noise, floor = syn.peek_blocks(m * n)
        chunk = np.empty((m * n, noise.shape[1]))
        t0s = np.empty(m_calls + 1)
        _ramp_chunk(t0, self._emg_dt, n, m_calls, self._ms_period, self._t_ms_prev,
                    self._ramp_inv_s, self._ramp_a0, self._ramp_da, noise, floor, chunk, t0s)
        self._keep_chunk(chunk, n, m, t0s)
        return chunk[:n]

    def _keep_chunk(self, chunk: np.ndarray, n: int, m: int, t0s: np.ndarray) -> None:
        """A new chunk of ``m`` calls of ``n`` samples (``t0s`` the calls' start times), its first
        call served now: the next ``emg(n)`` serves the second from it."""
        t0l = t0s.tolist()
        self._ck = chunk
        self._ck_n = n
        self._ck_m = m
        self._ck_i = 1
        self._ck_t0 = t0l
        self._emg_t = t0l[1]
        self._emg.consume(n)

    def _ramp_fractions(self, t0: float, n: int) -> list[float]:
        """Ramp fractions of the ``n`` samples after ``t0``: channel activations are interpolated
        linearly between the last two muscle updates, one update period behind, i.e. the fraction
        (t_k − period − t_prev)/(t_cur − t_prev) of the way from the previous to the current
        update's value, clipped to [0, 1]."""
        dt = self._emg_dt
        period = self._ms_period
        t_prev = self._t_ms_prev
        inv = self._ramp_inv_s
        frac = []
        for k in range(1, n + 1):
            x = (t0 + dt * k - period - t_prev) * inv
            frac.append(0.0 if x < 0.0 else (1.0 if x > 1.0 else x))
        return frac

    @property
    def activations(self) -> np.ndarray:
        """Activations (4,) of the measured muscles, 0..1: the fraction of each muscle's current
        capacity in use (the EMG amplitude follows it)."""
        return self._ch_cur.copy()

    @property
    def muscle_activations(self) -> np.ndarray:
        """Activations (17,) of every modelled muscle, in :attr:`muscle_names` order."""
        return self._muscle_a.copy()

    @property
    def force_w(self) -> np.ndarray:
        """The last hand force on the robot (3,), N, world."""
        return self._force_w.copy()

    @property
    def joint_torques_nm(self) -> np.ndarray:
        """The last arm joint torques (4,) N·m the muscles produced."""
        return self._tau.copy()

    @property
    def joint_angles_rad(self) -> np.ndarray:
        """The last arm posture (4,) rad (flexion, abduction, internal rotation, elbow)."""
        return np.array(self._q)

    def fatigue_state(self) -> dict[str, Any]:
        """Fatigue compartments per modelled muscle, the residual capacity of the four measured
        channels, and whether fatigue evolves."""
        st: dict[str, Any] = {"enabled": self._fatigue.enabled, "muscles": list(self.muscle_names)}
        st.update(self._fatigue.state())
        st["channel_residual_capacity"] = (self._mix @ self._fatigue.residual_capacity).tolist()
        st["channels"] = list(MUSCLES)
        return st

    def set_fatigue_enabled(self, enabled: bool) -> None:
        """Freeze (False) or run (True) the fatigue state."""
        self._fatigue.enabled = bool(enabled)

    def rest(self, duration_s: float) -> None:
        """Rest between trials or sets: recovery with no load for ``duration_s``."""
        self._fatigue.rest(duration_s)
        self._freq_scale = self._channel_freq_scale()

    def clear_fatigue(self) -> None:
        """Fully rested muscles (a new day)."""
        self._fatigue.reset()
        self._freq_scale = self._channel_freq_scale()

    def set_effort_override(self, muscle: str | None, level: float = 1.0) -> None:
        """Ask for an isometric voluntary contraction of ``muscle`` (one of
        :data:`~core.constants.MUSCLES`) at ``level`` (0..1, fraction of maximal
        effort; 1 = MVC), against an external restraint; ``None`` releases it (``level`` is then
        ignored, but must still be in [0, 1]).

        From the next muscle update on, the excitation of the muscle (both compartments of the
        biceps and the pectoralis) is ``level``, its synergists' ``0.15·level`` (never less than
        what holding the arm needs); activations follow with the normal 12/45 ms dynamics, the
        EMG with the normal synthesis (electrode gain, fatigue-shifted spectrum) and fatigue with
        the normal three-compartment update (target load = activation × residual capacity, which
        at ``level`` 1 recruits every resting unit, as Xia & Frey-Law's TL = 1). The hand holds
        the robot where it is when the effort begins (impedance about that point, no tracking).
        After release the subject tracks again, the hand force blending back over 0.15 s.
        Raises :class:`SubjectError` (a ValueError) for an unknown muscle or a level outside
        [0, 1]."""
        if isinstance(level, bool) or not isinstance(level, int | float | np.integer | np.floating):
            raise SubjectError(f"level must be a number in [0, 1], got {level!r}")
        lv = float(level)
        if not 0.0 <= lv <= 1.0:
            raise SubjectError(f"level must be in [0, 1] (fraction of maximal effort), got {level!r}")
        if muscle is None:
            if self._effort is not None:
                self._effort = None
                self._effort_drive = None
                if self._hold_uv is None:
                    self._effort_on = False  # not stepped since the effort began: nothing to blend
                else:
                    self._release_t = self._t
            return
        if not isinstance(muscle, str) or muscle not in self._effort_profiles:
            raise SubjectError(
                f"muscle must be one of {', '.join(MUSCLES)} (or None to release), got {muscle!r}"
            )
        if self._release_t is not None:
            self._hold_uv = None  # a new effort during a release blend: hold where the hand is now
        self._release_t = None
        self._effort = (muscle, lv)
        self._effort_drive = self._effort_profiles[muscle] * lv
        self._effort_on = True

    @property
    def effort_override(self) -> tuple[str, float] | None:
        """The active effort override ``(muscle, level)``, or None."""
        return self._effort

    # --- internals ---------------------------------------------------------------------------
    def _to_uv(self, p_w: np.ndarray) -> tuple[float, float]:
        d = np.asarray(p_w, dtype=float) - self.center_w
        return float(d @ self.u_w), float(d @ self.v_w)

    def _intended(self, t: float) -> tuple[float, float, float, float, float, float]:
        """Intended position, velocity and acceleration (display plane) at ``t``: the cubic fit
        of the delayed target, linearly interpolated between views, extrapolated and guarded."""
        if self._trk_live:
            self._track_unpack()
        if self._pv is not None:
            self._flush_view()
        n = self._h_n
        if not n:
            return self._hold_u, self._hold_v, 0.0, 0.0, 0.0, 0.0
        ht, hu, hv = self._ht, self._hu, self._hv
        lo = self._h_start
        hi = lo + n
        td = t - self._delay
        if td < ht[lo]:
            # Nothing seen yet that far back: keep holding the start position.
            return self._hold_u, self._hold_v, 0.0, 0.0, 0.0, 0.0
        us = []
        vs = []
        bis = bisect.bisect_right
        for off in _FIT_OFFSETS_S:
            x = td - off
            i = bis(ht, x, lo, hi)
            if i <= lo:
                us.append(hu[lo])
                vs.append(hv[lo])
            elif i >= hi:
                us.append(hu[hi - 1])
                vs.append(hv[hi - 1])
            else:
                t0, t1 = ht[i - 1], ht[i]
                w = (x - t0) / (t1 - t0) if t1 > t0 else 1.0
                u0, v0 = hu[i - 1], hv[i - 1]
                us.append(u0 + w * (hu[i] - u0))
                vs.append(v0 + w * (hv[i] - v0))
        u0, u1, u2, u3, u4 = us
        v0, v1, v2, v3, v4 = vs
        f0, f1, f2 = self._fit
        xu = f0[0] * u0 + f0[1] * u1 + f0[2] * u2 + f0[3] * u3 + f0[4] * u4
        xv = f0[0] * v0 + f0[1] * v1 + f0[2] * v2 + f0[3] * v3 + f0[4] * v4
        su = f1[0] * u0 + f1[1] * u1 + f1[2] * u2 + f1[3] * u3 + f1[4] * u4
        sv = f1[0] * v0 + f1[1] * v1 + f1[2] * v2 + f1[3] * v3 + f1[4] * v4
        au = f2[0] * u0 + f2[1] * u1 + f2[2] * u2 + f2[3] * u3 + f2[4] * u4
        av = f2[0] * v0 + f2[1] * v1 + f2[2] * v2 + f2[3] * v3 + f2[4] * v4
        # What the target has been doing (centre of the window, interpolated): held peaks.
        (g0, g1, g2, g3, g4), (k0, k1, k2, k3, k4) = self._fit_c
        cu = g0 * u0 + g1 * u1 + g2 * u2 + g3 * u3 + g4 * u4
        cv = g0 * v0 + g1 * v1 + g2 * v2 + g3 * v3 + g4 * v4
        du = k0 * u0 + k1 * u1 + k2 * u2 + k3 * u3 + k4 * u4
        dv = k0 * v0 + k1 * v1 + k2 * v2 + k3 * v3 + k4 * v4
        el = t - self._seen_t
        if el > 0.0:
            decay = math.exp(-el / _SEEN_HOLD_S)
            self._seen_v *= decay
            self._seen_a *= decay
            self._seen_t = t
        c_speed = math.hypot(cu, cv)
        if c_speed > self._seen_v:
            self._seen_v = c_speed
        c_acc = math.hypot(du, dv)
        if c_acc > self._seen_a:
            self._seen_a = c_acc
        v_max = _SEEN_VEL_GAIN * self._seen_v + _SEEN_VEL_MARGIN_M_S
        if v_max > _MAX_TARGET_VEL_M_S:
            v_max = _MAX_TARGET_VEL_M_S
        a_max = _SEEN_ACC_GAIN * self._seen_a + _SEEN_ACC_MARGIN_M_S2
        if a_max > _MAX_TARGET_ACC_M_S2:
            a_max = _MAX_TARGET_ACC_M_S2
        r = math.hypot(xu, xv)
        if r > _MAX_TARGET_OFFSET_M:
            xu, xv = xu * _MAX_TARGET_OFFSET_M / r, xv * _MAX_TARGET_OFFSET_M / r
        s = math.hypot(su, sv)
        if s > v_max:
            self.intent_capped += 1
            su, sv = su * v_max / s, sv * v_max / s
        a = math.hypot(au, av)
        if a > a_max:
            self.intent_capped += 1
            au, av = au * a_max / a, av * a_max / a
        return xu, xv, su, sv, au, av

    def _effort_force(
        self, t: float, pu: float, pv: float, vu: float, vv: float
    ) -> tuple[float, float]:
        """Hand force (display plane, N, before motor noise) during an effort override or its
        release: the impedance about the point where the hand was when the effort began (hold,
        no push), then, after release, a linear blend into the tracking law."""
        hold = self._hold_uv
        if hold is None:
            hold = self._hold_uv = (pu, pv)
        fu = self._k * (hold[0] - pu) - self._b * vu
        fv = self._k * (hold[1] - pv) - self._b * vv
        t_rel = self._release_t
        if t_rel is None:
            return fu, fv
        w = (t - t_rel) / _RELEASE_BLEND_S
        if w >= 1.0:
            self._effort_on = False
            self._release_t = None
            self._hold_uv = None
            w = 1.0
        if w <= 0.0:
            return fu, fv
        xu, xv, su, sv, au, av = self._intended(t)
        tu = self._m_int * au + self._k * (xu - pu) + self._b * (su - vu)
        tv = self._m_int * av + self._k * (xv - pv) + self._b * (sv - vv)
        return fu + w * (tu - fu), fv + w * (tv - fv)

    def _adapt(self, dt: float, vu: float, vv: float) -> None:
        """One period of force-field learning (module doc): regress the felt residual on the
        hand's velocity and acceleration (whose coefficient absorbs any mismatch between the
        mass the subject expects and the robot's); move the feedforward damping toward the
        velocity coefficient found."""
        prev = self._ad_prev
        self._ad_prev = (vu, vv)
        if prev is None:
            return
        x1u, x1v = prev
        x2u = (vu - x1u) / dt
        x2v = (vv - x1v) / dt
        m = self._m_int
        ru = m * x2u - self._fu
        rv = m * x2v - self._fv
        a = dt / _ADAPT_TAU_S
        st = self._ad_s
        st[0] += a * (x1u * x1u + x1v * x1v - st[0])  # v·v
        st[1] += a * (x1u * x2u + x1v * x2v - st[1])  # v·a
        st[2] += a * (x2u * x2u + x2v * x2v - st[2])  # a·a
        st[3] += a * (ru * x1u + rv * x1v - st[3])  # r·v
        st[4] += a * (ru * x2u + rv * x2v - st[4])  # r·a
        det = st[0] * st[2] - st[1] * st[1]
        if not det > 1e-30:
            return
        b_hat = -(st[3] * st[2] - st[4] * st[1]) / det - _ADAPT_B_DEAD_NS_M
        b_hat = 0.0 if b_hat < 0.0 else (_ADAPT_B_MAX_NS_M if b_hat > _ADAPT_B_MAX_NS_M else b_hat)
        b = self._ad_b + a * (b_hat - self._ad_b)
        self._ad_b = 0.0 if b < 1e-9 else b

    @property
    def adaptation(self) -> dict[str, float]:
        """What the subject has learned of the robot: the feedforward damping B_ff (N·s/m), the
        estimated damping B̂ (N·s/m) and mass mismatch μ (kg)."""
        if self._trk_live:
            self._track_unpack()
        st = self._ad_s
        det = st[0] * st[2] - st[1] * st[1]
        bv = (st[3] * st[2] - st[4] * st[1]) / det if det > 0 else 0.0
        ba = (st[0] * st[4] - st[1] * st[3]) / det if det > 0 else 0.0
        return {"b_ff_n_s_m": self._ad_b, "b_est_n_s_m": -bv, "mass_mismatch_kg": ba}

    def _motor_noise(self, dt: float) -> tuple[float, float]:
        """Two independent unit-variance low-pass noise samples (first order, noise_bandwidth_hz)."""
        if dt != self._noise_dt:
            self._noise_dt = dt
            rho = math.exp(-2.0 * math.pi * self._noise_bw * max(dt, 1e-6))
            self._noise_rho = rho
            self._noise_in = math.sqrt(max(1.0 - rho * rho, 0.0))
        if self._noise_i + 2 > len(self._noise_buf):
            self._noise_buf = self._rng.standard_normal(4096).tolist()
            self._noise_i = 0
        i = self._noise_i
        self._noise_i = i + 2
        rho, g = self._noise_rho, self._noise_in
        self._nu = rho * self._nu + g * self._noise_buf[i]
        self._nv = rho * self._nv + g * self._noise_buf[i + 1]
        return self._nu, self._nv

    def _solve(
        self,
        q: Sequence[float],
        tau: np.ndarray,
        dq: Sequence[float] | None = None,
        residual_capacity: np.ndarray | None = None,
    ) -> np.ndarray:
        rot, axes = Arm.shoulder_frames(q[0], q[1], q[2])
        r = self.muscle_geometry.moment_arms_flat(rot, axes, math.cos(q[3]), math.sin(q[3]))
        rc = self._fatigue.residual_capacity if residual_capacity is None else residual_capacity
        cap = self._fmax * rc
        if dq is not None and self._use_fv:
            # Fibre velocity ≈ musculotendon velocity (stiff tendon): l̇ = −Rᵀ·dq.
            v_norm = np.array(dq).dot(r) * self._neg_inv_vmax
            cap = cap * force_velocity(v_norm)
        res = self._opt.solve(r * cap, tau)
        if not res.feasible:
            self.infeasible_count += 1
        return res.activations

    def _channel_freq_scale(self) -> np.ndarray:
        drop = self.profile.emg.fatigue_mdf_drop
        return np.minimum(np.maximum(1.0 - drop * self._mix.dot(self._fatigue.m_f), 0.3), 1.0)

    def _ramp_update(self) -> None:
        """Per-channel start ``a0`` and change ``da`` of the EMG activation ramp between the last
        two muscle updates (as EmgSynth amplitudes), and the ramp's inverse duration (1/s)."""
        self._ramp_a0, self._ramp_da = self._emg.ramp_amplitudes(self._ch_prev, self._ch_cur)
        span = self._t_ms - self._t_ms_prev
        self._ramp_inv_s = 1.0 / span
        self._ck = None  # a new ramp: the precomputed chunk is void

    def _muscle_update(self, t: float, hand_w: Sequence[float], force_w: np.ndarray) -> None:
        """One update of the musculoskeletal side at ``t`` for the hand at ``hand_w`` (world, m)
        pushing the robot with ``force_w`` (N, world); see the module docstring."""
        hx, hy, hz = float(hand_w[0]), float(hand_w[1]), float(hand_w[2])
        dt = t - self._t_ms
        q: tuple[float, ...]
        if jit.ENABLED and self._fused_muscles and dt > 0.0:
            if self._effort_drive is None:
                if self._muscle_fused(t, dt, hx, hy, hz, force_w):
                    return
            else:
                self._arm_compiled(dt, hx, hy, hz, force_w)
            q, dq = self._q, self._dq
        else:
            try:
                q = self.arm.ik_xyz(hx, hy, hz)
            except ArmError:
                self.ik_failures += 1
                q = self._q
            # Filtered finite differences (first order, 10 Hz): the inertial torques are small and
            # slow next to gravity, so a few tens of ms of lag do not matter.
            if dt != self._fd_dt:
                self._fd_dt = dt
                self._fd_alpha = 1.0 - math.exp(-2.0 * math.pi * 10.0 * dt)
            al = self._fd_alpha
            q0, q1, q2, q3 = q
            p0, p1, p2, p3 = self._q
            d0, d1, d2, d3 = self._dq
            e0, e1, e2, e3 = self._ddq
            n0 = d0 + al * ((q0 - p0) / dt - d0)
            n1 = d1 + al * ((q1 - p1) / dt - d1)
            n2 = d2 + al * ((q2 - p2) / dt - d2)
            n3 = d3 + al * ((q3 - p3) / dt - d3)
            dq = (n0, n1, n2, n3)
            ddq = (
                e0 + al * ((n0 - d0) / dt - e0),
                e1 + al * ((n1 - d1) / dt - e1),
                e2 + al * ((n2 - d2) / dt - e2),
                e3 + al * ((n3 - d3) / dt - e3),
            )
            self._ddq = ddq
            self._dq = dq
            self._q = q
            self._tau = self.arm.joint_torques(np.array(q), np.array(dq), np.array(ddq), force_w)
        self._muscle_update_rest(t, dt)

    def _muscle_update_rest(self, t: float, dt: float) -> None:
        """:meth:`_muscle_update` after the inverse dynamics (``_q``, ``_dq``, ``_tau`` set): the
        static optimisation, activation and fatigue dynamics, the new EMG ramp."""
        q, dq = self._q, self._dq
        rc = self._fatigue.residual_capacity
        u = self._solve(q, self._tau, dq, rc)
        drive = self._effort_drive
        if drive is not None:
            # An isometric effort against an external restraint: its torque is not the arm's.
            u = np.maximum(u, drive)
        a = self._act.step(u, dt)
        self._fatigue.step(a * rc, dt)
        self._muscle_a = a
        self._ch_prev = self._ch_cur
        self._ch_cur = self._mix.dot(a)
        self._t_ms_prev = self._t_ms
        self._t_ms = t
        if self._fatigue.enabled:
            self._freq_scale = self._channel_freq_scale()
        self._ramp_update()


    def _arm_compiled(
        self, dt: float, hx: float, hy: float, hz: float, force_w: np.ndarray
    ) -> np.ndarray:
        """The start of :meth:`_muscle_update` (inverse kinematics, filtered differences, joint
        torques) through ``hardware.sim._muscle_kernels.arm_update`` (IK bit-identical, torques
        to rounding of ``Arm.joint_torques``); returns the rows ``q, dq, ddq, tau`` (4, 4)."""
        global _arm_update
        if _arm_update is None:
            from hardware.sim._muscle_kernels import arm_update

            _arm_update = arm_update
        par = self.__dict__.get("_arm_par")
        if par is None:
            from hardware.sim._muscle_kernels import arm_params

            par = self._arm_par = arm_params(self.arm)
        if dt != self._fd_dt:
            self._fd_dt = dt
            self._fd_alpha = 1.0 - math.exp(-2.0 * math.pi * 10.0 * dt)
        st = np.array((self._q, self._dq, self._ddq, self._q))
        if not _arm_update(par, hx, hy, hz, dt, self._fd_alpha, st, jit.kernel_array(force_w)):
            self.ik_failures += 1
        q, dq, ddq = st[:3].tolist()
        self._q = tuple(q)
        self._dq = tuple(dq)
        self._ddq = tuple(ddq)
        self._tau = st[3]
        return st

    def _muscle_fused(
        self, t: float, dt: float, hx: float, hy: float, hz: float, force_w: np.ndarray,
        ring: np.ndarray | None = None, tail: int = 0, base: float = 0.0,
        offsets: np.ndarray | None = None, n: int = 0,
    ) -> bool:
        """:meth:`_arm_compiled` then :meth:`_muscle_compiled` (no effort override) as one
        compiled call, ``hardware.sim._rig_kernels.muscle_period`` (the same two kernels, the
        constants in one array: bit-identical). The arm's state is updated either way; False
        where the muscle kernel hands the update back (the reference finishes it).

        With ``ring`` (``SimRobot._fused_period``: a ``SimEmg`` ring with room for ``n`` samples
        at ``tail`` without wrapping), the ``n`` EMG samples of the period that follows the
        update, :meth:`emg`'s call with its chunk (:meth:`_emg_chunk_compiled`), go into the ring
        in the same compiled call (``_rig_kernels.muscle_emg_period``), stamped
        ``base + offsets[r]``, when that chunk applies; :attr:`_emg_in_ring` says whether they
        did (the caller then does ``SimEmg.push_from``'s bookkeeping)."""
        global _muscle_period, _muscle_emg_period, _muscle_period_ep, _muscle_emg_period_ep
        if _muscle_period is None:
            from hardware.sim._rig_kernels import muscle_emg_period, muscle_period

            _muscle_period = muscle_period
            _muscle_emg_period = muscle_emg_period
        if _muscle_emg_period_ep is None:
            _muscle_period_ep, _muscle_emg_period_ep = _muscle_entries()
        self._emg_in_ring = False
        d = self.__dict__
        par = d.get("_arm_par")
        if par is None:
            from hardware.sim._muscle_kernels import arm_params

            par = self._arm_par = arm_params(self.arm)
        act, fat, opt = self._act, self._fatigue, self._opt
        # The constants' sources, by identity: one reassigned (a test speeding fatigue up, another
        # amplitude exponent) rebuilds them; edit them in place only before a reset.
        # (Tested one by one, in _muscle_consts_of's order, without building the tuple: this
        # runs every update and the chain of `is` costs about a third of the tuple and
        # any(map(is_not, ...)).)
        syn = self._emg
        mc = d.get("_muscle_consts")
        old = d.get("_muscle_consts_of")
        if (mc is None or old is None or old[0] is not self.muscle_geometry._map_t
                or old[1] is not self._neg_inv_vmax or old[2] is not self._fmax
                or old[3] is not self._use_fv or old[4] is not opt.eps_rel
                or old[5] is not opt.tol_nm or old[6] is not opt.max_iter
                or old[7] is not fat.fatigue_rate or old[8] is not fat.recovery_rate
                or old[9] is not fat.develop_gain or old[10] is not fat.relax_gain
                or old[11] is not self._mix or old[12] is not self.profile.emg.fatigue_mdf_drop
                or old[13] is not syn.gains_v or old[14] is not syn.amplitude_exponent):
            from hardware.sim._rig_kernels import muscle_constants

            key = (self.muscle_geometry._map_t, self._neg_inv_vmax, self._fmax, self._use_fv,
                   opt.eps_rel, opt.tol_nm, opt.max_iter, fat.fatigue_rate, fat.recovery_rate,
                   fat.develop_gain, fat.relax_gain, self._mix,
                   self.profile.emg.fatigue_mdf_drop, syn.gains_v, syn.amplitude_exponent)
            mc = self._muscle_consts = muscle_constants(*key[:-1], key[-1] == 1.0)
            self._muscle_consts_of = key
        # What depends on dt: the filtered differences' factor (as _muscle_update computes it),
        # the activation gains (act.gains) and the fatigue sub-steps. dt = t - t_ms takes a
        # handful of values a few ulps apart, in turn (half the updates change it), so they are
        # kept per dt while their other inputs are the same objects: the same numbers without
        # three exp() and a method call per update. (_fd_dt/_fd_alpha and act's own cache are
        # left to the reference paths, which refresh them when dt differs.)
        src = d.get("_dt_src")
        if (src is None or src[0] is not act or src[1] is not act.tau_act_s
                or src[2] is not act.tau_deact_s or src[3] is not fat._h_max):
            self._dt_src = (act, act.tau_act_s, act.tau_deact_s, fat._h_max)
            self._dt_factors = {}
        dtf = self._dt_factors
        got = dtf.get(dt)
        if got is None:
            if len(dtf) >= 64:
                dtf.clear()
            k_act, k_deact = act.gains(dt)
            got = dtf[dt] = (1.0 - math.exp(-2.0 * math.pi * 10.0 * dt), k_act, k_deact,
                             max(1, math.ceil(dt / fat._h_max)))
        alpha, k_act, k_deact, n_sub = got
        st = d.get("_st")
        st_of = d.get("_st_of")
        if (st is None or st_of is None or st_of[0] is not self._q or st_of[1] is not self._dq
                or st_of[2] is not self._ddq):
            # rows q, dq, ddq and (written by the kernel) tau; kept while the rows are the
            # attributes' values (the kernel wrote both), else built from them
            st = self._st = np.array((*self._q, *self._dq, *self._ddq, *self._q)).reshape(4, 4)
            self._st_flat = st.reshape(16)  # its rows read back as one list below
            self._st_tau = st[3]  # the torques' row: _tau (a view, rewritten with st)
        fatigue_on = fat.enabled
        # The kernel's results go into one of two buffers, in turn, whose views become the
        # state (activations, fatigue, channel activations, frequency scale, EMG ramp): the
        # buffer written now is never the one the state's current arrays are views of (their
        # previous values are still read as inputs and, the channel activations, kept as the
        # ramp's start); see _rig_kernels.muscle_period.
        mres = d.get("_mres")
        if mres is None or len(mres[0][0]) != 4 * len(act.a) + 16:
            mres = self._mres = (self._results_buffer(act.a.shape[0]),
                                 self._results_buffer(act.a.shape[0]))
            self._mres_i = 0
        j = self._mres_i
        self._mres_i = 1 - j
        res, views = mres[j]
        # The kernels' entry points (no typing of the 20 or 36 arguments) where every array's
        # type is certain: this method's own (par, mc, st, res, chunk, t0s), SimRobot's (the
        # force, a view of its period's float64 output: ring given; the ring and the stamp
        # offsets, which its own kernel's entry point takes), and, checked by identity, the
        # state's: each the view of the last call's results it became (_apply_muscle_step) or
        # an array checked before (_entry_arrays_ok), kept as _ep_ok; else the dispatcher.
        # (The scalars are unboxed as the entry point's types: float(), int(), truth.)
        lam, a_prev, m_r, m_a, m_f, ch_prev = opt._lam, act.a, fat.m_r, fat.m_a, fat.m_f, self._ch_cur
        buf, floor = syn._buf, syn._floor
        mp, mep = _muscle_period, _muscle_emg_period
        if ring is not None:
            pv = mres[1 - j][1]
            ok = d.get("_ep_ok", _NOT_CHECKED)
            if (a_prev is pv[0] or a_prev is ok[0]) and (ch_prev is pv[4] or ch_prev is ok[1]) \
                    and lam is ok[2] and buf is ok[3] and floor is ok[4] \
                    and (m_r is pv[1] or m_r is ok[5]) and (m_a is pv[2] or m_a is ok[6]) \
                    and (m_f is pv[3] or m_f is ok[7]):
                mp, mep = _muscle_period_ep, _muscle_emg_period_ep
            else:
                chk = (a_prev, ch_prev, lam, buf, floor, m_r, m_a, m_f)
                if _entry_arrays_ok(chk, (1, 1, 1, 2, 2, 1, 1, 1)):
                    self._ep_ok = chk
                    mp, mep = _muscle_period_ep, _muscle_emg_period_ep
                else:
                    self._ep_ok = _NOT_CHECKED
        m = 0
        if (ring is not None and n > 0 and self._ck_allowed and self._ck_calls > 1
                and syn.amplitude_exponent == 1.0):
            # emg(n) right after this update: its chunk (_emg_chunk_compiled) when it applies;
            # syn.samples_in_block(calls * n) // n
            left = syn.block - syn._pos
            need = self._ck_calls * n
            m = (need if need < left else left) // n
        if m > 1:
            calls = self._ck_calls
            chunk = np.empty((m * n, syn.n_channels))
            # the calls' start times: read into a list (_keep_chunk) before the next update
            t0s = d.get("_t0s_buf")
            if t0s is None or len(t0s) != calls + 1:
                t0s = self._t0s_buf = np.empty(calls + 1)
            t_prev = self._t_ms
            code = mep(
                par, mc, st, force_w if ring is not None else jit.kernel_array(force_w), lam,
                a_prev, m_r, m_a, m_f, ch_prev, hx, hy, hz, dt, alpha, k_act, k_deact, n_sub,
                fatigue_on, buf, floor, syn._pos,
                chunk, t0s, ring, offsets, self._emg_t, self._emg_dt, n, calls,
                self._ms_period, t_prev, t, tail, base, res)
        else:
            code = mp(
                par, mc, st, force_w if ring is not None else jit.kernel_array(force_w), lam,
                a_prev, m_r, m_a, m_f, ch_prev, hx, hy, hz, dt, alpha, k_act, k_deact, n_sub,
                fatigue_on, res)
        if not code & 1:  # _rig_kernels.MR_IK_OK
            self.ik_failures += 1
        v = self._st_flat.tolist()
        self._q = q = tuple(v[0:4])
        self._dq = dq = tuple(v[4:8])
        self._ddq = ddq = tuple(v[8:12])
        self._st_of = (q, dq, ddq)
        self._tau = self._st_tau
        if not code & 4:  # MR_RAN: the kernel handed the update back
            return False
        a, m_r, m_a, m_f, ch, fsc, r0, dr = views
        self._apply_muscle_step(t, bool(code & 2), a, fatigue_on, m_r, m_a, m_f, ch, fsc, r0, dr)
        if m > 1:
            # emg(n)'s chunk branch (_emg_chunk_compiled): the kernel built it
            self._keep_chunk(chunk, n, m, t0s)
            self._emg_in_ring = True
        else:
            self._ck = None
        return True

    @staticmethod
    def _results_buffer(n: int) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        """A results buffer of ``_rig_kernels.muscle_period`` for ``n`` muscles and its views
        (a, m_r, m_a, m_f, ch, fsc, r0, dr), made once."""
        res = np.zeros(4 * n + 16)
        views = (res[0:n], res[n:2 * n], res[2 * n:3 * n], res[3 * n:4 * n], res[4 * n:4 * n + 4],
                 res[4 * n + 4:4 * n + 8], res[4 * n + 8:4 * n + 12], res[4 * n + 12:4 * n + 16])
        return res, views

    def _muscle_compiled(
        self, t: float, q: Sequence[float] | np.ndarray, dq: Sequence[float] | np.ndarray,
        dt: float,
    ) -> bool:
        """The rest of :meth:`_muscle_update` after the inverse dynamics, without an effort
        override, through ``hardware.sim._muscle_kernels.muscle_step`` (equal to rounding);
        False, nothing changed, where the kernel hands the update back to the reference."""
        global _muscle_step
        muscle_step = _muscle_step
        if muscle_step is None:
            from hardware.sim._muscle_kernels import muscle_step

            _muscle_step = muscle_step
        act, fat, opt = self._act, self._fatigue, self._opt
        k_act, k_deact = act.gains(dt)
        fatigue_on = fat.enabled
        n_sub = max(1, math.ceil(dt / fat._h_max))
        qa = q if isinstance(q, np.ndarray) else np.array(q)
        dqa = dq if isinstance(dq, np.ndarray) else np.array(dq)
        it, feasible, a, m_r, m_a, m_f, ch, fsc, r0, dr = muscle_step(
            qa, dqa, jit.kernel_array(self._tau), self.muscle_geometry._map_t,
            self._neg_inv_vmax, self._fmax, self._use_fv, opt._lam, opt.eps_rel, opt.tol_nm,
            opt.max_iter, act.a, k_act, k_deact, fatigue_on, fat.m_r, fat.m_a, fat.m_f,
            fat.fatigue_rate, fat.recovery_rate, fat.develop_gain, fat.relax_gain, n_sub,
            dt / n_sub, self._mix, self.profile.emg.fatigue_mdf_drop, self._emg.gains_v,
            self._emg.amplitude_exponent == 1.0, self._ch_cur,
        )
        if it < 0:
            return False
        self._apply_muscle_step(t, feasible, a, fatigue_on, m_r, m_a, m_f, ch, fsc, r0, dr)
        self._ck = None
        return True

    def _apply_muscle_step(self, t: float, feasible: bool, a: np.ndarray, fatigue_on: bool,
                           m_r: np.ndarray, m_a: np.ndarray, m_f: np.ndarray, ch: np.ndarray,
                           fsc: np.ndarray, r0: np.ndarray, dr: np.ndarray) -> None:
        """Take a compiled muscle update's results (``muscle_step``'s outputs, also those of the
        fused ``muscle_period``/``muscle_emg_period``) into the subject's state at ``t``."""
        if not feasible:
            self.infeasible_count += 1
        self._act.a = a
        if fatigue_on:
            fat = self._fatigue
            fat.m_r, fat.m_a, fat.m_f = m_r, m_a, m_f
            self._freq_scale = fsc
        self._muscle_a = a
        self._ch_prev = self._ch_cur
        self._ch_cur = ch
        self._t_ms_prev = self._t_ms
        self._t_ms = t
        self._ramp_a0, self._ramp_da = r0, dr
        self._ramp_inv_s = 1.0 / (t - self._t_ms_prev)

# --- loading --------------------------------------------------------------------------------
def list_subjects() -> list[str]:
    """Names of the built-in subject profiles."""
    return list_profiles()


def load_subject(name_or_path: str | Path = "default", seed: int = 0, **kw: Any) -> SimSubject:
    """A :class:`SimSubject` from a built-in profile name or a YAML path; ``kw`` go to the
    constructor (``ellipse_center_w``, ``emg_fs_hz``, ``mains``, ``motion_artefacts`` ...).
    Raises :class:`~hardware.sim.profiles.ProfileError` (a ValueError) for an unknown name, listing
    the built-ins, or for a bad profile field."""
    prof = name_or_path if isinstance(name_or_path, SubjectProfile) else load_profile(name_or_path)
    if prof.model == "myoarm":
        from hardware.sim.myoarm import MyoArmSubject  # lazy: needs the myoarm extra

        return MyoArmSubject(prof, seed=seed, **kw)
    return SimSubject(prof, seed=seed, **kw)
