"""The drive emulator in a process of its own, on the loopback udp bus.

In the loop's process, the emulator's threads (bus notifier, firmware watchdog, heartbeat)
share the interpreter lock with the loop: every SYNC's physics and TPDOs wait for the loop to
let go of it, and the loop's cycle waits for them.  A drive has a CPU of its own;
:class:`EmulatorProcess` gives the emulator an interpreter of its own.  It starts
:class:`~sulpes.hw.emulator.DriveEmulator` in a child process (``spawn``) as the hub of a
:class:`~sulpes.hw.udpbus.UdpBus` on ``127.0.0.1`` (a free port), and the master joins that
bus (``interface="udp"``, :attr:`EmulatorProcess.channel`).  The child runs under the
scheduler it is given (``realtime``: SCHED_FIFO priority, 0 normal).

Only what the host needs crosses the pipe: the drive's events (:meth:`events`, for
:func:`sulpes.hw.sim.describe_fault`) and the count of SYNCs, at the end.
"""

from __future__ import annotations

import contextlib
import gc
import multiprocessing
import uuid
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

from sulpes.errors import HardwareError
from sulpes.hw.cia402 import DriveParams
from sulpes.hw.sim import require_setup
from sulpes.model.robot import Robot
from sulpes.sim.setup import PlantSetup
from sulpes.tasks import JointTrajectory

__all__ = ["EmulatorProcess", "start_emulator", "emulator_events"]

_START_TIMEOUT = 120.0
"""How long the child may take to import, compile and join [s] (a cold numba cache)."""


def _serve(conn: Connection, robot: Robot, setup: PlantSetup, trajectory: JointTrajectory,
           plant_dt: float, params: DriveParams, realtime: int) -> None:
    """The child: start the emulator as the udp bus hub, say its port, answer the host."""
    from sulpes.hw.emulator import DriveEmulator
    from sulpes.hw.floor import enter_realtime

    try:
        enter_realtime(realtime)
        emulator = DriveEmulator(robot, setup, trajectory, channel="hub:127.0.0.1:0",
                                 interface="udp", plant_dt=plant_dt, params=params).start()
    except BaseException as err:  # the host must hear why, not wait for the timeout
        conn.send(("error", f"{type(err).__name__}: {err}"))
        return
    # As the loop does for its run: no collector pauses in the firmware (what it allocates per
    # frame is freed by reference counting; the objects made at start are frozen).
    gc.collect()
    gc.freeze()
    gc.disable()
    conn.send(("ready", emulator.port))
    try:
        while True:
            try:
                request = conn.recv()
            except EOFError:
                return
            if request == "events":
                conn.send(list(emulator.logic.events))
            elif request == "stop":
                break
    finally:
        emulator.stop()
        with contextlib.suppress(BrokenPipeError, OSError):
            conn.send({"events": list(emulator.logic.events), "syncs": emulator.syncs})


class EmulatorProcess:
    """:class:`~sulpes.hw.emulator.DriveEmulator` in a child process, on the udp bus.

    Args:
        robot, setup, trajectory, plant_dt, params: As for the emulator (``setup``: a
            :class:`~sulpes.sim.setup.PlantSetup`, sent to the child).
        realtime: The child's SCHED_FIFO priority (0: the normal scheduler).
    """

    def __init__(self, robot: Robot, setup: PlantSetup, trajectory: JointTrajectory, *,
                 plant_dt: float, params: DriveParams, realtime: int = 0) -> None:
        require_setup(setup, "EmulatorProcess")  # here, not in the child after its start
        self._args = (robot, setup, trajectory, float(plant_dt), params, int(realtime))
        self._process: Any = None
        self._conn: Connection | None = None
        self.channel = ""
        self.syncs = 0
        self._final: list[Any] | None = None

    def start(self) -> EmulatorProcess:
        """Start the child and wait for its bus (raises :class:`HardwareError` if it fails)."""
        context = multiprocessing.get_context("spawn")
        parent, child = context.Pipe()
        self._process = context.Process(target=_serve, args=(child, *self._args),
                                        name="sulpes-drive-emulator", daemon=True)
        self._process.start()
        child.close()
        self._conn = parent
        if not parent.poll(_START_TIMEOUT):
            self.stop()
            raise HardwareError(f"the drive emulator's process did not start within "
                                f"{_START_TIMEOUT:g} s.")
        try:
            kind, value = parent.recv()
        except (EOFError, OSError):
            kind, value = "error", f"it exited with code {self._process.exitcode}"
        if kind != "ready":
            self.stop()
            raise HardwareError(f"the drive emulator's process failed to start: {value}")
        self.channel = f"127.0.0.1:{value}"
        return self

    def events(self) -> list[Any]:
        """The drive's state-machine events so far (the child's ``logic.events``)."""
        if self._final is not None:
            return self._final
        if self._conn is None:
            return []
        try:
            self._conn.send("events")
            if self._conn.poll(5.0):
                return list(self._conn.recv())
        except (BrokenPipeError, EOFError, OSError):
            pass
        return []

    def stop(self) -> None:
        """Stop the emulator (it leaves the bus) and the child; keeps its events."""
        conn, self._conn = self._conn, None
        if conn is not None:
            try:
                conn.send("stop")
                if conn.poll(5.0):
                    final = conn.recv()
                    if isinstance(final, dict):
                        self._final = list(final["events"])
                        self.syncs = int(final["syncs"])
            except (BrokenPipeError, EOFError, OSError):
                pass
            conn.close()
        if self._process is not None:
            self._process.join(timeout=5.0)
            if self._process.is_alive():
                self._process.kill()
                self._process.join(timeout=1.0)
            self._process = None

    def __enter__(self) -> EmulatorProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def start_emulator(robot: Robot, setup: PlantSetup, trajectory: JointTrajectory,
                   interface: str, channel: str | None, *, plant_dt: float,
                   params: DriveParams, realtime: int = 0,
                   ) -> tuple[Any, str | None, Callable[[], None]]:
    """The drive emulator that ``sulpes hw run`` starts for ``interface``: ``udp`` without a
    channel, in a process of its own (SCHED_FIFO one step below the loop's ``realtime``, so
    that on a small machine the loop keeps its core); ``virtual``, in this process (its
    threads inherit this thread's scheduling class, switched here); else none (real drives).

    Returns:
        The emulator (or None), the channel to join, and the undo of the scheduling switch.
    """
    if interface == "udp" and channel is None:
        emulator = EmulatorProcess(robot, setup, trajectory, plant_dt=plant_dt,
                                   params=params,
                                   realtime=max(1, realtime - 1) if realtime else 0).start()
        return emulator, emulator.channel, _nothing
    if interface == "virtual":
        from sulpes.hw.emulator import DriveEmulator
        from sulpes.hw.floor import enter_realtime

        channel = channel or f"sulpes-{uuid.uuid4().hex[:8]}"
        _, restore = enter_realtime(realtime)
        try:
            local = DriveEmulator(robot, setup, trajectory, channel=channel,
                                  interface=interface, plant_dt=plant_dt, params=params).start()
        except BaseException:
            restore()
            raise
        return local, channel, restore
    return None, channel, _nothing


def emulator_events(emulator: Any) -> list[Any]:
    """The drive events of an emulator, in this process or in its own."""
    if isinstance(emulator, EmulatorProcess):
        return emulator.events()
    return list(emulator.logic.events)


def _nothing() -> None:
    pass
