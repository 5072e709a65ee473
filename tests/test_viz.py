"""meshcat views: the offline page, the live server, a real browser, and no effect on results."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import meshcat
import numpy as np
import pytest

from sulpes.commands.cli import main
from sulpes.sim.result import SimulationResult
from sulpes.studies.scenarios import case1, run_scenario
from sulpes.viz import ArmScene, LiveView, RecordingWindow, close_viewer, export_html, serve
from sulpes.viz.meshcat_view import look_at_task

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def short_run(arm):
    return run_scenario(arm, case1(duration=0.3), "pd")


def test_scene_uses_the_urdf_visuals(arm):
    scene = ArmScene(arm)
    assert {"base_link", "upper_arm", "forearm", "hand"} <= set(scene.links)
    poses = scene.link_poses(np.array([0.0, np.pi / 2]))
    np.testing.assert_allclose(poses["hand"][:3, 3], [0.3, 0, 0.3], atol=1e-12)


def test_export_is_self_contained_and_not_overwritten(arm, short_run, tmp_path):
    page = export_html(arm, short_run, tmp_path / "run.html")
    text = page.read_text()
    assert "MeshCat.Viewer" in text and "data:application/octet-binary;base64," in text
    assert "http://" not in text.split("<script>")[0]  # nothing fetched from a network
    assert text.count("handle_command_bytearray") > 20
    with pytest.raises(FileExistsError):
        export_html(arm, short_run, page)


@pytest.mark.parametrize("controller", ["uppac", "pd"])
def test_viewer_never_changes_results(arm, controller):
    # Without an observer the loop makes one compiled call per sample (sense, law, actuate);
    # with one it calls them separately around the observer: the numbers must not move.
    def run(**kwargs):
        return run_scenario(arm, scenario, controller, **kwargs)

    scenario = case1(duration=0.05)
    plain = run()
    window = RecordingWindow()
    viewed = run(observer=LiveView(arm, meshcat.Visualizer(window=window), every=10))
    assert len(window.commands) > 50  # the view really was driven
    for name in ("theta_link", "theta_motor", "motor_torque", "spring_torque"):
        assert np.array_equal(getattr(plain, name), getattr(viewed, name)), name


def test_live_run_log_is_bit_identical_and_headless_fallback(tmp_path, monkeypatch, capsys):
    args = ["run", "--controller", "pd", "--duration", "0.02", "--quiet"]
    assert main([*args, "--out", str(tmp_path / "plain")]) == 0
    assert main([*args, "--out", str(tmp_path / "live"), "--viz"]) == 0
    a = SimulationResult.load(tmp_path / "plain" / "result.npz")
    b = SimulationResult.load(tmp_path / "live" / "result.npz")
    assert np.array_equal(a.theta_link, b.theta_link) and np.array_equal(a.motor_torque,
                                                                          b.motor_torque)

    import sulpes.viz as viz

    def broken(*_args, **_kwargs):
        raise OSError("no free port")

    monkeypatch.setattr(viz, "serve", broken)
    assert main([*args, "--out", str(tmp_path / "headless"), "--viz"]) == 0
    assert "running headless" in capsys.readouterr().err
    c = SimulationResult.load(tmp_path / "headless" / "result.npz")
    assert np.array_equal(a.theta_link, c.theta_link)


def _screenshot(target: str, out: Path, profile: Path, budget_ms: int = 4000) -> np.ndarray:
    """A headless-Chromium screenshot of ``target``.  Chromium sometimes hangs on a heavy page
    on a loaded machine; such a try is ended after 150 s and made once more, fresh."""
    from PIL import Image

    for attempt in range(2):
        command = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu",
                   "--disable-background-networking", "--no-first-run",
                   "--disable-component-update", "--disable-sync", "--enable-unsafe-swiftshader",
                   "--use-angle=swiftshader", f"--user-data-dir={profile}-{attempt}",
                   "--window-size=800,600", f"--virtual-time-budget={budget_ms}",
                   f"--screenshot={out}", target]
        process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                   text=True, start_new_session=True)
        try:
            _, errors = process.communicate(timeout=150)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)  # chromium and its own child processes
            process.communicate()
            continue
        assert process.returncode == 0 and out.exists(), errors[-2000:]
        return np.asarray(Image.open(out).convert("RGB"), dtype=float)
    pytest.fail(f"headless chromium hung twice on {target}")


def _skin_pixels(image: np.ndarray) -> int:
    # The arm's links are skin-coloured (0.93, 0.76, 0.62); the empty scene has none of it.
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    return int(np.count_nonzero((r > 170) & (g > 120) & (b > 80) & (r > b + 40) & (g > b + 15)))


@pytest.fixture()
def chromium():
    if CHROMIUM is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is required in CI (.ci/run installs it)")
        pytest.skip("chromium is not installed (apt-get install chromium)")
    return CHROMIUM


def test_browser_draws_the_arm_offline_and_live(arm, short_run, tmp_path, chromium):
    empty = RecordingWindow()
    look_at_task(meshcat.Visualizer(window=empty), short_run)
    (tmp_path / "empty.html").write_text(empty.html())
    page = export_html(arm, short_run, tmp_path / "run.html")
    blank = _screenshot((tmp_path / "empty.html").as_uri(), tmp_path / "empty.png",
                        tmp_path / "profile1")
    drawn = _screenshot(page.as_uri(), tmp_path / "run.png", tmp_path / "profile2")
    assert _skin_pixels(blank) == 0
    assert _skin_pixels(drawn) > 500
    assert np.mean(np.abs(drawn - blank)) > 0.5

    vis, url = serve(arm, short_run)
    try:
        live = _screenshot(url, tmp_path / "live.png", tmp_path / "profile3")
    finally:
        close_viewer(vis)
    assert _skin_pixels(live) > 500


# --------------------------------------------------------------------------- viewer binding
def _listening(port: int) -> list[str]:
    """Local addresses (hex, as /proc/net/tcp* writes them) listening on ``port``."""
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as f:
            for row in f.read().splitlines()[1:]:
                cells = row.split()
                address, _, hex_port = cells[1].rpartition(":")
                if cells[3] == "0A" and int(hex_port, 16) == port:
                    found.append(address)
    return found


def _port(url: str) -> int:
    return int(url.rsplit(":", 1)[1].split("/")[0])


linux_only = pytest.mark.skipif(not Path("/proc/net/tcp").exists(),
                                reason="reads listening sockets from /proc/net")


@linux_only
def test_viewer_listens_on_loopback_only_by_default(arm):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the default host gives no warning
        vis, url = serve(arm)
    try:
        assert url.startswith("http://127.0.0.1:")
        assert _listening(_port(url)) == ["0100007F"]  # 127.0.0.1, and no IPv6 or 0.0.0.0
        zmq_port = _port(vis.window.zmq_url)
        assert _listening(zmq_port) == ["0100007F"]
    finally:
        close_viewer(vis)
    assert vis.window.server_proc.poll() is not None  # stopped


@linux_only
def test_viewer_elsewhere_only_when_asked_and_with_a_warning(arm):
    with pytest.warns(UserWarning, match=r"listens on 0\.0\.0\.0 \(every interface\): anyone"):
        vis, url = serve(arm, host="0.0.0.0")
    try:
        assert _listening(_port(url)) == ["00000000"]
        assert _listening(_port(vis.window.zmq_url)) == ["0100007F"]  # commands stay local
    finally:
        close_viewer(vis)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.exists() and stat.read_text().rsplit(")", 1)[1].split()[0] == "Z")


_PARENT = """
import time
from sulpes.viz.server import start_server
server = start_server()
print(server.process.pid, server.web_url, flush=True)
time.sleep(120)
"""


@linux_only
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_viewer_server_ends_with_its_parent(signum):
    import sys

    # A process started in the background by a shell ignores SIGINT; give the parent the
    # default handler, as a terminal's Ctrl-C finds it.
    parent = subprocess.Popen([sys.executable, "-c", _PARENT], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE,
                              preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        line = parent.stdout.readline().decode()
        pid, url = int(line.split()[0]), line.split()[1]
        assert _alive(pid) and _listening(_port(url))
        parent.send_signal(signum)
        parent.wait(timeout=20)
        deadline = time.monotonic() + 10
        while _alive(pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(pid), f"the meshcat server outlived its parent ({signum!r})"
    finally:
        if parent.poll() is None:
            parent.kill()


# --------------------------------------------------------------------------- meshes and camera
_PANDA_SIDECAR = """
[end_effector]
frame = "panda_hand"
offset = [0.0, 0.0, 0.1]

[locked]
panda_joint3 = 0.0
panda_joint5 = 0.0
panda_joint7 = 0.785
panda_finger_joint1 = 0.02
panda_finger_joint2 = 0.02
""" + "".join(f"""
[joints.panda_joint{j}]
motor_inertia = 1.0
motor_damping = 0.5
stiffness = 30.0
damping = 2.0
torque_limit = 87.0
""" for j in (1, 2, 4, 6))


@pytest.fixture(scope="module")
def panda(tmp_path_factory):
    """example-robot-data's Panda as shipped (package:// meshes), four joints unlocked."""
    from sulpes.model.resources import example_robot_data_urdf
    from sulpes.model.robot import load_robot

    sidecar = tmp_path_factory.mktemp("panda") / "panda.sea.toml"
    sidecar.write_text(_PANDA_SIDECAR)
    return load_robot(example_robot_data_urdf("panda"), sea=sidecar)


def test_package_meshes_are_found_and_drawn(panda):
    scene = ArmScene(panda)
    assert scene.mesh_count == 11 and scene.capsule_links == []  # every link's .dae, no capsule
    light = ArmScene(panda, meshes=False)
    assert light.mesh_count == 0 and "panda_link4" in light.capsule_links
    window = RecordingWindow()
    scene.draw(meshcat.Visualizer(window=window))
    import umsgpack

    geometries = [c["object"]["geometries"][0] for c in map(umsgpack.unpackb, window.commands)
                  if c["type"] == "set_object" and c["object"].get("geometries")]
    meshes = [geo for geo in geometries if geo["type"] == "_meshfile"]
    assert len(meshes) == 11 and {m["format"] for m in meshes} == {"dae"}  # files travel inline
    assert all(len(m["data"]) > 10_000 for m in meshes)


def test_camera_frames_robot_and_task_looking_at_its_plane(panda):
    from sulpes.tasks import CircleTask
    from sulpes.viz.meshcat_view import frame_camera, view_direction

    task = CircleTask.in_plane(center=(0.5, 0.0, 0.45), normal=(1.0, 0.3, 0.5), radius=0.1)
    q = 0.5 * (panda.position_lower + panda.position_upper)
    points = np.vstack([ArmScene(panda).points(q), task.samples()])
    target, eye = frame_camera(meshcat.Visualizer(window=RecordingWindow()), points, task.normal)
    np.testing.assert_allclose(target, 0.5 * (points.min(axis=0) + points.max(axis=0)))
    look = (eye - target) / np.linalg.norm(eye - target)
    assert look @ task.normal > 0.95  # along the task plane's normal
    half_fov = np.radians(75.0) / 2
    angles = [np.arccos(np.clip((target - eye) @ (p - eye) / np.linalg.norm(target - eye)
                                / np.linalg.norm(p - eye), -1, 1)) for p in points]
    assert max(angles) < half_fov  # everything is in view
    # a vertical plane is seen from the front, raised so that the ground is not edge-on
    front = view_direction(np.array([0.0, 1.0, 0.0]))
    assert front[1] < -0.9 and np.degrees(np.arcsin(front[2])) > 15
    assert view_direction(np.array([0.0, 0.0, -1.0]))[2] > 0.9  # a horizontal one from above


def _robot_pixels(image: np.ndarray, background: np.ndarray) -> int:
    return int(np.count_nonzero(np.abs(image - background).max(axis=2) > 40))


def test_browser_draws_the_meshes_not_capsules(panda, tmp_path, chromium):
    from sulpes.tasks import CircleTask
    from sulpes.viz import snapshot_html
    from sulpes.viz.meshcat_view import frame_camera

    task = CircleTask.in_plane(center=(0.5, 0.0, 0.45), normal=(1.0, 0.3, 0.5), radius=0.1)
    mid = 0.5 * (panda.position_lower + panda.position_upper)  # the live view's posture
    points = np.vstack([ArmScene(panda).points(mid), task.samples()])
    empty = RecordingWindow()
    frame_camera(meshcat.Visualizer(window=empty), points, task.normal)
    pages = {"empty": empty.html(), "meshes": snapshot_html(panda, mid, task),
             "capsules": snapshot_html(panda, mid, task, meshes=False)}
    shots = {}
    for name, page in pages.items():
        (tmp_path / f"{name}.html").write_text(page)
        shots[name] = _screenshot((tmp_path / f"{name}.html").as_uri(), tmp_path / f"{name}.png",
                                  tmp_path / f"profile_{name}")
    meshed = _robot_pixels(shots["meshes"], shots["empty"])
    capsules = _robot_pixels(shots["capsules"], shots["empty"])
    assert capsules > 500  # the page draws a robot at all
    # The meshes, not capsules: a mesh that is not found falls back to the capsule picture
    # (no difference), one the browser cannot load leaves its link out (few pixels).  Measured
    # here: 24.7k robot pixels with meshes, 21.3k with capsules, 36.2k differing between them.
    assert meshed > 0.8 * capsules, (meshed, capsules)
    assert _robot_pixels(shots["meshes"], shots["capsules"]) > 1.2 * capsules



_MESH = "package://example-robot-data/robots/panda_description/meshes/collision/link{}.stl"


def test_live_view_draws_package_meshes(arm_text, write_urdf, tmp_path, chromium):
    """The shipped arm with Panda's (small, STL) meshes from package:// URIs, in the live view
    (the Panda's 15 MB of .dae files take longer to reach a browser than a test should wait)."""
    import re

    from sulpes.model.robot import load_robot
    from sulpes.viz.meshcat_view import frame_camera

    count = iter(range(1, 6))
    meshed_text = re.sub(r"<geometry>.*?</geometry>",
                         lambda _: f'<geometry><mesh filename="{_MESH.format(next(count))}"/>'
                                   "</geometry>", arm_text)
    from sulpes.model.resources import example_robot_data_root

    share = example_robot_data_root().parents[1]  # holds the package example-robot-data
    robot = load_robot(write_urdf(meshed_text, "meshed_arm.urdf"), package_dirs=[share])
    assert ArmScene(robot).mesh_count == 5 and ArmScene(robot).capsule_links == []
    mid = 0.5 * (robot.position_lower + robot.position_upper)
    points = ArmScene(robot).points(mid)
    empty = RecordingWindow()
    frame_camera(meshcat.Visualizer(window=empty), points, np.array([0.0, -1.0, 0.0]))
    (tmp_path / "empty.html").write_text(empty.html())
    background = _screenshot((tmp_path / "empty.html").as_uri(), tmp_path / "empty.png",
                             tmp_path / "profile_empty")
    shots = {}
    for meshes in (True, False):
        vis, url = serve(robot)
        try:
            if not meshes:  # the same scene with capsules
                scene = ArmScene(robot, meshes=False)
                scene.draw(vis)
                scene.pose_frame(vis, mid, None, None, None)
                frame_camera(vis, points, np.array([0.0, -1.0, 0.0]))
            shots[meshes] = _screenshot(url, tmp_path / f"live_{meshes}.png",
                                        tmp_path / f"profile_{meshes}", 8000)
        finally:
            close_viewer(vis)
    meshed, capsules = (_robot_pixels(shots[m], background) for m in (True, False))
    assert capsules > 300 and meshed > 0.8 * capsules, (meshed, capsules)
    assert _robot_pixels(shots[True], shots[False]) > 0.5 * capsules


# --------------------------------------------------------------------------- packaging
def test_viz_is_sulpes_viz_and_no_import_cycle(tmp_path):
    """``viz/`` installs as ``sulpes.viz`` (no top-level ``viz``), and importing either side
    first works: sulpes never imports the viewer, the viewer imports sulpes' modules only."""
    import sys

    code = """
import sys
import sulpes
assert VIEWER_FIRST or "sulpes.viz" not in sys.modules
import sulpes.viz, sulpes.viz.server
try:
    import viz
except ImportError:
    pass
else:
    raise SystemExit("a top-level viz package is installed: " + viz.__file__)
print("ok")
"""
    for first in ("VIEWER_FIRST = False\n",
                  "VIEWER_FIRST = True\nimport sulpes.viz.meshcat_view\n"):
        done = subprocess.run([sys.executable, "-c", first + code], cwd=tmp_path,
                              capture_output=True, text=True, timeout=120, check=False)
        assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-2000:]


def test_camera_on_a_long_run_needs_no_huge_matrices():
    from sulpes.viz.meshcat_view import task_normal

    t = np.linspace(0, 20, 200_001)  # a 20 s run logged at 1e-4 s
    path = np.column_stack([0.35 + 0.15 * np.cos(t), 0 * t, 0.15 * np.sin(t)])
    np.testing.assert_allclose(np.abs(task_normal(path)), [0, 1, 0], atol=1e-9)
    line = np.column_stack([t, 0 * t, 0.5 * t])
    normal = task_normal(line)
    assert abs(normal @ np.array([1.0, 0.0, 0.5])) < 1e-9 and abs(normal[2]) < 0.5
