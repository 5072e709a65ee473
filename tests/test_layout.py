"""Layouts declared once (STYLE §20): the rows of gains, state, I/O and log, the check of a
kernel's declared diagnostics at construction, and the one tick factory."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import textwrap
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from sulpes.controllers import (
    AdmittanceParams,
    Blftc,
    BlftcParams,
    FunnelParams,
    KernelController,
    Layout,
    MotorPD,
    MotorPDParams,
    NnSmc,
    NnSmcParams,
    StaleKernelError,
    UndeclaredRowError,
    Uppac,
    UppacParams,
    blftc,
    gain,
    io_layout,
    nnsmc,
    pd,
    uppac,
)
from sulpes.controllers.base import GUARD_ROWS, check_guard_rows, guarded_io
from sulpes.controllers.outer import OUTER_GAINS, OUTER_MEMORY
from sulpes.errors import ConfigError
from sulpes.jit import njit
from sulpes.signals import ASSIST_TORQUE, IO_ROWS, IO_SIGNALS, MOTOR_TORQUE
from sulpes.studies.gains import PER_JOINT_KEYS
from tests.conftest import ROOT

PAPER = ((Uppac, UppacParams, uppac), (NnSmc, NnSmcParams, nnsmc), (Blftc, BlftcParams, blftc),
         (MotorPD, MotorPDParams, pd))

_LEAKY = """
import math
import numpy as np
from sulpes.controllers import KernelController
from sulpes.jit import njit
from sulpes.signals import IO_ROWS, MOTOR_TORQUE, ASSIST_TORQUE

@njit
def leaky_step(p, io, t, dt):
    for i in range(io.shape[1]):
        io[MOTOR_TORQUE, i] = p[0, i]
        io[ASSIST_TORQUE, i] = math.nan
        io[IO_ROWS, i] = 1.0       # declared: "calls"
        io[IO_ROWS + 1, i] = 2.0   # not declared: one row too many

class Leaky(KernelController):
    name = "leaky"
    diagnostic_names = {names!r}
    kernel = staticmethod(leaky_step)
    joint_axes = (1,)

    def __init__(self, n):
        super().__init__(n)
        self.kernel_args = (np.ones((1, n)),)

    def reset(self):
        pass
"""


def _run_leaky(names: tuple[str, ...]) -> subprocess.CompletedProcess[str]:
    """Build the controller in a fresh process: were the write not caught, it could corrupt
    memory (the failure this check exists for), which must not take the test run down."""
    code = _LEAKY.format(names=names) + textwrap.dedent("""
        from sulpes.controllers import UndeclaredRowError
        try:
            controller = Leaky(2)
        except UndeclaredRowError as error:
            print("UndeclaredRowError:", error)
        else:
            print("built", controller.io_rows)
    """)
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)


def test_a_kernel_writing_an_undeclared_diagnostic_row_is_a_typed_error_at_construction():
    done = _run_leaky(("calls",))
    assert done.returncode == 0, done.stderr
    assert "UndeclaredRowError:" in done.stdout, done.stdout
    message = done.stdout
    assert f"writes I/O row {IO_ROWS + 1}" in message      # the row it wrote
    assert "leaky.diagnostic_names" in message             # which controller
    assert "diagnostic_names" in message.split(".", 2)[-1]  # and the fix
    assert "'leaky_step'" in message


def test_the_same_kernel_builds_once_its_diagnostics_are_declared():
    done = _run_leaky(("calls", "extra"))
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"built {IO_ROWS + 2}", done.stdout


def test_the_guard_rows_catch_a_write_past_the_declared_rows():
    buffer, io = guarded_io(IO_ROWS + 1, 3)
    assert io.flags.c_contiguous and io.shape == (IO_ROWS + 1, 3)
    assert np.isnan(io[ASSIST_TORQUE]).all()  # no τ_r until a controller writes one
    assert not np.delete(io, ASSIST_TORQUE, axis=0).any()

    class Named:
        name, diagnostic_names, kernel = "x", ("a",), None

    check_guard_rows(buffer, IO_ROWS + 1, Named())  # nothing written: no error
    buffer[IO_ROWS + GUARD_ROWS, 1] = 0.0  # the last guard row
    with pytest.raises(UndeclaredRowError, match=f"row {IO_ROWS + GUARD_ROWS}"):
        check_guard_rows(buffer, IO_ROWS + 1, Named())


@pytest.mark.parametrize("cls, params, module", PAPER, ids=[c.name for c, _, _ in PAPER])
def test_the_paper_kernels_arrays_are_their_layouts(cls, params, module):
    controller = cls(params(), 2)
    assert controller.gains.shape == (module.GAINS.size, 2)
    assert controller.memory.shape == (module.MEMORY.size, 2)
    assert module.IO.size == controller.io_rows == IO_ROWS + len(controller.diagnostic_names)
    assert module.IO.names == (*IO_SIGNALS, *controller.diagnostic_names)
    # The outer loop's block is the outer loop's own packing, wherever it sits.
    np.testing.assert_array_equal(controller.gains[module.G.outer], controller.outer.gains)
    assert controller.memory[module.M.outer].shape[0] == OUTER_MEMORY.size


def test_a_gain_row_is_the_field_of_its_name():
    params = UppacParams(c2=(700.0, 800.0), anti_windup=True, guard_margin=2e-3)
    controller = Uppac(params, 2)
    np.testing.assert_array_equal(controller.gains[uppac.G.c2], [700.0, 800.0])
    np.testing.assert_array_equal(controller.gains[uppac.G.anti_windup], [1.0, 1.0])
    np.testing.assert_array_equal(controller.gains[uppac.G.guard_margin], [2e-3, 2e-3])
    lens = controller.gains[uppac.G.lens]
    np.testing.assert_array_equal(lens, controller.lens.gains)


def test_adding_a_gain_is_one_field():
    @dataclass(frozen=True)
    class Params:
        outer: AdmittanceParams = field(default_factory=AdmittanceParams,
                                        metadata={"layout": OUTER_GAINS})
        k1: Any = field(default=2.0, metadata=gain(unit="1/s", check="positive"))
        flag: bool = field(default=True, metadata=gain(per_joint=False))
        nodes: int = 7  # not a gain: no row

    @dataclass(frozen=True)
    class More(Params):
        k2: Any = field(default=(3.0, 4.0), metadata=gain(check="nonnegative"))

    base, more = Layout.of(Params), Layout.of(More)
    assert base.names == ("outer", "k1", "flag") and base.size == OUTER_GAINS.size + 2
    assert more.size == base.size + 1 and more.row("k2") == base.size
    rows = more.pack_params(More(), 2, "law.", outer=OUTER_GAINS.pack_params(AdmittanceParams(), 2))
    np.testing.assert_array_equal(rows[more.index.k2], [3.0, 4.0])
    np.testing.assert_array_equal(rows[more.index.flag], [1.0, 1.0])
    assert more.row("outer.spring_damping") == OUTER_GAINS.row("spring_damping")
    with pytest.raises(ConfigError, match=r"law\.k2: must be >= 0"):
        more.pack_params(More(k2=-1.0), 2, "law.", outer=0.0)
    with pytest.raises(ConfigError, match=r"law\.k1: needs one entry per joint"):
        more.pack_params(More(k1=(1.0, 2.0, 3.0)), 2, "law.", outer=0.0)


def test_a_layout_refuses_what_it_cannot_lay_out():
    with pytest.raises(ConfigError, match="twice"):
        Layout("x", "a", ("a", 2))
    with pytest.raises(ConfigError, match="row count"):
        Layout("x", ("a", 0))
    rows = Layout("x", "a", ("b", 2))
    with pytest.raises(ConfigError, match="no such row"):
        rows.row("c")
    with pytest.raises(ConfigError, match="block of 2 rows"):
        rows.row("b")
    with pytest.raises(ConfigError, match="needs a value"):
        rows.pack({"a": 1.0}, 2)
    with pytest.raises(ConfigError, match="no such rows"):
        rows.pack({"a": 1.0, "b": 0.0, "c": 1.0}, 2)
    assert rows.span("b") == slice(1, 3) and rows.index.b == slice(1, 3)


def test_a_kernel_compiled_for_other_rows_says_so():
    """What a kernel loaded from a stale disk cache meets: arrays of another layout."""
    controller = Blftc(BlftcParams(), 2)
    gains, memory = controller.kernel_args
    io = np.zeros((controller.io_rows, 2))
    with pytest.raises(StaleKernelError, match="__pycache__"):
        blftc.blftc_step(np.vstack([gains, gains[:1]]), memory, io, 0.0, 1e-3)
    blftc.blftc_step(gains, memory, io, 0.0, 1e-3)  # its own layout runs


def test_per_joint_keys_come_from_the_declarations():
    for params, prefix in ((AdmittanceParams, "admittance"), (UppacParams, "uppac"),
                           (NnSmcParams, "nnsmc"), (BlftcParams, "blftc"),
                           (MotorPDParams, "pd")):
        for f in dataclasses.fields(params):
            spec = f.metadata.get("gain")
            key = f"{prefix}.{f.name}"
            if spec is not None:
                assert (key in PER_JOINT_KEYS) == spec.per_joint, key
    assert all(f"uppac.funnel.{f.name}" in PER_JOINT_KEYS
               for f in dataclasses.fields(FunnelParams))
    assert len(set(PER_JOINT_KEYS)) == len(PER_JOINT_KEYS)


def test_the_io_layout_names_the_signal_rows():
    rows = io_layout("law", ("a", "b")).index
    assert rows.motor_torque == MOTOR_TORQUE and rows.a == IO_ROWS and rows.b == IO_ROWS + 1


def test_one_tick_factory_for_every_kernel():
    from sulpes.sim import ticks

    first = ticks.tick_for(pd.pd_step, 2)
    assert ticks.tick_for(pd.pd_step, 2) is first  # built once per kernel and process
    assert not hasattr(ticks, "PAPER_TICKS")
    with pytest.raises(ConfigError, match="takes 5 arguments"):
        ticks.make_tick(pd.pd_step, 3)
    source = (ROOT / "sulpes" / "sim" / "ticks.py").read_text()
    assert "exec(" not in source and "compile(" not in source


def test_the_loop_logs_the_rows_the_ticks_write():
    from sulpes.sim import loop, ticks

    assert tuple(loop.LOG_SIGNALS) == ticks.LOG_SIGNALS


@njit
def _two_rows(p, io, t, dt):  # type: ignore[no-untyped-def]
    for i in range(io.shape[1]):
        io[MOTOR_TORQUE, i] = p[0, i]
        io[IO_ROWS, i] = t


class _TwoRows(KernelController):
    name = "two_rows"
    diagnostic_names = ("t",)
    kernel = staticmethod(_two_rows)
    joint_axes = (1,)

    def __init__(self, n: int) -> None:
        super().__init__(n)
        self.kernel_args = (np.full((1, n), 3.0),)

    def reset(self) -> None:
        pass


def test_the_construction_probe_leaves_the_controller_as_built():
    controller = _TwoRows(2)
    np.testing.assert_array_equal(controller.kernel_args[0], 3.0)
    built = Uppac(UppacParams(), 2)
    assert not built.memory.any() and not built.weights.any()
