"""The fast path: the same closed loop as :func:`sulpes.scenarios.run_scenario`, compiled.

The readable path (``SeaPlant`` + a ``Controller`` object + ``simulate``) spends ~270 µs per
step in small NumPy operations.  Here the controller's per-sample math and the RK4 bookkeeping
are numba kernels working in preallocated buffers; the link dynamics stay Pinocchio's (four
``pin.aba`` calls per step from Python, the floor of any URDF-generic loop).  The result is
the same :class:`~sulpes.simulate.SimulationResult`, equal to the readable path to rounding
(``tests/test_fast.py`` compares them to 1e-9 over a 1 s run).

Scope: the paper's controllers (``uppac``, ``nnsmc``, ``blftc``) on any robot, with sensor
noise, the patient's activity and tremor, control period = plant step; no supervisor or fault
injection (use the readable path for those).  Install the ``fast`` extra (numba).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin

from sulpes.controllers import Blftc, NnSmc, Uppac
from sulpes.controllers.base import Controller
from sulpes.errors import ConfigError, SulpesError
from sulpes.plant import PlantState, SeaPlant, droop_equilibrium
from sulpes.robot import Robot
from sulpes.scenarios import Scenario, make_controller, plant_times
from sulpes.signals import Command, Measurement, Reference
from sulpes.simulate import SimulationResult, run_metadata
from sulpes.task import JointTrajectory, solve_joint_trajectory

__all__ = ["FAST_CONTROLLERS", "FastController", "run_fast", "numba_available"]

FAST_CONTROLLERS = ("uppac", "nnsmc", "blftc")

njit: Any
try:
    from numba import njit
except ImportError:  # pragma: no cover - exercised only without the extra
    njit = None


def numba_available() -> bool:
    """Whether the ``fast`` extra (numba) is installed."""
    return njit is not None


def _require_numba() -> None:
    if njit is None:
        raise SulpesError("the fast path needs numba: pip install 'sulpes[fast]'")


_jit = njit(cache=True) if njit is not None else (lambda function: function)
"""numba's compiler (cached on disk) when the ``fast`` extra is installed."""

@_jit
def outer(tau_r, theta_l, dtheta_l, theta_d, dtheta_d, k_a, b_a, k_s, b_s, decay, st,
          dt, theta_r, dtheta_r, ddtheta_r):
    # st: [0] first flag, then deflection (n) and previous θ̇_r (n)
    n = theta_l.shape[0]
    for i in range(n):
        tau_r[i] = k_a[i] * (theta_d[i] - theta_l[i]) + b_a[i] * (dtheta_d[i] - dtheta_l[i])
    first = st[0] == 0.0
    for i in range(n):
        if first:
            st[1 + i] = tau_r[i] / k_s[i]
        deflection = st[1 + i]
        ddef = (tau_r[i] - k_s[i] * deflection) / b_s[i]
        theta_r[i] = theta_l[i] + deflection
        dtheta_r[i] = dtheta_l[i] + ddef
        prev = dtheta_r[i] if first else st[1 + n + i]
        ddtheta_r[i] = (dtheta_r[i] - prev) / dt
        st[1 + i] = decay[i] * deflection + (1.0 - decay[i]) * tau_r[i] / k_s[i]
        st[1 + n + i] = dtheta_r[i]
    st[0] = 1.0

@_jit
def reference(theta_l, dtheta_l, theta_d, dtheta_d, k_a, b_a, k_s, b_s, decay, ost, dt):
    # The outer loop's τ_r and motor reference θ_r, θ̇_r, θ̈_r, as new arrays.
    n = theta_l.shape[0]
    tau_r, yd, dyd, ddyd = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    outer(tau_r, theta_l, dtheta_l, theta_d, dtheta_d, k_a, b_a, k_s, b_s, decay, ost, dt,
          yd, dyd, ddyd)
    return tau_r, yd, dyd, ddyd


@_jit
def tde_estimate(tde, i, dy, applied, use_feedback, alpha, dt):
    # F̂ of (10) for joint i; tde = [has previous, ẏ_{k-1} (n), u_{k-1} (n)].  Returns
    # (F̂, u_{k-1}); the drive's report replaces u_{k-1} when feedback is on.
    n = (tde.shape[0] - 1) // 2
    has_prev = tde[0] != 0.0
    if use_feedback and has_prev:
        tde[1 + n + i] = applied
    prev_v = tde[1 + i] if has_prev else dy
    u_prev = tde[1 + n + i] if has_prev else 0.0
    return (dy - prev_v) / dt - alpha * u_prev, u_prev


@_jit
def tde_commit(tde, dy, u):
    # Remember ẏ_k and u_k for the next sample.
    n = dy.shape[0]
    for i in range(n):
        tde[1 + i] = dy[i]
        tde[1 + n + i] = u[i]
    tde[0] = 1.0


@_jit
def feedforward(mode, gain, state, i, ddyd):
    # The baselines' ÿ_d feed-forward: none (0), raw (1) or first-order low-pass (2).
    if mode == 0:
        return 0.0
    if mode == 1:
        return ddyd
    state[i] = state[i] + gain * (ddyd - state[i])
    return state[i]


@_jit
def rbf(x, scales, centers, width_sq, q):
    nodes, d = centers.shape
    for j in range(nodes):
        acc = 0.0
        for m in range(d):
            diff = x[m] / scales[m] - centers[j, m]
            acc += diff * diff
        q[j] = math.exp(-acc / width_sq)

@_jit
def uppac(t, y, dy, theta_l, dtheta_l, theta_d, dtheta_d, applied, use_feedback, dt,
          p, fun, lens, k_a, b_a, k_s, b_s, decay, ost, zeta1, zeta2, tde, guards,
          rbf1_s, rbf1_c, rbf1_w, rbf2_s, rbf2_c, rbf2_w, u, diag):
    # p rows: alpha, c1, c2, lambda1, lambda2, leak1, leak2; p[7, 0]: young, p[7, 1]: eps
    n = y.shape[0]
    tau_r, yd, dyd, ddyd = reference(theta_l, dtheta_l, theta_d, dtheta_d, k_a, b_a, k_s, b_s,
                                     decay, ost, dt)
    young = p[7, 0] != 0.0
    eps = p[7, 1]
    nodes = zeta1.shape[1]
    x1 = np.empty(6)
    x2 = np.empty(17)
    q1 = np.empty(nodes)
    q2 = np.empty(nodes)
    for i in range(n):
        l0, lf, u0, uf, kl, ku = fun[0, i], fun[1, i], fun[2, i], fun[3, i], fun[4, i], \
            fun[5, i]
        el = math.exp(-kl * t)
        eu = math.exp(-ku * t)
        dl_ = (l0 - lf) * el
        du_ = (u0 - uf) * eu
        lower = dl_ + lf
        dlower = -kl * dl_
        ddlower = kl * kl * dl_
        upper = du_ + uf
        dupper = -ku * du_
        ddupper = ku * ku * du_
        z1_raw = y[i] - yd[i]
        z1 = min(max(z1_raw, -(1 - eps) * lower), (1 - eps) * upper)
        if z1 != z1_raw:
            guards[0] += 1
        total = lower + upper
        k1 = total ** 2 / ((lower + z1) * (upper - z1))
        b1 = (upper - z1) / total * dlower - (lower + z1) / total * dupper
        x1[0], x1[1], x1[2], x1[3], x1[4], x1[5] = y[i], yd[i], lower, dlower, upper, dupper
        rbf(x1, rbf1_s, rbf1_c, rbf1_w, q1)
        nn1 = 0.0
        for j in range(nodes):
            nn1 += zeta1[i, j] * q1[j]
        a = dyd[i] - b1 - p[1, i] * z1 - nn1
        if young:
            a = a - 0.5 * z1 * k1
        amp, scale, lim = lens[0, i], lens[1, i], lens[2, i]
        arg = scale * z1
        if abs(arg) > lim:
            guards[1] += 1
            arg = min(max(arg, -lim), lim)
        mu = amp * math.cos(arg)
        dmu_dz = -amp * scale * math.sin(arg)
        dmu = dmu_dz * (dy[i] - dyd[i])
        limit = (1 - eps) * mu
        dy_g = min(max(dy[i], -limit), limit)
        a_g = min(max(a, -limit), limit)
        if dy_g != dy[i]:
            guards[2] += 1
        if a_g != a:
            guards[3] += 1
        z2 = dy_g - a_g
        k2 = (mu + mu) ** 2 / ((mu + dy_g) * (mu - dy_g))
        b2 = (mu - dy_g) / (mu + mu) * dmu - (mu + dy_g) / (mu + mu) * dmu
        f_hat, u_prev = tde_estimate(tde, i, dy[i], applied[i], use_feedback, p[0, i], dt)
        vals = (y[i], dy[i], yd[i], dyd[i], ddyd[i], lower, dlower, ddlower, upper, dupper,
                ddupper, mu, dmu, mu, dmu, nn1, u_prev)
        for m in range(17):
            x2[m] = vals[m]
        rbf(x2, rbf2_s, rbf2_c, rbf2_w, q2)
        nn2 = 0.0
        for j in range(nodes):
            nn2 += zeta2[i, j] * q2[j]
        v = -f_hat - b2 - p[2, i] * z2 - nn2 - z1 * k1 / k2
        if young:
            v = v - 0.5 * z2 * k2
        u[i] = v / p[0, i]
        s1 = 0.0
        s2 = 0.0
        for j in range(nodes):
            zeta1[i, j] += dt * p[3, i] * (z1 * k1 * q1[j] - p[5, i] * zeta1[i, j])
            zeta2[i, j] += dt * p[4, i] * (z2 * k2 * q2[j] - p[6, i] * zeta2[i, j])
            s1 += zeta1[i, j]
            s2 += zeta2[i, j]
        diag[0, i], diag[1, i], diag[2, i], diag[3, i] = yd[i], dyd[i], ddyd[i], z1_raw
        diag[4, i], diag[5, i], diag[6, i], diag[7, i] = z2, a, mu, lower
        diag[8, i], diag[9, i], diag[10, i], diag[11, i] = upper, k1, k2, f_hat
        diag[12, i], diag[13, i], diag[14, i] = s1, s2, tau_r[i]
    tde_commit(tde, dy, u)

@_jit
def nnsmc(y, dy, theta_l, dtheta_l, theta_d, dtheta_d, dt, p, ff_mode, ff_gain, ff_state,
          k_a, b_a, k_s, b_s, decay, ost, weights, rbf_s, rbf_c, rbf_w, u, diag):
    # p rows: alpha, r1, r2, r3
    n = y.shape[0]
    tau_r, yd, dyd, ddyd = reference(theta_l, dtheta_l, theta_d, dtheta_d, k_a, b_a, k_s, b_s,
                                     decay, ost, dt)
    nodes = weights.shape[1]
    x = np.empty(5)
    q = np.empty(nodes)
    for i in range(n):
        e = y[i] - yd[i]
        de = dy[i] - dyd[i]
        s = de + p[1, i] * e
        x[0], x[1], x[2], x[3], x[4] = y[i], dy[i], yd[i], dyd[i], ddyd[i]
        rbf(x, rbf_s, rbf_c, rbf_w, q)
        nn = 0.0
        for j in range(nodes):
            nn += weights[i, j] * q[j]
        ff = feedforward(ff_mode, ff_gain, ff_state, i, ddyd[i])
        u[i] = (ff - p[1, i] * de - p[2, i] * s - nn) / p[0, i]
        total = 0.0
        for j in range(nodes):
            weights[i, j] += dt * p[3, i] * s * q[j]
            total += weights[i, j]
        diag[0, i], diag[1, i], diag[2, i], diag[3, i] = yd[i], dyd[i], ddyd[i], e
        diag[4, i], diag[5, i], diag[6, i] = s, total, tau_r[i]

@_jit
def blftc(y, dy, theta_l, dtheta_l, theta_d, dtheta_d, applied, use_feedback, dt, p,
          alpha1_dot, ff_mode, ff_gain, ff_state, eps, k_a, b_a, k_s, b_s, decay, ost, tde,
          guards, u, diag):
    # p rows: alpha, bound, k1, k2
    n = y.shape[0]
    tau_r, yd, dyd, ddyd = reference(theta_l, dtheta_l, theta_d, dtheta_d, k_a, b_a, k_s, b_s,
                                     decay, ost, dt)
    for i in range(n):
        e1_raw = y[i] - yd[i]
        limit = (1 - eps) * p[1, i]
        e1 = min(max(e1_raw, -limit), limit)
        if e1 != e1_raw:
            guards[0] += 1
        alpha1 = dyd[i] - p[2, i] * e1
        e2 = dy[i] - alpha1
        f_hat = tde_estimate(tde, i, dy[i], applied[i], use_feedback, p[0, i], dt)[0]
        v = -f_hat - p[3, i] * e2 - e1 / (p[1, i] ** 2 - e1 * e1)
        if alpha1_dot:
            ff = feedforward(ff_mode, ff_gain, ff_state, i, ddyd[i])
            v = v + ff - p[2, i] * (dy[i] - dyd[i])
        u[i] = v / p[0, i]
        diag[0, i], diag[1, i], diag[2, i], diag[3, i] = yd[i], dyd[i], ddyd[i], e1_raw
        diag[4, i], diag[5, i], diag[6, i] = e2, f_hat, tau_r[i]
    tde_commit(tde, dy, u)

@_jit
def measure(i, w, draws, k_s, b_s, log, meas, accel, h, tau):
    # Finish the previous step's RK4 (its last acceleration is in ``accel``), then log the
    # true state (rows 0-3) and the noisy measurement (meas, and log rows 4-8).
    n = k_s.shape[0]
    if i > 0:
        stage(4, h, w, accel, 0, np.zeros(1), np.zeros((3, 1, n)), np.zeros((6, n)), tau)
    x = w[0]
    for m in range(n):
        ql, vl, qm, vm = x[m], x[n + m], x[2 * n + m], x[3 * n + m]
        log[0, i, m], log[1, i, m], log[2, i, m], log[3, i, m] = ql, vl, qm, vm
        mql = ql + draws[i, 0, m]
        mqm = qm + draws[i, 1, m]
        mvl = vl + draws[i, 2, m]
        mvm = vm + draws[i, 3, m]
        meas[0, m], meas[1, m], meas[2, m], meas[3, m] = mql, mvl, mqm, mvm
        meas[4, m] = k_s[m] * (mqm - mql) + b_s[m] * (mvm - mvl)
        log[4, i, m], log[5, i, m], log[6, i, m], log[7, i, m] = mql, mvl, mqm, mvm
        log[8, i, m] = meas[4, m]


@_jit
def record(i, j, w, u, limit, tau, kp, pat, const, diag, diag_log, guards, guard_log, log, h,
           accel):
    # Saturate and log the command, the patient torque and the controller's signals, then
    # prepare RK4's first stage.
    # pat: θ_d, θ̇_d, tremor on the half-step grid; const rows: K_p, B_p, K_s, B_s, B_m, J_m.
    n = u.shape[0]
    x = w[0]
    for m in range(n):
        tau[m] = min(max(u[m], -limit[m]), limit[m])
        log[12, i, m], log[13, i, m] = u[m], tau[m]
        ql, vl = x[m], x[n + m]
        log[15, i, m] = kp[j] * (const[0, m] * (pat[0, j, m] - ql) + const[1, m]
                                 * (pat[1, j, m] - vl)) + pat[2, j, m]
        log[14, i, m] = diag[diag.shape[0] - 1, m]
        for r in range(diag.shape[0] - 1):
            diag_log[r, i, m] = diag[r, m]
    total = 0
    for g in range(guards.shape[0]):
        total += guards[g]
    guard_log[i] = total
    stage(0, h, w, accel, j, kp, pat, const, tau)


@_jit
def stage(s, h, w, accel, index, kp, pat, const, tau_m):
    # w rows: 0 the state x = [θ_l, θ̇_l, θ_m, θ̇_m], 1-4 RK4's k1-k4, 5 the stage state,
    # 6 the stage's link torque τ_s + τ_p (first n entries).  Store the link acceleration of
    # stage s-1 (from pin.aba), then prepare stage s for the next pin.aba (s = 4: finish).
    n = tau_m.shape[0]
    if s > 0:
        for m in range(n):
            w[s, n + m] = accel[m]
    if s == 4:
        step = h / 6.0
        for m in range(4 * n):
            w[0, m] = w[0, m] + step * (w[1, m] + 2.0 * w[2, m] + 2.0 * w[3, m] + w[4, m])
        return
    c = 0.0 if s == 0 else (0.5 if s < 3 else 1.0)
    for m in range(4 * n):
        w[5, m] = w[0, m] + c * h * w[s, m] if s > 0 else w[0, m]
    for m in range(n):
        ql, vl, qm, vm = w[5, m], w[5, n + m], w[5, 2 * n + m], w[5, 3 * n + m]
        tau_s = const[2, m] * (qm - ql) + const[3, m] * (vm - vl)
        w[6, m] = tau_s + kp[index] * (const[0, m] * (pat[0, index, m] - ql)
                                       + const[1, m] * (pat[1, index, m] - vl)) \
            + pat[2, index, m]
        w[s + 1, m] = vl
        w[s + 1, 2 * n + m] = vm
        w[s + 1, 3 * n + m] = (tau_m[m] - const[4, m] * vm - tau_s) / const[5, m]


@_jit
def uppac_packed(t, meas, theta_d, dtheta_d, applied, dt, pp, op, ost, z, tde, guards, r1,
                 r2, u, diag):
    # pp rows 0-7: gains (see uppac), 8-13: funnel, 14-16: lens, 17: [feedback, w1, w2]
    uppac(t, meas[2], meas[3], meas[0], meas[1], theta_d, dtheta_d, applied,
          pp[17, 0] != 0.0, dt, pp[0:8], pp[8:14], pp[14:17], op[0], op[1], op[2], op[3],
          op[4], ost, z[0], z[1], tde, guards, r1[0], r1[1:], pp[17, 1], r2[0], r2[1:],
          pp[17, 2], u, diag)

@_jit
def nnsmc_packed(meas, theta_d, dtheta_d, dt, p, ff, ff_state, op, ost, weights, r, u,
                 diag):
    nnsmc(meas[2], meas[3], meas[0], meas[1], theta_d, dtheta_d, dt, p, int(ff[0]), ff[1],
          ff_state, op[0], op[1], op[2], op[3], op[4], ost, weights, r[0], r[1:], ff[2], u,
          diag)

@_jit
def blftc_packed(meas, theta_d, dtheta_d, applied, dt, p, ff, ff_state, op, ost, tde,
                 guards, u, diag):
    blftc(meas[2], meas[3], meas[0], meas[1], theta_d, dtheta_d, applied, ff[3] != 0.0, dt,
          p, ff[4] != 0.0, int(ff[0]), ff[1], ff_state, ff[2], op[0], op[1], op[2], op[3],
          op[4], ost, tde, guards, u, diag)


_KERNELS = {"uppac": uppac_packed, "nnsmc": nnsmc_packed, "blftc": blftc_packed,
            "stage": stage, "measure": measure, "record": record}


def _kernels() -> dict[str, Any]:
    """The compiled kernels (numba compiles each on its first call, then caches it)."""
    _require_numba()
    return _KERNELS


_UPPAC_DIAG = ("theta_r", "dtheta_r", "ddtheta_r", "z1", "z2", "virtual_control", "mu_x",
               "mu_zl", "mu_zu", "K1", "K2", "F_hat", "zeta1_sum", "zeta2_sum")
_NNSMC_DIAG = ("theta_r", "dtheta_r", "ddtheta_r", "z1", "s", "weights_sum")
_BLFTC_DIAG = ("theta_r", "dtheta_r", "ddtheta_r", "z1", "e2", "F_hat")


def _feedforward_code(params: Any, dt: float) -> tuple[float, float]:
    """A baseline's ÿ_d feed-forward as the kernels take it: (mode index, low-pass gain)."""
    return (float(("none", "raw", "lowpass").index(params.feedforward)),
            1.0 - math.exp(-dt / params.feedforward_time_constant))


class _FastStep:
    """One compiled controller with its buffers, packed into few arrays (numba's call cost
    grows with the number of arguments): ``__call__`` computes u for one sample."""

    def __init__(self, controller: Controller, dt: float) -> None:
        k = _kernels()
        self.name = controller.name
        self.dt = dt
        self.n = n = controller.n  # type: ignore[attr-defined]
        self.u = np.zeros(n)
        self.diag_names: tuple[str, ...]
        self.args: tuple[Any, ...]
        self.kernel: Any
        o = controller.outer  # type: ignore[attr-defined]
        op = np.vstack([o.k_a, o.b_a, o.k_s, o.b_s, np.exp(-o.k_s * dt / o.b_s)])
        ost = np.zeros(1 + 2 * n)
        self.kernel = k[controller.name] if controller.name in FAST_CONTROLLERS else None
        if isinstance(controller, Uppac):
            c = controller
            self.diag_names = _UPPAC_DIAG
            pp = np.zeros((18, max(n, 3)))  # row 17 holds three scalars whatever n is
            f = c.funnel
            pp[:17, :n] = np.vstack([c.alpha, c.c1, c.c2, c.lambda1, c.lambda2, c.leakage1,
                                     c.leakage2, np.zeros(n), f.l0, f.lf, f.u0, f.uf, f.kl,
                                     f.ku, c.lens.amplitude, c.lens.scale,
                                     np.full(n, c.lens.argument_limit)])
            pp[7, 0] = 1.0 if c.params.young_terms else 0.0
            pp[7, 1] = c.params.guard_margin
            pp[17, 0] = 1.0 if c.params.drive_feedback else 0.0
            pp[17, 1], pp[17, 2] = c.rbf1.width_squared, c.rbf2.width_squared
            self.guards = np.zeros(4, dtype=np.int64)
            r1 = np.vstack([c.rbf1.scales, c.rbf1.centers])
            r2 = np.vstack([c.rbf2.scales, c.rbf2.centers])
            self.args = (dt, pp, op, ost, np.zeros((2, n, c.params.rbf_nodes)),
                         np.zeros(1 + 2 * n), self.guards, r1, r2)
        elif isinstance(controller, NnSmc):
            c2 = controller
            self.diag_names = _NNSMC_DIAG
            p = np.vstack([c2.alpha, c2.r1, c2.r2, c2.r3])
            ff = np.array([*_feedforward_code(c2.params, dt), c2.rbf.width_squared])
            self.guards = np.zeros(1, dtype=np.int64)
            self.args = (dt, p, ff, np.zeros(n), op, ost, np.zeros((n, c2.params.rbf_nodes)),
                         np.vstack([c2.rbf.scales, c2.rbf.centers]))
        elif isinstance(controller, Blftc):
            c3 = controller
            self.diag_names = _BLFTC_DIAG
            p = np.vstack([c3.alpha, c3.bound, c3.k1, c3.k2])
            ff = np.array([*_feedforward_code(c3.params, dt), c3.params.guard_margin,
                           1.0 if c3.params.drive_feedback else 0.0,
                           1.0 if c3.params.alpha1_dot else 0.0])
            self.guards = np.zeros(1, dtype=np.int64)
            self.args = (dt, p, ff, np.zeros(n), op, ost, np.zeros(1 + 2 * n), self.guards)
        else:
            raise ConfigError("controller", controller.name,
                              f"the fast path runs {', '.join(FAST_CONTROLLERS)}")
        self.diag = np.zeros((len(self.diag_names) + 1, n))

    def __call__(self, t: float, meas: np.ndarray, theta_d: np.ndarray, dtheta_d: np.ndarray,
                 applied: np.ndarray) -> np.ndarray:
        """u for one sample; ``meas`` rows: θ_l, θ̇_l, θ_m, θ̇_m, τ_s."""
        if self.name == "uppac":
            self.kernel(t, meas, theta_d, dtheta_d, applied, *self.args, self.u, self.diag)
        elif self.name == "nnsmc":
            self.kernel(meas, theta_d, dtheta_d, *self.args, self.u, self.diag)
        else:
            self.kernel(meas, theta_d, dtheta_d, applied, *self.args, self.u, self.diag)
        return self.u


def run_fast(robot: Robot, scenario: Scenario, controller: str,
             trajectory: JointTrajectory | None = None, *,
             observer: Callable[[int, PlantState], None] | None = None) -> SimulationResult:
    """The fast path of :func:`~sulpes.scenarios.run_scenario` (same result to rounding).

    ``observer`` (a live viewer) is called with a copy of each sample's true state, as in
    :func:`~sulpes.simulate.simulate`; it cannot change the run.

    Raises:
        SulpesError: numba is not installed.
        ConfigError: The controller has no fast path.
    """
    _require_numba()
    if controller not in FAST_CONTROLLERS:
        raise ConfigError("controller", controller,
                          f"the fast path runs {', '.join(FAST_CONTROLLERS)}")
    kernels = _kernels()
    h = scenario.dt
    times = plant_times(scenario)
    if trajectory is None:
        trajectory = solve_joint_trajectory(robot, scenario.task, times)
    n = robot.nq
    samples = len(times) - 1
    state = droop_equilibrium(robot, trajectory.reference(0),
                              impedance_stiffness=scenario.admittance.impedance_stiffness,
                              offset=np.asarray(scenario.initial_offset, dtype=float))
    SeaPlant(robot, state, h)  # validates the step against RK4 stability, as the plant does
    ctrl = make_controller(scenario, controller, n)
    step = _FastStep(ctrl, h)

    # The patient on the half-step grid: θ_d, θ̇_d, k_p(t) and tremor(t).
    theta_mid, dtheta_mid = trajectory.midpoints()
    half = 2 * len(trajectory) - 1
    theta_h = np.empty((half, n))
    dtheta_h = np.empty((half, n))
    theta_h[0::2], theta_h[1::2] = trajectory.theta, theta_mid
    dtheta_h[0::2], dtheta_h[1::2] = trajectory.dtheta, dtheta_mid
    t_half = 0.5 * h * np.arange(half)
    patient = scenario.patient
    kp = np.array([patient.activity(float(t)) for t in t_half])
    tremor = np.zeros((half, n)) if patient.tremor is None else \
        np.array([patient.tremor(float(t)) for t in t_half])
    k_pat = np.asarray(patient.stiffness, dtype=float)
    b_pat = np.asarray(patient.damping, dtype=float)

    # Sensor noise, drawn in the same order as SeaPlant.measure: θ_l, θ_m, θ̇_l, θ̇_m.
    noise = scenario.noise
    draws = np.zeros((samples, 4, n))
    if noise is not None and noise.enabled:
        rng = np.random.default_rng(scenario.seed)
        count = 4 if noise.on_velocity else 2
        draws[:, :count] = np.clip(rng.normal(0.0, noise.angle_std, (samples, count, n)),
                                   -noise.clip, noise.clip)

    k_s, b_s = robot.spring_stiffness, robot.spring_damping
    j_m, b_m, limit = robot.motor_inertia, robot.motor_damping, robot.torque_limit
    model, data = robot.model, robot.model.createData()
    x = state.as_vector()
    names = ("theta_link", "dtheta_link", "theta_motor", "dtheta_motor", "meas_theta_link",
             "meas_dtheta_link", "meas_theta_motor", "meas_dtheta_motor", "meas_spring_torque",
             "theta_d", "dtheta_d", "ddtheta_d", "motor_torque_cmd", "motor_torque",
             "assist_torque_ref", "patient_torque")
    log = np.empty((len(names), samples, n))
    diag_log = np.empty((len(step.diag_names), samples, n))
    guard_log = np.empty(samples)
    tau = np.zeros(n)
    meas = np.empty((5, n))
    accel = np.zeros(n)
    measure, record, stage = kernels["measure"], kernels["record"], kernels["stage"]
    aba = pin.aba
    theta_d, dtheta_d = trajectory.theta, trajectory.dtheta
    pat = np.stack([theta_h, dtheta_h, tremor])
    const = np.vstack([k_pat, b_pat, k_s, b_s, b_m, j_m])
    work = np.zeros((7, 4 * n))
    work[0] = x
    q_stage, v_stage, tau_link = work[5, :n], work[5, n:2 * n], work[6, :n]
    started = time.perf_counter()
    kernel, args, guards, diag, u = step.kernel, step.args, step.guards, step.diag, step.u
    applied, spare = tau, np.zeros(n)
    for i in range(samples):
        j = 2 * i
        measure(i, work, draws, k_s, b_s, log, meas, accel, h, tau)
        if observer is not None:
            observer(i, PlantState.from_vector(work[0]))
        applied, tau = tau, spare  # the torque applied over the last step is the feedback
        spare = applied
        if step.name == "uppac":
            kernel(i * h, meas, theta_d[i], dtheta_d[i], applied, *args, u, diag)
        elif step.name == "nnsmc":
            kernel(meas, theta_d[i], dtheta_d[i], *args, u, diag)
        else:
            kernel(meas, theta_d[i], dtheta_d[i], applied, *args, u, diag)
        record(i, j, work, u, limit, tau, kp, pat, const, diag, diag_log, guards, guard_log,
               log, h, accel)
        accel = aba(model, data, q_stage, v_stage, tau_link)
        stage(1, h, work, accel, j + 1, kp, pat, const, tau)
        accel = aba(model, data, q_stage, v_stage, tau_link)
        stage(2, h, work, accel, j + 1, kp, pat, const, tau)
        accel = aba(model, data, q_stage, v_stage, tau_link)
        stage(3, h, work, accel, j + 2, kp, pat, const, tau)
        accel = aba(model, data, q_stage, v_stage, tau_link)
    stage(4, h, work, accel, 0, kp, pat, const, tau)
    wall = time.perf_counter() - started
    log_dict = {name: log[k] for k, name in enumerate(names)}
    log_dict["theta_d"] = trajectory.theta[:samples].copy()
    log_dict["dtheta_d"] = trajectory.dtheta[:samples].copy()
    log_dict["ddtheta_d"] = trajectory.ddtheta[:samples].copy()
    t = times[:samples]
    log_dict["spring_torque"] = k_s * (log_dict["theta_motor"] - log_dict["theta_link"]) + b_s * (
        log_dict["dtheta_motor"] - log_dict["dtheta_link"])
    diag_arrays = {name: diag_log[k] for k, name in enumerate(step.diag_names)}
    diagnostics: dict[str, np.ndarray] = dict(diag_arrays)
    diagnostics["guard_events"] = guard_log
    metadata = run_metadata(
        robot, ctrl, task=scenario.task, patient=scenario.patient, noise=scenario.noise,
        seed=scenario.seed, duration=scenario.duration, plant_dt=h, control_period=h,
        initial_state=state, wall_time=wall,
        extra={"fast_path": True,
               "scenario": {"case": scenario.case, "description": scenario.description,
                            "initial_offset": np.asarray(scenario.initial_offset).tolist()}})
    p_endpoint = np.array([robot.end_effector_position(q) for q in log_dict["theta_link"]])
    return SimulationResult(t=t, p_desired=scenario.task.position(t), p_endpoint=p_endpoint,
                            diagnostics=diagnostics, metadata=metadata, **log_dict)


class FastController(Controller):
    """A paper controller, compiled: the :class:`~sulpes.controllers.Controller` interface and
    the numbers of its readable twin (to rounding), at a few microseconds per step.

    Args:
        controller: The readable controller (:class:`~sulpes.controllers.Uppac`,
            :class:`~sulpes.controllers.NnSmc` or :class:`~sulpes.controllers.Blftc`) whose
            parameters it takes.
        dt: The control period it will be stepped at [s] (fixed: the kernels precompute it).
        diagnostics: Return the internal signals (θ_r, z₁, …) with each command; the metrics
            need them, a hardware loop need not pay for them.
    """

    def __init__(self, controller: Controller, dt: float, *, diagnostics: bool = True) -> None:
        _require_numba()
        self.readable = controller
        self.name = controller.name
        self.params = getattr(controller, "params", None)
        self.dt = float(dt)
        self.diagnostics = diagnostics
        self.reset()

    def reset(self) -> None:
        self._step = _FastStep(self.readable, self.dt)
        n = self._step.n
        self._meas = np.empty((5, n))
        self._t0: float | None = None

    def step(self, measurement: Measurement, reference: Reference, dt: float) -> Command:
        if abs(dt - self.dt) > 1e-15 * max(dt, 1.0):
            raise ConfigError("dt", dt, f"this compiled controller runs at {self.dt:g} s")
        if self._t0 is None:
            self._t0 = measurement.t
        meas = self._meas
        meas[0], meas[1] = measurement.theta_link, measurement.dtheta_link
        meas[2], meas[3] = measurement.theta_motor, measurement.dtheta_motor
        meas[4] = measurement.spring_torque
        # Without drive feedback the kernel's own previous command stands in (as readable).
        applied = measurement.applied_torque
        if applied is None:
            applied = self._step.u.copy()
        elif applied.dtype != np.float64:
            applied = applied.astype(np.float64)
        u = self._step(measurement.t - self._t0, meas, reference.theta, reference.dtheta,
                       applied)
        diag = self._step.diag
        if not self.diagnostics:
            return Command(motor_torque=u.copy(), assist_torque_ref=diag[-1].copy())
        return Command(motor_torque=u.copy(), assist_torque_ref=diag[-1].copy(),
                       diagnostics={name: diag[k].copy()
                                    for k, name in enumerate(self._step.diag_names)})
