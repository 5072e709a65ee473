"""Where robot files come from: shipped package data, example-robot-data, ``package://`` URIs.

The shipped robots (``urdf/``) and run configs (``configs/``) are the package data
``sulpes.urdf`` and ``sulpes.configs``; they are found through :mod:`importlib.resources`, so they
work from a source checkout, an editable install and a wheel alike.
"""

from __future__ import annotations

import atexit
import contextlib
import os
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

from sulpes.errors import ConfigError, did_you_mean

__all__ = ["example_robot_data_names", "example_robot_data_root", "example_robot_data_urdf",
           "find_shipped", "package_search_path", "resolve_config", "resolve_sea",
           "resolve_uri", "resolve_urdf", "shipped_config", "shipped_file", "shipped_names",
           "shipped_urdf"]

_CHECKOUT = Path(__file__).resolve().parents[2]
_FILES = contextlib.ExitStack()
atexit.register(_FILES.close)


def _package_folder(package: str, checkout_folder: str) -> Traversable | None:
    try:
        return resources.files(package)
    except ModuleNotFoundError:  # a source checkout that was never installed
        folder = _CHECKOUT / checkout_folder
        return folder if folder.is_dir() else None


def shipped_file(package: str, name: str) -> Path:
    """A file of the package data ``package`` (``sulpes.urdf`` or ``sulpes.configs``) as a path.

    Raises:
        FileNotFoundError: No such file is shipped; the message lists those that are.
    """
    folder = _package_folder(package, package.rpartition(".")[2])
    entry = folder.joinpath(name) if folder is not None else None
    if entry is None or not entry.is_file():
        available = sorted(e.name for e in folder.iterdir()
                           if e.is_file() and not e.name.startswith("_")) if folder else []
        raise FileNotFoundError(f"no shipped file {name!r} in {package}; available: "
                                f"{', '.join(available) or '(none: the package data is missing)'}")
    # A real file for file-system installs; a temporary copy (kept until exit) for zip imports.
    return Path(_FILES.enter_context(resources.as_file(entry)))


def shipped_urdf(name: str = "sulpes_arm.urdf") -> Path:
    """Path of a robot description (or sidecar) shipped with sulpes (``urdf/`` in the source).

    Raises:
        FileNotFoundError: No such file is shipped; the message lists those that are.
    """
    return shipped_file("sulpes.urdf", name)


def shipped_config(name: str) -> Path:
    """Path of a run config shipped with sulpes (``configs/`` in the source).

    Raises:
        FileNotFoundError: No such file is shipped; the message lists those that are.
    """
    return shipped_file("sulpes.configs", name)


# ============================================================================ names or paths

_KINDS: dict[str, tuple[str, str, tuple[str, ...]]] = {
    # kind: (package, source folder, endings a shipped file of that kind has)
    "urdf": ("sulpes.urdf", "urdf", (".urdf",)),
    "sea": ("sulpes.urdf", "urdf", (".sea.toml",)),
    "config": ("sulpes.configs", "configs", (".toml",)),
}
_LABELS = {"urdf": "robot", "sea": "sidecar", "config": "config"}


def shipped_names(kind: str) -> list[str]:
    """The file names of the shipped robots (``"urdf"``), sidecars (``"sea"``) or run configs
    (``"config"``), sorted."""
    package, folder_name, endings = _KINDS[kind]
    folder = _package_folder(package, folder_name)
    if folder is None:
        return []
    names = [e.name for e in folder.iterdir() if e.is_file() and not e.name.startswith("_")]
    if kind == "config":  # a sweep file is no run config (``sulpes sweep`` reads it)
        names = [n for n in names if not n.startswith("sweep")]
    return sorted(n for n in names if n.endswith(endings))


def find_shipped(name: str | Path, kind: str) -> Path | None:
    """The shipped file that ``name`` names, or ``None``.

    ``name`` names a shipped file when it is relative and is the bare file name
    (``sulpes_arm.urdf``), the name without its ending (``sulpes_arm``), or a path into the
    source's folder (``urdf/sulpes_arm.urdf``, ``configs/ur5.toml``, ``../urdf/...``).  It is
    not checked whether ``name`` exists as given: :func:`resolve_urdf` and its siblings try
    that first.
    """
    package, folder_name, endings = _KINDS[kind]
    path = Path(name)
    if path.is_absolute() or not path.name or (len(path.parts) > 1
                                               and path.parts[-2] != folder_name):
        return None
    candidates = [path.name] + [path.name + e for e in endings if not path.name.endswith(e)]
    available = shipped_names(kind)
    for candidate in candidates:
        if candidate in available:
            return shipped_file(package, candidate)
    return None


def _resolve(name: str | Path, kind: str, base: str | Path | None, key: str,
             base_is: str | None) -> Path:
    path = Path(name).expanduser()
    folder = Path.cwd() if base is None else Path(base)
    candidate = path if path.is_absolute() else folder / path
    if candidate.is_file():
        return candidate.resolve()
    shipped = find_shipped(path, kind)
    if shipped is not None:
        return shipped
    label = _LABELS[kind]
    where = base_is or ("the current folder" if base is None else "the folder")
    if candidate.is_dir():
        problem = f"is a folder, not a {label} file"
    elif path.is_absolute():
        problem = "no such file"
    else:
        problem = (f"no such file in {where} ({folder.resolve()}), and no shipped {label} of "
                   "that name")
    names = shipped_names(kind)
    stems = [n.removesuffix(_KINDS[kind][2][0]) for n in names]
    hint = did_you_mean(path.name, names) or did_you_mean(path.name, stems)
    raise ConfigError(key, str(name), problem,
                      f"{hint.strip()} Shipped {label}s (found by name from any folder): "
                      f"{', '.join(names) or '(none)'}.".strip())


def resolve_urdf(name: str | Path, *, base: str | Path | None = None, key: str = "--urdf",
                 base_is: str | None = None) -> Path:
    """The URDF file ``name`` names: a path to an existing file (relative to ``base``, default
    the current folder), which always wins, or else a shipped robot (see
    :func:`find_shipped`: ``sulpes_arm``, ``sulpes_arm.urdf``, ``urdf/sulpes_arm.urdf``).

    Args:
        name: What the user gave.
        base: The folder relative paths start from (default: the current folder).
        key: What the message calls the value (``--urdf``, ``robot.urdf`` of a config, ...).
        base_is: How the message describes ``base``, e.g. ``"the config file's folder"``
            (default: "the current folder" when ``base`` is None).

    Raises:
        ConfigError: Neither: the message says where it looked and lists the shipped robots.
    """
    return _resolve(name, "urdf", base, key, base_is)


def resolve_sea(name: str | Path, *, base: str | Path | None = None, key: str = "--sea",
                base_is: str | None = None) -> Path:
    """The sidecar file ``name`` names (like :func:`resolve_urdf`; shipped sidecars such as
    ``panda.sea.toml`` are found by name).

    Raises:
        ConfigError: Neither a file nor a shipped sidecar; the message lists those shipped.
    """
    return _resolve(name, "sea", base, key, base_is)


def resolve_config(name: str | Path, *, base: str | Path | None = None, key: str = "--config",
                   base_is: str | None = None) -> Path:
    """The run config ``name`` names (like :func:`resolve_urdf`): an existing file, else a
    shipped config (``ur5``, ``ur5.toml``, ``configs/ur5.toml``).

    Raises:
        ConfigError: Neither a file nor a shipped config; the message lists those shipped.
    """
    return _resolve(name, "config", base, key, base_is)


# ============================================================================ example-robot-data


def _loaders() -> dict[str, Any]:
    try:
        from example_robot_data.robots_loader import ROBOTS
    except ImportError:
        return {}
    return dict(ROBOTS)


def example_robot_data_names() -> list[str]:
    """Every robot name the installed example-robot-data loaders know (sorted; [] if absent)."""
    return sorted(_loaders())


def example_robot_data_root() -> Path | None:
    """example-robot-data's ``robots`` share folder (parent of its ``*_description`` packages)."""
    try:
        import example_robot_data
    except ImportError:
        return None
    for loader in _loaders().values():
        if loader.path:
            try:
                return Path(example_robot_data.getModelPath(loader.path)).resolve()
            except OSError:
                continue
    return None


def example_robot_data_urdf(name: str, *, key: str = "example_robot_data") -> Path:
    """The URDF that example-robot-data's loader ``name`` loads (e.g. ``"ur5"``, ``"panda"``).

    Raises:
        ConfigError: example-robot-data is not installed, the name is unknown (the message lists
            the known names), or that loader reads an SDF file rather than a URDF.
    """
    loaders = _loaders()
    if not loaders:
        raise ConfigError(key, name, "example-robot-data is not installed",
                          "pip install example-robot-data example-robot-data-loaders")
    if name not in loaders:
        raise ConfigError(key, name, "no such robot in example-robot-data",
                          f"Known names: {', '.join(sorted(loaders))}.")
    loader = loaders[name]
    if not loader.urdf_filename:
        raise ConfigError(key, name, "this example-robot-data robot is an SDF model, not a URDF",
                          "Choose a URDF robot, or give its URDF with urdf = \"...\".")
    import example_robot_data

    sub = os.path.join(loader.path, loader.urdf_subpath, loader.urdf_filename)
    try:
        root = example_robot_data.getModelPath(sub)
    except OSError as err:
        raise ConfigError(key, name, f"example-robot-data knows the name but {sub} is not "
                          "installed", "Reinstall example-robot-data.") from err
    return (Path(root) / sub).resolve()


# ============================================================================ package:// URIs


def package_search_path(package_dirs: tuple[Path, ...] | list[Path] = ()) -> list[Path]:
    """Folders searched for ``package://NAME/...``, in order: ``package_dirs``, then
    example-robot-data's share folder, then each entry of ``ROS_PACKAGE_PATH``."""
    folders = [Path(p) for p in package_dirs]
    root = example_robot_data_root()
    if root is not None:
        folders.append(root)
        # package://example-robot-data/robots/... names the share folder's parent's child.
        folders.append(root.parents[1])
    folders += [Path(p) for p in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if p]
    return folders


def resolve_uri(uri: str, *, urdf_path: Path | None = None,
                package_dirs: tuple[Path, ...] | list[Path] = ()) -> Path | None:
    """The file a URDF's mesh URI names, or ``None`` when it cannot be found.

    ``package://NAME/rest`` is searched as ``FOLDER/NAME/rest`` (and as ``FOLDER/rest`` where the
    folder itself is package ``NAME``, as ``ROS_PACKAGE_PATH`` entries may be) through
    :func:`package_search_path`; ``file://`` URIs are absolute paths; a plain path is relative
    to the URDF's folder.
    """
    if uri.startswith("package://"):
        package, _, rest = uri[len("package://"):].partition("/")
        for folder in package_search_path(package_dirs):
            candidates = [folder / package / rest]
            if folder.name == package:
                candidates.append(folder / rest)
            for candidate in candidates:
                if candidate.is_file():
                    return candidate
        return None
    if uri.startswith("file://"):
        candidate = Path(uri[len("file://"):])
    else:
        candidate = Path(uri)
        if not candidate.is_absolute() and urdf_path is not None:
            candidate = urdf_path.parent / candidate
    return candidate if candidate.is_file() else None
