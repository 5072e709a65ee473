"""The hardware seam: one :class:`Drive` interface for a simulated plant or a real drive.

A controller never sees a drive: the real-time loop (:mod:`sulpes.hw.runtime`) reads a
:class:`~sulpes.signals.Measurement` from it, hands that to the controller, and writes the
controller's motor torque back.  Whatever is behind the seam (the SEA plant in the same
process, a CANopen drive, the drive emulator) the controller cannot tell.

Life cycle::

    drive.open(period)      # connect and configure, power stage off
    drive.enable(t0)        # energise (CiA 402: shutdown, switch on, enable operation)
    loop:  m = drive.read(); ...; drive.write(tau); drive.idle(next_deadline)
    drive.quick_stop()      # any time, from any thread: ramp the torque to zero, power off
    drive.close()           # always: leaves the drive de-energised and disconnected

Times are on the loop's clock, ``time.perf_counter()`` [s].
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from sulpes.signals import Measurement

__all__ = ["Drive", "require_extra"]


class Drive(ABC):
    """A set of ``n`` SEA joint drives behind one interface.

    ``read`` and ``write`` are called from the loop's thread only; ``quick_stop`` and
    ``safe`` may be called from any thread (the loop's watchdog calls them).
    """

    n: int
    """Number of joints."""
    name: str = "drive"

    @abstractmethod
    def open(self, period: float) -> None:
        """Connect and configure for a control period ``period`` [s]; nothing is energised."""

    @abstractmethod
    def enable(self, t0: float) -> None:
        """Energise every axis; the cyclic exchange starts at clock time ``t0`` [s]."""

    @abstractmethod
    def read(self) -> Measurement:
        """This period's sensor sample (SI units, joint side).

        Raises:
            DriveTimeoutError: The drive did not answer in time (the loop counts a miss).
        """

    @abstractmethod
    def write(self, motor_torque: np.ndarray) -> None:
        """Send this period's motor torque τ_m [N·m], shape (n,), finite."""

    def idle(self, until: float) -> None:  # noqa: B027 - optional hook, nothing by default
        """The loop has nothing to do until clock time ``until`` [s]: a simulated drive
        advances its physics here.  A real drive does nothing."""

    @abstractmethod
    def quick_stop(self) -> None:
        """Ramp every axis's torque to zero and switch its power stage off (CiA 402 quick
        stop).  Idempotent, thread-safe, never raises for a drive that is already safe."""

    @property
    @abstractmethod
    def operating(self) -> bool:
        """Every axis is in OPERATION_ENABLED (the loop stops if one leaves it)."""

    @property
    @abstractmethod
    def safe(self) -> bool:
        """No axis can produce torque (every power stage off), as far as the drive reports."""

    @abstractmethod
    def close(self) -> None:
        """De-energise (quick stop if still operating) and disconnect.  Always safe to call."""

    @property
    def io_delay(self) -> float:
        """The transport delay this backend adds between a sample and the command computed
        from it taking effect [s], beyond the controller's own cycle (0: none).  A predictor
        (``uppac_hw``) is built for it (:func:`sulpes.hw.run.hw_run_config`)."""
        return 0.0

    @property
    def sample_times(self) -> bool:
        """Whether :attr:`Measurement.t <sulpes.signals.Measurement.t>` is the instant the
        sensors were sampled, so that the loop may give a late sample the time that really
        passed (:attr:`LoopParams.sample_tolerance <sulpes.hw.loop_types.LoopParams.
        sample_tolerance>`).  False (the default): the time is when the master asked (a SYNC's
        send time), and a drive locked to the SYNC grid samples on that grid; the controller's
        ``dt`` stays whole periods."""
        return False

    def describe(self) -> dict[str, Any]:
        """What the run folder records about this drive."""
        return {"name": self.name, "joints": self.n}


def require_extra(module: str) -> Any:
    """Import an optional dependency of the ``hw`` extra, or fail with the install hint.

    Raises:
        MissingExtraError: The module is not installed.
    """
    import importlib

    from sulpes.errors import MissingExtraError

    try:
        return importlib.import_module(module)
    except ImportError as err:
        raise MissingExtraError(
            f"the canopen backend needs {module!r}, which is not installed: "
            "pip install 'sulpes[hw]' (canopen and python-can).") from err
