"""Any arm on a flexible base: compose a real manipulator (example-robot-data) with a tyre base (issue 7).

:func:`mount` generates the URDF text of the whole robot — a ``base`` link (box, inertia, four
``<fbmm_tyre>`` tags at the footprint corners, as in ``urdf/spatial.urdf.xacro``), a fixed joint from the
base to the arm's root link at the mount height, and the arm's links and joints copied from its URDF — and
builds a :class:`fbmm.Robot` with a free-flyer root from it. Mesh URIs (``package://...``) are kept, so
``pinocchio.buildGeomFromUrdfString`` resolves them with :func:`fbmm.robot.package_dirs`.

Base frame convention: the ``base`` link frame lies in the plane of the tyre contact points (z = 0 at
unloaded tyres), centred in the a × b footprint, x forward (along a). The box of height ``height`` sits
``clearance`` above that plane; the arm's root is mounted on the centre of the box top
(``mount_height = clearance + height`` by default).

What is copied from the arm: ``<link>``, ``<joint>`` and top-level ``<material>`` elements (``<gazebo>``,
``<transmission>`` are dropped). Inertials of zero mass are dropped (Pinocchio treats a link without one
the same way), a root link without mass or geometry that hangs on a single fixed joint (UR's ``world``) is
collapsed into the mount joint, and arm names that clash with the base's get the arm name as a prefix
(UR5's zero-mass ``base`` link becomes ``ur5_base``). Joint limits are kept: Pinocchio reads them into
``model.lowerPositionLimit`` / ``upperPositionLimit``; :func:`check_joint_limits` checks a trajectory.
"""

from __future__ import annotations

import copy
import functools
import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from fbmm.description import description_dirs, read_description
from fbmm.errors import ModelError, ParameterError
from fbmm.robot import Robot, package_dirs, register_robot
from fbmm.validation import check_array, check_bool, check_nonnegative, check_positive

__all__ = ["ARMS", "ArmSpec", "FlexibleBase", "TyreSuspension", "mount", "load_arm", "check_joint_limits",
           "arm_joint_names", "robots_folder", "compose_urdf"]

#: Names the base adds to the model; arm links/joints with these names get the arm name as a prefix.
BASE_LINK = "base"
MOUNT_JOINT = "arm_mount"
TYRE_NAMES = ("tyre_fl", "tyre_fr", "tyre_rl", "tyre_rr")
_RESERVED = {BASE_LINK, MOUNT_JOINT, *TYRE_NAMES, "universe", "root_joint"}


@dataclass(frozen=True)
class ArmSpec:
    """A known arm of example-robot-data.

    Attributes:
        urdf: the URDF file relative to example-robot-data's ``robots`` folder.
        ee_frame: default end-effector frame.
        q0: default arm pose [rad], one value per arm joint in the URDF's joint order (after locking).
        locked: joints turned into fixed joints at their zero position (e.g. gripper fingers).
        note: why the pose and the choices.
    """

    urdf: str
    ee_frame: str
    q0: tuple[float, ...]
    locked: tuple[str, ...] = ()
    note: str = ""


#: Known arms. Poses: the tool points forward (+x of the base, into a wall in front of it) with the elbow
#: well bent and the wrist away from its singularities; see docs/arms.md for the numbers.
ARMS: dict[str, ArmSpec] = {
    "ur5": ArmSpec(
        "ur_description/urdf/ur5_robot.urdf", "tool0",
        (-0.235, -1.41, 1.58, -0.165, 1.336, 0.0),
        note="elbow up and bent 1.58 rad, wrist 2 at 1.34 rad: tool0's z axis along base +x, tool0 0.55 m in "
             "front of the base centre and 0.35 m above the mount (pan -0.235 rad centres it at y = 0); "
             "singular values of the position Jacobian 0.72, 0.56, 0.30 m"),
    "panda": ArmSpec(
        "panda_description/urdf/panda.urdf", "panda_hand_tcp",
        (0.0, -0.244, 0.0, -2.366, 0.0, 3.17, 0.785),
        locked=("panda_finger_joint1", "panda_finger_joint2"),
        note="elbow bent (joint 4 = -2.37 rad, 0.7 rad inside its limits), joint 6 = 3.17 rad (0.58 rad below "
             "its limit): the TCP 0.6 m in front of the base centre and 0.5 m above the mount, the hand "
             "pointing forward and 30 deg down; singular values of the position Jacobian 0.88, 0.87, 0.23 m; "
             "the fingers are locked closed (a pressing tool, not a gripper)"),
}


@dataclass(frozen=True)
class TyreSuspension:
    """Four tyres at the footprint corners: vertical spring–dampers, ``f = K(δ)·δ + c_t·δ̇``, K = K1·δ + K2.

    Attributes:
        K1: [N/m²] >= 0; default 1000, the paper's value.
        K2: [N/m] > 0 per tyre; default 20000 (a 60 kg robot sinks ≈ 7 mm; heave ≈ 5.7 Hz).
        c_t: [N·s/m] >= 0 per tyre; default 200 (heave damping ratio ≈ 0.18 for 60 kg: lightly damped, so
            the base vibration the active controllers fight is visible).
        unilateral: tyres may lift off (default False, the paper's tyres never do).
    """

    K1: float = 1000.0
    K2: float = 20000.0
    c_t: float = 200.0
    unilateral: bool = False

    def __post_init__(self) -> None:
        check_nonnegative("K1", self.K1, "N/m²")
        check_positive("K2", self.K2, "N/m")
        check_nonnegative("c_t", self.c_t, "N·s/m")
        check_bool("unilateral", self.unilateral)


@dataclass(frozen=True)
class FlexibleBase:
    """A mobile base on tyres (all values are assumptions for a small indoor platform, see docs/arms.md).

    Attributes:
        mass: [kg] > 0; default 40 (twice the paper's 20 kg base: a real arm of 17–21 kg on top).
        inertia: diagonal (Ixx, Iyy, Izz) [kg·m²] about the box centre, each > 0; default ``None``: a solid
            box of ``mass`` and the ``a × b × height`` dimensions (1.5, 2.43, 3.33 kg·m² at the defaults).
        a: footprint length along base x [m] > 0; default 0.8.
        b: footprint width along base y [m] > 0; default 0.6.
        height: box height [m] > 0; default 0.3.
        clearance: height of the box bottom above the tyre contact plane [m] >= 0 (the wheel radius);
            default 0.1.
        suspension: the :class:`TyreSuspension`.
    """

    mass: float = 40.0
    inertia: tuple[float, float, float] | None = None
    a: float = 0.8
    b: float = 0.6
    height: float = 0.3
    clearance: float = 0.1
    suspension: TyreSuspension = field(default_factory=TyreSuspension)

    def __post_init__(self) -> None:
        check_positive("mass", self.mass, "kg")
        for name in ("a", "b", "height"):
            check_positive(name, getattr(self, name), "m")
        check_nonnegative("clearance", self.clearance, "m")
        if self.inertia is not None:
            valid = "three finite numbers > 0 (Ixx, Iyy, Izz) [kg·m²], or None for a solid box"
            ixx, iyy, izz = check_array("inertia", self.inertia, valid, shape=(3,))
            if min(ixx, iyy, izz) <= 0:
                raise ParameterError("inertia", self.inertia, valid)
            if ixx + iyy < izz or iyy + izz < ixx or izz + ixx < iyy:
                raise ParameterError("inertia", self.inertia, "principal moments that satisfy the triangle "
                                     "inequality (Ixx + Iyy >= Izz, ...) [kg·m²]")
        if not isinstance(self.suspension, TyreSuspension):
            raise ParameterError("suspension", self.suspension, "a fbmm.mount.TyreSuspension")

    @property
    def inertia_diag(self) -> tuple[float, float, float]:
        """(Ixx, Iyy, Izz) [kg·m²]: the given values or the solid box's."""
        if self.inertia is not None:
            return tuple(float(x) for x in self.inertia)  # type: ignore[return-value]
        m, a, b, h = self.mass, self.a, self.b, self.height
        return (m * (b * b + h * h) / 12.0, m * (a * a + h * h) / 12.0, m * (a * a + b * b) / 12.0)

    @property
    def top(self) -> float:
        """Height of the box top above the base frame (the tyre contact plane) [m]."""
        return self.clearance + self.height

    def params(self) -> dict[str, float | bool]:
        """Flat parameter dictionary (names as :func:`load_arm` accepts them)."""
        ix, iy, iz = self.inertia_diag
        s = self.suspension
        return {"mass": self.mass, "Ib_x": ix, "Ib_y": iy, "Ib_z": iz, "a": self.a, "b": self.b,
                "height": self.height, "clearance": self.clearance, "K1": s.K1, "K2": s.K2, "c_t": s.c_t,
                "unilateral": s.unilateral}


def robots_folder() -> Path:
    """example-robot-data's ``robots`` folder (``cmeel.prefix/share/example-robot-data/robots``)."""
    for d in package_dirs():
        folder = Path(d) / "example-robot-data" / "robots"
        if folder.is_dir():
            return folder
    raise ModelError("example-robot-data is not installed (no cmeel.prefix/share/example-robot-data/robots)")


# --------------------------------------------------------------------------------------------------
# URDF composition
def _fmt(x: float) -> str:
    return repr(float(x))


def _xyz(v: Sequence[float]) -> str:
    return " ".join(_fmt(x) for x in v)


def _origin_se3(el: ET.Element | None) -> pin.SE3:
    if el is None:
        return pin.SE3.Identity()
    xyz = np.array([float(x) for x in (el.get("xyz") or "0 0 0").split()])
    rpy = np.array([float(x) for x in (el.get("rpy") or "0 0 0").split()])
    return pin.SE3(pin.rpy.rpyToMatrix(*rpy), xyz)


def _set_origin(joint: ET.Element, placement: pin.SE3) -> None:
    origin = joint.find("origin")
    if origin is None:
        origin = ET.SubElement(joint, "origin")
    origin.set("xyz", _xyz(placement.translation))
    origin.set("rpy", _xyz(pin.rpy.matrixToRpy(placement.rotation)))


def _is_empty_link(link: ET.Element) -> bool:
    return all(link.find(tag) is None for tag in ("inertial", "visual", "collision"))


def _mass(link: ET.Element) -> float:
    mass = link.find("inertial/mass")
    if mass is None:
        return 0.0
    try:
        return float(mass.get("value", "0"))
    except ValueError:
        return math.nan


def _box_visual(parent: ET.Element, size: Sequence[float], xyz: Sequence[float], material: str,
                rgba: str) -> None:
    vis = ET.SubElement(parent, "visual")
    ET.SubElement(vis, "origin", xyz=_xyz(xyz), rpy="0 0 0")
    geo = ET.SubElement(vis, "geometry")
    ET.SubElement(geo, "box", size=_xyz(size))
    mat = ET.SubElement(vis, "material", name=material)
    ET.SubElement(mat, "color", rgba=rgba)


def _wheel_visual(parent: ET.Element, xyz: Sequence[float], radius: float, width: float) -> None:
    vis = ET.SubElement(parent, "visual")
    ET.SubElement(vis, "origin", xyz=_xyz(xyz), rpy=f"{_fmt(math.pi / 2)} 0 0")
    geo = ET.SubElement(vis, "geometry")
    ET.SubElement(geo, "cylinder", radius=_fmt(radius), length=_fmt(width))
    mat = ET.SubElement(vis, "material", name="fbmm_tyre_black")
    ET.SubElement(mat, "color", rgba="0.1 0.1 0.1 1")


def _base_elements(base: FlexibleBase) -> list[ET.Element]:
    """The ``base`` link and its four tyre tags."""
    link = ET.Element("link", name=BASE_LINK)
    inertial = ET.SubElement(link, "inertial")
    centre = (0.0, 0.0, base.clearance + base.height / 2.0)
    ET.SubElement(inertial, "origin", xyz=_xyz(centre), rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=_fmt(base.mass))
    ix, iy, iz = base.inertia_diag
    ET.SubElement(inertial, "inertia", ixx=_fmt(ix), iyy=_fmt(iy), izz=_fmt(iz), ixy="0", ixz="0", iyz="0")
    _box_visual(link, (base.a, base.b, base.height), centre, "fbmm_base_blue", "0.2 0.4 0.8 1")
    # Wheels are drawn for the eye only (radius = clearance); the tyre forces act at the contact points.
    if base.clearance > 0:
        width = min(0.08, base.b / 4.0)
        for sx in (1, -1):
            for sy in (1, -1):
                _wheel_visual(link, (sx * base.a / 2.0, sy * (base.b / 2.0 + width / 2.0), base.clearance),
                              base.clearance, width)
    s = base.suspension
    out = [link]
    for name, (sx, sy) in zip(TYRE_NAMES, ((1, 1), (1, -1), (-1, 1), (-1, -1)), strict=True):
        out.append(ET.Element("fbmm_tyre", name=name, link=BASE_LINK, x=_fmt(sx * base.a / 2.0),
                              y=_fmt(sy * base.b / 2.0), z="0", K1=_fmt(s.K1), K2=_fmt(s.K2), c=_fmt(s.c_t),
                              unilateral="true" if s.unilateral else "false"))
    return out


@dataclass
class _Arm:
    name: str
    links: list[ET.Element]
    joints: list[ET.Element]
    materials: list[ET.Element]
    root: str
    root_placement: pin.SE3
    renamed: dict[str, str]


def _load_arm_tree(name: str, text: str, source: Path | None, locked: Sequence[str]) -> _Arm:
    try:
        robot = ET.fromstring(text.encode())
    except ET.ParseError as exc:
        raise ModelError(f"{name}: malformed URDF ({exc})") from exc
    links = [copy.deepcopy(el) for el in robot.findall("link")]
    joints = [copy.deepcopy(el) for el in robot.findall("joint")]
    materials = [copy.deepcopy(el) for el in robot.findall("material")]
    if not links:
        raise ModelError(f"{name}: the arm URDF has no <link>")
    for j in joints:
        if j.get("name") in locked:
            j.set("type", "fixed")
            for tag in ("axis", "limit", "mimic", "dynamics", "safety_controller", "calibration"):
                for el in j.findall(tag):
                    j.remove(el)
    missing = sorted(set(locked) - {j.get("name") for j in joints})
    if missing:
        raise ModelError(f"{name}: joints to lock {missing} are not in the URDF")
    # Zero-mass inertials: Pinocchio ignores them, fbmm's validation rejects them.
    for link in links:
        inertial = link.find("inertial")
        if inertial is not None and _mass(link) == 0.0:
            link.remove(inertial)
    # Relative mesh paths are relative to the arm's file: make them absolute.
    if source is not None:
        for mesh in [m for link in links for m in link.iter("mesh")]:
            fn = mesh.get("filename", "")
            if fn and "://" not in fn and not Path(fn).is_absolute():
                mesh.set("filename", str((source.parent / fn).resolve()))
    children = {j.find("child").get("link") for j in joints if j.find("child") is not None}  # type: ignore[union-attr]
    roots = [lk.get("name") for lk in links if lk.get("name") not in children]
    if len(roots) != 1:
        raise ModelError(f"{name}: the arm URDF must be one tree with one root link (roots: {roots})")
    root = str(roots[0])
    placement = pin.SE3.Identity()
    # Collapse empty roots hanging on one fixed joint (UR's "world" link).
    while True:
        link = next(lk for lk in links if lk.get("name") == root)
        out = [j for j in joints if j.find("parent") is not None and j.find("parent").get("link") == root]  # type: ignore[union-attr]
        if not (_is_empty_link(link) and len(out) == 1 and out[0].get("type") == "fixed"):
            break
        placement = placement * _origin_se3(out[0].find("origin"))
        links.remove(link)
        joints.remove(out[0])
        root = str(out[0].find("child").get("link"))  # type: ignore[union-attr]
    # Name clashes with the base: prefix the arm's names.
    renamed: dict[str, str] = {}
    for el in [*links, *joints]:
        old = el.get("name", "")
        if old in _RESERVED:
            new = f"{name}_{old}"
            renamed[old] = new
            el.set("name", new)
    for j in joints:
        for role in ("parent", "child"):
            ref = j.find(role)
            if ref is not None and ref.get("link") in renamed:
                ref.set("link", renamed[ref.get("link", "")])
        mimic = j.find("mimic")
        if mimic is not None and mimic.get("joint") in renamed:
            mimic.set("joint", renamed[mimic.get("joint", "")])
    root = renamed.get(root, root)
    return _Arm(name, links, joints, materials, root, placement, renamed)


def compose_urdf(arm_name: str, arm_urdf: str, base: FlexibleBase, mount_height: float, *,
                 source: Path | None = None, locked: Sequence[str] = (), robot_name: str | None = None
                 ) -> tuple[str, dict[str, str]]:
    """URDF text of ``arm_urdf`` mounted on ``base``; returns it and the arm names that were renamed."""
    arm = _load_arm_tree(arm_name, arm_urdf, source, locked)
    robot = ET.Element("robot", name=robot_name or f"{arm_name}_on_flexible_base")
    robot.append(ET.Comment(f" Generated by fbmm.mount: {arm_name} on a flexible tyre base. "
                            f"Base parameters: {base.params()} "))
    for el in _base_elements(base):
        robot.append(el)
    joint = ET.SubElement(robot, "joint", name=MOUNT_JOINT, type="fixed")
    ET.SubElement(joint, "parent", link=BASE_LINK)
    ET.SubElement(joint, "child", link=arm.root)
    _set_origin(joint, pin.SE3(np.eye(3), np.array([0.0, 0.0, mount_height])) * arm.root_placement)
    for el in [*arm.materials, *arm.links, *arm.joints]:
        robot.append(el)
    ET.indent(robot, space="  ")
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n", arm.renamed


# --------------------------------------------------------------------------------------------------
def arm_joint_names(robot: Robot) -> list[str]:
    """Names of the arm's joints (``robot.arm`` coordinates), in ``v`` order."""
    return [robot.q_names[i] for i in robot.arm]


def _default_arm_pose(model: pin.Model, names: Sequence[str]) -> np.ndarray:
    """A custom arm's pose: 0 where 0 is inside the limits, else the middle of the range."""
    out = []
    for n in names:
        j = model.joints[model.getJointId(n)]
        lo, hi = model.lowerPositionLimit[j.idx_q], model.upperPositionLimit[j.idx_q]
        out.append(0.0 if lo <= 0.0 <= hi else 0.5 * (lo + hi))
    return np.array(out)


def mount(arm: str | Path, base: FlexibleBase | None = None, *, ee_frame: str | None = None,
          mount_height: float | None = None, arm_q0: Sequence[float] | None = None) -> Robot:
    """An arm on a flexible tyre base, as a :class:`fbmm.Robot` with a free-flyer root.

    Args:
        arm: a known arm (:data:`ARMS`: ``"ur5"``, ``"panda"``) or a path to a ``.urdf`` / ``.urdf.xacro``.
        base: the :class:`FlexibleBase` (default: ``FlexibleBase()``).
        ee_frame: end-effector frame (default: the arm's entry in :data:`ARMS`; for a file: its last link,
            the deepest leaf of the tree).
        mount_height: height of the arm's root above the base frame (the tyre contact plane) [m], >= 0
            (default: the box top, ``base.clearance + base.height``).
        arm_q0: the arm's start pose (default: :data:`ARMS`' pose; for a file: 0 or mid-range per joint).

    Returns:
        the robot; ``robot.q0`` is the arm pose with the base at its static tyre equilibrium
        (:meth:`fbmm.Robot.static_equilibrium`).

    Raises:
        ParameterError: unknown arm name, bad ``base``, ``mount_height`` or ``arm_q0`` (named, with the
            valid range), or a start pose outside the joint limits.
        ModelError: missing or malformed arm URDF, or an EE frame that does not exist.
    """
    base = FlexibleBase() if base is None else base
    if not isinstance(base, FlexibleBase):
        raise ParameterError("base", base, "a fbmm.mount.FlexibleBase or None")
    if mount_height is None:
        mount_height = base.top
    check_nonnegative("mount_height", mount_height, "m")
    key = str(arm)
    spec = ARMS.get(key)
    if spec is not None:
        path = robots_folder() / spec.urdf
        name = key
        text = read_description(path)
        ee = ee_frame or spec.ee_frame
        locked: Sequence[str] = spec.locked
    else:
        path = Path(key)
        if not (path.suffix == ".urdf" or path.name.endswith(".urdf.xacro")):
            raise ParameterError("arm", key, f"one of {sorted(ARMS)} or a path to a .urdf/.urdf.xacro file")
        text = read_description(path)
        name = path.name.removesuffix(".xacro").removesuffix(".urdf")
        ee = ee_frame or ""
        locked = ()
    urdf, renamed = compose_urdf(name, text, base, float(mount_height), source=path, locked=locked)
    if not ee:
        ee = _deepest_leaf(urdf)
    ee = renamed.get(ee, ee)
    params: dict[str, Any] = {**base.params(), "mount_height": float(mount_height)}
    robot = Robot(f"{name}_fbmm", urdf, params=params, source=path.name, ee_frame=ee, root="free_flyer",
                  mesh_dirs=() if spec is not None else description_dirs(path))
    names = arm_joint_names(robot)
    if arm_q0 is not None:
        pose = check_array("arm_q0", arm_q0, f"{len(names)} finite numbers (joints {names}) [rad or m]",
                           shape=(len(names),))
    elif spec is not None:
        pose = np.array(spec.q0, dtype=float)
        if pose.size != len(names):  # pragma: no cover - the table is tested
            raise ModelError(f"ARMS[{key!r}].q0 has {pose.size} values for joints {names}")
    else:
        pose = _default_arm_pose(robot.model, names)
    q = pin.neutral(robot.model)
    for n, val in zip(names, pose, strict=True):
        jid = robot.model.getJointId(n)
        q[robot.model.joints[jid].idx_q] = val
    check_joint_limits(robot, q, names)
    # Start the equilibrium search with every tyre compressed by its share of the weight: from unloaded
    # unilateral tyres (zero force, zero stiffness) the root solver can wander to a tipped-over balance.
    q[2] = -robot.total_mass * 9.81 / (4.0 * base.suspension.K2)
    robot.q0 = robot.static_equilibrium(q)
    robot.check_mass_matrix()
    values = robot.element_values(robot.q0)
    lifted = [name for name, ch in values.items() if float(ch["compression"][0]) <= 0.0]
    if lifted:
        raise ModelError(f"{name} on this base: tyres {lifted} carry no load at the start pose (the arm tips the "
                         f"base over); use a heavier or wider base, bilateral tyres or another arm pose")
    return robot


def _deepest_leaf(urdf: str) -> str:
    root = ET.fromstring(urdf.encode())
    parent: dict[str, str] = {str(j.find("child").get("link")): str(j.find("parent").get("link"))  # type: ignore[union-attr]
                              for j in root.findall("joint")}
    depth: dict[str, int] = {}

    def d(link: str) -> int:
        if link not in depth:
            depth[link] = 0 if link not in parent else d(parent[link]) + 1
        return depth[link]

    leaves = [lk.get("name", "") for lk in root.findall("link") if lk.get("name") not in parent.values()]
    return max(leaves, key=d)


_LOAD_ARM_KEYS = {f.name for f in fields(FlexibleBase)} - {"inertia", "suspension"}


def load_arm(name: str | Path, *, ee_frame: str | None = None, **params: Any) -> Robot:
    """:func:`mount` with flat parameters (``fbmm info ur5 --set mass=60``, ``fbmm.load_robot("ur5")``).

    Args:
        name: arm name or path (as :func:`mount`).
        ee_frame: EE frame (``None`` or ``"ee"``, :func:`fbmm.load_robot`'s default: the arm's own).
        **params: ``mass``, ``Ib_x``, ``Ib_y``, ``Ib_z`` (all three or none), ``a``, ``b``, ``height``,
            ``clearance``, ``K1``, ``K2``, ``c_t``, ``unilateral``, ``mount_height``.

    Raises:
        ParameterError: an unknown parameter name or a bad value.
    """
    susp_keys = {f.name for f in fields(TyreSuspension)}
    valid = sorted(_LOAD_ARM_KEYS | susp_keys | {"Ib_x", "Ib_y", "Ib_z", "mount_height"})
    base_kw: dict[str, Any] = {}
    susp_kw: dict[str, Any] = {}
    inertia: dict[str, Any] = {}
    mount_height = None
    for key, value in params.items():
        if key in _LOAD_ARM_KEYS:
            base_kw[key] = value
        elif key in susp_keys:
            susp_kw[key] = value
        elif key in ("Ib_x", "Ib_y", "Ib_z"):
            inertia[key] = value
        elif key == "mount_height":
            mount_height = value
        else:
            raise ParameterError(key, value, f"one of {valid}",
                                 f"unknown parameter {key!r} for an arm on a flexible base; valid: {', '.join(valid)}")
    if inertia:
        if len(inertia) != 3:
            raise ParameterError("inertia", inertia, "all of Ib_x, Ib_y, Ib_z, or none (a solid box)")
        base_kw["inertia"] = (inertia["Ib_x"], inertia["Ib_y"], inertia["Ib_z"])
    base = FlexibleBase(**base_kw, suspension=TyreSuspension(**susp_kw))
    return mount(name, base, ee_frame=None if ee_frame in (None, "ee") else ee_frame, mount_height=mount_height)


def check_joint_limits(robot: Robot, q_series: Any, names: Sequence[str] | None = None, *,
                       t: Any = None, tol: float = 1e-9) -> None:
    """Raise if a configuration or a trajectory leaves the joint limits of the model.

    Args:
        robot: the robot (limits from ``robot.model.lowerPositionLimit`` / ``upperPositionLimit``).
        q_series: one configuration ``(nq,)`` or a trajectory ``(T, nq)``.
        names: the joints to check (default: every arm joint with one coordinate and finite limits).
        t: optional times ``(T,)`` [s], quoted in the message.
        tol: tolerance [rad or m].

    Raises:
        ParameterError: the first violation (earliest time index, then joint order); ``name`` is the
            joint, the message gives the time index, the value and the limits.
    """
    model = robot.model
    q = np.asarray(q_series, dtype=float)
    if q.ndim == 1:
        q = q[None, :]
    if q.ndim != 2 or q.shape[1] != model.nq:
        raise ParameterError("q_series", np.shape(q_series), f"shape (nq,) or (T, nq) with nq = {model.nq}")
    names = arm_joint_names(robot) if names is None else list(names)
    cols, los, his, checked = [], [], [], []
    for n in names:
        if not model.existJointName(n):
            raise ParameterError("names", n, f"joints of the model ({list(model.names)[1:]})")
        j = model.joints[model.getJointId(n)]
        if j.nq != 1:
            continue  # continuous or multi-DOF joints: no scalar limits
        lo, hi = model.lowerPositionLimit[j.idx_q], model.upperPositionLimit[j.idx_q]
        if not (np.isfinite(lo) and np.isfinite(hi)):
            continue
        cols.append(j.idx_q)
        los.append(lo)
        his.append(hi)
        checked.append(n)
    if not cols:
        return
    sub = q[:, cols]
    bad = (sub < np.array(los) - tol) | (sub > np.array(his) + tol)
    if not bad.any():
        return
    k, c = np.argwhere(bad)[0]
    when = f"time index {k}" + (f" (t = {float(np.asarray(t)[k]):.4g} s)" if t is not None else "")
    value = float(sub[k, c])
    raise ParameterError(checked[c], value, f"[{los[c]:.6g}, {his[c]:.6g}]",
                         f"joint {checked[c]!r} leaves its limits [{los[c]:.6g}, {his[c]:.6g}] at {when}: "
                         f"q = {value:.6g}")


def _load_registered_arm(name: str, *, ee_frame: str, root: str | None, **params: Any) -> Robot:
    """``fbmm.load_robot(name)`` of a known arm: :func:`load_arm` (the root of an arm on tyres is a free flyer)."""
    if root not in (None, "free_flyer"):
        raise ParameterError("root", root, "None or 'free_flyer' (an arm on a tyre base floats on its tyres)")
    return load_arm(name, ee_frame=ee_frame, **params)


for _arm in ARMS:
    register_robot(_arm, functools.partial(_load_registered_arm, _arm))
