"""The package's shape, as tested properties.

* Controllers see measurements and references only: no Pinocchio, no plant, no robot model.
* The layer rule: every module of sulpes (and sulpes.viz) sits on one floor of :data:`FLOORS`,
  and no module imports a module of a higher floor, not even inside a function or lazily by
  name (a facade's ``_EXPORTS`` table, ``importlib.import_module("sulpes....")``).  Imports
  under ``if TYPE_CHECKING:`` are for the type checker only and do not count.
* No import cycles, in-function imports included.
"""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from sulpes.controllers import MotorPD, MotorPDParams
from sulpes.model.plant import SeaPlant
from sulpes.model.robot import Robot
from sulpes.sim.loop import simulate
from tests.conftest import ROOT

FORBIDDEN_TOP = {"pinocchio", "yourdfpy", "meshcat", "example_robot_data", "hppfcl", "coal"}
ALLOWED_INTERNAL = ("sulpes.signals", "sulpes.errors", "sulpes.controllers", "sulpes.jit",
                    "sulpes.jit_marker")


def imports_of(path: Path, package: str) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                module = f"{base}.{node.module}" if node.module else base
            else:
                module = node.module or ""
            found.add(module)
            found.update(f"{module}.{alias.name}" for alias in node.names)
    return found


def violations(folder: Path, package: str) -> list[str]:
    """Forbidden imports of every module under ``folder``, following sulpes-internal imports."""
    problems = []
    seen: set[str] = set()
    queue = [(p, package) for p in sorted(folder.glob("*.py"))]
    while queue:
        path, pkg = queue.pop()
        if str(path) in seen:
            continue
        seen.add(str(path))
        for name in imports_of(path, pkg):
            top = name.split(".")[0]
            if top in FORBIDDEN_TOP:
                problems.append(f"{path.name} imports {name}")
            elif top == "sulpes":
                if not any(name == a or name.startswith(a + ".") for a in ALLOWED_INTERNAL):
                    problems.append(f"{path.name} imports {name}")
                module = ROOT / name.replace(".", "/")
                for target in (module.with_suffix(".py"), module / "__init__.py"):
                    if target.exists():
                        queue.append((target, name if target.name == "__init__.py"
                                      else name.rsplit(".", 1)[0]))
    return problems


# ------------------------------------------------------------------ the layer rule
FLOORS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("base", ("sulpes.errors", "sulpes.signals", "sulpes.jit", "sulpes.jit_marker",
              "sulpes.atomic", "sulpes.outputs", "sulpes.progress", "sulpes.pools")),
    ("model", ("sulpes.model", "sulpes.tasks")),
    ("controllers", ("sulpes.controllers",)),
    ("safety", ("sulpes.safety",)),
    ("sim", ("sulpes.sim",)),
    ("studies", ("sulpes.studies", "sulpes.export", "sulpes.sweep", "sulpes.robot_tools")),
    ("future", ("sulpes.future",)),
    ("hw", ("sulpes.hw",)),
    ("viz", ("sulpes.viz",)),
    ("interface", ("sulpes.commands", "sulpes")),
)
"""The floors, lowest first: a module may import its own floor and the floors below.  A
module's floor is that of the longest prefix listed.  Each folder is one floor: the package's
own folder holds the base (the words every floor shares) and the lazy facade of the public
names (``sulpes`` itself, its ``_EXPORTS``: on top); every other folder is listed whole."""

PACKAGE_DIRS = {"sulpes": ROOT / "sulpes", "sulpes.viz": ROOT / "viz"}


def module_files(dirs: dict[str, Path] = PACKAGE_DIRS) -> dict[str, Path]:
    """Every module of the package and its file, by dotted name."""
    files = {}
    for base, folder in dirs.items():
        for path in sorted(folder.rglob("*.py")):
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            files[".".join([base, *parts])] = path
    return files


def _is_type_checking(test: ast.expr) -> bool:
    return "TYPE_CHECKING" in ast.unparse(test)


def lazy_exports(tree: ast.Module) -> dict[str, str]:
    """A lazy facade's ``_EXPORTS`` table: public name → the module that defines it."""
    for node in tree.body:
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Dict) and any(
                isinstance(t, ast.Name) and t.id == "_EXPORTS" for t in node.targets):
            return {k.value: v.value for k, v in zip(node.value.keys, node.value.values,
                                                     strict=True)
                    if isinstance(k, ast.Constant) and isinstance(v, ast.Constant)}
    return {}


def imported_modules(name: str, tree: ast.Module, known: set[str],
                     exports: dict[str, dict[str, str]] | None = None
                     ) -> list[tuple[str, int]]:
    """The package modules ``name`` (parsed as ``tree``) imports, with the line of each: plain
    and ``from`` imports at any depth (functions included, ``if TYPE_CHECKING:`` blocks not),
    a facade's ``_EXPORTS`` table and ``importlib.import_module`` of a literal name.  A name
    taken from a lazy facade (``from sulpes import simulate``) is an import of the module its
    ``_EXPORTS`` names (``exports``: facade → table).  Importing
    ``a.b.c`` also runs the package ``a.b`` (its ``__init__``), so that counts as imported too,
    except for the root package (whose ``__init__`` imports nothing when it runs) and ``name``'s
    own packages (already running)."""
    package = name if _is_package(name, known) else name.rsplit(".", 1)[0]
    exports = exports or {}
    found: list[tuple[str, int]] = []

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child.test):
                for item in child.orelse:
                    visit_node(item)
                continue
            visit_node(child)

    def visit_node(node: ast.AST) -> None:
        if isinstance(node, ast.Import):
            found.extend((alias.name, node.lineno) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                module = f"{base}.{node.module}" if node.module else base
            else:
                module = node.module or ""
            table = exports.get(module, {})
            for alias in node.names:
                sub = f"{module}.{alias.name}"
                found.append((sub if sub in known else table.get(alias.name, module),
                              node.lineno))
        elif isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id == "_EXPORTS" for t in node.targets) \
                and isinstance(node.value, ast.Dict):
            found.extend((v.value, node.lineno) for v in node.value.values
                         if isinstance(v, ast.Constant) and isinstance(v.value, str))
        elif isinstance(node, ast.Call) and ast.unparse(node.func).endswith("import_module") \
                and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            found.append((node.args[0].value, node.lineno))
        visit(node)

    visit(tree)
    out = []
    for target, line in found:
        while target and target not in known:  # ``from a.b import name``: the module a.b
            target = target.rpartition(".")[0]
        if not target:
            continue  # not a module of the package
        parts = target.split(".")
        for depth in range(2, len(parts) + 1):
            module = ".".join(parts[:depth])
            if module in known and module != name and not name.startswith(module + ".") \
                    and (module == target or _is_package(module, known)):
                out.append((module, line))
        if target == parts[0] and target != name:  # a name the root defines itself
            out.append((target, line))
    return out


def _is_package(name: str, known: set[str]) -> bool:
    return any(other.startswith(name + ".") for other in known)


def import_graph(files: dict[str, Path]) -> dict[str, list[tuple[str, int]]]:
    """Module → the package modules it imports, with the line of each import."""
    known = set(files)
    trees = {name: ast.parse(path.read_text(), filename=str(path)) for name, path in files.items()}
    exports = {name: lazy_exports(tree) for name, tree in trees.items()}
    return {name: imported_modules(name, tree, known, exports) for name, tree in trees.items()}


def floor_of(module: str, floors: tuple[tuple[str, tuple[str, ...]], ...] = FLOORS
             ) -> tuple[int, str] | None:
    """(index, name) of the floor of ``module``: that of the longest prefix listed (the root
    package, every module's prefix, only for itself)."""
    best: tuple[int, int, str] | None = None
    for index, (floor, prefixes) in enumerate(floors):
        for prefix in prefixes:
            below = "." in prefix and module.startswith(prefix + ".")
            if (module == prefix or below) and (
                    best is None or len(prefix) > best[0]):
                best = (len(prefix), index, floor)
    return None if best is None else (best[1], best[2])


def layer_violations(graph: dict[str, list[tuple[str, int]]]) -> list[str]:
    """Every import of a higher floor, and every module on no floor."""
    problems = []
    for module in sorted(graph):
        own = floor_of(module)
        if own is None:
            problems.append(f"{module} is on no floor: add it to FLOORS")
            continue
        for target, line in graph[module]:
            other = floor_of(target)
            if other is not None and other[0] > own[0]:
                problems.append(f"{module}:{line} ({own[1]}) imports {target} ({other[1]})")
    return problems


def import_cycles(graph: dict[str, list[tuple[str, int]]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), sorted."""
    edges = {m: sorted({t for t, _ in targets if t in graph}) for m, targets in graph.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges[v]:
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            connect(v)
    return sorted(cycles)


def folder_floors(files: dict[str, Path],
                  floors: tuple[tuple[str, tuple[str, ...]], ...] = FLOORS
                  ) -> dict[Path, set[str]]:
    """The floors of the modules in each folder (a package's ``__init__`` counts for its own
    folder; the root package itself, the facade on top, is left out)."""
    found: dict[Path, set[str]] = {}
    for name, path in files.items():
        if name in PACKAGE_DIRS:
            continue
        floor = floor_of(name, floors)
        found.setdefault(path.parent, set()).add("none" if floor is None else floor[1])
    return found


def test_each_folder_is_one_floor():
    """A folder holds the modules of one floor only: the package's own folder the base, each
    subpackage one floor whole."""
    mixed = {str(folder.relative_to(ROOT)): sorted(floors)
             for folder, floors in folder_floors(module_files()).items() if len(floors) > 1}
    assert mixed == {}


def test_the_folder_rule_catches_a_planted_module(tmp_path):
    """A study dropped into the model's folder (a floor table that puts it on the studies floor)
    makes that folder mixed."""
    package = tmp_path / "sulpes"
    (package / "model").mkdir(parents=True)
    for name in ("__init__", "plant", "soak"):
        (package / "model" / f"{name}.py").write_text("")
    planted = (("model", ("sulpes.model",)), ("studies", ("sulpes.model.soak",)))
    floors = folder_floors(module_files({"sulpes": package}), planted)
    assert floors == {package / "model": {"model", "studies"}}
    assert folder_floors(module_files({"sulpes": package}), planted[:1]) == {
        package / "model": {"model"}}


def test_no_module_imports_a_higher_floor():
    assert layer_violations(import_graph(module_files())) == []


def test_the_package_has_no_import_cycles():
    assert import_cycles(import_graph(module_files())) == []


def test_the_layer_rule_catches_a_planted_violation(tmp_path):
    """A model module that imports the scenarios inside a function (the way the old cycles hid),
    a controller module that imports the future work lazily by name, and a two-module cycle:
    each is caught, with the line of the import."""
    package = tmp_path / "sulpes"
    for folder in ("controllers", "model", "studies", "sim"):
        (package / folder).mkdir(parents=True)
        (package / folder / "__init__.py").write_text("")
    for name in ("errors", "__init__"):
        (package / f"{name}.py").write_text("import numpy as np\n")
    (package / "studies" / "scenarios.py").write_text("import numpy as np\n")
    (package / "future.py").write_text("from sulpes.studies.scenarios import np\n")
    (package / "model" / "plant.py").write_text(textwrap.dedent("""
        from sulpes.errors import np

        def run():
            from sulpes.studies.scenarios import np as again
            return again
    """))
    (package / "controllers" / "lazy.py").write_text(
        "import importlib\n\ndef load():\n    return importlib.import_module('sulpes.future')\n")
    (package / "sim" / "loop.py").write_text("from sulpes.sim import batch\n")
    (package / "sim" / "batch.py").write_text("import sulpes.sim.loop\n")
    graph = import_graph(module_files({"sulpes": package}))
    found = layer_violations(graph)
    assert "sulpes.model.plant:5 (model) imports sulpes.studies.scenarios (studies)" in found
    assert "sulpes.controllers.lazy:4 (controllers) imports sulpes.future (future)" in found
    assert not any(v.startswith(("sulpes.future", "sulpes.errors", "sulpes.sim.loop")) for v in found)
    assert import_cycles(graph) == [["sulpes.sim.batch", "sulpes.sim.loop"]]
    assert floor_of("sulpes.studies.campaign") == (5, "studies")
    assert floor_of("sulpes.safety.supervisor") == (3, "safety")
    assert floor_of("elsewhere") is None


def test_imports_for_the_type_checker_do_not_count():
    tree = ast.parse(textwrap.dedent("""
        from typing import TYPE_CHECKING
        if TYPE_CHECKING:
            from sulpes.studies.scenarios import Scenario
        else:
            from sulpes.errors import ConfigError
    """))
    assert imported_modules("sulpes.model.plant", tree, {"sulpes.studies.scenarios", "sulpes.errors",
                                                   "sulpes.model.plant"}) == [("sulpes.errors", 6)]


def test_the_future_work_registers_its_controllers_into_the_scenarios():
    """The scenarios build the future-work trainers by name without importing sulpes.future:
    it registers them (sulpes.controllers.registry) when it is imported."""
    code = textwrap.dedent("""
        import sys
        from sulpes.errors import ConfigError
        from sulpes.studies.scenarios import CONTROLLERS, case1, make_controller
        assert not any(m.startswith("sulpes.future") for m in sys.modules), "imported future"
        assert CONTROLLERS == ("uppac", "nnsmc", "blftc", "pd"), CONTROLLERS
        try:
            make_controller(case1(0.1), "uppac_kf", 2)
        except ConfigError as err:
            assert "registered when sulpes.future is imported" in str(err), err
        else:
            raise AssertionError("built an unregistered controller")
        import sulpes.future
        from sulpes.studies import scenarios
        assert scenarios.EXTENSIONS == ("uppac_kf", "uppac_aan", "uppac_speed", "uppac_hw")
        assert type(make_controller(case1(0.1), "uppac_kf", 2)).__name__ == "CompiledTrainer"
        print("ok")
    """)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                          check=False)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "ok"


def test_a_second_builder_cannot_take_a_registered_name():
    import sulpes.studies.scenarios  # noqa: F401  (registers the paper's controllers)
    from sulpes.controllers.registry import ControllerEntry, controller_entry, register_controller
    from sulpes.errors import ConfigError

    before = controller_entry("uppac")
    with pytest.raises(ConfigError, match=r"controller: is registered already by another "
                                          r"builder \(got 'uppac'\)"):
        register_controller(ControllerEntry("uppac", lambda sc, n, robot: MotorPD(
            MotorPDParams(), n), gains="uppac"))
    assert controller_entry("uppac") is before


def test_controllers_import_neither_pinocchio_nor_the_plant():
    assert violations(ROOT / "sulpes" / "controllers", "sulpes.controllers") == []


def test_the_checker_catches_a_violation(tmp_path):
    (tmp_path / "bad.py").write_text("import numpy as np\nfrom sulpes.model.plant import SeaPlant\n")
    (tmp_path / "worse.py").write_text("import pinocchio as pin\n")
    found = violations(tmp_path, "sulpes.controllers")
    assert any("sulpes.model.plant" in v for v in found)
    assert any("pinocchio" in v for v in found)


def test_controllers_run_with_pinocchio_unimportable():
    code = textwrap.dedent("""
        import sys
        class Block:
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in ("pinocchio", "yourdfpy", "meshcat"):
                    raise ImportError("blocked: " + name)
        sys.meta_path.insert(0, Block())
        import numpy as np
        from sulpes.controllers import MotorPD, MotorPDParams
        from sulpes.signals import Measurement, Reference
        z = np.zeros(2)
        m = Measurement(0.0, z, z, z, z, z)
        r = Reference(0.0, z + 0.1, z, z)
        c = MotorPD(MotorPDParams(), 2).step(m, r, 1e-4)
        assert np.all(np.isfinite(c.motor_torque))
        assert "pinocchio" not in sys.modules
        print("ok")
    """)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                          check=False)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "ok"


def test_controller_holds_no_reference_to_the_plant(arm):
    controller = MotorPD(MotorPDParams(), 2)
    simulate(arm, controller, duration=0.01)

    def walk(obj, depth=0):
        if depth > 6:
            return
        assert not isinstance(obj, (SeaPlant, Robot)), type(obj)
        assert "pinocchio" not in type(obj).__module__
        children = vars(obj).values() if hasattr(obj, "__dict__") else (
            obj.values() if isinstance(obj, dict) else obj if isinstance(obj, (list, tuple)) else ())
        for child in children:
            if not isinstance(child, (np.ndarray, str, float, int, bool, type(None))):
                walk(child, depth + 1)

    walk(controller)


def test_the_patients_true_state_never_reaches_a_controller(arm):
    """An acting patient (voluntary effort, slacking, fatigue, spasticity) keeps its state in
    its stage, on the plant's side: no controller module imports the patient, and after a run
    the trainer holds no reference to the stage, its model or its state arrays."""
    from sulpes.controllers.trainer import AssistParams, Trainer, TrainerParams
    from sulpes.model.patient import (
        Fatigue,
        PatientModel,
        PatientStage,
        Slacking,
        Spasticity,
        Voluntary,
        patient_stage,
    )
    from sulpes.studies.scenarios import case1, plant_times, run_scenario
    from sulpes.tasks import solve_joint_trajectory

    for path in (ROOT / "sulpes" / "controllers").glob("*.py"):
        assert not any(name == "sulpes.model.patient" or name.startswith("sulpes.model.patient.")
                       for name in imports_of(path, "sulpes.controllers")), path.name
    sc = case1(0.01)
    traj = solve_joint_trajectory(arm, sc.task, plant_times(sc))
    model = PatientModel(base=sc.patient, voluntary=Voluntary(0.5), slacking=Slacking(),
                         fatigue=Fatigue(), spasticity=Spasticity())
    stage = patient_stage(model, arm, traj, sc.dt)
    controller = Trainer(TrainerParams(assist=AssistParams()), 2)
    run_scenario(arm, sc, controller, trajectory=traj, faults=stage)
    state_ids = {id(stage._s), id(stage._p), id(stage)}

    def walk(obj, depth=0):
        if depth > 8:
            return
        assert not isinstance(obj, (PatientStage, PatientModel, SeaPlant, Robot)), type(obj)
        assert id(obj) not in state_ids
        children = vars(obj).values() if hasattr(obj, "__dict__") else (
            obj.values() if isinstance(obj, dict) else obj if isinstance(obj, (list, tuple)) else ())
        for child in children:
            if not isinstance(child, (str, float, int, bool, type(None))):
                walk(child, depth + 1)

    walk(controller)
