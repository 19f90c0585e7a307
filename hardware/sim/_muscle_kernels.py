"""Compiled muscle update of the simulated subject (numba, ``cache=True``), beside its reference
:meth:`hardware.sim.subject.SimSubject._muscle_update`.

- :func:`muscle_step`: everything of one muscle update after the arm's inverse dynamics, in one
  call: the moment arms (``Arm.shoulder_frames`` + ``MuscleGeometry.moment_arms_flat``), the
  force-velocity factor (``force_velocity``), the capacities, static optimisation (the kernel
  ``hardware.sim._static_opt.solve``), activation dynamics (``ActivationDynamics.step``), the
  three-compartment fatigue (the kernel ``hardware.sim._kernels.fatigue_step``), the channel mix,
  the channel frequency scale (``SimSubject._channel_freq_scale``) and the EMG ramp amplitudes
  (``EmgSynth.ramp_amplitudes``). The same formulas element by element; the reference's small
  matrix products (``dot``) are BLAS sums, here index-order sums, so results agree to rounding
  (tests/hardware/test_sim_kernels.py). Where the static-optimisation kernel hands a call back
  (a failed pivot) nothing is updated and the reference runs the update.

Import this module only when a kernel is about to run (it imports numba).
"""

from __future__ import annotations

import math

import numpy as np

from core.jit import guard_cache

# numba's cache checks this file only: drop it when a kernel compiled in here changes
guard_cache(__file__, "_kernels.py", "_static_opt.py")

from numba import njit  # noqa: E402

from hardware.sim._kernels import fatigue_step  # noqa: E402
from hardware.sim._static_opt import solve  # noqa: E402

_FV_K = 0.25
_FV_SLOPE = 2.0 * (1.0 + 1.0 / _FV_K) / 0.8


@njit(cache=True, nogil=True)
def moment_arms(q: np.ndarray, map_t: np.ndarray, r: np.ndarray) -> None:
    """``R(q)`` (4, n) into ``r``: ``Arm.shoulder_frames`` then ``MuscleGeometry.moment_arms_flat``
    with ``map_t`` its ``_map_t`` (6n, 12)."""
    n = r.shape[1]
    c1, s1 = math.cos(q[0]), math.sin(q[0])
    c2, s2 = math.cos(q[1]), math.sin(q[1])
    c3, s3 = math.cos(q[2]), math.sin(q[2])
    s1s2 = s1 * s2
    c1s2 = c1 * s2
    feat = np.empty(12)
    feat[0] = c1 * c3 + s1s2 * s3
    feat[1] = -s1 * c2
    feat[2] = c1 * s3 - s1s2 * c3
    feat[3] = s1 * c3 - c1s2 * s3
    feat[4] = c1 * c2
    feat[5] = s1 * s3 + c1s2 * c3
    feat[6] = -c2 * s3
    feat[7] = -s2
    feat[8] = c2 * c3
    feat[9] = math.cos(q[3])
    feat[10] = math.sin(q[3])
    feat[11] = 1.0
    axes = (0.0, 0.0, 1.0, -c1, -s1, 0.0, -s1 * c2, c1 * c2, -s2)
    out = np.empty(6 * n)
    for i in range(6 * n):
        v = 0.0
        for k in range(12):
            v += map_t[i, k] * feat[k]
        out[i] = v
    for i in range(n):
        inv_sh = out[4 * n + i] ** -0.5
        inv_el = out[5 * n + i] ** -0.5
        o0, o1, o2 = out[3 * i], out[3 * i + 1], out[3 * i + 2]
        for a in range(3):
            r[a, i] = (axes[3 * a] * o0 + axes[3 * a + 1] * o1 + axes[3 * a + 2] * o2) * inv_sh
        r[3, i] = out[3 * n + i] * inv_el


@njit(cache=True, nogil=True)
def muscle_step(q: np.ndarray, dq: np.ndarray, tau: np.ndarray, map_t: np.ndarray,
                neg_inv_vmax: np.ndarray, fmax: np.ndarray, use_fv: bool, lam: np.ndarray,
                eps_rel: float, tol_nm: float, max_iter: int, a_prev: np.ndarray,
                k_act: float, k_deact: float, fatigue_on: bool, m_r: np.ndarray,
                m_a: np.ndarray, m_f: np.ndarray, fatigue_rate: np.ndarray,
                recovery_rate: np.ndarray, ld: float, lr: float, n_sub: int, h: float,
                mix: np.ndarray, mdf_drop: float, gains: np.ndarray, linear_amp: bool,
                ch_prev: np.ndarray):
    """One muscle update after the inverse dynamics (module docstring). Returns ``(iterations,
    feasible, a, M_R, M_A, M_F, channels, freq_scale, ramp_a0, ramp_da)``; iterations < 0: the
    static optimisation handed the call back, nothing was updated. ``lam`` is updated in place;
    the fatigue arrays are new (the inputs when ``fatigue_on`` is False)."""
    m, n = 4, fmax.shape[0]
    r = np.empty((m, n))
    moment_arms(q, map_t, r)
    rc = np.empty(n)
    cap = np.empty(n)
    for i in range(n):
        rc[i] = 1.0 - m_f[i]
        cap[i] = fmax[i] * rc[i]
    if use_fv:
        for i in range(n):
            v = 0.0
            for k in range(m):
                v += dq[k] * r[k, i]
            v = v * neg_inv_vmax[i]
            if v < 0.0:
                v = max(v, -0.95)
                fv = (1.0 + v) / (1.0 - v / _FV_K)
            else:
                v = min(v, 2.0)
                fv = 1.8 - 0.8 * math.exp(-v * _FV_SLOPE)
            cap[i] = cap[i] * fv
    c = np.empty((m, n))
    for k in range(m):
        for i in range(n):
            c[k, i] = r[k, i] * cap[i]
    u = np.empty(n)
    residual = np.empty(m)
    it = solve(c, tau, lam, eps_rel, tol_nm, max_iter, u, residual)
    a = np.empty(n)
    ch = np.empty(4)
    fsc = np.empty(4)
    r0 = np.empty(4)
    dr = np.empty(4)
    if it < 0:
        return it, False, a, m_r, m_a, m_f, ch, fsc, r0, dr
    feasible = True
    for k in range(m):
        if not abs(residual[k]) <= tol_nm:
            feasible = False
    for i in range(n):
        d = u[i] - a_prev[i]
        a[i] = a_prev[i] + d * (k_act if d > 0.0 else k_deact)
    if fatigue_on:
        tl = np.empty(n)
        for i in range(n):
            tl[i] = a[i] * rc[i]
        m_r, m_a, m_f = fatigue_step(tl, m_r, m_a, m_f, fatigue_rate, recovery_rate, ld, lr,
                                     n_sub, h)
    for j in range(4):
        v = 0.0
        w = 0.0
        for i in range(n):
            v += mix[j, i] * a[i]
            w += mix[j, i] * m_f[i]
        ch[j] = v
        s = 1.0 - mdf_drop * w
        fsc[j] = min(max(s, 0.3), 1.0)
        lo = min(max(ch_prev[j], 0.0), 1.0)
        hi = min(max(v, 0.0), 1.0)
        if linear_amp:
            lo *= gains[j]
            hi *= gains[j]
        r0[j] = lo
        dr[j] = hi - lo
    return it, feasible, a, m_r, m_a, m_f, ch, fsc, r0, dr


def arm_params(arm: object) -> np.ndarray:
    """Flat parameters of a built-in :class:`hardware.sim.arm.Arm` for :func:`arm_update`:
    ``[mirror (3), shoulder (3, internal frame), l1, l2, cos φ, sin φ, gravity (3), grip point in
    the last joint's frame (3)]`` then per joint ``[R (9), p (3), axis (3), mass, com (3), inertia
    about the com (9)]`` (28) from its Pinocchio model (a serial chain of revolute joints)."""
    import pinocchio as pin  # noqa: F401  (the model's types)

    pm = arm.pin_model  # type: ignore[attr-defined]
    n = pm.njoints - 1
    if list(pm.parents)[1:] != list(range(n)) or n != 4:
        raise ValueError("arm_update needs the 4-joint serial arm")
    g = arm.geometry  # type: ignore[attr-defined]
    head = [*arm._mirror_l, *arm._shoulder_l, g.upper_arm_m, g.elbow_to_grip_m,  # type: ignore[attr-defined]
            arm._cos_sw, arm._sin_sw, *np.asarray(pm.gravity.linear).tolist(),  # type: ignore[attr-defined]
            *np.asarray(pm.frames[arm.grip_frame_id].placement.translation).tolist()]  # type: ignore[attr-defined]
    out = np.zeros(16 + 28 * n)
    out[:16] = head
    for i in range(1, n + 1):
        jm = pm.joints[i]
        jd = jm.createData()
        jm.calc(jd, np.zeros(1))
        sub = np.asarray(jd.S).ravel()
        if np.abs(sub[:3]).max() != 0.0 or abs(float(np.linalg.norm(sub[3:])) - 1.0) > 1e-12:
            raise ValueError(f"joint {i} is not revolute")
        pl, inert = pm.jointPlacements[i], pm.inertias[i]
        if float(pm.armature[i - 1]) != 0.0:
            raise ValueError("arm_update has no armature")
        b = 16 + 28 * (i - 1)
        out[b : b + 9] = np.asarray(pl.rotation).ravel()
        out[b + 9 : b + 12] = np.asarray(pl.translation)
        out[b + 12 : b + 15] = sub[3:]
        out[b + 15] = inert.mass
        out[b + 16 : b + 19] = np.asarray(inert.lever)
        out[b + 19 : b + 28] = np.asarray(inert.inertia).ravel()
    return out


@njit(cache=True, nogil=True)
def _ik(par: np.ndarray, x_m: float, y_m: float, z_m: float, q: np.ndarray) -> bool:
    """``Arm.ik_xyz`` into ``q``; False where it raises (out of reach, swivel undefined)."""
    dx = x_m * par[0] - par[3]
    dy = y_m * par[1] - par[4]
    dz = z_m - par[5]
    tx, ty, tz = -dx, dz, dy
    d = math.sqrt(tx * tx + ty * ty + tz * tz)
    l1, l2 = par[6], par[7]
    if d >= 0.995 * (l1 + l2) or d <= abs(l1 - l2) + 0.05 * l1:
        return False
    nx, ny, nz = tx / d, ty / d, tz / d
    cos_int = (l1 * l1 + l2 * l2 - d * d) / (2.0 * l1 * l2)
    q4 = math.pi - math.acos(max(-1.0, min(1.0, cos_int)))
    a = (l1 * l1 - l2 * l2 + d * d) / (2.0 * d)
    rho = math.sqrt(max(l1 * l1 - a * a, 0.0))
    gx, gy, gz = 0.0, -1.0, 0.0
    gn = gx * nx + gy * ny + gz * nz
    u1x, u1y, u1z = gx - gn * nx, gy - gn * ny, gz - gn * nz
    nu = math.sqrt(u1x * u1x + u1y * u1y + u1z * u1z)
    if nu < 1e-9:
        return False
    u1x, u1y, u1z = u1x / nu, u1y / nu, u1z / nu
    u2x = ny * u1z - nz * u1y
    u2y = nz * u1x - nx * u1z
    u2z = nx * u1y - ny * u1x
    if u2z < 0.0:
        u2x, u2y, u2z = -u2x, -u2y, -u2z
    c, s = par[8], par[9]
    ex = a * nx + rho * (c * u1x + s * u2x)
    ey = a * ny + rho * (c * u1y + s * u2y)
    ez = a * nz + rho * (c * u1z + s * u2z)
    sx, sy, sz = ex / l1, ey / l1, ez / l1
    q2 = math.asin(max(-1.0, min(1.0, sz)))
    q1 = math.atan2(sx, -sy)
    fx, fy, fz = (tx - ex) / l2, (ty - ey) / l2, (tz - ez) / l2
    c1, s1 = math.cos(q1), math.sin(q1)
    c2, s2 = math.cos(q2), math.sin(q2)
    r1x, r1y = c1 * fx + s1 * fy, -s1 * fx + c1 * fy
    fpx = r1x
    fpz = s2 * r1y + c2 * fz
    q3 = math.atan2(-fpz, fpx)
    q[0] = q1
    q[1] = q2
    q[2] = q3
    q[3] = q4
    return True


@njit(cache=True, nogil=True)
def _arm_torques(par: np.ndarray, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray,
                 force_w: np.ndarray, tau: np.ndarray) -> None:
    """``Arm.joint_torques``: RNEA of the arm (``pinocchio.rnea``) plus ``J_gripᵀ F`` (the grip's
    world-aligned linear Jacobian, ``F`` mirrored for a left arm), into ``tau``."""
    n = 4
    rot_w = np.empty((n, 3, 3))  # joint frames in the world
    pos_w = np.empty((n, 3))
    rot = np.empty((n, 3, 3))  # parent -> joint
    vel = np.empty((n, 6))
    acc = np.empty((n, 6))
    frc = np.empty((n, 6))
    hv = np.empty(6)
    fa = np.empty(6)
    for i in range(n):
        b = 16 + 28 * i
        ax, ay, az = par[b + 12], par[b + 13], par[b + 14]
        c, s = math.cos(q[i]), math.sin(q[i])
        t = 1.0 - c
        # Rodrigues: c I + s [a]x + (1 - c) a aᵀ
        rj = ((c + t * ax * ax, t * ax * ay - s * az, t * ax * az + s * ay),
              (t * ay * ax + s * az, c + t * ay * ay, t * ay * az - s * ax),
              (t * az * ax - s * ay, t * az * ay + s * ax, c + t * az * az))
        for r in range(3):
            for k in range(3):
                rot[i, r, k] = (par[b + 3 * r] * rj[0][k] + par[b + 3 * r + 1] * rj[1][k]
                                + par[b + 3 * r + 2] * rj[2][k])
        px, py, pz = par[b + 9], par[b + 10], par[b + 11]
        if i == 0:
            for r in range(3):
                for k in range(3):
                    rot_w[i, r, k] = rot[i, r, k]
            pos_w[i, 0], pos_w[i, 1], pos_w[i, 2] = px, py, pz
        else:
            for r in range(3):
                pos_w[i, r] = (pos_w[i - 1, r] + rot_w[i - 1, r, 0] * px
                               + rot_w[i - 1, r, 1] * py + rot_w[i - 1, r, 2] * pz)
                for k in range(3):
                    rot_w[i, r, k] = (rot_w[i - 1, r, 0] * rot[i, 0, k]
                                      + rot_w[i - 1, r, 1] * rot[i, 1, k]
                                      + rot_w[i - 1, r, 2] * rot[i, 2, k])
        # parent motion (the base accelerates against gravity), moved into this joint's frame
        if i == 0:
            pv = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            pa = (-par[10], -par[11], -par[12], 0.0, 0.0, 0.0)
        else:
            pv = (vel[i - 1, 0], vel[i - 1, 1], vel[i - 1, 2], vel[i - 1, 3], vel[i - 1, 4],
                  vel[i - 1, 5])
            pa = (acc[i - 1, 0], acc[i - 1, 1], acc[i - 1, 2], acc[i - 1, 3], acc[i - 1, 4],
                  acc[i - 1, 5])
        for src, dst in ((pv, vel), (pa, acc)):
            lx = src[0] - (py * src[5] - pz * src[4])
            ly = src[1] - (pz * src[3] - px * src[5])
            lz = src[2] - (px * src[4] - py * src[3])
            for k in range(3):
                dst[i, k] = rot[i, 0, k] * lx + rot[i, 1, k] * ly + rot[i, 2, k] * lz
                dst[i, 3 + k] = (rot[i, 0, k] * src[3] + rot[i, 1, k] * src[4]
                                 + rot[i, 2, k] * src[5])
        vi = vel[i]
        ai = acc[i]
        qd = dq[i]
        # a += v x (S qd), with S qd = (0, a qd); v += S qd; a += S qdd
        wx, wy, wz = ax * qd, ay * qd, az * qd
        ai[0] += vi[1] * wz - vi[2] * wy
        ai[1] += vi[2] * wx - vi[0] * wz
        ai[2] += vi[0] * wy - vi[1] * wx
        ai[3] += vi[4] * wz - vi[5] * wy
        ai[4] += vi[5] * wx - vi[3] * wz
        ai[5] += vi[3] * wy - vi[4] * wx
        vi[3] += wx
        vi[4] += wy
        vi[5] += wz
        ai[3] += ax * ddq[i]
        ai[4] += ay * ddq[i]
        ai[5] += az * ddq[i]
        # f = I a + v x* (I v), spatial inertia about the joint origin
        m = par[b + 15]
        cx, cy, cz = par[b + 16], par[b + 17], par[b + 18]
        for mo, out in ((vi, hv), (ai, fa)):
            ux, uy, uz = mo[3], mo[4], mo[5]
            lx = m * (mo[0] - (cy * uz - cz * uy))
            ly = m * (mo[1] - (cz * ux - cx * uz))
            lz = m * (mo[2] - (cx * uy - cy * ux))
            out[0], out[1], out[2] = lx, ly, lz
            out[3] = (par[b + 19] * ux + par[b + 20] * uy + par[b + 21] * uz) + (cy * lz - cz * ly)
            out[4] = (par[b + 22] * ux + par[b + 23] * uy + par[b + 24] * uz) + (cz * lx - cx * lz)
            out[5] = (par[b + 25] * ux + par[b + 26] * uy + par[b + 27] * uz) + (cx * ly - cy * lx)
        wx, wy, wz = vi[3], vi[4], vi[5]
        ux, uy, uz = vi[0], vi[1], vi[2]
        frc[i, 0] = fa[0] + (wy * hv[2] - wz * hv[1])
        frc[i, 1] = fa[1] + (wz * hv[0] - wx * hv[2])
        frc[i, 2] = fa[2] + (wx * hv[1] - wy * hv[0])
        frc[i, 3] = fa[3] + (wy * hv[5] - wz * hv[4]) + (uy * hv[2] - uz * hv[1])
        frc[i, 4] = fa[4] + (wz * hv[3] - wx * hv[5]) + (uz * hv[0] - ux * hv[2])
        frc[i, 5] = fa[5] + (wx * hv[4] - wy * hv[3]) + (ux * hv[1] - uy * hv[0])
    for i in range(n - 1, -1, -1):
        b = 16 + 28 * i
        tau[i] = par[b + 12] * frc[i, 3] + par[b + 13] * frc[i, 4] + par[b + 14] * frc[i, 5]
        if i > 0:
            px, py, pz = par[b + 9], par[b + 10], par[b + 11]
            f0 = rot[i, 0, 0] * frc[i, 0] + rot[i, 0, 1] * frc[i, 1] + rot[i, 0, 2] * frc[i, 2]
            f1 = rot[i, 1, 0] * frc[i, 0] + rot[i, 1, 1] * frc[i, 1] + rot[i, 1, 2] * frc[i, 2]
            f2 = rot[i, 2, 0] * frc[i, 0] + rot[i, 2, 1] * frc[i, 1] + rot[i, 2, 2] * frc[i, 2]
            n0 = rot[i, 0, 0] * frc[i, 3] + rot[i, 0, 1] * frc[i, 4] + rot[i, 0, 2] * frc[i, 5]
            n1 = rot[i, 1, 0] * frc[i, 3] + rot[i, 1, 1] * frc[i, 4] + rot[i, 1, 2] * frc[i, 5]
            n2 = rot[i, 2, 0] * frc[i, 3] + rot[i, 2, 1] * frc[i, 4] + rot[i, 2, 2] * frc[i, 5]
            frc[i - 1, 0] += f0
            frc[i - 1, 1] += f1
            frc[i - 1, 2] += f2
            frc[i - 1, 3] += n0 + (py * f2 - pz * f1)
            frc[i - 1, 4] += n1 + (pz * f0 - px * f2)
            frc[i - 1, 5] += n2 + (px * f1 - py * f0)
    # J_gripᵀ F: column i = (R_w,i a_i) x (p_grip - o_i), F mirrored into the internal frame
    gx, gy, gz = par[13], par[14], par[15]
    last = n - 1
    pg = np.empty(3)
    for r in range(3):
        pg[r] = (pos_w[last, r] + rot_w[last, r, 0] * gx + rot_w[last, r, 1] * gy
                 + rot_w[last, r, 2] * gz)
    fx, fy, fz = force_w[0] * par[0], force_w[1] * par[1], force_w[2] * par[2]
    for i in range(n):
        b = 16 + 28 * i
        zx = rot_w[i, 0, 0] * par[b + 12] + rot_w[i, 0, 1] * par[b + 13] + rot_w[i, 0, 2] * par[b + 14]
        zy = rot_w[i, 1, 0] * par[b + 12] + rot_w[i, 1, 1] * par[b + 13] + rot_w[i, 1, 2] * par[b + 14]
        zz = rot_w[i, 2, 0] * par[b + 12] + rot_w[i, 2, 1] * par[b + 13] + rot_w[i, 2, 2] * par[b + 14]
        rx, ry, rz = pg[0] - pos_w[i, 0], pg[1] - pos_w[i, 1], pg[2] - pos_w[i, 2]
        jx = zy * rz - zz * ry
        jy = zz * rx - zx * rz
        jz = zx * ry - zy * rx
        tau[i] += fx * jx + fy * jy + fz * jz


@njit(cache=True, nogil=True)
def arm_update(par: np.ndarray, hx: float, hy: float, hz: float, dt: float, alpha: float,
               state: np.ndarray, force_w: np.ndarray) -> bool:
    """The start of ``SimSubject._muscle_update``: inverse kinematics of the hand (``_ik``; the
    previous posture where it fails, returning False), the filtered finite differences and the
    joint torques (``_arm_torques``). ``state`` (4, 4): rows q, dq, ddq (the previous update's,
    replaced by this one's) and tau (written)."""
    q = np.empty(4)
    ok = _ik(par, hx, hy, hz, q)
    if not ok:
        for j in range(4):
            q[j] = state[0, j]
    for j in range(4):
        p = state[0, j]
        d = state[1, j]
        e = state[2, j]
        nd = d + alpha * ((q[j] - p) / dt - d)
        state[2, j] = e + alpha * ((nd - d) / dt - e)
        state[1, j] = nd
        state[0, j] = q[j]
    _arm_torques(par, state[0], state[1], state[2], force_w, state[3])
    return ok


def warm() -> None:
    """Load (or compile, the first time on a machine) every kernel of this module."""
    n = 3
    z = np.zeros(n)
    one = np.ones(n)
    map_t = np.zeros((6 * n, 12))
    map_t[4 * n :, 11] = 1.0
    par = np.zeros(16 + 28 * 4)
    par[:3] = 1.0
    par[6:8] = (0.3, 0.35)
    par[8] = 1.0
    for i in range(4):
        par[16 + 28 * i + np.array([0, 4, 8])] = 1.0
        par[16 + 28 * i + 14] = 1.0
    st = np.zeros((4, 4))
    arm_update(par, 0.2, 0.1, 0.0, 0.008, 0.4, st, np.zeros(3))
    muscle_step(np.zeros(4), np.zeros(4), np.zeros(4), map_t, -one, one, True, np.zeros(4),
                1e-9, 1e-3, 40, z, 0.5, 0.2, True, one.copy(), z.copy(), z.copy(), one * 0.01,
                one * 0.001, 10.0, 10.0, 1, 0.002, np.ones((4, n)), 0.1, np.ones(4), True,
                np.zeros(4))
