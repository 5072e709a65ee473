"""The arm in meshcat (:class:`ArmScene`): its links from the URDF's visual geometry (or
capsules), the task and the hand's path, and the assistive torques as arrows, posed per frame.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import meshcat
import meshcat.geometry as g
import numpy as np
import pinocchio as pin
import yourdfpy
from meshcat.animation import Animation

from sulpes.model.robot import Robot

if TYPE_CHECKING:
    from sulpes import SimulationResult

__all__ = ["ArmScene", "TORQUE_ARROW_M_PER_NM"]

TORQUE_ARROW_M_PER_NM = 0.01
"""Arrow length per N·m of assistive torque [m]."""

_ROOT = "sulpes"
_CYLINDER_FIX = pin.SE3(pin.utils.rotate("x", np.pi / 2), np.zeros(3)).homogeneous
"""URDF cylinders run along z, meshcat's along y."""


def _color(rgba: Iterable[float] | None, default: int = 0xB0B4BA) -> tuple[int, float]:
    if rgba is None:
        return default, 1.0
    r, gr, b, a = (float(x) for x in rgba)
    return (int(r * 255) << 16) | (int(gr * 255) << 8) | int(b * 255), a


@dataclass
class _Visual:
    link: str
    geometry: Any
    origin: np.ndarray
    color: int
    opacity: float


class ArmScene:
    """The meshcat scene of a robot and a run's task.

    Args:
        robot: The loaded robot (its URDF gives the visuals, its model the link placements).
        meshes: Draw the URDF's meshes (found through :meth:`~sulpes.model.robot.Robot.resolve_uri`:
            the robot's ``package_dirs``, example-robot-data, ``ROS_PACKAGE_PATH``, then the
            URDF's own folders); False draws capsules instead (a light page).

    Attributes:
        mesh_count: How many mesh visuals are drawn.
        capsule_links: The links drawn as capsules (no visual, or a mesh that was not found).
    """

    def __init__(self, robot: Robot, *, meshes: bool = True) -> None:
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        self.meshes = meshes
        self.mesh_count = 0
        self.capsule_links: list[str] = []
        self.visuals = self._read_visuals(robot.path)
        self.links = sorted({v.link for v in self.visuals})
        self._frame_ids = {link: self.model.getFrameId(link) for link in self.links}
        self._joint_ids = list(range(1, self.model.njoints))

    # ----------------------------------------------------------------- geometry
    def _read_visuals(self, path: Path) -> list[_Visual]:
        urdf = yourdfpy.URDF.load(str(path), load_meshes=False, build_scene_graph=False)
        colors = {m.name: (m.color.rgba if m.color is not None else None)
                  for m in urdf.robot.materials}
        visuals: list[_Visual] = []
        for link in urdf.robot.links:
            if not self.model.existFrame(link.name):
                continue
            drawn = False
            for visual in link.visuals:
                geometry = self._geometry(visual.geometry, path)
                if geometry is None:
                    continue
                origin = visual.origin if visual.origin is not None else np.eye(4)
                if visual.geometry.cylinder is not None:
                    origin = origin @ _CYLINDER_FIX
                if visual.geometry.mesh is not None:
                    self.mesh_count += 1
                    scale = visual.geometry.mesh.scale
                    if scale is not None:
                        origin = origin @ np.diag([*np.broadcast_to(
                            np.asarray(scale, dtype=float), (3,)), 1.0])
                material = visual.material
                rgba = None
                if material is not None:
                    rgba = material.color.rgba if material.color is not None else \
                        colors.get(material.name)
                color, opacity = _color(rgba)
                visuals.append(_Visual(link.name, geometry, np.asarray(origin), color, opacity))
                drawn = True
            massive = link.inertial is not None and link.inertial.mass is not None and \
                link.inertial.mass > 0
            if not drawn and (massive or link.visuals):  # massless frames stay invisible
                visuals.extend(self._capsule(link.name))
                self.capsule_links.append(link.name)
        return visuals

    def _geometry(self, geometry: Any, urdf_path: Path) -> Any:
        if geometry.box is not None:
            return g.Box(list(geometry.box.size))
        if geometry.cylinder is not None:
            return g.Cylinder(geometry.cylinder.length, geometry.cylinder.radius)
        if geometry.sphere is not None:
            return g.Sphere(geometry.sphere.radius)
        if geometry.mesh is not None:
            if not self.meshes:
                return None
            uri = geometry.mesh.filename
            mesh_path = self.robot.resolve_uri(uri) or _resolve_mesh(uri, urdf_path)
            if mesh_path is None:
                warnings.warn(f"{urdf_path}: mesh {uri!r} not found (searched the robot's "
                              "package_dirs, example-robot-data, ROS_PACKAGE_PATH and the "
                              "URDF's folders); drawing a capsule", stacklevel=4)
                return None
            loaders = {".stl": g.StlMeshGeometry, ".obj": g.ObjMeshGeometry,
                       ".dae": g.DaeMeshGeometry}
            loader = loaders.get(mesh_path.suffix.lower())
            if loader is None:
                warnings.warn(f"{urdf_path}: mesh {uri!r}: meshcat cannot draw "
                              f"{mesh_path.suffix!r} files (only .stl, .obj, .dae); drawing a "
                              "capsule", stacklevel=4)
                return None
            return loader.from_file(str(mesh_path))
        return None

    def _capsule(self, link: str) -> list[_Visual]:
        """A sphere at the link's origin and a rod to its centre of mass and children."""
        frame = self.model.frames[self.model.getFrameId(link)]
        joint = frame.parentJoint
        com = self.model.inertias[joint].lever
        parts = [_Visual(link, g.Sphere(0.02), np.eye(4), 0x8899AA, 1.0)]
        for child in range(1, self.model.njoints):
            if self.model.parents[child] == joint:
                com = self.model.jointPlacements[child].translation
        length = float(np.linalg.norm(com))
        if length > 1e-6:
            axis = com / length
            rotation = _rotation_from_y(axis)
            origin = pin.SE3(rotation, com / 2).homogeneous
            parts.append(_Visual(link, g.Cylinder(length, 0.012), origin, 0x8899AA, 1.0))
        return parts

    # ----------------------------------------------------------------- kinematics
    def link_poses(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """World placement of every drawn link at joint angles ``q``, as 4×4 matrices."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return {link: self.data.oMf[fid].homogeneous.copy()
                for link, fid in self._frame_ids.items()}

    def joint_frames(self) -> list[np.ndarray]:
        """World placement of each actuated joint (after the last FK), 4×4."""
        return [self.data.oMi[j].homogeneous.copy() for j in self._joint_ids]

    def joint_axes(self) -> list[np.ndarray]:
        """Each actuated joint's rotation axis in its own frame, shape (3,)."""
        axes = []
        for j in self._joint_ids:
            joint = self.model.joints[j].extract()
            name = joint.shortname()
            if hasattr(joint, "axis"):
                axes.append(np.asarray(joint.axis, dtype=float))
            elif name[-1] in "XYZ":
                axes.append(np.eye(3)["XYZ".index(name[-1])])
            else:
                axes.append(np.array([0.0, 1.0, 0.0]))
        return axes

    # ----------------------------------------------------------------- drawing
    def draw(self, vis: meshcat.Visualizer, result: SimulationResult | None = None) -> None:
        """Create the scene's objects; with ``result``, the circle and the hand's trace too."""
        root = vis[_ROOT]
        root.delete()
        for i, visual in enumerate(self.visuals):
            material = g.MeshPhongMaterial(color=visual.color, opacity=visual.opacity,
                                           transparent=visual.opacity < 1.0)
            node = root["robot"][visual.link][f"visual_{i}"]
            node.set_object(visual.geometry, material)
            node.set_transform(visual.origin)
        for j, axis in enumerate(self.joint_axes()):
            arrow = root["torque"][f"joint_{j}"]
            shaft = arrow["shaft"]
            shaft.set_object(g.Cylinder(1.0, 0.006), g.MeshLambertMaterial(color=0xD62728))
            shaft.set_transform(pin.SE3(np.eye(3), np.array([0.0, 0.5, 0.0])).homogeneous)
            arrow.set_transform(self._arrow_pose(np.eye(4), axis, 0.0)
                                @ np.diag([1.0, 1e-6, 1.0, 1.0]))  # no torque yet
        if result is not None:
            self._draw_paths(root, result)

    def points(self, q: np.ndarray) -> np.ndarray:
        """World positions of the drawn links and their visuals at ``q``, shape (N, 3) [m]
        (what the camera must keep in view)."""
        poses = self.link_poses(q)
        points = [pose[:3, 3] for pose in poses.values()]
        points += [(poses[v.link] @ v.origin)[:3, 3] for v in self.visuals]
        points.append(self.robot.end_effector_position(q))
        return np.array(points)

    def draw_task(self, vis: meshcat.Visualizer, path: np.ndarray) -> None:
        """Draw a desired path (N, 3) [m] in green, with markers for the desired point and
        the hand."""
        root = vis[_ROOT]
        root["task"]["circle"].set_object(
            g.Line(g.PointsGeometry(np.asarray(path, dtype=np.float32).T),
                   g.LineBasicMaterial(color=0x2CA02C, linewidth=2)))
        root["task"]["desired_point"].set_object(g.Sphere(0.012),
                                                 g.MeshLambertMaterial(color=0x2CA02C))
        root["task"]["hand_point"].set_object(g.Sphere(0.012),
                                              g.MeshLambertMaterial(color=0xFF7F0E))

    def _draw_paths(self, root: meshcat.Visualizer, result: SimulationResult) -> None:
        stride = max(len(result.t) // 2000, 1)
        desired = result.p_desired[::stride].T.astype(np.float32)
        actual = result.p_endpoint[::stride].T.astype(np.float32)
        root["task"]["circle"].set_object(
            g.Line(g.PointsGeometry(desired), g.LineBasicMaterial(color=0x2CA02C, linewidth=2)))
        root["task"]["trace"].set_object(
            g.Line(g.PointsGeometry(actual), g.LineBasicMaterial(color=0xFF7F0E, linewidth=2)))
        root["task"]["desired_point"].set_object(g.Sphere(0.012),
                                                 g.MeshLambertMaterial(color=0x2CA02C))
        root["task"]["hand_point"].set_object(g.Sphere(0.012),
                                              g.MeshLambertMaterial(color=0xFF7F0E))

    @staticmethod
    def _arrow_pose(joint_pose: np.ndarray, axis: np.ndarray, torque: float) -> np.ndarray:
        """Pose of a torque arrow: at the joint, local y along the joint axis, y-scaled."""
        world_axis = joint_pose[:3, :3] @ axis
        pose = np.eye(4)
        pose[:3, :3] = _rotation_from_y(world_axis)
        pose[:3, 3] = joint_pose[:3, 3]
        return pose

    def pose_frame(self, target: Any, q: np.ndarray, torque: np.ndarray | None,
                   desired: np.ndarray | None, hand: np.ndarray | None) -> None:
        """Set every moving node for one instant, on a visualizer or an animation frame."""
        root = target[_ROOT]
        for link, pose in self.link_poses(q).items():
            root["robot"][link].set_transform(pose)
        frames = self.joint_frames()
        for j, axis in enumerate(self.joint_axes()):
            tau = 0.0 if torque is None or not np.isfinite(torque[j]) else float(torque[j])
            node = root["torque"][f"joint_{j}"]
            pose = self._arrow_pose(frames[j], axis, tau)
            length = TORQUE_ARROW_M_PER_NM * tau
            scale = [1.0, length if abs(length) > 1e-6 else 1e-6, 1.0]
            if hasattr(node, "current_frame"):  # an animation frame: scale is its own track
                node.set_transform(pose)
                node.set_property("scale", "vector3", scale)
            else:  # one transform, so that a live server's replay cannot undo the scale
                node.set_transform(pose @ np.diag([*scale, 1.0]))
        for name, point in (("desired_point", desired), ("hand_point", hand)):
            if point is not None:
                root["task"][name].set_transform(pin.SE3(np.eye(3), point).homogeneous)

    def animation(self, result: SimulationResult, fps: int = 30) -> Animation:
        """One meshcat animation of the whole run, ``fps`` frames per simulated second."""
        animation = Animation(default_framerate=fps)
        duration = float(result.t[-1] - result.t[0])
        frames = max(int(duration * fps), 1)
        for frame in range(frames + 1):
            t = result.t[0] + frame / fps
            k = min(int(np.searchsorted(result.t, t)), len(result.t) - 1)
            with animation.at_frame(_FrameTarget(), frame) as target:
                self.pose_frame(target, result.theta_link[k], result.assist_torque_ref[k],
                                result.p_desired[k], result.p_endpoint[k])
        return animation


class _FrameTarget:
    """Lets :meth:`Animation.at_frame` address paths relative to the meshcat root."""

    path = meshcat.path.Path(("meshcat",))


def _mid_range(robot: Robot) -> np.ndarray:
    """Mid-range joint angles [rad] (0 for a joint without limits)."""
    mid = 0.5 * (robot.position_lower + robot.position_upper)
    return np.where(np.isfinite(mid), mid, 0.0)


def _rotation_from_y(axis: np.ndarray) -> np.ndarray:
    """A rotation taking the local y axis onto ``axis`` (unit or not)."""
    y = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(y[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    x = np.cross(y, helper)
    x /= np.linalg.norm(x)
    z = np.cross(x, y)
    return np.column_stack([x, y, z])


def _resolve_mesh(filename: str, urdf_path: Path) -> Path | None:
    """A mesh path: absolute, relative to the URDF, or package://PKG/… under a folder PKG."""
    if filename.startswith("file://"):
        filename = filename[len("file://"):]
    if filename.startswith("package://"):
        package, _, rest = filename[len("package://"):].partition("/")
        for parent in urdf_path.resolve().parents:
            if parent.name == package and (parent / rest).is_file():
                return parent / rest
        return None
    candidate = Path(filename)
    if not candidate.is_absolute():
        candidate = urdf_path.parent / candidate
    return candidate if candidate.is_file() else None
