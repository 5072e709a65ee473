"""A simulation's result: every logged signal as an array, with the run's metadata.

:class:`SimulationResult` saves to and loads from one ``.npz`` file.  What the file keeps: every
signal of the dataclass below and every controller diagnostic, at every ``log_every``-th control
sample (the metadata's ``log_every``; default 1), as float64, or as float32 in a compressed
archive with ``compact=True``; and the metadata as JSON (versions, robot, controller and its
parameters, task, patient, noise, seed, timing, safety events, faults, and ``storage``).
"""

from __future__ import annotations

import json
import re
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sulpes.errors import ConfigError, ResultFileError

__all__ = ["SIGNALS", "SimulationResult"]

_FORMAT = "sulpes-result-1"

SIGNALS = (
    "theta_link", "dtheta_link", "theta_motor", "dtheta_motor",
    "meas_theta_link", "meas_dtheta_link", "meas_theta_motor", "meas_dtheta_motor",
    "meas_spring_torque", "spring_torque", "theta_d", "dtheta_d", "ddtheta_d",
    "motor_torque_cmd", "motor_torque", "assist_torque_ref", "patient_torque",
    "p_desired", "p_endpoint",
)


_JOINT_UNITS = {
    # signal: (unit of a rotary joint, unit of a prismatic joint)
    "theta_link": ("rad", "m"), "dtheta_link": ("rad_s", "m_s"),
    "theta_motor": ("rad", "m"), "dtheta_motor": ("rad_s", "m_s"),
    "meas_theta_link": ("rad", "m"), "meas_dtheta_link": ("rad_s", "m_s"),
    "meas_theta_motor": ("rad", "m"), "meas_dtheta_motor": ("rad_s", "m_s"),
    "meas_spring_torque": ("Nm", "N"), "spring_torque": ("Nm", "N"),
    "theta_d": ("rad", "m"), "dtheta_d": ("rad_s", "m_s"), "ddtheta_d": ("rad_s2", "m_s2"),
    "motor_torque_cmd": ("Nm", "N"), "motor_torque": ("Nm", "N"),
    "assist_torque_ref": ("Nm", "N"), "patient_torque": ("Nm", "N"),
}
"""The unit suffix of each joint signal's columns in :meth:`SimulationResult.to_table`."""
_CARTESIAN = ("p_desired", "p_endpoint")


def _column_label(name: str) -> str:
    """A joint name as it appears in a column name: letters, digits and ``_`` only."""
    return re.sub(r"[^0-9A-Za-z_]+", "_", str(name)).strip("_")


def _joint_labels(metadata: dict[str, Any], n: int) -> tuple[list[str], list[bool]]:
    """Column labels of the n joints (their names when known and distinct, else 1..n) and
    whether each joint is prismatic (from ``metadata["robot"]["joint_types"]`` if recorded)."""
    robot = metadata.get("robot") if isinstance(metadata, dict) else None
    robot = robot if isinstance(robot, dict) else {}
    names = robot.get("joint_names")
    labels = [_column_label(x) for x in names] if isinstance(names, list) else []
    if len(labels) != n or len(set(labels)) != n or not all(labels):
        labels = [str(j + 1) for j in range(n)]
    types = robot.get("joint_types")
    prismatic = [str(x).lower() == "prismatic" for x in types] \
        if isinstance(types, list) and len(types) == n else [False] * n
    return labels, prismatic


@dataclass(eq=False)
class SimulationResult:
    """Every signal of a run, sampled at the control instants ``t`` (N samples).

    Joint signals have shape (N, n); Cartesian ones (N, 3) in the world frame [m].  The motor
    torque of sample k is held over [t_k, t_k + control period).  ``diagnostics`` holds the
    controller's internal signals by name.
    """

    t: np.ndarray
    """Sample times [s], shape (N,)."""
    theta_link: np.ndarray
    """True θ_l [rad]."""
    dtheta_link: np.ndarray
    """True θ̇_l [rad/s]."""
    theta_motor: np.ndarray
    """True θ_m [rad]."""
    dtheta_motor: np.ndarray
    """True θ̇_m [rad/s]."""
    meas_theta_link: np.ndarray
    """Measured θ_l [rad], as the controller received it (after any sensor fault and the
    supervisor's plausibility check)."""
    meas_dtheta_link: np.ndarray
    """Measured θ̇_l [rad/s]."""
    meas_theta_motor: np.ndarray
    """Measured θ_m [rad]."""
    meas_dtheta_motor: np.ndarray
    """Measured θ̇_m [rad/s]."""
    meas_spring_torque: np.ndarray
    """Measured τ_s [N·m]."""
    spring_torque: np.ndarray
    """True τ_s, SPEC eq. (3) [N·m]."""
    theta_d: np.ndarray
    """Desired joint angles θ_d [rad]."""
    dtheta_d: np.ndarray
    """θ̇_d [rad/s]."""
    ddtheta_d: np.ndarray
    """θ̈_d [rad/s²]."""
    motor_torque_cmd: np.ndarray
    """τ_m as commanded by the controller [N·m]."""
    motor_torque: np.ndarray
    """τ_m as applied, after the drive's saturation [N·m]."""
    assist_torque_ref: np.ndarray
    """τ_r, the assistive-torque reference (SPEC eq. 6) [N·m]; NaN if the controller has none."""
    patient_torque: np.ndarray
    """τ_p, SPEC eq. (5), at the sample instants [N·m]."""
    p_desired: np.ndarray
    """P_d, the desired hand position [m], shape (N, 3)."""
    p_endpoint: np.ndarray
    """P_p = FK(true θ_l), the patient's hand position [m], shape (N, 3)."""
    diagnostics: dict[str, np.ndarray] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def endpoint_error(self) -> np.ndarray:
        """P_d − P_p in the world frame [m], shape (N, 3)."""
        return self.p_desired - self.p_endpoint

    def __len__(self) -> int:
        return len(self.t)

    def to_table(self) -> dict[str, np.ndarray]:
        """Every logged signal as named 1-D columns of N rows, units in the names.

        ``pandas.DataFrame(result.to_table())`` gives one row per logged sample.  The columns,
        in this order:

        - ``t_s``: the sample time [s];
        - one column per joint of each joint signal, ``<signal>_<joint>_<unit>``, e.g.
          ``theta_link_shoulder_rad``, ``motor_torque_cmd_elbow_Nm``.  ``<joint>`` is the
          robot's joint name from ``metadata["robot"]["joint_names"]`` (characters other than
          letters, digits and ``_`` replaced by ``_``); when the names are not recorded, or two
          of them would give the same column, the joints are numbered 1..n instead
          (``theta_link_1_rad``).  Units: ``rad``, ``rad_s`` (rad/s), ``rad_s2`` (rad/s²),
          ``Nm``; a joint that ``metadata["robot"]["joint_types"]`` marks prismatic gets ``m``,
          ``m_s``, ``m_s2`` and ``N`` instead;
        - ``p_desired_<x|y|z>_m`` and ``p_endpoint_<x|y|z>_m``, world frame [m];
        - every controller diagnostic, ``diag_<name>`` for a scalar one and ``diag_<name>_<j>``
          (j = 1..m, the diagnostic's own component index, flattened in C order when it has
          more than one axis) otherwise.  Diagnostics carry no unit in their names: each
          controller defines its own (see its documentation).

        Columns are views or copies of the result's arrays, in their dtype (float64 as
        simulated; float32 for a ``compact`` file).

        Raises:
            ResultFileError: A signal does not have N rows, or a column name would repeat.
        """
        n_rows = len(self.t)
        table: dict[str, np.ndarray] = {"t_s": np.asarray(self.t).reshape(-1)}

        def add(name: str, column: np.ndarray) -> None:
            if name in table:
                raise ResultFileError(f"column {name!r} would appear twice; rename the "
                                      "diagnostic or the joint that gives it.")
            table[name] = column

        def rows(name: str, values: np.ndarray) -> np.ndarray:
            values = np.asarray(values)
            if values.ndim == 0 or values.shape[0] != n_rows:
                raise ResultFileError(f"signal {name!r} has shape {values.shape}, expected "
                                      f"{n_rows} rows (one per sample of t).")
            return values.reshape(n_rows, -1)

        n_joints = rows("theta_link", self.theta_link).shape[1]
        labels, prismatic = _joint_labels(self.metadata, n_joints)
        for name, (rotary, linear) in _JOINT_UNITS.items():
            values = rows(name, getattr(self, name))
            if values.shape[1] != n_joints:
                raise ResultFileError(f"signal {name!r} has {values.shape[1]} columns, "
                                      f"expected one per joint ({n_joints}).")
            for j, label in enumerate(labels):
                add(f"{name}_{label}_{linear if prismatic[j] else rotary}", values[:, j])
        for name in _CARTESIAN:
            values = rows(name, getattr(self, name))
            if values.shape[1] != 3:
                raise ResultFileError(f"signal {name!r} has {values.shape[1]} columns, "
                                      "expected 3 (x, y, z).")
            for j, axis in enumerate("xyz"):
                add(f"{name}_{axis}_m", values[:, j])
        for key, diag in self.diagnostics.items():
            values = rows(f"diagnostic {key}", diag)
            label = _column_label(key) or "unnamed"
            if np.asarray(diag).ndim == 1:
                add(f"diag_{label}", values[:, 0])
            else:
                for j in range(values.shape[1]):
                    add(f"diag_{label}_{j + 1}", values[:, j])
        return table

    def decimated(self, every: int) -> SimulationResult:
        """Every ``every``-th sample (the first one included), as a new result.

        Raises:
            ConfigError: ``every`` is not a positive whole number.
        """
        if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
            raise ConfigError("log_every", every, "must be a whole number >= 1")
        if every == 1:
            return self
        meta = dict(self.metadata)
        meta["log_every"] = int(every) * int(meta.get("log_every", 1))
        return SimulationResult(
            t=self.t[::every], **{k: getattr(self, k)[::every] for k in SIGNALS},
            diagnostics={k: v[::every] for k, v in self.diagnostics.items()}, metadata=meta)

    def save(self, path: str | Path, *, overwrite: bool = False, log_every: int = 1,
             compact: bool = False) -> Path:
        """Write the result to one ``.npz`` file (arrays plus JSON metadata), atomically.

        Args:
            path: Target file (``.npz`` is appended if missing).
            overwrite: Replace an existing file.
            log_every: Keep every N-th sample (``t`` included); the metadata records it.
            compact: Store the signals as float32 (``t`` stays float64) in a compressed
                archive; :meth:`load` returns exactly what was written.

        The file is written under a temporary name beside the target and renamed into place,
        so an interrupted save never leaves a partial ``.npz`` under the target's name.

        Raises:
            ResultFileError: The file exists and ``overwrite`` is False.
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(path.suffix + ".npz") if path.suffix else \
                path.with_suffix(".npz")
        if path.exists() and not overwrite:
            raise ResultFileError(f"{path} exists; pass overwrite=True (or --force) to replace it.")
        result = self.decimated(log_every)
        dtype = np.float32 if compact else None
        arrays = {"t": result.t, **{name: np.asarray(getattr(result, name), dtype=dtype)
                                    for name in SIGNALS}}
        arrays.update({f"diag__{k}": np.asarray(v, dtype=dtype)
                       for k, v in result.diagnostics.items()})
        meta = dict(result.metadata)
        meta["storage"] = "float32, compressed" if compact else "float64"
        header = json.dumps({"format": _FORMAT, "metadata": meta}, sort_keys=True)
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(f".{path.name}.partial")
        try:
            with partial.open("wb") as handle:
                writer: Any = np.savez_compressed if compact else np.savez
                writer(handle, __header__=np.array(header), **arrays)
            partial.replace(path)
        finally:
            partial.unlink(missing_ok=True)
        return path

    @classmethod
    def load(cls, path: str | Path) -> SimulationResult:
        """Read a file written by :meth:`save`.

        Raises:
            ResultFileError: The file is missing or is not a sulpes result.
        """
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                header = json.loads(str(data["__header__"]))
                arrays = {k: data[k] for k in data.files if k != "__header__"}
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile,
                zlib.error) as err:
            raise ResultFileError(f"{path}: not a readable sulpes result ({err}); it may be "
                                  "truncated or not written by sulpes. Run it again.") from err
        if not isinstance(header, dict):
            raise ResultFileError(f"{path}: not a sulpes result (no header).")
        if header.get("format") != _FORMAT:
            raise ResultFileError(f"{path}: format {header.get('format')!r}, expected {_FORMAT!r}.")
        missing = [k for k in ("t", *SIGNALS) if k not in arrays]
        if missing:
            raise ResultFileError(f"{path}: missing signals {missing}.")
        diagnostics = {k[len("diag__"):]: v for k, v in arrays.items() if k.startswith("diag__")}
        return cls(t=arrays["t"], **{k: arrays[k] for k in SIGNALS},
                   diagnostics=diagnostics, metadata=header["metadata"])


