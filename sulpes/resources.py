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

from sulpes.errors import ConfigError

__all__ = ["example_robot_data_names", "example_robot_data_root", "example_robot_data_urdf",
           "package_search_path", "resolve_uri", "shipped_config", "shipped_file",
           "shipped_urdf"]

_CHECKOUT = Path(__file__).resolve().parents[1]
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
