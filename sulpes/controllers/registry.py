"""The controllers a run can name, and how each is built: a registry the floors above write into.

A lower floor must be able to build a controller that a higher one defines: a run config, or
:func:`sulpes.studies.scenarios.make_controller`, names ``uppac_kf``, and the future-work trainer
that
builds it lives in :mod:`sulpes.future`, which imports the scenarios.  Rather than import
upward, the scenarios read this registry, and each floor registers its own controllers when it
is imported: :mod:`sulpes.studies.scenarios` the paper's three and ``pd``, :mod:`sulpes.future` its
trainers (``import sulpes.future``; the ``sulpes`` command does).

An entry holds what the run needs to know about a controller besides its class: the gain table
of a :class:`~sulpes.studies.scenarios.Scenario` it reads, whether its builder needs the robot,
whether
its patient follows the controller's own (warped) cue, and whether it keeps diagnostics that the
loop does not log.  This module imports nothing of sulpes but the controller interface and the
errors (tests/test_architecture.py).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from sulpes.controllers.base import Controller
from sulpes.errors import ConfigError, did_you_mean

__all__ = ["ControllerEntry", "controller_entry", "controller_names", "find_controller",
           "register_controller", "unknown_controller_hint"]


@dataclass(frozen=True)
class ControllerEntry:
    """How to build one named controller, and what a run does differently for it."""

    name: str
    """The name a run config and :func:`~sulpes.studies.scenarios.make_controller` take."""
    build: Callable[[Any, int, Any], Controller]
    """``build(scenario, n, robot)``: the controller for ``n`` joints with the scenario's gains;
    ``robot`` is the plant's :class:`~sulpes.model.robot.Robot` when :attr:`needs_robot`, else
    ``None``."""
    gains: str
    """The scenario's gain table it reads (``[uppac]``, ``[nnsmc]``, …): its own name for the
    paper's controllers and ``pd``, ``"uppac"`` for the future-work trainers."""
    needs_robot: bool = False
    """The builder needs the robot (a phase table solved by the task's IK on it)."""
    cue_load: Callable[[Controller, Any, Any, float], Any] | None = None
    """For a controller whose patient follows its warped cue:
    ``cue_load(controller, patient, trajectory, plant_dt)`` is the stage that adds the patient's
    pull toward the cue through the loop's link-torque channel (``faults=``)."""
    keeps_history: bool = False
    """The controller's ``history`` holds per-sample diagnostics the loop does not log;
    :func:`~sulpes.studies.scenarios.run_scenario` copies them into the result."""

    def __post_init__(self) -> None:
        if not (isinstance(self.name, str) and self.name.isidentifier()):
            raise ConfigError("controller", self.name, "a controller name is one identifier",
                              "Use letters, digits and underscores, e.g. 'uppac_kf'.")
        if not callable(self.build):
            raise ConfigError(f"{self.name}.build", self.build, "must be callable as "
                              "build(scenario, n, robot) -> Controller")


_ENTRIES: dict[str, ControllerEntry] = {}


def register_controller(entry: ControllerEntry) -> ControllerEntry:
    """Add ``entry`` under its name; the same builder registering again (a module imported
    a second time) replaces its entry.

    Raises:
        ConfigError: Another entry has that name already.
    """
    known = _ENTRIES.get(entry.name)
    same_builder = known is not None and (known.build.__module__, known.build.__qualname__) \
        == (entry.build.__module__, entry.build.__qualname__)
    if known is not None and not same_builder:
        raise ConfigError("controller", entry.name, "is registered already by another builder",
                          "Choose another name for the new controller.")
    _ENTRIES[entry.name] = entry
    return entry


def controller_names() -> tuple[str, ...]:
    """The names registered now, in registration order."""
    return tuple(_ENTRIES)


def find_controller(name: object) -> ControllerEntry | None:
    """The entry of ``name``, or ``None`` if no controller has that name."""
    return _ENTRIES.get(name) if isinstance(name, str) else None


def controller_entry(name: object, key: str = "controller") -> ControllerEntry:
    """The entry of ``name``.

    Raises:
        ConfigError: No controller has that name; the message lists the registered ones,
            suggests the nearest, and says how the future-work controllers get registered.
    """
    entry = find_controller(name)
    if entry is not None:
        return entry
    raise ConfigError(key, name, f"unknown controller; available: "
                      f"{', '.join(controller_names())}", unknown_controller_hint(name))


def unknown_controller_hint(name: object) -> str:
    """The fix for an unknown controller ``name``: the nearest registered name, and, while
    :mod:`sulpes.future` has registered nothing, how its trainers get registered."""
    hint = did_you_mean(name, controller_names()).strip()
    if not any(e.build.__module__.startswith("sulpes.future") for e in _ENTRIES.values()):
        hint = (f"{hint} The future-work trainers (uppac_kf, uppac_aan, uppac_speed, "
                "uppac_hw) are registered when sulpes.future is imported.").lstrip()
    return hint
