"""The plant's forward dynamics in compiled code: Featherstone's ABA on a Pinocchio model.

The simulation loop integrates SPEC eq. (1) with four forward-dynamics calls per RK4 step.
Called from Python, ``pin.aba`` costs about 1 µs each (2.9 µs on a 6-joint arm), and every call
is a crossing from Python that keeps the rest of the step out of compiled code.  This module
takes the model's constants (joint placements, axes, spatial inertias, armature, gravity) out
of Pinocchio once, when a robot is loaded, and runs the articulated-body algorithm on them in
numba (:func:`aba`), so that a whole control period, or a whole run, is one compiled call.
Where it can, it also generates and compiles C for the arm's structure
(:mod:`sulpes.model.native`: about 0.08 µs per call on the 2-joint arm, against 0.4 µs for the
numba ABA), and compiled code calls whichever passed its check through :func:`forward`.

**Pinocchio stays the model and the oracle.**  :func:`compiled_dynamics` compares the compiled
ABA with ``pin.aba`` at random states before it is used; if they differ by more than
:data:`AGREEMENT` (relative to the size of the acceleration), or the model has a joint this ABA
does not know, it refuses the compiled path with a :class:`CompiledDynamicsWarning` and the run
uses ``pin.aba``; the generated C ABA is checked the same way, and a refusal of it (or a
machine where it cannot be built: no C compiler, no CasADi) leaves the numba ABA, with a
warning.  ``SULPES_DYNAMICS=numba`` in the environment skips the generated C,
``SULPES_DYNAMICS=pinocchio`` chooses ``pin.aba`` always.

Supported joints: revolute and prismatic joints about any axis (Pinocchio's ``RX``, ``RY``,
``RZ``, ``RevoluteUnaligned``, ``PX``, ``PY``, ``PZ``, ``PrismaticUnaligned``) in a tree rooted
at a fixed base, the joints :func:`sulpes.model.robot.load_robot` accepts (one coordinate each).

Spatial vectors follow Pinocchio: motion ``[v; ω]``, force ``[f; n]``, each joint's quantities
in its own frame.  The transform of joint ``i`` is ``X_i``, the 6×6 matrix that maps a motion of
the parent's frame into joint ``i``'s frame (``liMi.actInv``); forces go back with ``X_iᵀ``.
The model is two arrays with named columns (``C_*`` for the constants, ``W_*`` for the
workspace), so compiled code takes it as two arguments; the kernels are in
:mod:`sulpes.model.featherstone` (re-exported here).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import warnings
import weakref
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from sulpes.errors import ConfigError
from sulpes.model.featherstone import (  # noqa: F401  (the kernels and their columns, re-exported)
    C_ARMATURE,
    C_AXIS,
    C_GRAVITY,
    C_INERTIA,
    C_KIND,
    C_P0,
    C_PARENT,
    C_R0,
    CONST_COLUMNS,
    PRISMATIC,
    REVOLUTE,
    S_BLOCKS,
    S_SCRATCH,
    S_WORK,
    W_ACC,
    W_BIAS,
    W_D,
    W_IA,
    W_PA,
    W_POS,
    W_ROT,
    W_U,
    W_U_VEC,
    W_VEL,
    WORK_COLUMNS,
    aba,
    aba_entry,
    frame_positions,
)
from sulpes.model.native import NativeABA, NativeUnavailableError, forward
from sulpes.model.native import build as build_native

__all__ = ["AGREEMENT", "DYNAMICS_CHOICES", "CompiledDynamics", "CompiledDynamicsWarning", "aba",
           "compiled_dynamics", "dynamics_choice", "forward", "frame_positions"]

AGREEMENT = 1e-10
"""Largest difference allowed between the compiled ABA and ``pin.aba`` [relative to
max(1, |θ̈|)], at every one of :data:`CHECK_STATES` random states."""
CHECK_STATES = 64
"""Random states (q in the joint range, speeds and torques of the arm's own scale) at which a
model's compiled ABA is compared with ``pin.aba`` when it is built."""
CHECK_SEED = 20240917
"""The seed of the check's random states (the same check every time)."""
_KINDS = {"JointModelRX": (REVOLUTE, (1.0, 0.0, 0.0)), "JointModelRY": (REVOLUTE, (0.0, 1.0, 0.0)),
          "JointModelRZ": (REVOLUTE, (0.0, 0.0, 1.0)), "JointModelPX": (PRISMATIC, (1.0, 0.0, 0.0)),
          "JointModelPY": (PRISMATIC, (0.0, 1.0, 0.0)),
          "JointModelPZ": (PRISMATIC, (0.0, 0.0, 1.0)),
          "JointModelRevoluteUnaligned": (REVOLUTE, None),
          "JointModelPrismaticUnaligned": (PRISMATIC, None)}


class CompiledDynamicsWarning(UserWarning):
    """The compiled ABA was refused for a model (unsupported joint, or it disagrees with
    ``pin.aba``): the run uses ``pin.aba``, which gives the same physics more slowly."""


@dataclass(frozen=True)
class CompiledDynamics:
    """A model's constants for :func:`aba`, and the workspace the algorithm writes.

    ``const`` has one row per joint (columns ``C_*``), ``work`` one row per joint (columns
    ``W_*``) and a last row of scratch (``S_*``).  One :class:`CompiledDynamics` serves one
    run at a time (the workspace is shared); :meth:`copy` gives another.
    """

    const: np.ndarray
    work: np.ndarray
    agreement: float
    """The largest difference from ``pin.aba`` measured when it was built (relative)."""
    native: NativeABA | None = None
    """The generated C ABA of the arm's structure (:mod:`sulpes.model.native`) where it was
    built and passed its check; ``None``: the numba ABA."""

    @property
    def entry(self) -> int:
        """The address compiled code passes to :func:`sulpes.model.native.forward`: the
        generated library's entry point, else the numba ABA's
        (:func:`~sulpes.model.featherstone.aba_entry`)."""
        return aba_entry() if self.native is None else self.native.entry

    @property
    def kind(self) -> str:
        """``"native"`` (the generated C ABA) or ``"numba"``."""
        return "numba" if self.native is None else "native"

    @property
    def nq(self) -> int:
        """The model's joints (one coordinate each)."""
        return int(self.const.shape[0])

    @classmethod
    def from_model(cls, model: Any) -> CompiledDynamics:
        """The arrays of ``model`` (a ``pinocchio.Model``).

        Raises:
            ValueError: A joint is not one of the supported kinds, or has more than one
                coordinate (the message names it).
        """
        n = model.njoints - 1
        if model.nq != n or model.nv != n:
            raise ValueError(f"the compiled ABA needs one coordinate per joint (nq = nv = "
                             f"{n} joints), the model has nq = {model.nq}, nv = {model.nv}")
        const = np.zeros((n, CONST_COLUMNS))
        gravity = np.asarray(model.gravity.vector, dtype=float)
        armature = np.asarray(model.armature, dtype=float)
        for i in range(1, model.njoints):
            joint = model.joints[i]
            name = joint.shortname()
            if name not in _KINDS or joint.idx_v != i - 1 or joint.idx_q != i - 1:
                raise ValueError(f"joint {model.names[i]!r} is a {name}; the compiled ABA knows "
                                 f"{', '.join(sorted(_KINDS))}")
            row = const[i - 1]
            kind, fixed = _KINDS[name]
            row[C_PARENT] = model.parents[i] - 1
            row[C_KIND] = kind
            row[C_AXIS:C_AXIS + 3] = fixed if fixed is not None else np.asarray(
                joint.extract().axis)
            row[C_R0:C_R0 + 9] = np.asarray(model.jointPlacements[i].rotation).ravel()
            row[C_P0:C_P0 + 3] = model.jointPlacements[i].translation
            row[C_INERTIA:C_INERTIA + 36] = np.asarray(model.inertias[i].matrix()).ravel()
            row[C_ARMATURE] = armature[i - 1]
            row[C_GRAVITY:C_GRAVITY + 6] = gravity
        return cls(const, np.zeros((n + 1, WORK_COLUMNS)), math.nan)

    def copy(self) -> CompiledDynamics:
        """The same constants with a workspace of its own."""
        return CompiledDynamics(self.const, np.zeros_like(self.work), self.agreement,
                                self.native)

    def forward(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """θ̈ = FD(q, v, τ) [rad/s²] (SPEC eq. 1 solved for the acceleration), by :func:`aba`."""
        out = np.zeros(self.nq)
        forward(self.const, self.work, self.entry, np.ascontiguousarray(q, dtype=float),
                np.ascontiguousarray(v, dtype=float), np.ascontiguousarray(tau, dtype=float),
                out)
        return out

    def positions(self, theta: np.ndarray, joint: int, point: np.ndarray) -> np.ndarray:
        """World positions [m], shape (N, 3), of ``point`` (fixed in the frame of Pinocchio's
        joint ``joint``, 1-based) at each row of ``theta`` (N, nq): :func:`frame_positions`."""
        theta = np.ascontiguousarray(np.atleast_2d(theta), dtype=float)
        out = np.empty((theta.shape[0], 3))
        frame_positions(self.const, self.work, theta, int(joint) - 1,
                        np.ascontiguousarray(point, dtype=float), out)
        return out

    def kinematics_disagreement(self, model: Any, rng: np.random.Generator, states: int
                                ) -> float:
        """The largest difference [m] from Pinocchio's forward kinematics of every joint's
        origin and of a point 0.1 m off it, over ``states`` random states."""
        data = model.createData()
        low = np.where(np.isfinite(model.lowerPositionLimit), model.lowerPositionLimit, -math.pi)
        high = np.where(np.isfinite(model.upperPositionLimit), model.upperPositionLimit, math.pi)
        theta = rng.uniform(low, high, size=(states, self.nq))
        point = np.array([0.1, -0.05, 0.07])
        worst = 0.0
        for joint in range(1, model.njoints):
            got = self.positions(theta, joint, point)
            for k in range(states):
                pin.forwardKinematics(model, data, theta[k])
                expected = data.oMi[joint].act(point)
                error = float(np.max(np.abs(got[k] - expected)))
                if not math.isfinite(error):
                    return math.inf
                worst = max(worst, error)
        return worst

    def disagreement(self, model: Any, rng: np.random.Generator, states: int) -> float:
        """The largest relative difference from ``pin.aba`` over ``states`` random states."""
        data = model.createData()
        low = np.where(np.isfinite(model.lowerPositionLimit), model.lowerPositionLimit, -math.pi)
        high = np.where(np.isfinite(model.upperPositionLimit), model.upperPositionLimit, math.pi)
        worst = 0.0
        for _ in range(states):
            q = rng.uniform(low, high)
            v = rng.normal(0.0, 3.0, self.nq)
            tau = rng.normal(0.0, 20.0, self.nq)
            expected = pin.aba(model, data, q, v, tau)
            got = self.forward(q, v, tau)
            scale = max(1.0, float(np.max(np.abs(expected))))
            error = float(np.max(np.abs(got - expected))) / scale
            if not math.isfinite(error):
                return math.inf
            worst = max(worst, error)
        return worst


DYNAMICS_CHOICES = ("compiled", "numba", "pinocchio")
"""What ``SULPES_DYNAMICS`` may ask for: ``compiled`` (the default: the generated C ABA of
:mod:`sulpes.model.native`, else the numba ABA, else ``pin.aba``, each checked against
``pin.aba`` first), ``numba`` (the numba ABA, else ``pin.aba``), ``pinocchio`` (``pin.aba``)."""


def dynamics_choice() -> str:
    """One of :data:`DYNAMICS_CHOICES`: the forward dynamics the environment asks for
    (``SULPES_DYNAMICS``; default ``compiled``, which falls back by itself).

    Raises:
        ConfigError: ``SULPES_DYNAMICS`` is set to anything else.
    """
    raw = os.environ.get("SULPES_DYNAMICS", "")
    choice = raw.strip().lower() or "compiled"
    if choice not in DYNAMICS_CHOICES:
        raise ConfigError("SULPES_DYNAMICS", raw, "must be 'compiled', 'numba' or 'pinocchio'",
                          "Unset it for the fastest checked forward dynamics, set it to "
                          "'numba' to skip the generated C ABA, or to 'pinocchio' to run on "
                          "pin.aba itself.")
    return choice


_BUILT: weakref.WeakKeyDictionary[Any, dict[str, CompiledDynamics | None]] = \
    weakref.WeakKeyDictionary()


def compiled_dynamics(model: Any, *, label: str = "the robot") -> CompiledDynamics | None:
    """The checked compiled ABA of ``model``, or ``None`` where the run must use ``pin.aba``.

    Built once per model object and checked against ``pin.aba`` at :data:`CHECK_STATES`
    random states (seeded, so the check is the same every time).  A refusal warns once, with
    :class:`CompiledDynamicsWarning`, saying why; ``SULPES_DYNAMICS=pinocchio`` returns
    ``None`` without a warning.
    """
    choice = dynamics_choice()
    if choice == "pinocchio":
        return None
    try:
        return _BUILT[model][choice]
    except (KeyError, TypeError):
        pass
    built: CompiledDynamics | None = None
    reason = ""
    try:
        candidate = CompiledDynamics.from_model(model)
        if choice == "compiled":
            built = _native(candidate, model, label)
        if built is None:  # the numba ABA, checked the same way
            error = _disagreement(candidate, model)
            if error > AGREEMENT:
                reason = (f"it differs from pin.aba (or Pinocchio's kinematics) by {error:.3g} "
                          f"at a random state, more than {AGREEMENT:g}")
            else:
                built = dataclasses.replace(candidate, agreement=error)
    except ValueError as refusal:
        built, reason = None, str(refusal)
    except Exception as failure:  # numba could not compile (no compiler, a broken install)
        built, reason = None, f"it could not be compiled ({type(failure).__name__}: {failure})"
    if built is None:
        warnings.warn(f"compiled forward dynamics refused for {label}: {reason}; the run uses "
                      "pin.aba (the same physics, slower)", CompiledDynamicsWarning,
                      stacklevel=2)
    with contextlib.suppress(TypeError):  # a model that takes no weak reference: built again
        _BUILT.setdefault(model, {})[choice] = built
    return built


def _disagreement(candidate: CompiledDynamics, model: Any) -> float:
    """The check of a candidate: its largest difference from ``pin.aba`` at
    :data:`CHECK_STATES` seeded random states and from Pinocchio's kinematics at 8."""
    rng = np.random.default_rng(CHECK_SEED)
    return max(candidate.disagreement(model, rng, CHECK_STATES),
               candidate.kinematics_disagreement(model, rng, 8))


def _native(candidate: CompiledDynamics, model: Any, label: str) -> CompiledDynamics | None:
    """``candidate`` with the generated C ABA of its structure where that builds and passes
    the check; else ``None`` (the numba ABA is tried next), with a
    :class:`CompiledDynamicsWarning` that says why."""
    try:
        library = build_native(candidate.const)
    except NativeUnavailableError as why:
        warnings.warn(f"generated C forward dynamics unavailable for {label}: {why}; the run "
                      "uses the numba ABA (the same physics, slower)", CompiledDynamicsWarning,
                      stacklevel=3)
        return None
    native = dataclasses.replace(candidate, native=library)
    error = _disagreement(native, model)
    if not error <= AGREEMENT:
        warnings.warn(f"generated C forward dynamics refused for {label}: it differs from "
                      f"pin.aba by {error:.3g} at a random state, more than {AGREEMENT:g}; the "
                      "run uses the numba ABA (the same physics, slower)",
                      CompiledDynamicsWarning, stacklevel=3)
        return None
    return dataclasses.replace(native, agreement=error)
