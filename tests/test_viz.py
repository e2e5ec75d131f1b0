"""Visualisation layer: loopback-only meshcat server, standalone HTML replays, headless-browser playback."""

from __future__ import annotations

import base64
import contextlib
import json
import os
import re
import subprocess
import sys
import textwrap
import time
from importlib.metadata import distribution
from pathlib import Path

import numpy as np
import pinocchio as pin
import psutil
import pytest

from fbmm.errors import ParameterError
from fbmm.viz import start_meshcat_server, write_replay
from fbmm.viz.browser import SCENE_MESHES_JS, browser_missing, headless_chromium, open_replay, screenshot_replay
from fbmm.viz.replay import LOOP_REPEAT, frame_indices
from fbmm.viz.result_replay import replay_from_result
from fbmm.viz.scene import add_path, add_plane, arrow_state, geometry_node, set_arrow
from sims.scenario import load_scenario, run

pytestmark = [
    # meshcat 0.3.2 imports zmq.eventloop.ioloop, deprecated since pyzmq 17 (fbmm.viz silences it on import,
    # but pinocchio.visualize may import meshcat first in some orders).
    pytest.mark.filterwarnings("ignore:zmq.eventloop.ioloop is deprecated:DeprecationWarning"),
]

MB = 1024 * 1024
SERVER_MODULE = "fbmm.viz._meshcat_server"

TWO_BOX_URDF = """<?xml version="1.0"?>
<robot name="two_box">
  <link name="world"/>
  <link name="cart">
    <inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual>
      <geometry><box size="0.4 0.3 0.2"/></geometry>
      <material name="blue"><color rgba="0.2 0.4 0.8 1"/></material>
    </visual>
  </link>
  <link name="arm">
    <inertial>
      <origin xyz="0 0 0.25"/><mass value="1"/>
      <inertia ixx="0.02" iyy="0.02" izz="0.001" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.25"/>
      <geometry><box size="0.05 0.05 0.5"/></geometry>
      <material name="orange"><color rgba="0.9 0.5 0.1 1"/></material>
    </visual>
  </link>
  <joint name="x" type="prismatic">
    <parent link="world"/><child link="cart"/><axis xyz="1 0 0"/>
    <limit lower="-2" upper="2" effort="100" velocity="10"/>
  </joint>
  <joint name="theta" type="revolute">
    <parent link="cart"/><child link="arm"/><origin xyz="0 0 0.1"/><axis xyz="0 -1 0"/>
    <limit lower="-3" upper="3" effort="100" velocity="10"/>
  </joint>
</robot>
"""
ROOF = {"name": "roof", "point": (0.0, 0.0, 0.62), "normal": (0.0, 0.0, -1.0), "size": (1.5, 0.6)}


# ------------------------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def two_box():
    model = pin.buildModelFromXML(TWO_BOX_URDF)
    visual = pin.buildGeomFromUrdfString(model, TWO_BOX_URDF, pin.GeometryType.VISUAL)
    return model, visual


@pytest.fixture(scope="module")
def ur5():
    share = Path(str(distribution("example-robot-data").locate_file("cmeel.prefix/share")))
    urdf = share / "example-robot-data/robots/ur_description/urdf/ur5_robot.urdf"
    model, visual = pin.buildModelsFromUrdf(str(urdf), package_dirs=[str(share)],
                                            geometry_types=pin.GeometryType.VISUAL)
    return model, visual


def planar_motion(model, duration=4.0, dt=1e-3):
    """4 s of cart + arm motion, the EE tip path and a contact force that is zero half of the time."""
    t = np.arange(0.0, duration + 0.5 * dt, dt)
    q = np.stack([0.3 * np.sin(np.pi * t), 0.6 * np.sin(2 * np.pi * t)], axis=1)
    data = model.createData()
    arm = model.getFrameId("arm")
    ee = np.empty((t.size, 3))
    for k, qk in enumerate(q):
        pin.forwardKinematics(model, data, qk)
        pin.updateFramePlacements(model, data)
        ee[k] = data.oMf[arm].act(np.array([0.0, 0.0, 0.5]))
    force = np.zeros((t.size, 3))
    force[:, 2] = -20.0 * np.clip(np.sin(np.pi * t), 0.0, None)
    return t, q, ee, force


@pytest.fixture(scope="module")
def box_replay(two_box, tmp_path_factory):
    model, visual = two_box
    t, q, ee, force = planar_motion(model)
    path = tmp_path_factory.mktemp("replay") / "two_box.html"
    out = write_replay(path, model, visual, t, q, fps=30, surfaces=[ROOF],
                       arrows={"contact": (ee, force, 0xFF0000)}, ee_path=ee, title="two boxes <test>")
    return out, model, visual, t


@pytest.fixture(scope="module")
def planar_run_replay(tmp_path_factory):
    """The replay that `fbmm run planar --vibration avee --out DIR --replay` writes."""
    from fbmm.result import load_result
    from fbmm.viz.result_replay import robot_from_result
    from sims.cli import main

    out = tmp_path_factory.mktemp("run")
    assert main(["run", "planar", "--vibration", "avee", "--duration", "2.0", "--out", str(out), "--replay"]) == 0
    result = load_result(out / "run.npz")
    robot = robot_from_result(result)
    return out / "replay.html", robot.model, robot.visual_model, result.t


def ur5_motion(nq: int) -> tuple[np.ndarray, np.ndarray]:
    """4 s of shoulder and elbow motion of the UR5 (the replay fixture's), sampled at 100 Hz."""
    t = np.linspace(0.0, 4.0, 401)
    q = np.zeros((t.size, nq))
    q[:, 0] = np.sin(t)
    q[:, 1] = -1.0 + 0.3 * np.sin(2 * t)
    q[:, 2] = 1.2
    return t, q


@pytest.fixture(scope="module")
def ur5_replay(ur5, tmp_path_factory):
    model, visual = ur5
    t, q = ur5_motion(model.nq)
    wall = {"name": "wall", "point": (0.6, 0.0, 0.4), "normal": (-1.0, 0.0, 0.0), "size": 1.0}
    path = tmp_path_factory.mktemp("replay") / "ur5.html"
    out = write_replay(path, model, visual, t, q, surfaces=[wall], title="ur5")
    return out, model, visual, t


def commands(html: str) -> list[dict]:
    """Decode the msgpack commands the static page replays (base64 data: URLs)."""
    import umsgpack

    blobs = re.findall(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"', html)
    return [umsgpack.unpackb(base64.b64decode(b)) for b in blobs]


def gone(pid: int, create_time: float, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            proc = psutil.Process(pid)
            if proc.create_time() != create_time or proc.status() == psutil.STATUS_ZOMBIE:
                return True
        except psutil.NoSuchProcess:
            return True
        time.sleep(0.05)
    return False


def live_servers() -> list[psutil.Process]:
    """meshcat servers started by this test process (others on the machine are not ours to judge)."""
    found = []
    for proc in psutil.Process().children(recursive=True):
        with contextlib.suppress(psutil.NoSuchProcess):
            if SERVER_MODULE in proc.cmdline() and proc.status() != psutil.STATUS_ZOMBIE:
                found.append(proc)
    return found


# ------------------------------------------------------------------------------------------------ (a) server
def test_server_listens_on_loopback_only():
    with start_meshcat_server() as server:
        proc = psutil.Process(server.pid)
        created = proc.create_time()
        listening = [c for c in proc.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN]
        ports = {c.laddr.port for c in listening}
        assert len(listening) >= 2, listening
        assert all(c.laddr.ip == "127.0.0.1" for c in listening), listening
        zmq_port = int(server.zmq_url.rsplit(":", 1)[1])
        web_port = int(re.match(r"http://127\.0\.0\.1:(\d+)/static/$", server.web_url).group(1))
        assert {zmq_port, web_port} <= ports
        assert server.zmq_url.startswith("tcp://127.0.0.1:")
        assert [p.pid for p in live_servers()] == [server.pid]  # the browser test's "no server" check works
    assert gone(server.pid, created)
    assert live_servers() == []
    assert not server.running


def test_server_stopped_after_exception_and_keyboard_interrupt():
    for exc in (RuntimeError("boom"), KeyboardInterrupt()):
        with pytest.raises(type(exc)):
            with start_meshcat_server() as server:
                pid, created = server.pid, psutil.Process(server.pid).create_time()
                raise exc
        assert gone(pid, created)


def test_server_close_is_idempotent_and_visualizer_round_trips():
    server = start_meshcat_server()
    created = psutil.Process(server.pid).create_time()
    try:
        vis = server.visualizer()
        import meshcat.geometry as mg

        vis["probe"].set_object(mg.Box([0.1, 0.2, 0.3]))
        page = vis.static_html()
        assert any(c.get("path") == "/meshcat/probe" for c in commands(page))
    finally:
        server.close()
        server.close()
    assert gone(server.pid, created)


def test_server_started_without_waiting_is_ready_when_first_used():
    """wait=False returns at once (no URLs yet); visualizer() waits for them; a start that fails raises there."""
    server = start_meshcat_server(wait=False)
    try:
        assert server.zmq_url == server.web_url == "" and server.running
        vis = server.visualizer()
        assert server.zmq_url.startswith("tcp://127.0.0.1:") and server.web_url.endswith("/static/")
        assert server.ready() is server  # at once, the same URLs
        import meshcat.geometry as mg

        vis["probe"].set_object(mg.Box([0.1, 0.1, 0.1]))
        assert any(c.get("path") == "/meshcat/probe" for c in commands(vis.static_html()))
        from fbmm.viz import MeshcatServerError

        web_port = int(server.web_url.rsplit(":", 1)[1].split("/")[0])
        late = start_meshcat_server(web_port=web_port, timeout=20, wait=False)  # the port is taken: fails later
        with pytest.raises(MeshcatServerError, match="did not start"):
            late.ready()
        assert not late.running  # ready() stopped it
    finally:
        server.close()


def test_server_stopped_at_interpreter_exit_and_when_parent_dies(tmp_path):
    for ending in ("pass", "os.kill(os.getpid(), signal.SIGKILL)"):
        script = textwrap.dedent(f"""
            import os, signal
            from fbmm.viz import start_meshcat_server
            server = start_meshcat_server()
            print(server.pid, flush=True)
            {ending}
        """)
        res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60,
                             cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])})
        pid = int(res.stdout.split()[0])
        try:
            created = psutil.Process(pid).create_time()
        except psutil.NoSuchProcess:
            continue
        assert gone(pid, created, timeout=5.0), f"server {pid} outlived its parent ({ending})"


def test_server_rejects_bad_ports_and_reports_a_taken_port():
    with pytest.raises(ParameterError) as err:
        start_meshcat_server(zmq_port=70000)
    assert err.value.name == "zmq_port"
    with pytest.raises(ParameterError):
        start_meshcat_server(web_port="80")  # type: ignore[arg-type]
    from fbmm.viz import MeshcatServerError

    with start_meshcat_server() as first:
        web_port = int(first.web_url.rsplit(":", 1)[1].split("/")[0])
        with pytest.raises(MeshcatServerError, match="did not start"):
            start_meshcat_server(web_port=web_port, timeout=20)


# ------------------------------------------------------------------------------------------------ (b) replay file
def test_replay_is_standalone_small_and_animated(box_replay):
    path, model, visual, t = box_replay
    size = path.stat().st_size
    print(f"\nplanar two-box replay (4 s, 30 fps, primitives): {size / MB:.2f} MB")
    assert size < 5 * MB
    html = path.read_text(encoding="utf-8")
    assert "<title>two boxes &lt;test&gt;</title>" in html
    for server_ref in ("http://127.0.0.1", "tcp://", "localhost:"):
        assert server_ref not in html
    # the page's own script builds the viewer and replays inlined data: URLs; it never opens a websocket
    # (meshcat's bundled JS contains a ws:// template for Viewer.connect(), which is not called)
    page_script = html.split("new MeshCat.Viewer", 1)[1]
    assert "connect(" not in page_script and "ws://" not in page_script and "WebSocket" not in page_script
    schemes = set(re.findall(r'fetch\("([a-z]+):', page_script))
    assert schemes == {"data"}
    cmds = commands(html)
    anims = [c for c in cmds if c["type"] == "set_animation"]
    assert len(anims) == 1
    anim = anims[0]
    assert anim["options"]["play"] is True
    assert anim["options"]["loopMode"] == LOOP_REPEAT
    assert anim["options"]["repetitions"] == float("inf")
    clips = {a["path"]: a["clip"] for a in anim["animations"]}
    n_frames = len(frame_indices(t, 30.0))
    assert n_frames == 121
    for g in visual.geometryObjects:
        clip = clips["/meshcat/" + geometry_node("robot", g.name)]
        assert clip["fps"] == 30.0
        names = {tr["name"]: tr for tr in clip["tracks"]}
        assert set(names) == {".position", ".quaternion"}
        assert len(names[".position"]["keys"]) == n_frames
        assert names[".position"]["keys"][-1]["time"] == pytest.approx(4.0 * 30)
    # the cart slides along x: its keyed x positions follow 0.3 sin(pi t)
    cart = clips["/meshcat/" + geometry_node("robot", visual.geometryObjects[0].name)]
    xs = np.array([k["value"][0] for k in {tr["name"]: tr for tr in cart["tracks"]}[".position"]["keys"]])
    assert xs.max() == pytest.approx(0.3, abs=1e-3) and xs.min() == pytest.approx(-0.3, abs=1e-3)
    # the force arrow: length follows |F| (0.05 m/N), hidden while F = 0
    arrow = {tr["name"]: tr for tr in clips["/meshcat/arrows/contact"]["tracks"]}
    visible = [k["value"] for k in arrow[".visible"]["keys"]]
    assert any(visible) and not all(visible)
    shaft = [k["value"][1] for k in {tr["name"]: tr for tr in clips["/meshcat/arrows/contact/shaft"]["tracks"]}
             [".scale"]["keys"]]
    head = [k["value"][1] for k in {tr["name"]: tr for tr in clips["/meshcat/arrows/contact/head"]["tracks"]}
            [".position"]["keys"]]
    assert max(shaft) == pytest.approx(20.0 * 0.05 - 0.04, abs=1e-3)  # 1 m arrow minus its 4 cm head
    assert max(head) == pytest.approx(max(shaft))
    objects = {c["path"] for c in cmds if c["type"] == "set_object"}
    assert {"/meshcat/surfaces/roof", "/meshcat/ee_path", "/meshcat/arrows/contact/shaft"} <= objects
    assert not list(path.parent.glob(".*.tmp"))  # atomic write left no temporary file


def test_replay_keys_each_pose_as_meshcat_converts_the_placement(ur5_replay, box_replay):
    # Reference: meshcat's own matrix -> track conversion (js_position, js_quaternion: an eigendecomposition per
    # matrix) of each geometry's placement, computed here with Pinocchio frame by frame.
    from meshcat.animation import js_position, js_quaternion
    from meshcat.transformations import quaternion_matrix

    path, model, visual, t = ur5_replay
    _, q = ur5_motion(model.nq)
    idx = frame_indices(t, 30.0)
    anim = next(c for c in commands(path.read_text(encoding="utf-8")) if c["type"] == "set_animation")
    clips = {a["path"]: {tr["name"]: tr for tr in a["clip"]["tracks"]} for a in anim["animations"]}
    data, gdata = model.createData(), visual.createData()
    for k, i in enumerate(idx):
        pin.forwardKinematics(model, data, q[i])
        pin.updateGeometryPlacements(model, data, visual, gdata)
        for g, geom in enumerate(visual.geometryObjects):
            tracks = clips["/meshcat/" + geometry_node("robot", geom.name)]
            m = gdata.oMg[g].homogeneous
            assert np.allclose(tracks[".position"]["keys"][k]["value"], js_position(m), rtol=0, atol=1e-12)
            assert np.allclose(tracks[".quaternion"]["keys"][k]["value"], js_quaternion(m), rtol=0, atol=1e-12)
    # the force arrow's keyed orientation turns the shape's +y axis onto the force whenever it is shown
    path, model, visual, t = box_replay
    anim = next(c for c in commands(path.read_text(encoding="utf-8")) if c["type"] == "set_animation")
    arrow = next({tr["name"]: tr for tr in a["clip"]["tracks"]} for a in anim["animations"]
                 if a["path"] == "/meshcat/arrows/contact")
    _, _, _, force = planar_motion(model)
    for k, i in enumerate(frame_indices(t, 30.0)):
        if arrow[".visible"]["keys"][k]["value"]:
            x, y, z, w = arrow[".quaternion"]["keys"][k]["value"]
            assert w >= 0.0
            axis = quaternion_matrix([w, x, y, z])[:3, :3] @ [0.0, 1.0, 0.0]
            assert np.allclose(axis, force[i] / np.linalg.norm(force[i]), atol=1e-12)


@pytest.mark.parametrize("vibration", ["avcb", "avee"])
def test_run_replay_draws_the_forces_that_act(tmp_path, vibration):
    # Both runs record the AVEE and AVCB channels; the replay draws an arrow only for a force that is nonzero.
    result = run(load_scenario("planar", vibration=vibration, duration=2.0))
    html = replay_from_result(result, tmp_path / "replay.html").read_text(encoding="utf-8")
    anim = next(c for c in commands(html) if c["type"] == "set_animation")
    arrows = {a["path"].removeprefix("/meshcat/arrows/") for a in anim["animations"]
              if a["path"].startswith("/meshcat/arrows/") and a["path"].count("/") == 3}
    robot = result.robot()
    expected = {"contact", "avee"} if vibration == "avee" else {"contact"} | {
        f"avcb_{f}" for f in robot.suspension_frames}
    assert arrows == expected
    if vibration == "avcb":  # the arrows start at the suspension points, found here by Pinocchio
        idx = frame_indices(result.t, 30.0)
        data = robot.model.createData()
        tracks = next({tr["name"]: tr for tr in a["clip"]["tracks"]} for a in anim["animations"]
                      if a["path"] == f"/meshcat/arrows/avcb_{robot.suspension_frames[0]}")
        for k in (0, len(idx) // 2, len(idx) - 1):
            pin.framesForwardKinematics(robot.model, data, result.q[idx[k]])
            point = data.oMf[robot.model.getFrameId(robot.suspension_frames[0])].translation
            assert np.allclose(tracks[".position"]["keys"][k]["value"], point, atol=1e-12)


def test_ur5_replay_carries_meshes(ur5_replay):
    path, model, visual, t = ur5_replay
    size = path.stat().st_size
    print(f"\nUR5 replay (4 s, 30 fps, example-robot-data visual DAE meshes): {size / MB:.2f} MB")
    assert size < 16 * MB  # the visual meshes alone are 6.6 MB of COLLADA text
    cmds = commands(path.read_text(encoding="utf-8"))
    meshes = {c["path"] for c in cmds if c["type"] == "set_object"
              and c["object"]["object"].get("type") == "_meshfile_object"}
    assert meshes == {"/meshcat/" + geometry_node("robot", g.name) for g in visual.geometryObjects}
    assert len(meshes) == 7


def test_the_in_process_scene_writes_the_servers_page(ur5, tmp_path, monkeypatch):
    """StaticScene (the default) runs meshcat's own server handler in this process: the same page, byte for byte.

    meshcat names every geometry and material with uuid1(); both exports count from zero so that they can be
    compared. Every command is packed by fbmm's packb (C msgpack) as umsgpack, meshcat's packer, packs it.
    """
    import itertools
    import uuid

    import meshcat.geometry
    import umsgpack

    import fbmm.viz.server as server_module
    from fbmm.viz.static_scene import StaticScene

    model, visual = ur5
    t = np.linspace(0.0, 2.0, 201)
    q = np.zeros((t.size, model.nq))
    q[:, 0] = np.sin(t)
    force = np.zeros((t.size, 3))
    force[100:, 0] = 5.0
    origins = np.zeros((t.size, 3))
    packed = []

    def checked(data):
        out = pack(data)
        packed.append(out == umsgpack.packb(data))
        return out

    pack = server_module.packb
    monkeypatch.setattr(server_module, "packb", checked)  # command_frames packs for the server and StaticScene
    pages = []
    for how in ("server", "static", "static-shared"):
        counter = itertools.count()
        monkeypatch.setattr(meshcat.geometry.uuid, "uuid1", lambda c=counter: uuid.UUID(int=next(c)))
        kw = dict(surfaces=[{"name": "wall", "point": (0.6, 0.0, 0.4), "normal": (-1.0, 0.0, 0.0)}],
                  arrows={"push": (origins, force, 0x22AA22)}, title="same page")
        path = tmp_path / f"{how}.html"
        if how == "server":
            with start_meshcat_server() as srv:
                write_replay(path, model, visual, t, q, server=srv, **kw)
        elif how == "static":
            write_replay(path, model, visual, t, q, **kw)
        else:
            with StaticScene() as scene:  # a scene used before is cleared by the next export
                write_replay(tmp_path / "first.html", model, visual, t[:50], q[:50], server=scene)
                counter = itertools.count()
                monkeypatch.setattr(meshcat.geometry.uuid, "uuid1", lambda c=counter: uuid.UUID(int=next(c)))
                write_replay(path, model, visual, t, q, server=scene, **kw)
        pages.append(path.read_bytes())
    assert pages[0] == pages[1] == pages[2]
    assert len(packed) > 20 and all(packed)


def test_the_static_scene_refuses_what_the_handler_refuses(two_box):
    from fbmm.viz import MeshcatServerError
    from fbmm.viz.static_scene import StaticScene

    scene = StaticScene()
    vis = scene.visualizer()

    class Odd:
        def lower(self):
            return {"type": "no_such_command", "path": "/meshcat/x"}

    with pytest.raises(MeshcatServerError, match="refused a no_such_command"):
        vis.window.send(Odd())
    scene.close()
    with pytest.raises(MeshcatServerError, match="closed"):
        scene.visualizer()


def test_replay_overwrites_atomically(two_box, tmp_path):
    model, visual = two_box
    t = np.linspace(0.0, 1.0, 11)
    q = np.zeros((t.size, model.nq))
    target = tmp_path / "r.html"
    target.write_text("old")
    out = write_replay(target, model, visual, t, q, fps=10, loop=False)
    assert out == target.resolve()
    html = target.read_text(encoding="utf-8")
    anim = next(c for c in commands(html) if c["type"] == "set_animation")
    assert anim["options"]["repetitions"] == 1 and anim["options"]["loopMode"] == 2200
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.html"]


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"t": np.array([0.0, 0.2, 0.1])}, "t"),
        ({"t": np.array([0.0, 0.1, 0.1])}, "t"),
        ({"t": np.array([0.0])}, "t"),
        ({"q": np.zeros((3, 3))}, "q"),
        ({"q": np.zeros((4, 2))}, "q"),
        ({"fps": 0}, "fps"),
        ({"fps": 241}, "fps"),
        ({"fps": -5.0}, "fps"),
        ({"arrows": {"f": (np.zeros((3, 3)), np.zeros((2, 3)), 0xFF0000)}}, "arrows['f'].vectors"),
        ({"arrows": {"f": (np.zeros((3, 3)), np.zeros((3, 3)), "red")}}, "arrows['f'].color"),
        ({"ee_path": np.zeros((5, 2))}, "ee_path"),
        ({"arrow_scale": 0.0}, "arrow_scale"),
    ],
)
def test_replay_validates_inputs(two_box, tmp_path, kwargs, name):
    model, visual = two_box
    args = {"t": np.array([0.0, 0.1, 0.2]), "q": np.zeros((3, model.nq))}
    args.update(kwargs)
    t, q = args.pop("t"), args.pop("q")
    with pytest.raises(ParameterError) as err:
        write_replay(tmp_path / "x.html", model, visual, t, q, **args)
    assert err.value.name == name
    assert not (tmp_path / "x.html").exists()


def test_frame_indices_decimate_and_never_repeat():
    t = np.linspace(0.0, 2.0, 2001)
    idx = frame_indices(t, 30.0)
    assert len(idx) == 61 and idx[0] == 0 and idx[-1] == 2000
    assert np.allclose(t[idx][:-1], np.arange(60) / 30.0, atol=6e-4)
    sparse = np.linspace(0.0, 1.0, 6)  # 5 Hz data shown at 30 fps: each sample once
    assert list(frame_indices(sparse, 30.0)) == [0, 1, 2, 3, 4, 5]


_VISUALIZER_IMPORT = """
import importlib.util, json, sys
from fbmm.viz.scene import pinocchio_meshcat_visualizer
cls = pinocchio_meshcat_visualizer()
import pinocchio.visualize as pv
from pinocchio.visualize import viser_visualizer
hidden_then = "trimesh" not in sys.modules
import trimesh  # a later import works as usual
print(json.dumps({"cls": cls is pv.MeshcatVisualizer, "trimesh_not_imported": hidden_then,
                  "viser_found": importlib.util.find_spec("viser") is not None,
                  "viser_usable": viser_visualizer.import_viser_succeed, "trimesh": trimesh.__name__}))
"""


@pytest.mark.parametrize("with_viser", [False, True])
def test_pinocchio_visualizer_imported_without_trimesh_only_when_viser_is_absent(tmp_path, with_viser):
    # pinocchio.visualize's viser viewer imports trimesh before it finds viser missing; without viser the
    # import is skipped and nothing else changes, with viser (here a stand-in module) it is left alone.
    env = dict(os.environ)
    if with_viser:
        (tmp_path / "viser.py").write_text("")
        env["PYTHONPATH"] = os.pathsep.join([str(tmp_path), env.get("PYTHONPATH", "")])
    out = subprocess.run([sys.executable, "-c", _VISUALIZER_IMPORT], capture_output=True, text=True, timeout=120,
                         env=env, check=True).stdout
    got = json.loads(out)
    assert got["cls"] and got["trimesh"] == "trimesh"
    assert got["viser_found"] is with_viser
    assert got["viser_usable"] is with_viser
    assert got["trimesh_not_imported"] is not with_viser


def test_arrow_geometry_follows_the_vector():
    rng = np.random.default_rng(3)
    vectors = [*rng.normal(size=(20, 3)), np.array([0.0, -2.0, 0.0]), np.array([0.0, 5.0, 0.0])]
    for v in vectors:
        st = arrow_state((1.0, 2.0, 3.0), v, 0.05)
        rot = st.transform[:3, :3]
        assert np.allclose(rot @ rot.T, np.eye(3)) and np.linalg.det(rot) == pytest.approx(1.0)
        assert np.allclose(rot @ [0.0, 1.0, 0.0], v / np.linalg.norm(v))
        assert np.allclose(st.transform[:3, 3], (1.0, 2.0, 3.0))
        length = 0.05 * np.linalg.norm(v)
        assert st.shaft_length + 0.04 * st.head_scale == pytest.approx(length)
        assert st.visible
    assert not arrow_state((0, 0, 0), (0, 0, 0), 0.05).visible


def test_live_helpers_send_their_objects():
    with start_meshcat_server() as server:
        vis = server.visualizer()
        add_plane(vis, "surfaces/wall", (1.0, 0.0, 0.5), (-1.0, 0.0, 0.0), (1.0, 0.5))
        add_path(vis, "ee_path", np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.5], [1.0, 0.0, 0.5]]))
        set_arrow(vis, "arrows/f", (0.0, 0.0, 1.0), (0.0, 0.0, -10.0), scale=0.05)
        set_arrow(vis, "arrows/f", (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), scale=0.05)  # zero hides it
        with pytest.raises(ParameterError) as err:
            add_plane(vis, "bad", (0, 0, 0), (0, 0, 0), 1.0)
        assert err.value.name == "normal"
        cmds = commands(vis.static_html())
    objects = {c["path"] for c in cmds if c["type"] == "set_object"}
    assert {"/meshcat/surfaces/wall", "/meshcat/ee_path", "/meshcat/arrows/f/shaft",
            "/meshcat/arrows/f/head"} <= objects
    visibility = [c["value"] for c in cmds if c["type"] == "set_property" and c["path"] == "/meshcat/arrows/f"]
    assert visibility == [False, True, False]  # created hidden, shown, hidden again
    wall = next(c for c in cmds if c["type"] == "set_transform" and c["path"] == "/meshcat/surfaces/wall")
    matrix = np.array(wall["matrix"]).reshape(4, 4).T  # column-major on the wire
    assert np.allclose(matrix[:3, 2], (-1.0, 0.0, 0.0))  # box thickness axis along the normal
    assert np.allclose(matrix[:3, 3], (1.0025, 0.0, 0.5))  # front face in the plane, box behind it


# ------------------------------------------------------------------------------------------------ (c) browser
INSPECT_JS = """
const a = window.viewer.animator;
return {
    actions: a.actions.length,
    tracks: a.actions.reduce((n, act) => n + act.getClip().tracks.length, 0),
    duration: a.duration,
    playing: a.playing,
    looping: a.actions.every(act => act.loop === 2201 && act.repetitions === Infinity),
    clock: a.clock.elapsedTime,
    running: a.clock.running,
};
"""


@pytest.mark.browser
@pytest.mark.parametrize("replay", ["box_replay", "ur5_replay", "planar_run_replay"])
def test_replay_plays_in_headless_chromium_from_file(replay, request):
    reason = browser_missing()
    if reason is not None:
        pytest.skip(f"headless browser test needs Debian chromium + chromium-driver: {reason}")
    path, model, visual, t = request.getfixturevalue(replay)
    assert live_servers() == [], "a meshcat server is still alive; the replay must play without one"
    with headless_chromium((800, 600)) as driver:
        open_replay(driver, path, timeout=90)
        assert driver.execute_script("return typeof window.viewer === 'object' && window.viewer !== null")
        meshes = set(driver.execute_script(SCENE_MESHES_JS))
        expected = {geometry_node("robot", g.name) for g in visual.geometryObjects}
        expected.add("surfaces/wall" if replay == "ur5_replay" else "surfaces/roof")
        assert expected <= meshes, sorted(expected - meshes)
        first = driver.execute_script(INSPECT_JS)
        assert first["actions"] >= len(visual.geometryObjects)
        assert first["tracks"] >= 2 * len(visual.geometryObjects)
        assert first["duration"] == pytest.approx(t[-1] - t[0], abs=1e-6)
        assert first["playing"] and first["running"] and first["looping"]
        time.sleep(0.5)
        second = driver.execute_script(INSPECT_JS)
        assert second["clock"] > first["clock"], (first, second)
        severe = [e for e in driver.get_log("browser") if e.get("level") == "SEVERE"]
        assert severe == []
    shot = os.environ.get("FBMM_SCREENSHOT")
    if shot and replay == "box_replay":
        out = screenshot_replay(path, shot, size=(800, 600))
        assert out.stat().st_size > 1000


def test_fbmm_run_view_draws_live_and_stops_its_server(tmp_path, capsys, monkeypatch):
    """`fbmm run --view`: a loopback server while the run lasts, frames drawn, no server left afterwards."""
    from fbmm.viz.live import LiveView
    from sims.cli import main

    drawn = []
    original = LiveView.observe

    def spy(self, t, q, force=False):
        before = self._last
        original(self, t, q, force)
        if self._last != before:
            drawn.append(t)
            assert [c.laddr.ip for c in psutil.Process(self.server.pid).net_connections(kind="inet")
                    if c.status == psutil.CONN_LISTEN] == ["127.0.0.1", "127.0.0.1"]

    monkeypatch.setattr(LiveView, "observe", spy)
    assert main(["run", "planar", "--duration", "0.5", "--view", "--wait", "0", "--keep", "0", "--out",
                 str(tmp_path)]) == 0
    assert "live view at http://127.0.0.1:" in capsys.readouterr().out
    assert 10 <= len(drawn) <= 20  # one frame per slice of 1/30 s of simulated time
    assert live_servers() == []


LIVE_JS = """
const v = window.viewer;
if (!v || !v.animator) { return null; }
let n = 0;
v.scene.traverse(o => { if (o.isMesh) { n += 1; } });
return {meshes: n, actions: v.animator.actions.length, playing: v.animator.playing};
"""


class Lines:
    """The lines a child process prints, read by a thread, waited for by content."""

    def __init__(self, stream) -> None:
        import queue
        import threading

        self.seen: list[str] = []
        self._stream = stream
        self._queue: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=lambda: [self._queue.put(line) for line in stream], daemon=True)
        self._thread.start()

    def close(self) -> None:
        """After the process has exited: the rest of its output read, the pipe closed."""
        self._thread.join(timeout=10)
        self._stream.close()

    def wait_for(self, text: str, timeout: float) -> str:
        import queue

        deadline = time.monotonic() + timeout
        for line in self.seen:
            if text in line:
                return line
        while time.monotonic() < deadline:
            try:
                line = self._queue.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                break
            self.seen.append(line)
            if text in line:
                return line
        raise AssertionError(f"no line with {text!r} within {timeout:g} s; seen: {self.seen}")

    def wait_or_dump(self, proc: subprocess.Popen, timeout: float) -> int:
        """``proc``'s exit code; if it is still running after ``timeout`` seconds, fail with where its threads are.

        ``proc`` must run Python with ``-X faulthandler``: SIGABRT then prints every thread's traceback.
        """
        import signal

        try:
            return proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired as exc:
            proc.send_signal(signal.SIGABRT)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=10)
            self.close()
            while not self._queue.empty():
                self.seen.append(self._queue.get())
            raise AssertionError(f"still running {timeout:g} s later; its output and threads:\n"
                                 + "".join(self.seen)) from exc


@pytest.mark.browser
def test_fbmm_run_view_waits_for_a_browser_and_keeps_replaying_until_ctrl_c(tmp_path):
    """``fbmm run --view``: the run starts only once a browser shows the page, the viewer then replays the run
    until Ctrl-C (saying so), and Ctrl-C ends the command with exit code 0 and no server left behind."""
    import signal

    reason = browser_missing()
    if reason is not None:
        pytest.skip(f"headless browser test needs Debian chromium + chromium-driver: {reason}")
    # -X faulthandler: a command that hangs is failed with its threads' tracebacks (Lines.wait_or_dump). SIGINT is
    # made the default for the child: a test run started as a background job of a shell (`make test &`) ignores
    # SIGINT, the child would inherit that and Python would then never raise KeyboardInterrupt.
    ignored = signal.getsignal(signal.SIGINT) == signal.SIG_IGN
    if ignored:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        proc = subprocess.Popen([sys.executable, "-X", "faulthandler", "-u", "-m", "sims.cli", "run", "planar",
                                 "--duration", "0.5", "--view", "--out", str(tmp_path)],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    finally:
        if ignored:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
    out = Lines(proc.stdout)
    try:
        waiting = out.wait_for("fbmm: waiting for a browser at ", 60)
        url = waiting.split(" at ", 1)[1].split()[0]
        assert url.startswith("http://127.0.0.1:") and "press Enter" not in waiting  # stdin is not a terminal
        time.sleep(2.0)
        assert proc.poll() is None and not (tmp_path / "run.npz").exists(), out.seen  # nobody looks: no run yet
        server = [p for p in psutil.Process(proc.pid).children(recursive=True) if SERVER_MODULE in p.cmdline()]
        assert len(server) == 1
        with headless_chromium((800, 600)) as driver:
            driver.get(url)
            out.wait_for("fbmm: browser connected; running", 30)
            done = out.wait_for("fbmm: run done; the viewer at ", 60)
            assert "replays it until Ctrl-C" in done and url in done
            assert (tmp_path / "run.npz").is_file() and (tmp_path / "metrics.json").is_file()
            deadline = time.monotonic() + 30
            state = None
            while time.monotonic() < deadline:
                state = driver.execute_script(LIVE_JS)
                if state and state["actions"] > 0 and state["meshes"] > 0:
                    break
                time.sleep(0.1)
            assert state and state["actions"] > 0 and state["meshes"] > 0 and state["playing"], state
            time.sleep(1.0)
            assert proc.poll() is None  # still there, replaying
        proc.send_signal(signal.SIGINT)
        assert out.wait_or_dump(proc, 30) == 0
        out.wait_for("fbmm: viewer closed", 5)
        assert gone(server[0].pid, server[0].create_time())
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        out.close()
