"""A URDF's link–joint tree as its XML gives it, and where a URDF named on the command line
is found.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sulpes.errors import ConfigError, did_you_mean
from sulpes.model.resources import (
    example_robot_data_names,
    example_robot_data_urdf,
    find_shipped,
    resolve_urdf,
)
from sulpes.model.urdf_checks import parse_xml

__all__ = ["find_urdf"]


def find_urdf(urdf: str | Path) -> tuple[Path, str | None]:
    """The URDF file ``urdf`` names, and the example-robot-data name when it is one.

    ``urdf`` is an existing file, a robot shipped with sulpes (``sulpes_arm``,
    ``sulpes_arm.urdf``) or an example-robot-data loader name (``panda``, ``ur5``).

    Raises:
        ConfigError: None of these; the message lists the shipped and example-robot-data names.
    """
    path = Path(urdf).expanduser()
    if path.is_file() or find_shipped(path, "urdf") is not None:
        return resolve_urdf(path, key="URDF"), None
    names = example_robot_data_names()
    if str(urdf) in names:
        return example_robot_data_urdf(str(urdf), key="URDF"), str(urdf)
    try:
        resolve_urdf(path, key="URDF")
    except ConfigError as err:
        hint = did_you_mean(str(urdf), names).strip()
        more = f" example-robot-data robots (by name): {', '.join(names)}." if names else ""
        raise ConfigError("URDF", str(urdf), str(err).split(": ", 1)[-1].rstrip(),
                          f"{hint}{more}".strip()) from err
    raise AssertionError("unreachable")  # pragma: no cover (resolve_urdf raised)


def _float(raw: str | None) -> float | None:
    if raw is None:
        return None
    try:
        value = float(raw)
    except ValueError:
        return None
    return value if math.isfinite(value) else None


@dataclass(frozen=True)
class _Joint:
    name: str
    kind: str
    parent: str
    child: str
    lower: float | None
    upper: float | None
    velocity: float | None
    effort: float | None

    @property
    def moves(self) -> bool:
        return self.kind != "fixed"

    @property
    def unbounded(self) -> bool:
        return self.kind == "continuous"


@dataclass(frozen=True)
class _Tree:
    """The link–joint tree of a URDF as its XML gives it."""

    path: Path
    root: ET.Element
    name: str
    joints: dict[str, _Joint]
    """By name, in file order."""
    masses: dict[str, float | None]
    """Link masses [kg] in file order (None: no <inertial>, or an unreadable mass)."""
    children: dict[str, list[str]]
    """Child joints of each link."""
    parent_joint: dict[str, str]
    """The joint each non-root link hangs from."""

    @classmethod
    def read(cls, path: Path) -> _Tree:
        root = parse_xml(path)
        joints = {}
        for element in root.findall("joint"):
            limit = element.find("limit")
            get = (lambda key: None) if limit is None else limit.get
            parent, child = element.find("parent"), element.find("child")
            joints[element.get("name", "")] = _Joint(
                name=element.get("name", ""), kind=element.get("type", ""),
                parent="" if parent is None else parent.get("link", ""),
                child="" if child is None else child.get("link", ""),
                lower=_float(get("lower")), upper=_float(get("upper")),
                velocity=_float(get("velocity")), effort=_float(get("effort")))
        masses: dict[str, float | None] = {}
        for link in root.findall("link"):
            mass = link.find("inertial/mass")
            masses[link.get("name", "")] = None if mass is None else _float(mass.get("value"))
        children: dict[str, list[str]] = {name: [] for name in masses}
        parent_joint = {}
        for joint in joints.values():
            children.setdefault(joint.parent, []).append(joint.name)
            parent_joint[joint.child] = joint.name
        return cls(path, root, root.get("name", ""), joints, masses, children, parent_joint)

    @property
    def movable(self) -> list[str]:
        return [j.name for j in self.joints.values() if j.moves]

    @property
    def root_link(self) -> str:
        roots = [link for link in self.masses if link not in self.parent_joint]
        return roots[0] if roots else next(iter(self.masses), "")

    def chain(self, link: str) -> list[str]:
        """The joints from the root to ``link``, root first."""
        out: list[str] = []
        seen = set()
        while link in self.parent_joint and link not in seen:
            seen.add(link)
            joint = self.joints[self.parent_joint[link]]
            out.append(joint.name)
            link = joint.parent
        return out[::-1]

    def below(self, link: str) -> list[str]:
        """Every link carried by ``link`` (itself first, then depth first)."""
        out, stack = [], [link]
        while stack:
            current = stack.pop()
            out.append(current)
            stack.extend(self.joints[j].child for j in reversed(self.children.get(current, [])))
        return out

    def movable_below(self, link: str) -> int:
        return sum(1 for lk in self.below(link)[1:]
                   if self.joints[self.parent_joint[lk]].moves)

    def tip(self, link: str) -> str:
        """The end of the chain from ``link``: follow single children; at a branch, go on into
        the child that carries the most movable joints if it carries two or more (an arm, not
        a gripper's fingers), else stop there, at its first tool frame if it has one (a leaf
        link welded to it, such as the Panda's ``panda_hand_tcp`` or the UR5's ``ee_link``)."""
        seen = set()
        while link not in seen:
            seen.add(link)
            kids = self.children.get(link, [])
            if len(kids) == 1:
                link = self.joints[kids[0]].child
                continue
            if not kids:
                return link
            counts = [self.movable_below(self.joints[k].child)
                      + int(self.joints[k].moves) for k in kids]
            best = int(np.argmax(counts))
            if counts[best] < 2:
                tools = [self.joints[k].child for k in kids if not self.joints[k].moves
                         and not self.children.get(self.joints[k].child)]
                return tools[0] if tools else link
            link = self.joints[kids[best]].child
        return link

    def candidates(self, tip: str, start: str | None = None) -> list[str]:
        """Frames that could carry the task point: ``tip`` first, then the leaves below
        ``start`` (default: the root)."""
        links = self.below(start if start is not None else self.root_link)
        leaves = [lk for lk in links if not self.children.get(lk)]
        return list(dict.fromkeys([tip, *leaves]))
