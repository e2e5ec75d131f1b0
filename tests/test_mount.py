"""Real arms on a flexible base (fbmm.mount, issue 7): mass, kinematics, tyre equilibrium, limits, scenarios."""

from __future__ import annotations

import base64
import re

import numpy as np
import pinocchio as pin
import pytest

import fbmm
import fbmm.robot
from fbmm.description import URDF_DIR
from fbmm.errors import ModelError, ParameterError
from fbmm.mount import ARMS, FlexibleBase, TyreSuspension, check_joint_limits, load_arm, mount, robots_folder
from fbmm.robot import BUILTIN_PARAMS, robot_names

G = 9.81
ARM_JOINTS_UR5 = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
                  "wrist_3_joint"]


@pytest.fixture(scope="module", params=sorted(ARMS))
def arm(request):
    """(name, composed robot, standalone example-robot-data model)."""
    name = request.param
    standalone = pin.buildModelFromUrdf(str(robots_folder() / ARMS[name].urdf))
    return name, mount(name), standalone


def test_mass_is_arm_plus_base(arm):
    name, robot, standalone = arm
    arm_mass = sum(i.mass for i in standalone.inertias)
    assert arm_mass > 10.0  # UR5 21 kg, Panda 17.5 kg: a real arm, not an empty model
    assert robot.total_mass == pytest.approx(arm_mass + FlexibleBase().mass, abs=1e-9)
    heavier = mount(name, FlexibleBase(mass=55.0))
    assert heavier.total_mass == pytest.approx(arm_mass + 55.0, abs=1e-9)


def _arm_q_indices(model, names):
    return [model.joints[model.getJointId(n)].idx_q for n in names]


def test_arm_kinematics_match_the_standalone_arm(arm):
    name, robot, standalone = arm
    ee = ARMS[name].ee_frame
    names = [robot.q_names[i] for i in robot.arm]
    idx_c = _arm_q_indices(robot.model, names)
    idx_s = _arm_q_indices(standalone, names)
    lo, hi = standalone.lowerPositionLimit[idx_s], standalone.upperPositionLimit[idx_s]
    # The arm's root sits on the box top (clearance + height above the base frame), no rotation.
    base = FlexibleBase()
    mount_tf = pin.SE3(np.eye(3), np.array([0.0, 0.0, base.clearance + base.height]))
    d_c, d_s = robot.model.createData(), standalone.createData()
    rng = np.random.default_rng(7)
    for _ in range(20):
        x = rng.uniform(lo, hi)
        q_c = pin.neutral(robot.model)  # base at identity: x = y = z = 0, unit quaternion
        q_c[idx_c] = x
        q_s = pin.neutral(standalone)  # locked joints (Panda fingers) stay at 0
        q_s[idx_s] = x
        pin.framesForwardKinematics(robot.model, d_c, q_c)
        pin.framesForwardKinematics(standalone, d_s, q_s)
        composed = d_c.oMf[robot.model.getFrameId(ee)]
        alone = mount_tf * d_s.oMf[standalone.getFrameId(ee)]
        assert np.abs(composed.homogeneous - alone.homogeneous).max() < 1e-10
    # joint limits are kept
    np.testing.assert_array_equal(robot.model.lowerPositionLimit[idx_c], lo)
    np.testing.assert_array_equal(robot.model.upperPositionLimit[idx_c], hi)


def test_static_tyre_equilibrium(arm):
    _, robot, _ = arm
    q = robot.q0
    susp = FlexibleBase().suspension
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    o_base = data.oMf[robot.model.getFrameId("base")]
    com = pin.centerOfMass(robot.model, data, q)
    forces, points = [], []
    for sx in (1, -1):
        for sy in (1, -1):
            p = o_base.act(np.array([sx * 0.4, sy * 0.3, 0.0]))  # corner of the 0.8 x 0.6 footprint
            delta = -p[2]  # unloaded tyre height 0
            forces.append((susp.K1 * delta + susp.K2) * delta)
            points.append(p)
    forces, points = np.array(forces), np.array(points)
    weight = robot.total_mass * G
    assert forces.min() > 0
    assert forces.sum() == pytest.approx(weight, rel=1e-7)
    # moment balance about the base origin: tyre forces (up) against the weight at the centre of mass
    origin = o_base.translation
    moment = sum(np.cross(p - origin, [0.0, 0.0, f]) for p, f in zip(points, forces, strict=True))
    moment += np.cross(com - origin, [0.0, 0.0, -weight])
    assert np.abs(moment[:2]).max() < 1e-6 * weight
    # the static sink: about m g / (4 K2), a few millimetres
    assert -q[2] == pytest.approx(weight / (4 * susp.K2), rel=0.1)


def test_unilateral_tyres_rest_on_all_four():
    robot = mount("panda", FlexibleBase(suspension=TyreSuspension(unilateral=True)))
    values = robot.element_values(robot.q0)
    assert all(values[el.name]["compression"][0] > 0.005 for el in robot.force_elements)
    roll, pitch, _ = pin.rpy.matrixToRpy(pin.Quaternion(robot.q0[3:7]).toRotationMatrix())
    assert abs(roll) < 0.01 and abs(pitch) < 0.01  # not a tipped-over balance on two tyres
    with pytest.raises(ModelError):  # a 2 kg, 0.2 m base cannot carry a UR5 reaching 0.55 m forward
        mount("ur5", FlexibleBase(mass=2.0, a=0.2, b=0.2, suspension=TyreSuspension(unilateral=True)))


def test_joint_limit_violation_names_the_joint():
    robot = mount("panda")
    q = np.tile(robot.q0, (20, 1))
    check_joint_limits(robot, q)  # the default pose is inside the limits
    j4 = robot.model.joints[robot.model.getJointId("panda_joint4")].idx_q
    q[7:, j4] = -0.01  # upper limit -0.0698
    with pytest.raises(ParameterError, match=r"panda_joint4.*\[-3.0718, -0.0698\].*time index 7") as err:
        check_joint_limits(robot, q)
    assert err.value.name == "panda_joint4"
    check_joint_limits(robot, q, names=["panda_joint1"])  # only the named joints are checked
    ur5 = mount("ur5")
    elbow = ur5.model.joints[ur5.model.getJointId("elbow_joint")].idx_q
    q = ur5.q0.copy()
    q[elbow] = 3.2
    with pytest.raises(ParameterError, match=r"elbow_joint.*3.14159.*time index 0"):
        check_joint_limits(ur5, q)
    with pytest.raises(ParameterError, match="panda_joint4"):
        mount("panda", arm_q0=[0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0])  # joint 4 = 0 is outside its limits


@pytest.mark.parametrize(("make", "field"), [
    (lambda: FlexibleBase(mass=-1.0), "mass"),
    (lambda: FlexibleBase(mass=float("nan")), "mass"),
    (lambda: FlexibleBase(a=0.0), "a"),
    (lambda: FlexibleBase(height="tall"), "height"),
    (lambda: FlexibleBase(clearance=-0.1), "clearance"),
    (lambda: FlexibleBase(inertia=(1.0, -1.0, 1.0)), "inertia"),
    (lambda: FlexibleBase(inertia=(1.0, 1.0, 5.0)), "inertia"),
    (lambda: TyreSuspension(K2=0.0), "K2"),
    (lambda: TyreSuspension(K1=-5.0), "K1"),
    (lambda: TyreSuspension(c_t=True), "c_t"),
    (lambda: TyreSuspension(unilateral="yes"), "unilateral"),
    (lambda: mount("ur5", mount_height=-0.2), "mount_height"),
    (lambda: mount("kuka"), "arm"),
    (lambda: load_arm("ur5", wheelbase=1.0), "wheelbase"),
])
def test_bad_base_parameters_raise(make, field):
    with pytest.raises(ParameterError) as err:
        make()
    assert err.value.name == field
    assert err.value.valid  # the message gives the valid range


def test_load_robot_and_custom_urdf(tmp_path):
    ur5 = fbmm.load_robot("ur5")
    assert ur5.root == "free_flyer" and ur5.ee_frame == "tool0" and len(ur5.arm) == 6
    assert {"tyre_fl", "tyre_rr", "ur5_base"} <= {f.name for f in ur5.model.frames}  # UR5's 'base' renamed
    assert "ur5_base" in ur5.describe() and "Tyre 'tyre_fl'" in ur5.describe()
    assert fbmm.load_robot("panda", mass=60.0).total_mass == pytest.approx(60.0 + 17.451901)
    urdf = tmp_path / "two_link.urdf"
    urdf.write_text("""<robot name="two_link">
      <link name="base"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01"
        ixy="0" ixz="0" iyz="0"/></inertial></link>
      <link name="l1"><inertial><origin xyz="0 0 0.2"/><mass value="2"/><inertia ixx="0.03" iyy="0.03"
        izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial></link>
      <link name="tip"/>
      <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 1 0"/>
        <limit lower="0.5" upper="1.5" effort="10" velocity="1"/></joint>
      <joint name="tip_joint" type="fixed"><parent link="l1"/><child link="tip"/><origin xyz="0 0 0.4"/></joint>
    </robot>""")
    robot = mount(urdf)
    assert robot.ee_frame == "tip" and robot.total_mass == pytest.approx(43.0)
    assert robot.model.existFrame("two_link_base")  # clashes with the base link: prefixed
    assert robot.q0[robot.model.joints[robot.model.getJointId("j1")].idx_q] == pytest.approx(1.0)  # mid-range
    with pytest.raises(ModelError, match="nope"):
        mount(urdf, ee_frame="nope")


# meshcat 0.3.2 imports zmq.eventloop.ioloop, deprecated since pyzmq 17 (as in tests/test_viz.py)
@pytest.mark.filterwarnings("ignore:zmq.eventloop.ioloop is deprecated:DeprecationWarning")
def test_ur5_wall_runs_and_makes_contact(tmp_path):
    from sims.arm_wall import arm_metrics
    from sims.scenario import load_scenario, run

    sc = load_scenario("ur5-wall", "avee", duration=1.5)
    result = run(sc, record_every=5)
    m = result.metrics()
    assert m["contact_onset_s"] is not None and 0.8 < m["contact_onset_s"] < 1.5
    fn = result.contact_normal_force
    assert fn[-1] == pytest.approx(10.0, abs=1.0)  # the force ramp has reached F_d = 10 N at 1.5 s
    assert m["peak_active_force_contact_N"] > 0 and m["peak_active_force_approach_N"] == 0.0  # AVEE: contact only
    check_joint_limits(sc.robot, result.q, t=result.t)
    torques = m["peak_joint_torques_contact_Nm"]
    assert set(torques) == set(ARM_JOINTS_UR5) and torques["shoulder_lift_joint"] > 10.0  # holds the arm up
    contact = result.t >= m["contact_onset_s"]
    lift = result.meta["q_names"].index("shoulder_lift_joint")
    assert torques["shoulder_lift_joint"] == np.max(np.abs(result.tau[contact, lift]))
    keys = {f"{r}_rate_{k}" for r in ("heave", "pitch") for k in ("settling_time_s", "settled", "settling_residual",
                                                                       "settling_hold_s")}
    assert set(arm_metrics(result)) == keys | {"heave_p2p_transient_um"}
    assert result.meta["urdf"] == sc.robot.urdf
    # the replay carries the arm's meshes (the example-robot-data COLLADA files, inlined)
    pytest.importorskip("meshcat")
    import umsgpack

    from fbmm.viz.result_replay import replay_from_result

    html = replay_from_result(result, tmp_path / "replay.html").read_text(encoding="utf-8")
    blobs = re.findall(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"', html)
    objects = [umsgpack.unpackb(base64.b64decode(b)) for b in blobs]
    meshes = {c["path"].rsplit("/", 1)[-1] for c in objects
              if c["type"] == "set_object" and c["object"]["object"].get("type") == "_meshfile_object"}
    assert meshes == {"base_link_0", "shoulder_link_0", "upper_arm_link_0", "forearm_link_0", "wrist_1_link_0",
                      "wrist_2_link_0", "wrist_3_link_0"}


def test_robot_names_come_from_one_registry(monkeypatch):
    """load_robot knows the xacro robots and the arms fbmm.mount registers, and lists exactly those names."""
    xacros = {p.name.removesuffix(".urdf.xacro") for p in URDF_DIR.glob("*.urdf.xacro")}
    assert set(robot_names()) == xacros | set(ARMS) == set(BUILTIN_PARAMS) | set(ARMS)
    with pytest.raises(ParameterError) as err:
        fbmm.load_robot("nosuch")
    assert err.value.name == "robot" and str(robot_names()) in str(err.value)
    with pytest.raises(ParameterError, match="'root'"):
        fbmm.load_robot("ur5", root="fixed")  # an arm on tyres floats
    calls = []

    def loader(*, ee_frame, root, **params):
        calls.append((ee_frame, root, params))
        return fbmm.load_robot("planar", ee_frame=ee_frame, root=root, **params)

    monkeypatch.setitem(fbmm.robot._ROBOTS, "my-planar", loader)
    robot = fbmm.load_robot("my-planar", k=3000.0)
    assert calls == [("ee", None, {"k": 3000.0})] and robot.params["k"] == 3000.0
    assert "my-planar" in robot_names()
