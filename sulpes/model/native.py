"""The plant's forward dynamics as generated C: Featherstone's ABA for one arm's structure.

The numba ABA of :mod:`sulpes.model.featherstone` reads every joint's placement, axis and
inertia from arrays at run time, so it does the arithmetic of any arm (0.4–0.7 µs per call on
the 2-joint arm).  An arm's *structure* (its tree, its joints' axes and placements) is fixed
when it is loaded, and most of those numbers are zeros and ones.  This module writes the
algorithm out once per structure as straight-line symbolic arithmetic (CasADi's ``SX``: zeros
and ones folded away, common subexpressions shared), generates C from it, compiles it with the
system's C compiler and loads it, so that a call costs a fraction of the numba one.

What is *not* structure stays an input, read at every call from the constants array of
:class:`sulpes.model.dynamics.CompiledDynamics` (the same array the numba ABA reads): each
link's mass, first moment and rotational inertia, each joint's armature, and gravity.  Two arms
that differ only in their inertias (a model-mismatch study, a patient of another size) share
one compiled library.

**Compiled once per structure, cached on disk.**  The library is named by a SHA-256 over the
generated C source (which holds the structure), the compiler's identity and this module's
version, and kept in ``$SULPES_CACHE_DIR/aba`` (default ``$XDG_CACHE_HOME/sulpes/aba``, i.e.
``~/.cache/sulpes/aba``); delete the folder at any time.  A file is written to a temporary name
and renamed into place, so a process never loads half a library.

Compiled code calls forward dynamics through :func:`forward`, one indirect call to the address
it is given (an integer argument, so the functions that call it stay in numba's disk cache):
this library's entry point, or the numba ABA's (:func:`~sulpes.model.featherstone.aba_entry`,
the same C signature), so a run compiles only the ABA it uses.  The entry point is re-entrant
(its workspace is on the caller's stack): any thread may call it, with the GIL released.

:func:`build` raises :class:`NativeUnavailableError` (with the reason) where the library cannot
be made: CasADi is not installed, no C compiler answers, the compiler fails.
:func:`sulpes.model.dynamics.compiled_dynamics` then uses the numba ABA, and checks whichever it
uses against ``pin.aba`` first.
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from llvmlite import ir
from numba import config as _numba_config
from numba import types
from numba.extending import intrinsic, overload

from sulpes.jit import njit
from sulpes.model import featherstone as fs

__all__ = ["ENTRY", "NativeABA", "NativeUnavailableError", "build", "cache_dir", "call_native",
           "call_native_rows", "forward", "forward_rows"]

VERSION = 2
"""The generator's version: part of every library's name, so a changed generator never loads
a library an older one wrote."""
ENTRY = "sulpes_aba"
"""The library's entry point, of :data:`~sulpes.model.featherstone.ENTRY_SIGNATURE` (``work``
and ``n`` unused: its workspace is on the stack, its joints fixed)."""
_PARAMETERS = 11
"""Inputs per joint read from the constants: m, m·c (3), the rotational inertia about the
joint's origin (6: xx, xy, xz, yy, yz, zz), the armature."""


class NativeUnavailableError(RuntimeError):
    """The generated C ABA cannot be built here; the message says why."""


@dataclass(frozen=True)
class NativeABA:
    """A loaded library of one arm structure's ABA.  Keep it alive while :attr:`entry` is in
    use (the address is valid while the library is loaded)."""

    path: Path
    """The compiled library (in :func:`cache_dir`)."""
    entry: int
    """The address of :data:`ENTRY`, for :func:`call_native`."""
    compiled: bool
    """Whether this process compiled it (False: loaded from the cache)."""
    _library: Any = field(repr=False, compare=False)

    def forward(self, const: np.ndarray, q: np.ndarray, v: np.ndarray,
                tau: np.ndarray) -> np.ndarray:
        """θ̈ [rad/s²] from Python (through ctypes; tests and checks, not the loop)."""
        n = const.shape[0]
        arrays = [np.ascontiguousarray(a, dtype=float) for a in (const, q, v, tau)]
        out = np.zeros(n)
        const_, q_, v_, tau_ = arrays
        call_native(self.entry, const_, np.zeros((n + 1, 1)), q_, v_, tau_, out)
        return out


_C_FUNCTION = ctypes.CFUNCTYPE(None, *([ctypes.POINTER(ctypes.c_double)] * 6),
                               ctypes.c_longlong)


def call_native(entry, const, work, q, v, tau, out):  # type: ignore[no-untyped-def]
    """``out`` ← θ̈ by the C function of :data:`~sulpes.model.featherstone.ENTRY_SIGNATURE`
    at address ``entry`` (the generated library's, or
    :func:`~sulpes.model.featherstone.aba_entry`).  Every array C-contiguous float64, as
    :func:`~sulpes.model.featherstone.aba` takes them.

    From Python it calls through ctypes; in compiled code it is one indirect call (the
    address is an argument, not a constant of the caller, so a function that calls it is
    cached on disk by numba like any other)."""
    pointer = ctypes.POINTER(ctypes.c_double)
    _C_FUNCTION(entry)(*(a.ctypes.data_as(pointer) for a in (const, work, q, v, tau, out)),
                       const.shape[0])


def _entry_function(builder: Any, address: Any) -> Any:
    """The C function of :data:`~sulpes.model.featherstone.ENTRY_SIGNATURE` at ``address`` (an
    LLVM integer), for an intrinsic to call."""
    pointer = ir.DoubleType().as_pointer()
    return builder.inttoptr(address, ir.FunctionType(
        ir.VoidType(), [pointer] * 6 + [ir.IntType(64)]).as_pointer())


@intrinsic
def _call(typingctx, entry, const, work, q, v, tau, out):  # type: ignore[no-untyped-def]
    sig = types.void(entry, const, work, q, v, tau, out)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        function = _entry_function(builder, args[0])
        arrays = [context.make_array(kind)(context, builder, value)
                  for kind, value in zip(signature.args[1:], args[1:], strict=True)]
        rows = builder.extract_value(arrays[0].shape, 0)
        builder.call(function, [a.data for a in arrays] + [rows])
        return context.get_dummy_value()

    return sig, codegen


@overload(call_native, jit_options={"cache": True})  # type: ignore[typeddict-unknown-key]
def _call_native_compiled(entry, const, work, q, v, tau, out):  # type: ignore[no-untyped-def]
    def implementation(entry, const, work, q, v, tau, out):  # type: ignore[no-untyped-def]
        _call(entry, const, work, q, v, tau, out)  # type: ignore[call-arg]

    return implementation


def call_native_rows(entry, const, work, rows):  # type: ignore[no-untyped-def]
    """:func:`call_native` on the four rows of ``rows`` (shape (4, n), C-contiguous): q, v,
    τ and the output θ̈."""
    call_native(entry, const, work, rows[0], rows[1], rows[2], rows[3])


@intrinsic
def _call_rows(typingctx, entry, const, work, rows):  # type: ignore[no-untyped-def]
    sig = types.void(entry, const, work, rows)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        function = _entry_function(builder, args[0])
        const_, work_, rows_ = (context.make_array(kind)(context, builder, value)
                                for kind, value in zip(signature.args[1:], args[1:],
                                                       strict=True))
        n = builder.extract_value(rows_.shape, 1)
        row = [builder.gep(rows_.data, [builder.mul(n, ir.Constant(n.type, r))])
               for r in range(4)]
        builder.call(function, [const_.data, work_.data, *row,
                                builder.extract_value(const_.shape, 0)])
        return context.get_dummy_value()

    return sig, codegen


@overload(call_native_rows, jit_options={"cache": True})  # type: ignore[typeddict-unknown-key]
def _call_native_rows_compiled(entry, const, work, rows):  # type: ignore[no-untyped-def]
    if not (isinstance(rows, types.Array) and rows.ndim == 2 and rows.layout == "C"):
        return None

    def implementation(entry, const, work, rows):  # type: ignore[no-untyped-def]
        _call_rows(entry, const, work, rows)  # type: ignore[call-arg]

    return implementation


if getattr(_numba_config, "DISABLE_JIT", False):  # plain Python (a debugger): the numba ABA too
    def forward(const, work, entry, q, v, tau, out):  # type: ignore[no-untyped-def]
        """``out`` ← θ̈: :func:`~sulpes.model.featherstone.aba` as plain Python where
        ``entry`` is 0, else the C function at ``entry`` through ctypes."""
        if entry == 0:
            fs.aba(const, work, q, v, tau, out)
        else:
            call_native(entry, const, work, q, v, tau, out)

    def forward_rows(const, work, entry, rows):  # type: ignore[no-untyped-def]
        """:func:`forward` on the rows q, v, τ, θ̈ of ``rows`` (shape (4, n))."""
        forward(const, work, entry, rows[0], rows[1], rows[2], rows[3])

else:
    @njit
    def forward(const, work, entry, q, v, tau, out):  # type: ignore[no-untyped-def]
        """``out`` ← θ̈ (SPEC eq. 1 solved for the acceleration) by the C function at
        ``entry``: the generated library's entry point or the numba ABA's
        (:attr:`sulpes.model.dynamics.CompiledDynamics.entry`).  The arrays as
        :func:`~sulpes.model.featherstone.aba`'s, each C-contiguous.  One indirect call, so
        a run compiles no ABA it does not use.  An address of 0 (no entry) gives NaN: a run
        on it fails its guard rather than the process."""
        if entry == 0:
            for i in range(out.shape[0]):
                out[i] = math.nan
            return
        call_native(entry, const, work, q, v, tau, out)

    @njit(counted=False)
    def forward_rows(const, work, entry, rows):  # type: ignore[no-untyped-def]
        """:func:`forward` on the rows of ``rows`` (shape (4, n), C-contiguous): q, v, τ in
        rows 0–2, θ̈ written into row 3.  The rows are passed by address, not as row views:
        a view costs an atomic reference count up and down (numba's), and the plant calls
        forward dynamics four times a step."""
        if entry == 0:
            for i in range(rows.shape[1]):
                rows[3, i] = math.nan
            return
        call_native_rows(entry, const, work, rows)


def cache_dir() -> Path:
    """Where compiled libraries are kept: ``$SULPES_CACHE_DIR/aba``, else
    ``$XDG_CACHE_HOME/sulpes/aba``, else ``~/.cache/sulpes/aba``."""
    root = os.environ.get("SULPES_CACHE_DIR", "").strip()
    if root:
        return Path(root).expanduser() / "aba"
    xdg = os.environ.get("XDG_CACHE_HOME", "").strip()
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "sulpes" / "aba"


def _compiler() -> list[str]:
    """The C compiler's command: ``$CC`` (split on spaces), else ``cc``, ``gcc`` or ``clang``."""
    chosen = os.environ.get("CC", "").split()
    if chosen:
        return chosen
    for name in ("cc", "gcc", "clang"):
        found = shutil.which(name)
        if found:
            return [found]
    raise NativeUnavailableError("no C compiler found (looked for $CC, cc, gcc, clang); install "
                                 "one (Debian: apt-get install gcc) for the fast forward "
                                 "dynamics")


def _symbolic(const: np.ndarray) -> Any:
    """The CasADi function (q, v, τ, p) → θ̈ of the arm whose structure is in ``const``:
    Featherstone's ABA (RBDA table 7.1) in Pinocchio's conventions, the same algorithm as
    :func:`sulpes.model.featherstone.aba`; ``p`` holds :data:`_PARAMETERS` inputs per joint
    then gravity (6)."""
    import casadi as ca

    n = const.shape[0]
    q, v, tau = ca.SX.sym("q", n), ca.SX.sym("v", n), ca.SX.sym("tau", n)
    p = ca.SX.sym("p", _PARAMETERS * n + 6)

    def skew(x: Any) -> Any:
        return ca.vertcat(ca.horzcat(0, -x[2], x[1]), ca.horzcat(x[2], 0, -x[0]),
                          ca.horzcat(-x[1], x[0], 0))

    def motion_cross(m: Any, x: Any) -> Any:  # m ×_m x, motions [v; ω]
        return ca.vertcat(ca.cross(m[3:6], x[0:3]) + ca.cross(m[0:3], x[3:6]),
                          ca.cross(m[3:6], x[3:6]))

    def force_cross(m: Any, f: Any) -> Any:  # m ×_f f, forces [f; n]
        return ca.vertcat(ca.cross(m[3:6], f[0:3]),
                          ca.cross(m[3:6], f[3:6]) + ca.cross(m[0:3], f[0:3]))

    def symmetric(m: Any) -> Any:  # the matrix of m's upper triangle (its lower is not computed)
        return ca.triu(m) + ca.triu(m, False).T

    def to_parent(inertia: Any, rotation: Any, position: Any) -> Any:
        # Xᵀ I X by blocks: with I = [[A, B], [Bᵀ, C]], A' = R A Rᵀ, B' = R B Rᵀ, C' = R C Rᵀ
        # and P = [p]×: [[A', B' − A'P], [P A' + B'ᵀ, C' + P B' − B'ᵀ P − P A' P]]
        # (the symmetric result built from its upper triangle)
        a = ca.mtimes(ca.mtimes(rotation, inertia[0:3, 0:3]), rotation.T)
        b = ca.mtimes(ca.mtimes(rotation, inertia[0:3, 3:6]), rotation.T)
        c = ca.mtimes(ca.mtimes(rotation, inertia[3:6, 3:6]), rotation.T)
        cross = skew(position)
        ap = ca.mtimes(a, cross)
        pb = ca.mtimes(cross, b)
        upper = b - ap
        lower = c + pb + pb.T - ca.mtimes(cross, ap)
        return symmetric(ca.vertcat(ca.horzcat(symmetric(a), upper),
                                    ca.horzcat(upper.T, symmetric(lower))))

    transforms, rotations, positions, subspace, inertia, armature = [], [], [], [], [], []
    for i in range(n):
        axis = const[i, fs.C_AXIS:fs.C_AXIS + 3]
        r0 = ca.DM(const[i, fs.C_R0:fs.C_R0 + 9].reshape(3, 3))
        p0 = ca.DM(const[i, fs.C_P0:fs.C_P0 + 3])
        rotation: Any
        position: Any
        if const[i, fs.C_KIND] == fs.PRISMATIC:
            rotation, position = r0, p0 + ca.mtimes(r0, ca.DM(axis)) * q[i]
            s = ca.vertcat(ca.DM(axis), ca.DM.zeros(3))
        else:
            a = ca.DM(axis)
            c, sn = ca.cos(q[i]), ca.sin(q[i])
            joint = c * ca.DM.eye(3) + sn * skew(a) + (1 - c) * ca.mtimes(a, a.T)
            rotation, position = ca.mtimes(r0, joint), p0
            s = ca.vertcat(ca.DM.zeros(3), a)
        # X maps a parent motion into the joint's frame: [Rᵀ, −Rᵀ[p]×; 0, Rᵀ] (liMi.actInv)
        rt = rotation.T
        x = ca.vertcat(ca.horzcat(rt, -ca.mtimes(rt, skew(position))),
                       ca.horzcat(ca.SX.zeros(3, 3), rt))
        transforms.append(x)
        rotations.append(rotation)
        positions.append(position)
        subspace.append(s)
        k = _PARAMETERS * i
        mass, first = p[k], p[k + 1:k + 4]
        xx, xy, xz, yy, yz, zz = (p[k + 4 + e] for e in range(6))
        rot = ca.vertcat(ca.horzcat(xx, xy, xz), ca.horzcat(xy, yy, yz), ca.horzcat(xz, yz, zz))
        # Pinocchio's spatial inertia about the joint's origin: [m 1, (m c)×ᵀ; (m c)×, I_o]
        inertia.append(ca.vertcat(ca.horzcat(mass * ca.SX.eye(3), skew(first).T),
                                  ca.horzcat(skew(first), rot)))
        armature.append(p[k + 10])
    gravity = p[_PARAMETERS * n:_PARAMETERS * n + 6]
    parents = [int(const[i, fs.C_PARENT]) for i in range(n)]

    vel: list[Any] = []
    bias: list[Any] = []
    ia: list[Any] = []
    pa: list[Any] = []
    for i in range(n):
        sq = subspace[i] * v[i]
        vi = sq if parents[i] < 0 else ca.mtimes(transforms[i], vel[parents[i]]) + sq
        vel.append(vi)
        bias.append(motion_cross(vi, sq))
        ia.append(inertia[i])
        pa.append(force_cross(vi, ca.mtimes(inertia[i], vi)))
    u_vec: list[Any] = [None] * n
    d: list[Any] = [None] * n
    u: list[Any] = [None] * n
    for i in range(n - 1, -1, -1):
        u_vec[i] = ca.mtimes(ia[i], subspace[i])
        d[i] = ca.dot(subspace[i], u_vec[i]) + armature[i]
        u[i] = tau[i] - ca.dot(subspace[i], pa[i])
        parent = parents[i]
        if parent >= 0:
            articulated = symmetric(ia[i] - ca.mtimes(u_vec[i], u_vec[i].T) / d[i])
            force = pa[i] + ca.mtimes(articulated, bias[i]) + u_vec[i] * u[i] / d[i]
            ia[parent] = ia[parent] + to_parent(articulated, rotations[i], positions[i])
            pa[parent] = pa[parent] + ca.mtimes(transforms[i].T, force)
    acc: list[Any] = [None] * n
    qdd = []
    for i in range(n):
        parent_acc = -gravity if parents[i] < 0 else acc[parents[i]]
        a = ca.mtimes(transforms[i], parent_acc) + bias[i]
        qi = (u[i] - ca.dot(u_vec[i], a)) / d[i]
        acc[i] = a + subspace[i] * qi
        qdd.append(qi)
    return ca.Function("sulpes_aba_kernel", [q, v, tau, p], [ca.vertcat(*qdd)])


def _source(const: np.ndarray) -> str:
    """The C source of the structure in ``const``: CasADi's generated kernel and the entry
    point :data:`ENTRY`, which gathers the inputs from the constants array."""
    import casadi as ca

    n = const.shape[0]
    function = _symbolic(const)
    generator = ca.CodeGenerator("sulpes_aba_kernel", {"with_header": False, "with_mem": False,
                                                       "casadi_real": "double",
                                                       "casadi_int": "long long int"})
    generator.add(function)
    body = generator.dump()
    gather = []
    for i in range(n):
        row = f"k + {i * fs.CONST_COLUMNS}"
        cells = {  # the 6x6 spatial inertia, row-major, at C_INERTIA
            "m": 0, "mcx": 6 * 5 + 1, "mcy": 6 * 3 + 2, "mcz": 6 * 4 + 0,
            "xx": 6 * 3 + 3, "xy": 6 * 3 + 4, "xz": 6 * 3 + 5,
            "yy": 6 * 4 + 4, "yz": 6 * 4 + 5, "zz": 6 * 5 + 5}
        order = ("m", "mcx", "mcy", "mcz", "xx", "xy", "xz", "yy", "yz", "zz")
        for e, name in enumerate(order):
            gather.append(f"  p[{_PARAMETERS * i + e}] = ({row})[{fs.C_INERTIA + cells[name]}];")
        gather.append(f"  p[{_PARAMETERS * i + 10}] = ({row})[{fs.C_ARMATURE}];")
    for e in range(6):
        gather.append(f"  p[{_PARAMETERS * n + e}] = k[{fs.C_GRAVITY + e}];")
    sizes = function.sz_arg(), function.sz_res(), function.sz_iw(), function.sz_w()
    entry = f"""
/* sulpes: the entry point (generator version {VERSION}, {n} joints). */
void {ENTRY}(const double *k, double *work, const double *q, const double *v,
             const double *tau, double *qdd, long long int n) {{
  double p[{_PARAMETERS * n + 6}];
  (void)work; (void)n;
  const double *arg[{max(sizes[0], 4)}];
  double *res[{max(sizes[1], 1)}];
  long long int iw[{max(sizes[2], 1)}];
  double w[{max(sizes[3], 1)}];
{chr(10).join(gather)}
  arg[0] = q; arg[1] = v; arg[2] = tau; arg[3] = p;
  res[0] = qdd;
  sulpes_aba_kernel(arg, res, iw, w, 0);
}}
"""
    return body + entry


def _compiler_identity(command: list[str]) -> str:
    try:
        done = subprocess.run([*command, "--version"], capture_output=True, text=True,
                              timeout=30, check=False)
    except (OSError, subprocess.SubprocessError) as failure:
        raise NativeUnavailableError(f"the C compiler {' '.join(command)!r} does not run "
                                     f"({failure})") from failure
    if done.returncode != 0:
        raise NativeUnavailableError(f"the C compiler {' '.join(command)!r} does not run "
                                     f"(exit {done.returncode})")
    return done.stdout.splitlines()[0] if done.stdout else " ".join(command)


def build(const: np.ndarray) -> NativeABA:
    """The loaded library of the structure in ``const`` (an (n, CONST_COLUMNS) constants
    array), from the cache where it is there, else generated, compiled and cached.

    Raises:
        NativeUnavailableError: CasADi is missing, no C compiler runs, or compiling fails (the
            message says which, with the compiler's output).
    """
    const = np.ascontiguousarray(const, dtype=float)
    try:
        import casadi
    except ImportError as missing:
        raise NativeUnavailableError("CasADi is not installed (pip install casadi)") from missing
    command = _compiler()
    source = _source(const)
    digest = hashlib.sha256()
    for part in (str(VERSION), str(getattr(casadi, "__version__", "")),
                 _compiler_identity(command), source):
        digest.update(part.encode())
        digest.update(b"\0")
    name = f"aba-{const.shape[0]}-{digest.hexdigest()[:24]}.so"
    target = cache_dir() / name
    if target.exists():
        try:
            return _load(target, compiled=False)
        except NativeUnavailableError:  # a damaged file in the cache (ours): build it again
            target.unlink(missing_ok=True)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        work = Path(tempfile.mkdtemp(prefix=".build-", dir=target.parent))
    except OSError:  # an unwritable cache: build for this process only
        work = Path(tempfile.mkdtemp(prefix="sulpes-aba-"))
        target = work / name
    try:
        _compile(command, source, work / name)
        if target.parent != work:
            (work / name).with_suffix(".c").write_text(source)
            os.replace((work / name).with_suffix(".c"), target.with_suffix(".c"))  # for readers
            os.replace(work / name, target)  # atomic: no process loads half a library
    except OSError as failure:
        raise NativeUnavailableError(f"compiling the forward dynamics failed ({failure})") \
            from failure
    finally:
        if target.parent != work:
            shutil.rmtree(work, ignore_errors=True)
    return _load(target, compiled=True)


def _compile(command: list[str], source: str, library: Path) -> None:
    c_file = library.with_name("aba.c")
    c_file.write_text(source)
    done = subprocess.run([*command, "-O2", "-fPIC", "-shared", "-o", str(library), str(c_file),
                           "-lm"], capture_output=True, text=True, timeout=600, check=False)
    if done.returncode != 0:
        raise NativeUnavailableError(f"compiling the forward dynamics failed (exit "
                                     f"{done.returncode}): {done.stderr.strip()[:400]}")


def _load(target: Path, compiled: bool) -> NativeABA:
    try:
        library = ctypes.CDLL(str(target))
        entry = ctypes.cast(getattr(library, ENTRY), ctypes.c_void_p).value
    except (OSError, AttributeError) as failure:
        raise NativeUnavailableError(f"the compiled forward dynamics {target} does not load "
                                     f"({failure})") from failure
    if not entry:
        raise NativeUnavailableError(f"{target} has no {ENTRY}")
    return NativeABA(target, int(entry), compiled, library)
