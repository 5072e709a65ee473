"""Animate a sulpes run in meshcat: the arm from its URDF, the circle, the hand's trace, torques.

The scene is built once and then driven by one meshcat ``Animation`` (play and scrub in the
viewer's controls), sampled at ``fps`` frames per simulated second:

* the links, drawn from the URDF's visual geometry (boxes, cylinders, spheres, meshes), or as
  simple capsules where a link has none or its mesh cannot be found;
* the desired circle P_d (green) and the hand's path P_p (orange), with markers for both at the
  current time;
* each joint's assistive torque τ_r as an arrow along the joint axis, its length proportional
  to the torque (right-hand rule).

:func:`export_html` writes a self-contained page (the viewer's JavaScript inline) that works
offline; :func:`serve` starts meshcat's local server and returns the visualizer and its URL;
:class:`LiveView` follows a running simulation.  Nothing here can change a result: it reads the
saved signals, or copies of the true state.

The arm and its drawing are :mod:`sulpes.viz.scene`; the camera that frames a task is
:mod:`sulpes.viz.camera`; this module makes pages, serves the viewer and follows a run.
"""

from __future__ import annotations

import base64
import contextlib
import io
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import meshcat
import numpy as np
import umsgpack

from sulpes.model.robot import Robot

from .camera import frame_camera, look_at_task, task_normal, view_direction
from .scene import TORQUE_ARROW_M_PER_NM, ArmScene, _mid_range
from .server import DEFAULT_HOST, start_server

if TYPE_CHECKING:
    from sulpes import SimulationResult

__all__ = ["ArmScene", "RecordingWindow", "export_html", "serve", "LiveView", "look_at_task",
           "close_viewer", "animation_html", "notebook_view", "TORQUE_ARROW_M_PER_NM",
           "frame_camera", "snapshot_html", "task_normal", "view_direction"]


class RecordingWindow:
    """A meshcat window that records commands instead of sending them, for offline pages."""

    def __init__(self) -> None:
        self.commands: list[bytes] = []

    def send(self, command: Any) -> None:
        self.commands.append(umsgpack.packb(command.lower()))

    def html(self) -> str:
        """A self-contained page: meshcat's viewer script inline, then the recorded scene."""
        script = (Path(meshcat.__file__).parent / "viewer" / "dist" / "main.min.js").read_text()
        calls = "".join(
            'fetch("data:application/octet-binary;base64,{}")'
            ".then(r => r.arrayBuffer())"
            ".then(b => viewer.handle_command_bytearray(new Uint8Array(b)));\n".format(
                base64.b64encode(c).decode("ascii")) for c in self.commands)
        return ("<!DOCTYPE html>\n<html><head><meta charset=utf-8><title>sulpes run</title>"
                "<style>body{margin:0}#meshcat-pane{width:100vw;height:100vh;overflow:hidden}"
                "</style></head><body><div id=\"meshcat-pane\"></div>\n"
                f"<script>{script}</script>\n<script>\n"
                "var viewer = new MeshCat.Viewer(document.getElementById('meshcat-pane'));\n"
                f"{calls}</script></body></html>\n")


def snapshot_html(robot: Robot, q: np.ndarray | None = None, task: Any = None, *,
                  t: float = 0.0, meshes: bool = True, distance: float | None = None,
                  view: Any = None) -> str:
    """A self-contained page of the robot at joint angles ``q`` [rad] (default mid-range),
    with ``task``'s path (a :class:`~sulpes.tasks.Task`) in green, its point at time ``t`` [s]
    and the hand, and the camera on the task's plane (or along ``view``, a direction (3,) to
    look from, world frame)."""
    scene = ArmScene(robot, meshes=meshes)
    q = _mid_range(robot) if q is None else np.asarray(q)
    window = RecordingWindow()
    vis = meshcat.Visualizer(window=window)
    points = scene.points(q)
    normal = np.array([0.0, -1.0, 0.0])
    desired = None
    scene.draw(vis)
    if task is not None:
        path = task.samples(400)
        normal = task.normal
        points = np.vstack([points, path])
        desired = task.position(t)
        scene.draw_task(vis, path)
    scene.pose_frame(vis, q, None, desired, robot.end_effector_position(q))
    frame_camera(vis, points, normal if view is None else np.asarray(view, dtype=float),
                 distance)
    return window.html()


def _show(vis: meshcat.Visualizer, scene: ArmScene, result: SimulationResult, fps: int) -> None:
    scene.draw(vis, result)
    look_at_task(vis, result, scene=scene)
    scene.pose_frame(vis, result.theta_link[0], result.assist_torque_ref[0],
                     result.p_desired[0], result.p_endpoint[0])
    vis.set_animation(scene.animation(result, fps), play=True, repetitions=1)


def animation_html(robot: Robot, result: SimulationResult, *, fps: int = 30) -> str:
    """The run's animation as one self-contained HTML page (a string)."""
    window = RecordingWindow()
    _show(meshcat.Visualizer(window=window), ArmScene(robot), result, fps)
    return window.html()


def notebook_view(robot: Robot, result: SimulationResult, *, fps: int = 30,
                  height: int = 420) -> Any:
    """The animation for a Jupyter cell (an iframe with the offline page inline)."""
    from html import escape

    from IPython.display import HTML

    page = escape(animation_html(robot, result, fps=fps), quote=True)
    return HTML(f'<iframe srcdoc="{page}" style="width:100%;height:{height}px;border:none">'
                "</iframe>")


def export_html(robot: Robot, result: SimulationResult, path: str | Path, *, fps: int = 30,
                overwrite: bool = False) -> Path:
    """Write the run's animation as one self-contained HTML file that works offline.

    Raises:
        FileExistsError: ``path`` exists and ``overwrite`` is False.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass --force (overwrite=True) to replace it.")
    path.write_text(animation_html(robot, result, fps=fps))
    return path


def serve(robot: Robot, result: SimulationResult | None = None, *, fps: int = 30,
          host: str = DEFAULT_HOST, task: Any = None) -> tuple[meshcat.Visualizer, str]:
    """Start a meshcat server with the scene; returns (vis, url).

    With ``result``, the run's animation; otherwise the robot (and ``task``'s path, a
    :class:`~sulpes.tasks.Task`, with the camera on its plane) for a live view.

    The server listens on ``host`` only (127.0.0.1, port 7000 and up, by default; another host
    warns) and ends with this process, even when it is killed (:mod:`sulpes.viz.server`).

    Raises:
        OSError: The server cannot start.
    """
    server = start_server(host)
    with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
        # meshcat prints the URL (we return it) and drops its first ZeroMQ socket unclosed
        warnings.simplefilter("ignore", ResourceWarning)
        vis = meshcat.Visualizer(zmq_url=server.zmq_url)
    vis.window.server_proc = server.process  # close_viewer stops it
    vis.window.web_url = server.web_url
    scene = ArmScene(robot)
    if result is not None:
        _show(vis, scene, result, fps)
    else:
        mid = _mid_range(robot)
        points, normal = scene.points(mid), np.array([0.0, -1.0, 0.0])
        if task is not None:
            path = task.samples(400)
            points, normal = np.vstack([points, path]), task.normal
        scene.draw(vis)
        scene.pose_frame(vis, mid, None, None, None)
        if task is not None:
            scene.draw_task(vis, path)
        frame_camera(vis, points, normal)
    return vis, server.web_url


def close_viewer(vis: meshcat.Visualizer) -> None:
    """Stop the meshcat server a :func:`serve` call started (meshcat 0.3 lacks a working
    ``close``)."""
    process = getattr(vis.window, "server_proc", None)
    if process is not None and process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout=5)
        except Exception:  # the server ignored SIGTERM; do not leave it behind
            process.kill()


class LiveView:
    """Follows a running simulation in meshcat, updating every ``every`` samples.

    Use it as the ``observer`` of :func:`sulpes.simulate`: it receives copies of the
    true state and has no way back into the loop.
    """

    def __init__(self, robot: Robot, vis: meshcat.Visualizer, every: int = 100) -> None:
        self.scene = ArmScene(robot)
        self.vis = vis
        self.every = max(int(every), 1)
        self.scene.draw(vis)

    def __call__(self, sample: int, state: Any) -> None:
        if sample % self.every == 0:
            self.scene.pose_frame(self.vis, state.theta_link, None, None, None)

    def close(self) -> None:
        """Stop the viewer's server (if this view started one)."""
        close_viewer(self.vis)
