"""Compiled kernels for the simulated rig (numba, ``cache=True``), beside their references.

- :func:`forward_dynamics`: ddq of a serial chain of revolute-z joints (the WAM of
  ``hardware.wam.model.WamModel``), from the recursive Newton-Euler algorithm (mass matrix column by
  column, bias torque with gravity) and a Cholesky solve; reference ``pinocchio.aba`` on the same
  model. Agrees to rounding (relative 1e-12, tests/hardware/test_sim_kernels.py), not bit for bit.
- :func:`articulated_dynamics`: the same ddq by the articulated-body algorithm (what
  ``pinocchio.aba`` runs), a third of :func:`forward_dynamics`'s cost; agrees to rounding.
- :func:`rk4_free_steps`: :meth:`hardware.sim.wam.SimWam._rk4_free` over ``substeps`` sub-steps,
  the same arithmetic term by term, with :func:`articulated_dynamics` in place of ``pinocchio.aba``;
  it gives up (returns False) where the reference would switch to its joint-stop path.
- :func:`fatigue_step`: :meth:`hardware.sim.fatigue.ThreeCompartmentFatigue.step`, element by
  element with the same operations (NaN propagates as in numpy): bit-identical.

Import this module only when a kernel is about to run (it imports numba).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit


def chain_params(pin_model: Any) -> np.ndarray:
    """Per joint ``[R (9, row-major), p (3), mass, com (3), inertia about com (9), armature]``
    (n_joints, 26) from a Pinocchio model of revolute-z joints in a serial chain, plus a last row
    holding the gravity vector in its first three entries."""
    pm = pin_model
    n = pm.njoints - 1
    if list(pm.parents)[1:] != list(range(n)):
        raise ValueError("forward_dynamics needs a serial chain")
    for i in range(1, n + 1):
        if pm.joints[i].shortname() != "JointModelRZ":
            raise ValueError(f"joint {i} is {pm.joints[i].shortname()}, forward_dynamics needs RZ")
    out = np.zeros((n + 1, 26))
    for i in range(1, n + 1):
        placement, inertia = pm.jointPlacements[i], pm.inertias[i]
        out[i - 1, 0:9] = np.asarray(placement.rotation).ravel()
        out[i - 1, 9:12] = np.asarray(placement.translation)
        out[i - 1, 12] = inertia.mass
        out[i - 1, 13:16] = np.asarray(inertia.lever)
        out[i - 1, 16:25] = np.asarray(inertia.inertia).ravel()
        out[i - 1, 25] = pm.armature[i - 1]
    out[n, 0:3] = np.asarray(pm.gravity.linear)
    return out


@njit(cache=True, nogil=True, inline="always")
def _inv_act(R: np.ndarray, p: np.ndarray, src: np.ndarray, dst: np.ndarray) -> None:
    # X^-1 on a motion: (R^T (v - p x w), R^T w)
    lx = src[0] - (p[1] * src[5] - p[2] * src[4])
    ly = src[1] - (p[2] * src[3] - p[0] * src[5])
    lz = src[2] - (p[0] * src[4] - p[1] * src[3])
    for k in range(3):
        dst[k] = R[0, k] * lx + R[1, k] * ly + R[2, k] * lz
        dst[3 + k] = R[0, k] * src[3] + R[1, k] * src[4] + R[2, k] * src[5]


@njit(cache=True, nogil=True, inline="always")
def _inertia_act(par: np.ndarray, i: int, src: np.ndarray, dst: np.ndarray) -> None:
    # spatial inertia about the joint origin on a motion: (m (v - c x w), I_c w + c x h)
    m = par[i, 12]
    cx, cy, cz = par[i, 13], par[i, 14], par[i, 15]
    wx, wy, wz = src[3], src[4], src[5]
    lx = m * (src[0] - (cy * wz - cz * wy))
    ly = m * (src[1] - (cz * wx - cx * wz))
    lz = m * (src[2] - (cx * wy - cy * wx))
    dst[0] = lx
    dst[1] = ly
    dst[2] = lz
    dst[3] = (par[i, 16] * wx + par[i, 17] * wy + par[i, 18] * wz) + (cy * lz - cz * ly)
    dst[4] = (par[i, 19] * wx + par[i, 20] * wy + par[i, 21] * wz) + (cz * lx - cx * lz)
    dst[5] = (par[i, 22] * wx + par[i, 23] * wy + par[i, 24] * wz) + (cx * ly - cy * lx)


def workspace(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Scratch arrays for :func:`forward_dynamics` on ``n`` joints (rotations, positions,
    (n + 2, 6) motions/forces, (n + 7, n) vectors)."""
    return np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((3 * n + 4, 6)), np.empty((n + 7, n))


@njit(cache=True, nogil=True)
def _rnea(par: np.ndarray, q: np.ndarray, v: np.ndarray, a: np.ndarray, gravity: bool,
          tau: np.ndarray, rot: np.ndarray, pos: np.ndarray, sp: np.ndarray) -> None:
    """Inverse dynamics tau = M(q)·a + C(q, v)·v (+ g(q)); motions (linear, angular) in joint
    frames, as in Pinocchio. ``rot``, ``pos``, ``sp`` scratch from :func:`workspace`."""
    n = q.shape[0]
    f = sp[0:n]  # spatial force on each body
    vel = sp[n : 2 * n]
    acc = sp[2 * n : 3 * n]
    base = sp[3 * n]
    base_a = sp[3 * n + 1]
    hv = sp[3 * n + 2]
    fa = sp[3 * n + 3]
    for k in range(6):
        base[k] = 0.0
        base_a[k] = 0.0
    if gravity:
        for k in range(3):
            base_a[k] = -par[n, k]  # the base accelerates against gravity
    for i in range(n):
        c, s = math.cos(q[i]), math.sin(q[i])
        for r in range(3):
            p0 = par[i, 3 * r]
            p1 = par[i, 3 * r + 1]
            rot[i, r, 0] = p0 * c + p1 * s
            rot[i, r, 1] = -p0 * s + p1 * c
            rot[i, r, 2] = par[i, 3 * r + 2]
            pos[i, r] = par[i, 9 + r]
        vi = vel[i]
        ai = acc[i]
        if i == 0:
            _inv_act(rot[i], pos[i], base, vi)
            _inv_act(rot[i], pos[i], base_a, ai)
        else:
            _inv_act(rot[i], pos[i], vel[i - 1], vi)
            _inv_act(rot[i], pos[i], acc[i - 1], ai)
        # joint motion about local z: a += v x (e_z qd), v += e_z qd, a += e_z qdd
        ai[0] += vi[1] * v[i]
        ai[1] -= vi[0] * v[i]
        ai[3] += vi[4] * v[i]
        ai[4] -= vi[3] * v[i]
        vi[5] += v[i]
        ai[5] += a[i]
        # f = I·a + v x* (I·v)
        _inertia_act(par, i, vi, hv)
        _inertia_act(par, i, ai, fa)
        wx, wy, wz = vi[3], vi[4], vi[5]
        ux, uy, uz = vi[0], vi[1], vi[2]
        f[i, 0] = fa[0] + (wy * hv[2] - wz * hv[1])
        f[i, 1] = fa[1] + (wz * hv[0] - wx * hv[2])
        f[i, 2] = fa[2] + (wx * hv[1] - wy * hv[0])
        f[i, 3] = fa[3] + (wy * hv[5] - wz * hv[4]) + (uy * hv[2] - uz * hv[1])
        f[i, 4] = fa[4] + (wz * hv[3] - wx * hv[5]) + (uz * hv[0] - ux * hv[2])
        f[i, 5] = fa[5] + (wx * hv[4] - wy * hv[3]) + (ux * hv[1] - uy * hv[0])
    for i in range(n - 1, -1, -1):
        tau[i] = f[i, 5] + par[i, 25] * a[i]
        if i > 0:
            R = rot[i]
            p = pos[i]
            fx = R[0, 0] * f[i, 0] + R[0, 1] * f[i, 1] + R[0, 2] * f[i, 2]
            fy = R[1, 0] * f[i, 0] + R[1, 1] * f[i, 1] + R[1, 2] * f[i, 2]
            fz = R[2, 0] * f[i, 0] + R[2, 1] * f[i, 1] + R[2, 2] * f[i, 2]
            nx = R[0, 0] * f[i, 3] + R[0, 1] * f[i, 4] + R[0, 2] * f[i, 5]
            ny = R[1, 0] * f[i, 3] + R[1, 1] * f[i, 4] + R[1, 2] * f[i, 5]
            nz = R[2, 0] * f[i, 3] + R[2, 1] * f[i, 4] + R[2, 2] * f[i, 5]
            f[i - 1, 0] += fx
            f[i - 1, 1] += fy
            f[i - 1, 2] += fz
            f[i - 1, 3] += nx + (p[1] * fz - p[2] * fy)
            f[i - 1, 4] += ny + (p[2] * fx - p[0] * fz)
            f[i - 1, 5] += nz + (p[0] * fy - p[1] * fx)


@njit(cache=True, nogil=True)
def forward_dynamics(par: np.ndarray, q: np.ndarray, v: np.ndarray, tau: np.ndarray,
                     out: np.ndarray, rot: np.ndarray, pos: np.ndarray, sp: np.ndarray,
                     vec: np.ndarray) -> None:
    """ddq (into ``out``) for generalized torque ``tau``: solve M(q)·ddq = tau - b(q, v).
    ``rot``, ``pos``, ``sp``, ``vec``: scratch from :func:`workspace`."""
    n = q.shape[0]
    mass = vec[0:n]
    zero = vec[n]
    e = vec[n + 1]
    col = vec[n + 2]
    rhs = vec[n + 3]
    for j in range(n):
        zero[j] = 0.0
        e[j] = 0.0
    for j in range(n):
        e[j] = 1.0
        _rnea(par, q, zero, e, False, col, rot, pos, sp)
        for i in range(n):
            mass[i, j] = col[i]
        e[j] = 0.0
    _rnea(par, q, v, zero, True, col, rot, pos, sp)
    for i in range(n):
        rhs[i] = tau[i] - col[i]
    # Cholesky M = L Lᵀ in place (lower triangle), then two triangular solves
    for j in range(n):
        d = mass[j, j]
        for k in range(j):
            d -= mass[j, k] * mass[j, k]
        d = math.sqrt(d)
        mass[j, j] = d
        for i in range(j + 1, n):
            s = mass[i, j]
            for k in range(j):
                s -= mass[i, k] * mass[j, k]
            mass[i, j] = s / d
    for i in range(n):
        s = rhs[i]
        for k in range(i):
            s -= mass[i, k] * rhs[k]
        rhs[i] = s / mass[i, i]
    for i in range(n - 1, -1, -1):
        s = rhs[i]
        for k in range(i + 1, n):
            s -= mass[k, i] * rhs[k]
        rhs[i] = s / mass[i, i]
    for i in range(n):
        out[i] = rhs[i]



def aba_workspace(n: int) -> np.ndarray:
    """Scratch for :func:`articulated_dynamics` on ``n`` joints: one (n, 64) array per joint row
    (transform 6x6 pieces, bias, articulated inertia and force); see the kernel."""
    return np.empty((n + 1, 112))


@njit(cache=True, nogil=True)
def articulated_dynamics(par: np.ndarray, q: np.ndarray, v: np.ndarray, tau: np.ndarray,
                         out: np.ndarray, ws: np.ndarray) -> None:
    """ddq (into ``out``) for generalized torque ``tau``: Featherstone's articulated-body
    algorithm (what ``pinocchio.aba`` runs) on the chain of :func:`chain_params`, armature added
    to the joint inertia ``D_i``; one O(n) pass each way instead of the n + 1 RNEA passes and the
    Cholesky of :func:`forward_dynamics`. Same model, other operation order: agrees with
    ``pinocchio.aba`` to rounding (tests/hardware/test_sim_kernels.py). ``ws`` from
    :func:`aba_workspace`. Spatial vectors are (linear, angular) in joint frames, as Pinocchio's.

    Per joint row of ``ws``: [0:9] rotation R (parent -> joint, row-major), [9:12] p,
    [12:18] v, [18:24] bias acceleration c, [24:30] bias force pA, [30:66] articulated inertia
    IA (6x6 row-major), [66:72] U = IA·S, [72:78] acceleration, [78] D, [79] u.
    The last row [0:36] is scratch for the 6x6 products."""
    n = q.shape[0]
    tmp = ws[n]
    # pass 1: kinematics, bias terms, rigid inertias
    for i in range(n):
        w = ws[i]
        c, s = math.cos(q[i]), math.sin(q[i])
        for r in range(3):
            p0 = par[i, 3 * r]
            p1 = par[i, 3 * r + 1]
            w[3 * r] = p0 * c + p1 * s
            w[3 * r + 1] = -p0 * s + p1 * c
            w[3 * r + 2] = par[i, 3 * r + 2]
            w[9 + r] = par[i, 9 + r]
        # v_i = X_i v_parent + S qd_i, X^-1 act: (R^T (v - p x w), R^T w)
        if i == 0:
            for k in range(6):
                w[12 + k] = 0.0
        else:
            pv = ws[i - 1]
            px, py, pz = w[9], w[10], w[11]
            lx = pv[12] - (py * pv[17] - pz * pv[16])
            ly = pv[13] - (pz * pv[15] - px * pv[17])
            lz = pv[14] - (px * pv[16] - py * pv[15])
            for k in range(3):
                w[12 + k] = w[k] * lx + w[3 + k] * ly + w[6 + k] * lz
                w[15 + k] = w[k] * pv[15] + w[3 + k] * pv[16] + w[6 + k] * pv[17]
        qd = v[i]
        # c_i = v_i x (S qd) (zero for the first joint: its parent is at rest)
        w[18] = w[13] * qd
        w[19] = -w[12] * qd
        w[20] = 0.0
        w[21] = w[16] * qd
        w[22] = -w[15] * qd
        w[23] = 0.0
        w[17] += qd
        # spatial inertia about the joint origin, 6x6: [[m E, -m[c]x], [m[c]x, Ic - m[c]x[c]x]]
        m = par[i, 12]
        cx, cy, cz = par[i, 13], par[i, 14], par[i, 15]
        ia = w[30:66]
        for k in range(36):
            ia[k] = 0.0
        ia[0] = m
        ia[7] = m
        ia[14] = m
        # -m [c]x in the top right block, m [c]x in the bottom left
        ia[4] = m * cz
        ia[5] = -m * cy
        ia[9] = -m * cz
        ia[11] = m * cx
        ia[15] = m * cy
        ia[16] = -m * cx
        ia[19] = -m * cz
        ia[20] = m * cy
        ia[24] = m * cz
        ia[26] = -m * cx
        ia[30] = -m * cy
        ia[31] = m * cx
        # Ic - m [c]x [c]x = Ic + m (|c|^2 E - c c^T)
        cc = cx * cx + cy * cy + cz * cz
        cv = (cx, cy, cz)
        for r in range(3):
            for k in range(3):
                val = par[i, 16 + 3 * r + k] - m * cv[r] * cv[k]
                if r == k:
                    val += m * cc
                ia[6 * (3 + r) + 3 + k] = val
        # pA = v x* (I v)
        for r in range(6):
            acc = 0.0
            for k in range(6):
                acc += ia[6 * r + k] * w[12 + k]
            tmp[r] = acc
        vx, vy, vz, wx, wy, wz = w[12], w[13], w[14], w[15], w[16], w[17]
        hx, hy, hz, nx, ny, nz = tmp[0], tmp[1], tmp[2], tmp[3], tmp[4], tmp[5]
        w[24] = wy * hz - wz * hy
        w[25] = wz * hx - wx * hz
        w[26] = wx * hy - wy * hx
        w[27] = (wy * nz - wz * ny) + (vy * hz - vz * hy)
        w[28] = (wz * nx - wx * nz) + (vz * hx - vx * hz)
        w[29] = (wx * ny - wy * nx) + (vx * hy - vy * hx)
    # pass 2: articulated inertias and bias forces, tip to base
    for i in range(n - 1, -1, -1):
        w = ws[i]
        ia = w[30:66]
        for r in range(6):
            w[66 + r] = ia[6 * r + 5]  # U = IA S, S = e_5
        d = w[71] + par[i, 25]
        u = tau[i] - w[29]
        w[78] = d
        w[79] = u
        if i == 0:
            break
        # Ia = IA - U U^T / D, pa = pA + Ia c + U u / D
        inv_d = 1.0 / d
        for r in range(6):
            for k in range(6):
                ia[6 * r + k] -= w[66 + r] * w[66 + k] * inv_d
        for r in range(6):
            acc = w[24 + r] + w[66 + r] * (u * inv_d)
            for k in range(6):
                acc += ia[6 * r + k] * w[18 + k]
            tmp[6 + r] = acc
        # to the parent: f_parent = X^T f = (R fl, R fn + p x (R fl)); IA_parent += X^T Ia X
        # with X = [[E, F], [0, E]], E = R^T, F = -R^T [p]x, by blocks (X's zero block skipped,
        # the symmetric result's lower triangle mirrored).
        px, py, pz = w[9], w[10], w[11]
        e = tmp[12:21]  # E row-major
        fm = tmp[21:30]  # F row-major
        for r in range(3):
            a0, a1, a2 = w[r], w[3 + r], w[6 + r]  # row r of R^T
            e[3 * r] = a0
            e[3 * r + 1] = a1
            e[3 * r + 2] = a2
            # -(row r of R^T)·[p]x, [p]x = [[0, -pz, py], [pz, 0, -px], [-py, px, 0]]
            fm[3 * r] = -(a1 * pz - a2 * py)
            fm[3 * r + 1] = -(-a0 * pz + a2 * px)
            fm[3 * r + 2] = -(a0 * py - a1 * px)
        par_w = ws[i - 1]
        # T = Ia X (6x6, tmp[48:84]): T[:, :3] = Ia[:, :3] E; T[:, 3:] = Ia[:, :3] F + Ia[:, 3:] E
        t = tmp[48:84]
        for r in range(6):
            i0, i1, i2 = ia[6 * r], ia[6 * r + 1], ia[6 * r + 2]
            i3, i4, i5 = ia[6 * r + 3], ia[6 * r + 4], ia[6 * r + 5]
            for k in range(3):
                t[6 * r + k] = i0 * e[k] + i1 * e[3 + k] + i2 * e[6 + k]
                t[6 * r + 3 + k] = ((i0 * fm[k] + i1 * fm[3 + k] + i2 * fm[6 + k])
                                    + (i3 * e[k] + i4 * e[3 + k] + i5 * e[6 + k]))
        # X^T T: rows 0-2 = E^T T[:3, :]; rows 3-5 = F^T T[:3, :] + E^T T[3:, :] (upper part)
        for r in range(3):
            for k in range(r, 6):
                acc = e[r] * t[k] + e[3 + r] * t[6 + k] + e[6 + r] * t[12 + k]
                par_w[30 + 6 * r + k] += acc
                if k >= 3 or k > r:
                    par_w[30 + 6 * k + r] += acc
        for r in range(3, 6):
            c = r - 3
            for k in range(r, 6):
                acc = ((fm[c] * t[k] + fm[3 + c] * t[6 + k] + fm[6 + c] * t[12 + k])
                       + (e[c] * t[18 + k] + e[3 + c] * t[24 + k] + e[6 + c] * t[30 + k]))
                par_w[30 + 6 * r + k] += acc
                if k > r:
                    par_w[30 + 6 * k + r] += acc
        fl0, fl1, fl2 = tmp[6], tmp[7], tmp[8]
        fn0, fn1, fn2 = tmp[9], tmp[10], tmp[11]
        rx = w[0] * fl0 + w[1] * fl1 + w[2] * fl2
        ry = w[3] * fl0 + w[4] * fl1 + w[5] * fl2
        rz = w[6] * fl0 + w[7] * fl1 + w[8] * fl2
        par_w[24] += rx
        par_w[25] += ry
        par_w[26] += rz
        par_w[27] += w[0] * fn0 + w[1] * fn1 + w[2] * fn2 + (py * rz - pz * ry)
        par_w[28] += w[3] * fn0 + w[4] * fn1 + w[5] * fn2 + (pz * rx - px * rz)
        par_w[29] += w[6] * fn0 + w[7] * fn1 + w[8] * fn2 + (px * ry - py * rx)
    # pass 3: accelerations, base to tip; the base accelerates against gravity
    for i in range(n):
        w = ws[i]
        if i == 0:
            for k in range(6):
                tmp[k] = 0.0
            for k in range(3):
                tmp[k] = -par[n, k]
        else:
            for k in range(6):
                tmp[k] = ws[i - 1][72 + k]
        px, py, pz = w[9], w[10], w[11]
        lx = tmp[0] - (py * tmp[5] - pz * tmp[4])
        ly = tmp[1] - (pz * tmp[3] - px * tmp[5])
        lz = tmp[2] - (px * tmp[4] - py * tmp[3])
        for k in range(3):
            w[72 + k] = w[k] * lx + w[3 + k] * ly + w[6 + k] * lz + w[18 + k]
            w[75 + k] = w[k] * tmp[3] + w[3 + k] * tmp[4] + w[6 + k] * tmp[5] + w[21 + k]
        ut_a = 0.0
        for k in range(6):
            ut_a += w[66 + k] * w[72 + k]
        qdd = (w[79] - ut_a) / w[78]
        out[i] = qdd
        w[77] += qdd


@njit(cache=True, nogil=True)
def _acc(par: np.ndarray, x: np.ndarray, w: np.ndarray, tau: np.ndarray, b: np.ndarray,
         fc: np.ndarray, inv: float, f: np.ndarray, out: np.ndarray, ws: np.ndarray) -> None:
    for j in range(x.shape[0]):
        f[j] = tau[j] - b[j] * w[j] - fc[j] * math.tanh(w[j] * inv)
    articulated_dynamics(par, x, w, f, out, ws)


def integrator_params(pin_model: Any, friction_viscous: np.ndarray,
                      friction_coulomb: np.ndarray, coulomb_velocity_scale: float,
                      joint_stops: bool, q_min: np.ndarray, q_max: np.ndarray) -> np.ndarray:
    """:func:`chain_params` plus rows for :func:`rk4_free_steps`: viscous friction, Coulomb
    friction, q_min, q_max, then ``[1 / coulomb velocity scale, joint_stops]``."""
    chain = chain_params(pin_model)
    n = chain.shape[0] - 1
    extra = np.zeros((5, chain.shape[1]))
    extra[0, :n] = friction_viscous
    extra[1, :n] = friction_coulomb
    extra[2, :n] = q_min
    extra[3, :n] = q_max
    extra[4, 0] = 1.0 / coulomb_velocity_scale
    extra[4, 1] = 1.0 if joint_stops else 0.0
    return np.ascontiguousarray(np.vstack([chain, extra]))


def ee_point(pin_model: Any, frame_id: int) -> np.ndarray:
    """The end-effector point (3,) in its parent joint's frame, for :func:`ee_kinematics`."""
    frame = pin_model.frames[frame_id]
    parent = frame.parentJoint if hasattr(frame, "parentJoint") else frame.parent
    if parent != pin_model.njoints - 1:
        raise ValueError("ee_kinematics needs the end-effector on the last joint")
    return np.array(frame.placement.translation, dtype=float)


@njit(cache=True, nogil=True)
def ee_kinematics(par: np.ndarray, ee: np.ndarray, q: np.ndarray, dq: np.ndarray,
                  kin: np.ndarray) -> None:
    """End-effector position, linear Jacobian (world-aligned) and velocity of the chain of
    :func:`chain_params` at ``(q, dq)`` into ``kin`` (18,): ``[p (3), J (3x4 row-major), J·dq
    (3)]`` — what ``WamModel.fk_jacobian`` gives from Pinocchio (frame placement, then
    ``J_i = z_i x (p − o_i)`` for the revolute-z joints), to rounding."""
    n = q.shape[0]
    rw = np.empty((n, 3, 3))
    ow = np.empty((n, 3))
    for i in range(n):
        c, s = math.cos(q[i]), math.sin(q[i])
        # joint placement R_i·Rz(q_i), p_i, composed onto the parent's world pose
        loc = np.empty((3, 3))
        for r in range(3):
            p0 = par[i, 3 * r]
            p1 = par[i, 3 * r + 1]
            loc[r, 0] = p0 * c + p1 * s
            loc[r, 1] = -p0 * s + p1 * c
            loc[r, 2] = par[i, 3 * r + 2]
        if i == 0:
            for r in range(3):
                ow[i, r] = par[i, 9 + r]
                for k in range(3):
                    rw[i, r, k] = loc[r, k]
        else:
            for r in range(3):
                ow[i, r] = (ow[i - 1, r] + rw[i - 1, r, 0] * par[i, 9] + rw[i - 1, r, 1] * par[i, 10]
                            + rw[i - 1, r, 2] * par[i, 11])
                for k in range(3):
                    rw[i, r, k] = (rw[i - 1, r, 0] * loc[0, k] + rw[i - 1, r, 1] * loc[1, k]
                                   + rw[i - 1, r, 2] * loc[2, k])
    last = n - 1
    for r in range(3):
        kin[r] = ow[last, r] + rw[last, r, 0] * ee[0] + rw[last, r, 1] * ee[1] + rw[last, r, 2] * ee[2]
    for r in range(3):
        kin[15 + r] = 0.0
    for i in range(n):
        zx, zy, zz = rw[i, 0, 2], rw[i, 1, 2], rw[i, 2, 2]
        dx, dy, dz = kin[0] - ow[i, 0], kin[1] - ow[i, 1], kin[2] - ow[i, 2]
        jx = zy * dz - zz * dy
        jy = zz * dx - zx * dz
        jz = zx * dy - zy * dx
        kin[3 + i] = jx
        kin[3 + n + i] = jy
        kin[3 + 2 * n + i] = jz
    for r in range(3):
        v = 0.0
        for i in range(n):
            v += kin[3 + r * n + i] * dq[i]
        kin[15 + r] = v


@njit(cache=True, nogil=True)
def rk4_free_steps_kin(par: np.ndarray, ee: np.ndarray, q: np.ndarray, dq: np.ndarray,
                       tau: np.ndarray, force: np.ndarray, jac: np.ndarray, h: float,
                       substeps: int, qv: np.ndarray, tau_total: np.ndarray,
                       kin: np.ndarray) -> bool:
    """:func:`rk4_free_steps_force`, then :func:`ee_kinematics` of the new state into ``kin``
    (the next period's hand position, Jacobian and velocity) when the step was taken."""
    if not rk4_free_steps_force(par, q, dq, tau, force, jac, h, substeps, qv, tau_total):
        return False
    ee_kinematics(par, ee, qv[0], qv[1], kin)
    return True


@njit(cache=True, nogil=True)
def rk4_free_steps_force(par: np.ndarray, q: np.ndarray, dq: np.ndarray, tau: np.ndarray,
                         force: np.ndarray, jac: np.ndarray, h: float, substeps: int,
                         qv: np.ndarray, tau_total: np.ndarray) -> bool:
    """:func:`rk4_free_steps_from` for the generalized torque ``tau + force·jac`` (the hand force
    (3,) through the end-effector Jacobian (3, n), as ``SimRobot`` sums it), written into
    ``tau_total`` (n,) too: the rig's period in one call."""
    n = q.shape[0]
    for j in range(n):
        tau_total[j] = tau[j] + (force[0] * jac[0, j] + force[1] * jac[1, j] + force[2] * jac[2, j])
        qv[0, j] = q[j]
        qv[1, j] = dq[j]
    return rk4_free_steps(par, qv, tau_total, h, substeps)


@njit(cache=True, nogil=True)
def rk4_free_steps_from(par: np.ndarray, q: np.ndarray, dq: np.ndarray, tau: np.ndarray,
                        h: float, substeps: int, qv: np.ndarray) -> bool:
    """:func:`rk4_free_steps` from ``(q, dq)`` into a new ``qv`` (2, n) (inputs untouched)."""
    for j in range(q.shape[0]):
        qv[0, j] = q[j]
        qv[1, j] = dq[j]
    return rk4_free_steps(par, qv, tau, h, substeps)


@njit(cache=True, nogil=True)
def rk4_free_steps(par: np.ndarray, qv: np.ndarray, tau: np.ndarray, h: float,
                   substeps: int) -> bool:
    """``substeps`` RK4 steps of ``h`` s on ``qv`` = (q, dq) (2, n), in place; ``par`` from
    :func:`integrator_params`. False, with ``qv`` untouched, if any sub-step starts within reach
    of a joint limit (where the reference switches to its joint-stop path)."""
    n = qv.shape[1]
    b = par[n + 1]
    fc = par[n + 2]
    q_min = par[n + 3]
    q_max = par[n + 4]
    inv = par[n + 5, 0]
    joint_stops = par[n + 5, 1] != 0.0
    ws = np.empty((n + 1, 112))
    w = np.empty((11, n))
    q0, v0, f, a1, a2, a3, a4, x, v2, v3, v4 = (w[0], w[1], w[2], w[3], w[4], w[5], w[6],
                                                w[7], w[8], w[9], w[10])
    for j in range(n):
        q0[j] = qv[0, j]
        v0[j] = qv[1, j]
    half = 0.5 * h
    sixth = h / 6.0
    for _ in range(substeps):
        if joint_stops:
            for j in range(n):
                reach = abs(v0[j]) * h + 0.01
                if q0[j] - q_min[j] < reach or q_max[j] - q0[j] < reach:
                    return False
        _acc(par, q0, v0, tau, b, fc, inv, f, a1, ws)
        for j in range(n):
            v2[j] = v0[j] + half * a1[j]
            x[j] = q0[j] + half * v0[j]
        _acc(par, x, v2, tau, b, fc, inv, f, a2, ws)
        for j in range(n):
            v3[j] = v0[j] + half * a2[j]
            x[j] = q0[j] + half * v2[j]
        _acc(par, x, v3, tau, b, fc, inv, f, a3, ws)
        for j in range(n):
            v4[j] = v0[j] + h * a3[j]
            x[j] = q0[j] + h * v3[j]
        _acc(par, x, v4, tau, b, fc, inv, f, a4, ws)
        for j in range(n):
            qn = q0[j] + sixth * (v0[j] + 2.0 * (v2[j] + v3[j]) + v4[j])
            v0[j] = v0[j] + sixth * (a1[j] + 2.0 * (a2[j] + a3[j]) + a4[j])
            q0[j] = qn
    for j in range(n):
        qv[0, j] = q0[j]
        qv[1, j] = v0[j]
    return True



@njit(cache=True, nogil=True)
def fatigue_step(target_load: np.ndarray, m_r: np.ndarray, m_a: np.ndarray, m_f: np.ndarray,
                 fatigue_rate: np.ndarray, recovery_rate: np.ndarray, ld: float, lr: float,
                 n_sub: int, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """New ``(M_R, M_A, M_F)`` after ``n_sub`` Euler sub-steps of ``h`` s (inputs untouched)."""
    n = m_a.shape[0]
    out_r = np.empty(n)
    out_a = np.empty(n)
    out_f = np.empty(n)
    for j in range(n):
        tl = target_load[j]
        if tl < 0.0:
            tl = 0.0
        if tl > 1.0:
            tl = 1.0
        r_, a_, f_ = m_r[j], m_a[j], m_f[j]
        fr, rr = fatigue_rate[j], recovery_rate[j]
        for k in range(n_sub):
            gap = tl - a_
            lo = gap if (gap <= r_ or gap != gap) else r_  # np.minimum: NaN wins
            c = lo * ld if ld == lr else (ld * lo if gap > 0.0 else lr * gap)
            fa = fr * a_
            rf = rr * f_
            a_ = a_ + h * (c - fa)
            if k + 1 < n_sub:
                r_ = r_ + h * (rf - c)
            f_ = f_ + h * (fa - rf)
        if a_ < 0.0:
            a_ = 0.0
        if a_ > 1.0:
            a_ = 1.0
        if f_ < 0.0:
            f_ = 0.0
        if f_ > 1.0:
            f_ = 1.0
        rest = 1.0 - a_ - f_
        if rest < 0.0:
            rest = 0.0
        out_r[j] = rest
        out_a[j] = a_
        out_f[j] = f_
    return out_r, out_a, out_f

def warm() -> None:
    """Load (or compile, the first time on a machine) every kernel of this module."""
    from hardware.wam.model import NOMINAL_Q, WamModel

    model = WamModel()
    par = integrator_params(model.pin_model, np.zeros(4), np.zeros(4), 1.0, True,
                            np.full(4, -10.0), np.full(4, 10.0))
    rk4_free_steps(par, np.array([NOMINAL_Q, np.zeros(4)], dtype=float), np.zeros(4), 1e-3, 1)
    rk4_free_steps_from(par, np.array(NOMINAL_Q, dtype=float), np.zeros(4), np.zeros(4), 1e-3, 1,
                        np.empty((2, 4)))
    rk4_free_steps_force(par, np.array(NOMINAL_Q, dtype=float), np.zeros(4), np.zeros(4),
                         np.zeros(3), np.zeros((3, 4)), 1e-3, 1, np.empty((2, 4)), np.empty(4))
    ee = ee_point(model.pin_model, model.ee_frame_id)
    rk4_free_steps_kin(par, ee, np.array(NOMINAL_Q, dtype=float), np.zeros(4), np.zeros(4),
                       np.zeros(3), np.zeros((3, 4)), 1e-3, 1, np.empty((2, 4)), np.empty(4),
                       np.empty(18))
    forward_dynamics(chain_params(model.pin_model), np.zeros(4), np.zeros(4), np.zeros(4),
                     np.empty(4), *workspace(4))
    articulated_dynamics(chain_params(model.pin_model), np.zeros(4), np.zeros(4), np.zeros(4),
                         np.empty(4), aba_workspace(4))
    one = np.ones(2)
    fatigue_step(one, one, one, one, one, one, 1.0, 1.0, 1, 0.1)
