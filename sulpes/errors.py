"""The sulpes exception tree.

Every error a user can cause derives from :class:`SulpesError` and from the builtin that fits it
(``ValueError``, ``LookupError``, ...), so ``except ValueError`` keeps working.  Each keeps the
offending value as an attribute and says in its message what to change.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "ConfigError",
    "FrameNotFoundError",
    "JointNotFoundError",
    "ResultFileError",
    "SeaDriveError",
    "SingularityError",
    "SulpesError",
    "TimeStepError",
    "UrdfError",
    "UrdfParseError",
    "UrdfWarning",
    "WorkspaceError",
]


class SulpesError(Exception):
    """Base class of every error raised by sulpes."""


class UrdfError(SulpesError, ValueError):
    """A robot description is invalid.

    Attributes:
        file: The URDF file (or ``"<string>"``).
        element: A short path to the offending element, e.g. ``link[upper_arm]/inertial/mass``.
        value: The offending value, as read.
    """

    def __init__(self, file: str | Path, element: str, value: Any, problem: str, fix: str) -> None:
        self.file = str(file)
        self.element = element
        self.value = value
        self.problem = problem
        super().__init__(f"{self.file}: {element}: {problem} (got {value!r}). {fix}")


class UrdfParseError(UrdfError):
    """The file is not well-formed XML, or its root is not ``<robot>``."""


class SeaDriveError(UrdfError):
    """An actuated joint lacks its SEA drive, or a drive parameter is invalid."""


class FrameNotFoundError(SulpesError, LookupError):
    """A frame name does not exist in the model; ``available`` lists those that do."""

    def __init__(self, file: str | Path, name: str, available: Sequence[str]) -> None:
        self.file = str(file)
        self.name = name
        self.available = tuple(available)
        super().__init__(
            f"{self.file}: end-effector frame {name!r} does not exist. "
            f"Frames in this model: {', '.join(self.available)}."
        )


class JointNotFoundError(SulpesError, LookupError):
    """A joint name does not exist in the model; ``available`` lists those that do."""

    def __init__(self, file: str | Path, element: str, name: str, available: Sequence[str]) -> None:
        self.file = str(file)
        self.element = element
        self.name = name
        self.available = tuple(available)
        super().__init__(
            f"{self.file}: {element}: joint {name!r} does not exist. "
            f"Actuated joints in this model: {', '.join(self.available)}."
        )


class WorkspaceError(SulpesError, ValueError):
    """A task point cannot be reached.

    Attributes:
        time: The first time [s] at which the task fails.
        point: The task point at that time, world frame [m].
        reach: ``(min, max)`` distance from the first joint that the end effector can reach [m],
            where it is known, else ``None``.
    """

    def __init__(self, message: str, time: float, point: Sequence[float] | np.ndarray,
                 reach: tuple[float, float] | None = None) -> None:
        self.time = float(time)
        self.point = tuple(float(p) for p in point)
        self.reach = reach
        super().__init__(message)


class SingularityError(WorkspaceError):
    """The task passes through, or too close to, a kinematic singularity."""


class ConfigError(SulpesError, ValueError):
    """A run parameter or configuration value is invalid.

    Attributes:
        key: The parameter or configuration key.
        value: The offending value.
    """

    def __init__(self, key: str, value: Any, problem: str, fix: str = "") -> None:
        self.key = key
        self.value = value
        message = f"{key}: {problem} (got {value!r})."
        super().__init__(f"{message} {fix}".strip())


class TimeStepError(ConfigError):
    """A time step is non-positive, too large for the plant, or not a whole multiple."""


class ResultFileError(SulpesError, OSError):
    """A saved result cannot be read, or would overwrite an existing file."""


class UrdfWarning(UserWarning):
    """A doubtful value in a robot description that does not stop loading (e.g. a welded link's
    inertia that fails the triangle inequality while the body it is merged into is valid)."""


class HardwareError(SulpesError, RuntimeError):
    """A drive or the real-time loop cannot go on (sulpes.hw): the message says why and what
    to check.  The drive has been quick-stopped before this is raised."""


class DriveTimeoutError(HardwareError, TimeoutError):
    """A drive did not answer within its deadline (its process data did not arrive).

    Attributes:
        waited: How long the read waited [s].
    """

    def __init__(self, message: str, waited: float) -> None:
        self.waited = float(waited)
        super().__init__(message)


class MissingExtraError(SulpesError, ImportError):
    """An optional dependency is not installed; the message gives the ``pip install``."""
