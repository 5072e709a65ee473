"""A simulation's result: every logged signal as an array, with the run's metadata.

:class:`SimulationResult` saves to and loads from one ``.npz`` file.  What the file keeps: every
signal of the dataclass below and every controller diagnostic, at every ``log_every``-th control
sample (the metadata's ``log_every``; default 1), as float64, or as float32 in a compressed
archive with ``compact=True``; and the metadata as JSON (versions, robot, controller and its
parameters, task, patient, noise, seed, timing, safety events, faults, and ``storage``).
"""

from __future__ import annotations

import json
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


