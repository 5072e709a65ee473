"""Featherstone's articulated-body algorithm and forward kinematics, compiled, on two arrays.

The kernels of :mod:`sulpes.model.dynamics`: a model is its constants ``const`` (one row per joint,
columns ``C_*``) and a workspace ``work`` (one row per joint, columns ``W_*``, and a last row of
scratch, ``S_*``), so compiled code takes it as two arguments.  Spatial vectors follow
Pinocchio: motion ``[v; ω]``, force ``[f; n]``, each joint's quantities in its own frame.
:class:`sulpes.model.dynamics.CompiledDynamics` builds the arrays from a Pinocchio model and checks
these kernels against ``pin.aba`` and Pinocchio's kinematics before a run uses them.
"""

from __future__ import annotations

import math

from numba import carray, cfunc, types
from numba import config as _numba_config
from numba import njit as _numba_njit

from sulpes.jit import njit

__all__ = ["CONST_COLUMNS", "ENTRY_SIGNATURE", "PRISMATIC", "REVOLUTE", "WORK_COLUMNS", "aba",
           "aba_entry", "frame_positions"]

REVOLUTE, PRISMATIC = 0, 1
"""Joint kinds of :class:`CompiledDynamics`."""

# Columns of a joint's row of the constants (:attr:`CompiledDynamics.const`).
C_PARENT = 0       # the parent joint's row (−1: the fixed base)
C_KIND = 1         # REVOLUTE or PRISMATIC
C_AXIS = 2         # the unit axis in the joint's frame (3)
C_R0 = 5           # the joint's placement in its parent's frame: rotation (3×3, row-major)
C_P0 = 14          # ... and translation (3) [m]
C_INERTIA = 17     # the link's spatial inertia in the joint's frame (6×6, row-major)
C_ARMATURE = 53    # the joint's armature [kg·m²] (added to D, as Pinocchio's ABA does)
C_GRAVITY = 54     # the model's gravity, a spatial acceleration [v; ω] (6), on every row
CONST_COLUMNS = 60
# Columns of a joint's row of the workspace (:attr:`CompiledDynamics.work`).
W_ROT = 0          # liMi's rotation (3×3)
W_POS = 9          # liMi's translation (3)
W_VEL = 12         # the link's spatial velocity (6)
W_BIAS = 18        # its bias acceleration c = v × S q̇ (6)
W_IA = 24          # its articulated inertia (6×6)
W_PA = 60          # its articulated bias force (6)
W_U_VEC = 66       # U = IA S (6)
W_D = 72           # D = Sᵀ U + armature
W_U = 73           # u = τ − Sᵀ pA
W_ACC = 74         # the link's spatial acceleration (6)
WORK_COLUMNS = 80
# Columns of the workspace's last row, the scratch of one call.
S_BLOCKS = 0       # the rotated blocks of an inertia being moved to the parent (6×6)
S_SCRATCH = 36     # a 3×3 product
S_WORK = 45        # a force (6)


_inline = _numba_njit(inline="always", cache=True)
"""The helpers of :func:`aba`, inlined into it by numba (a call between compiled functions
passes every array field by field, which on a 2-joint arm costs more than the arithmetic)."""

# The helpers index the two arrays by joint row and named column; they never slice (a slice is
# a new array object in compiled code, and on a 2-joint arm making them costs more than the
# arithmetic).  R[r, c] of joint i is ws[i, W_ROT + 3 r + c], IA[r, c] is ws[i, W_IA + 6 r + c].


@_inline
def _placement(const, ws, q, i):  # type: ignore[no-untyped-def]
    """Joint ``i``'s frame in its parent's (Pinocchio's ``liMi``) into ``ws[i]``: the
    placement times the joint's motion by ``q[i]`` about (or along) its unit axis: Rodrigues'
    rotation for a revolute joint, a translation for a prismatic one."""
    x, y, z = const[i, C_AXIS], const[i, C_AXIS + 1], const[i, C_AXIS + 2]
    if const[i, C_KIND] == REVOLUTE:
        s, c = math.sin(q[i]), math.cos(q[i])
        t = 1.0 - c
        j00, j01, j02 = c + t * x * x, t * x * y - s * z, t * x * z + s * y
        j10, j11, j12 = t * x * y + s * z, c + t * y * y, t * y * z - s * x
        j20, j21, j22 = t * x * z - s * y, t * y * z + s * x, c + t * z * z
        for r in range(3):
            b0, b1, b2 = const[i, C_R0 + 3 * r], const[i, C_R0 + 3 * r + 1], \
                const[i, C_R0 + 3 * r + 2]
            ws[i, W_ROT + 3 * r] = b0 * j00 + b1 * j10 + b2 * j20
            ws[i, W_ROT + 3 * r + 1] = b0 * j01 + b1 * j11 + b2 * j21
            ws[i, W_ROT + 3 * r + 2] = b0 * j02 + b1 * j12 + b2 * j22
            ws[i, W_POS + r] = const[i, C_P0 + r]
    else:
        qi = q[i]
        for r in range(3):
            b0, b1, b2 = const[i, C_R0 + 3 * r], const[i, C_R0 + 3 * r + 1], \
                const[i, C_R0 + 3 * r + 2]
            ws[i, W_ROT + 3 * r], ws[i, W_ROT + 3 * r + 1], ws[i, W_ROT + 3 * r + 2] = b0, b1, b2
            ws[i, W_POS + r] = const[i, C_P0 + r] + (b0 * x + b1 * y + b2 * z) * qi


@_inline
def _act_inv(ws, i, m0, m1, m2, m3, m4, m5, col):  # type: ignore[no-untyped-def]
    """``ws[i, col:col+6]`` ← the parent's motion [v; ω] = (m0 … m5) seen in joint ``i``'s
    frame: [Rᵀ (v − p × ω); Rᵀ ω] (Pinocchio's ``liMi.actInv``)."""
    px, py, pz = ws[i, W_POS], ws[i, W_POS + 1], ws[i, W_POS + 2]
    e0 = m0 - (py * m5 - pz * m4)
    e1 = m1 - (pz * m3 - px * m5)
    e2 = m2 - (px * m4 - py * m3)
    for r in range(3):
        r0, r1, r2 = ws[i, W_ROT + r], ws[i, W_ROT + 3 + r], ws[i, W_ROT + 6 + r]  # column r
        ws[i, col + r] = r0 * e0 + r1 * e1 + r2 * e2
        ws[i, col + 3 + r] = r0 * m3 + r1 * m4 + r2 * m5


@_inline
def _rotate_block(ws, i, r0, c0, s, o0, o1):  # type: ignore[no-untyped-def]
    """Scratch block ``(o0, o1)`` ← R · IA[r0:r0+3, c0:c0+3] · Rᵀ of joint ``i`` (scratch row
    ``s``)."""
    for r in range(3):
        for c in range(3):
            ws[s, S_SCRATCH + 3 * r + c] = (
                ws[i, W_IA + 6 * (r0 + r) + c0] * ws[i, W_ROT + 3 * c]
                + ws[i, W_IA + 6 * (r0 + r) + c0 + 1] * ws[i, W_ROT + 3 * c + 1]
                + ws[i, W_IA + 6 * (r0 + r) + c0 + 2] * ws[i, W_ROT + 3 * c + 2])
    for r in range(3):
        for c in range(3):
            ws[s, S_BLOCKS + 6 * (o0 + r) + o1 + c] = (
                ws[i, W_ROT + 3 * r] * ws[s, S_SCRATCH + c]
                + ws[i, W_ROT + 3 * r + 1] * ws[s, S_SCRATCH + 3 + c]
                + ws[i, W_ROT + 3 * r + 2] * ws[s, S_SCRATCH + 6 + c])


@_inline
def _to_parent(ws, i, p, s):  # type: ignore[no-untyped-def]
    """IA[p] += Xᵀ Ia X and pA[p] += Xᵀ pa: joint ``i``'s articulated inertia (6×6,
    symmetric, in ``ws[i]``'s IA) and its force (``ws[s]``'s work) moved into its parent's.

    With Ia = [[A, B], [Bᵀ, C]], the rotated blocks A' = R A Rᵀ, B' = R B Rᵀ, C' = R C Rᵀ and
    P = [p]×, the moved inertia is [[A', B' − A'P], [PA' + B'ᵀ, C' + PB' − B'ᵀP − PA'P]]; the
    force [f; n] moves to [R f; R n + p × R f]."""
    _rotate_block(ws, i, 0, 0, s, 0, 0)
    _rotate_block(ws, i, 0, 3, s, 0, 3)
    _rotate_block(ws, i, 3, 3, s, 3, 3)
    px, py, pz = ws[i, W_POS], ws[i, W_POS + 1], ws[i, W_POS + 2]
    # With P = [[0, −pz, py], [pz, 0, −px], [−py, px, 0]], row r of M P is
    # (M[r,1] pz − M[r,2] py, M[r,2] px − M[r,0] pz, M[r,0] py − M[r,1] px).
    for r in range(3):
        a0 = ws[s, S_BLOCKS + 6 * r]
        a1 = ws[s, S_BLOCKS + 6 * r + 1]
        a2 = ws[s, S_BLOCKS + 6 * r + 2]
        ap0, ap1, ap2 = a1 * pz - a2 * py, a2 * px - a0 * pz, a0 * py - a1 * px
        ws[s, S_SCRATCH + 3 * r], ws[s, S_SCRATCH + 3 * r + 1], ws[s, S_SCRATCH + 3 * r + 2] = \
            ap0, ap1, ap2  # A'P
        ws[p, W_IA + 6 * r] += a0
        ws[p, W_IA + 6 * r + 1] += a1
        ws[p, W_IA + 6 * r + 2] += a2
        for c, apc in ((0, ap0), (1, ap1), (2, ap2)):
            upper = ws[s, S_BLOCKS + 6 * r + 3 + c] - apc
            ws[p, W_IA + 6 * r + 3 + c] += upper
            ws[p, W_IA + 6 * (3 + c) + r] += upper  # lower left: the upper right transposed
    # lower right: C' + P B' − B'ᵀ P − P A' P = C' + S + Sᵀ − P (A'P), with S = P B'
    for c in range(3):  # S, column c: p × B'[:, c], into the free lower-left block
        b0 = ws[s, S_BLOCKS + 3 + c]
        b1 = ws[s, S_BLOCKS + 9 + c]
        b2 = ws[s, S_BLOCKS + 15 + c]
        ws[s, S_BLOCKS + 18 + c] = py * b2 - pz * b1
        ws[s, S_BLOCKS + 24 + c] = pz * b0 - px * b2
        ws[s, S_BLOCKS + 30 + c] = px * b1 - py * b0
    for c in range(3):  # P (A'P), column c: p × (A'P)[:, c]
        m0, m1, m2 = ws[s, S_SCRATCH + c], ws[s, S_SCRATCH + 3 + c], ws[s, S_SCRATCH + 6 + c]
        pap = (py * m2 - pz * m1, pz * m0 - px * m2, px * m1 - py * m0)
        for r in range(3):
            ws[p, W_IA + 6 * (3 + r) + 3 + c] += (ws[s, S_BLOCKS + 6 * (3 + r) + 3 + c]
                                                  + ws[s, S_BLOCKS + 6 * (3 + r) + c]
                                                  + ws[s, S_BLOCKS + 6 * (3 + c) + r] - pap[r])
    f = ws[s, S_WORK], ws[s, S_WORK + 1], ws[s, S_WORK + 2]
    nn = ws[s, S_WORK + 3], ws[s, S_WORK + 4], ws[s, S_WORK + 5]
    rf0 = ws[i, W_ROT] * f[0] + ws[i, W_ROT + 1] * f[1] + ws[i, W_ROT + 2] * f[2]
    rf1 = ws[i, W_ROT + 3] * f[0] + ws[i, W_ROT + 4] * f[1] + ws[i, W_ROT + 5] * f[2]
    rf2 = ws[i, W_ROT + 6] * f[0] + ws[i, W_ROT + 7] * f[1] + ws[i, W_ROT + 8] * f[2]
    ws[p, W_PA] += rf0
    ws[p, W_PA + 1] += rf1
    ws[p, W_PA + 2] += rf2
    ws[p, W_PA + 3] += (ws[i, W_ROT] * nn[0] + ws[i, W_ROT + 1] * nn[1] + ws[i, W_ROT + 2] * nn[2]
                        + py * rf2 - pz * rf1)
    ws[p, W_PA + 4] += (ws[i, W_ROT + 3] * nn[0] + ws[i, W_ROT + 4] * nn[1]
                        + ws[i, W_ROT + 5] * nn[2] + pz * rf0 - px * rf2)
    ws[p, W_PA + 5] += (ws[i, W_ROT + 6] * nn[0] + ws[i, W_ROT + 7] * nn[1]
                        + ws[i, W_ROT + 8] * nn[2] + px * rf1 - py * rf0)


@njit(counted=False)
def aba(const, ws, q, v, tau, out):  # type: ignore[no-untyped-def]
    """Featherstone's articulated-body algorithm: ``out`` ← θ̈ with M(q) θ̈ + C(q, θ̇) θ̇ + G(q)
    = τ (SPEC eq. 1), for the model whose constants are ``const`` (n, :data:`CONST_COLUMNS`),
    with the workspace ``ws`` (n + 1, :data:`WORK_COLUMNS`) (:class:`CompiledDynamics`).

    ``q``, ``v``, ``tau`` and ``out`` are 1-D of the model's ``nq``; the joints are in
    Pinocchio's order, every parent before its children.  Nothing is allocated.
    """
    n = const.shape[0]
    s = n  # the scratch row
    # Pass 1: velocities, bias accelerations and the bias forces, root to leaves.
    for i in range(n):
        _placement(const, ws, q, i)
        p = int(const[i, C_PARENT])
        if p >= 0:
            _act_inv(ws, i, ws[p, W_VEL], ws[p, W_VEL + 1], ws[p, W_VEL + 2], ws[p, W_VEL + 3],
                     ws[p, W_VEL + 4], ws[p, W_VEL + 5], W_VEL)
        else:
            for r in range(6):
                ws[i, W_VEL + r] = 0.0
        qd = v[i]
        off = 0 if const[i, C_KIND] == PRISMATIC else 3
        s0, s1, s2 = const[i, C_AXIS] * qd, const[i, C_AXIS + 1] * qd, const[i, C_AXIS + 2] * qd
        ws[i, W_VEL + off] += s0
        ws[i, W_VEL + off + 1] += s1
        ws[i, W_VEL + off + 2] += s2
        v0, v1, v2 = ws[i, W_VEL], ws[i, W_VEL + 1], ws[i, W_VEL + 2]
        w0, w1, w2 = ws[i, W_VEL + 3], ws[i, W_VEL + 4], ws[i, W_VEL + 5]
        # c = v × (S q̇): [ω × sv + v × sw; ω × sw], S q̇ = [s; 0] (prismatic) or [0; s]
        if off == 0:
            ws[i, W_BIAS], ws[i, W_BIAS + 1], ws[i, W_BIAS + 2] = (
                w1 * s2 - w2 * s1, w2 * s0 - w0 * s2, w0 * s1 - w1 * s0)
            ws[i, W_BIAS + 3], ws[i, W_BIAS + 4], ws[i, W_BIAS + 5] = 0.0, 0.0, 0.0
        else:
            ws[i, W_BIAS], ws[i, W_BIAS + 1], ws[i, W_BIAS + 2] = (
                v1 * s2 - v2 * s1, v2 * s0 - v0 * s2, v0 * s1 - v1 * s0)
            ws[i, W_BIAS + 3], ws[i, W_BIAS + 4], ws[i, W_BIAS + 5] = (
                w1 * s2 - w2 * s1, w2 * s0 - w0 * s2, w0 * s1 - w1 * s0)
        # IA = I; pA = v ×* (I v) = [ω × f; ω × n + v × f] with [f; n] = I v
        for r in range(6):
            hr = 0.0
            for c in range(6):
                value = const[i, C_INERTIA + 6 * r + c]
                ws[i, W_IA + 6 * r + c] = value
                hr += value * ws[i, W_VEL + c]
            ws[s, S_WORK + r] = hr
        h0, h1, h2 = ws[s, S_WORK], ws[s, S_WORK + 1], ws[s, S_WORK + 2]
        h3, h4, h5 = ws[s, S_WORK + 3], ws[s, S_WORK + 4], ws[s, S_WORK + 5]
        ws[i, W_PA] = w1 * h2 - w2 * h1
        ws[i, W_PA + 1] = w2 * h0 - w0 * h2
        ws[i, W_PA + 2] = w0 * h1 - w1 * h0
        ws[i, W_PA + 3] = w1 * h5 - w2 * h4 + v1 * h2 - v2 * h1
        ws[i, W_PA + 4] = w2 * h3 - w0 * h5 + v2 * h0 - v0 * h2
        ws[i, W_PA + 5] = w0 * h4 - w1 * h3 + v0 * h1 - v1 * h0
    # Pass 2: articulated inertias and forces, leaves to root.
    for i in range(n - 1, -1, -1):
        off = 0 if const[i, C_KIND] == PRISMATIC else 3
        a0, a1, a2 = const[i, C_AXIS], const[i, C_AXIS + 1], const[i, C_AXIS + 2]
        for r in range(6):  # U = IA S
            ws[i, W_U_VEC + r] = (ws[i, W_IA + 6 * r + off] * a0
                                  + ws[i, W_IA + 6 * r + off + 1] * a1
                                  + ws[i, W_IA + 6 * r + off + 2] * a2)
        d = (ws[i, W_U_VEC + off] * a0 + ws[i, W_U_VEC + off + 1] * a1
             + ws[i, W_U_VEC + off + 2] * a2 + const[i, C_ARMATURE])
        u = tau[i] - (ws[i, W_PA + off] * a0 + ws[i, W_PA + off + 1] * a1
                      + ws[i, W_PA + off + 2] * a2)
        ws[i, W_D], ws[i, W_U] = d, u
        p = int(const[i, C_PARENT])
        if p < 0:
            continue
        inv_d = 1.0 / d
        # Ia = IA − U Uᵀ / D (in place: IA is not needed again);  pa = pA + Ia c + U u / D
        for r in range(6):
            ur = ws[i, W_U_VEC + r] * inv_d
            for c in range(6):
                ws[i, W_IA + 6 * r + c] -= ur * ws[i, W_U_VEC + c]
        for r in range(6):
            acc_r = ws[i, W_PA + r] + ws[i, W_U_VEC + r] * u * inv_d
            for c in range(6):
                acc_r += ws[i, W_IA + 6 * r + c] * ws[i, W_BIAS + c]
            ws[s, S_WORK + r] = acc_r
        _to_parent(ws, i, p, s)
    # Pass 3: accelerations, root to leaves; the base accelerates by −g.
    for i in range(n):
        off = 0 if const[i, C_KIND] == PRISMATIC else 3
        p = int(const[i, C_PARENT])
        if p >= 0:
            _act_inv(ws, i, ws[p, W_ACC], ws[p, W_ACC + 1], ws[p, W_ACC + 2], ws[p, W_ACC + 3],
                     ws[p, W_ACC + 4], ws[p, W_ACC + 5], W_ACC)
        else:
            _act_inv(ws, i, -const[i, C_GRAVITY], -const[i, C_GRAVITY + 1],
                     -const[i, C_GRAVITY + 2], -const[i, C_GRAVITY + 3],
                     -const[i, C_GRAVITY + 4], -const[i, C_GRAVITY + 5], W_ACC)
        dot = 0.0
        for r in range(6):
            ws[i, W_ACC + r] += ws[i, W_BIAS + r]
            dot += ws[i, W_U_VEC + r] * ws[i, W_ACC + r]
        qdd = (ws[i, W_U] - dot) / ws[i, W_D]
        out[i] = qdd
        ws[i, W_ACC + off] += const[i, C_AXIS] * qdd
        ws[i, W_ACC + off + 1] += const[i, C_AXIS + 1] * qdd
        ws[i, W_ACC + off + 2] += const[i, C_AXIS + 2] * qdd


@njit(counted=False)
def frame_positions(const, work, theta, joint, point, out):  # type: ignore[no-untyped-def]
    """``out[k]`` ← the world position [m] of ``point`` (a point fixed in joint ``joint``'s
    frame, e.g. the task point) at each row ``theta[k]`` of joint angles: forward kinematics on
    the same constants as :func:`aba` (``work``'s rows are overwritten)."""
    n = const.shape[0]
    for k in range(theta.shape[0]):
        q = theta[k]
        for i in range(n):
            _placement(const, work, q, i)
        # walk from the joint to the base: world ← parent ← … ← joint, applied to the point
        x, y, z = point[0], point[1], point[2]
        i = joint
        while i >= 0:
            nx = (work[i, W_ROT] * x + work[i, W_ROT + 1] * y + work[i, W_ROT + 2] * z
                  + work[i, W_POS])
            ny = (work[i, W_ROT + 3] * x + work[i, W_ROT + 4] * y + work[i, W_ROT + 5] * z
                  + work[i, W_POS + 1])
            nz = (work[i, W_ROT + 6] * x + work[i, W_ROT + 7] * y + work[i, W_ROT + 8] * z
                  + work[i, W_POS + 2])
            x, y, z = nx, ny, nz
            i = int(const[i, C_PARENT])
        out[k, 0], out[k, 1], out[k, 2] = x, y, z


_POINTER = types.CPointer(types.float64)
ENTRY_SIGNATURE = types.void(_POINTER, _POINTER, _POINTER, _POINTER, _POINTER, _POINTER,
                             types.int64)
"""The C signature of a forward-dynamics entry point: ``void f(const double *const_, double
*work, const double *q, const double *v, const double *tau, double *qdd, long long n)``, the
arrays of :func:`aba` as pointers to their (C-contiguous) data and ``n`` the joints.  The
generated C ABA of :mod:`sulpes.model.native` has it, and so has :func:`aba_entry`."""


def _aba_c(k, work, q, v, tau, out, n):  # type: ignore[no-untyped-def]
    aba(carray(k, (n, CONST_COLUMNS)), carray(work, (n + 1, WORK_COLUMNS)), carray(q, (n,)),
        carray(v, (n,)), carray(tau, (n,)), carray(out, (n,)))


_ENTRY: list[object] = []


def aba_entry() -> int:
    """The address of :func:`aba` as a C function of :data:`ENTRY_SIGNATURE`, for compiled
    code that calls forward dynamics through an address
    (:func:`sulpes.model.native.forward` and :func:`~sulpes.model.native.forward_rows`).
    Compiled on the first call (cached on disk), so a run that uses the generated C ABA never
    compiles this one.  0 when numba is disabled
    (``NUMBA_DISABLE_JIT=1``: :func:`sulpes.model.native.forward` then runs :func:`aba` as
    plain Python)."""
    if getattr(_numba_config, "DISABLE_JIT", False):
        return 0
    if not _ENTRY:
        _ENTRY.append(cfunc(ENTRY_SIGNATURE, cache=True)(_aba_c))
    return int(_ENTRY[0].address)  # type: ignore[attr-defined]
