"""Robots: a Pinocchio model plus the force elements and index sets fbmm needs (docs/design.md §3)."""

from __future__ import annotations

import copy
import functools
import math
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
import pinocchio as pin
from scipy import optimize

from fbmm.core.extension import available, engine
from fbmm.description import (
    builtin_xacro,
    check_urdf,
    description_dirs,
    package_dirs,
    parse_force_tags,
    process_xacro,
    read_description,
    resolve_meshes,
    validate_urdf,
)
from fbmm.errors import ModelError, ParameterError
from fbmm.forces import TAGS, Actuator, ForceElement, JointActuator, PlaneContact, PointActuator
from fbmm.validation import PARAM_MAX, check_array, check_finite_vector, check_params

__all__ = ["Robot", "load_robot", "payload_inertia", "register_robot", "robot_names", "RobotLoader", "ParamSpec",
           "BUILTIN_PARAMS", "FREE_FLYER_NAMES", "PARAM_MAX", "MASS_MATRIX_RCOND", "package_dirs"]

#: Smallest ratio of the smallest to the largest eigenvalue of the mass matrix M(q0) fbmm accepts (a condition number
#: of at most 1e12): below it M is singular to rounding (the fuzz test's Ib_z = 2.2e-308 gave a smallest eigenvalue of
#: -8.6e-15) and the accelerations of the step would be noise. The arms of example-robot-data on their base are at
#: 6.5e-5 (panda) and 2.4e-4 (ur5), the paper's models at 6.7e-4 and 1.1e-2.
MASS_MATRIX_RCOND = 1e-12

#: Names of a free-flyer's six velocity coordinates (Pinocchio's LOCAL frame: body-axis rates).
FREE_FLYER_NAMES = ["x_b", "y_b", "z_b", "roll_b", "pitch_b", "yaw_b"]


@dataclass(frozen=True)
class ParamSpec:
    """A physical parameter of a built-in robot: default, unit, valid range and where it comes from."""

    default: float | bool
    unit: str
    kind: str  # "positive", "nonnegative" or "bool"
    source: str  # "paper" or "assumption: <reason>"


_P, _N = "positive", "nonnegative"

#: Parameters of the built-in robots (xacro arguments), paper values as defaults.
BUILTIN_PARAMS: dict[str, dict[str, ParamSpec]] = {
    "planar": {
        "m_v": ParamSpec(5.0, "kg", _P, "paper"),
        "m_b": ParamSpec(2.5, "kg", _P, "paper"),
        "m1": ParamSpec(1.0, "kg", _P, "paper"),
        "m2": ParamSpec(1.0, "kg", _P, "paper"),
        "L1": ParamSpec(0.5, "m", _P, "paper"),
        "L2": ParamSpec(0.5, "m", _P, "paper"),
        "I1": ParamSpec(0.125, "kg·m²", _P, "paper (about the centre of mass)"),
        "I2": ParamSpec(0.125, "kg·m²", _P, "paper (about the centre of mass)"),
        "k": ParamSpec(2000.0, "N/m", _P, "paper"),
        "c": ParamSpec(100.0, "N·s/m", _N, "paper"),
        "h_s": ParamSpec(0.3, "m", _N, "assumption: shoulder height keeping the elbow bent at the 0.8 m roof"),
    },
    "spatial": {
        "m_b": ParamSpec(20.0, "kg", _P, "paper"),
        "Ib_x": ParamSpec(1.67, "kg·m²", _P, "paper"),
        "Ib_y": ParamSpec(6.67, "kg·m²", _P, "paper"),
        "Ib_z": ParamSpec(8.3, "kg·m²", _P, "paper"),
        "a": ParamSpec(1.0, "m", _P, "paper (footprint along base x)"),
        "b": ParamSpec(0.5, "m", _P, "paper (footprint along base y)"),
        "h_base": ParamSpec(0.3, "m", _P, "assumption: base box height; the turret sits on its top"),
        "K1": ParamSpec(1000.0, "N/m²", _N, "paper"),
        "K2": ParamSpec(10000.0, "N/m", _P, "paper"),
        "c_t": ParamSpec(200.0, "N·s/m", _N,
                         "assumption: not in the paper; leaves the base modes lightly damped (docs/design.md §3.2)"),
        "unilateral": ParamSpec(False, "", "bool", "assumption: the paper's tyres never lift off"),
        "m1": ParamSpec(5.0, "kg", _P, "paper"),
        "m2": ParamSpec(5.0, "kg", _P, "paper"),
        "m3": ParamSpec(3.0, "kg", _P, "paper"),
        "m4": ParamSpec(2.0, "kg", _P, "paper"),
        "L1": ParamSpec(2.0, "m", _P, "paper"),
        "L2": ParamSpec(2.0, "m", _P, "paper"),
        "L3": ParamSpec(1.5, "m", _P, "paper"),
        "L4": ParamSpec(1.0, "m", _P, "paper"),
        "I1": ParamSpec(1.67, "kg·m²", _P, "paper"),
        "I2": ParamSpec(1.67, "kg·m²", _P, "paper"),
        "I3": ParamSpec(0.56, "kg·m²", _P, "paper"),
        "I4": ParamSpec(0.17, "kg·m²", _P, "paper"),
    },
}


def symmetric(upper: np.ndarray) -> np.ndarray:
    """The full symmetric matrix of which ``upper`` holds the upper triangle.

    Pinocchio's ``crba`` (M) and ``computeMinverse`` (M⁻¹) fill only the upper triangle; a caller that uses the
    whole matrix mirrors it with this function.
    """
    return np.triu(upper) + np.triu(upper, 1).T


def validate_params(robot: str, params: Mapping[str, Any]) -> dict[str, float | bool]:
    """Check parameter names and values of a built-in robot; returns the full set with defaults."""
    specs = BUILTIN_PARAMS[robot]
    return check_params(specs, params, f"robot {robot!r}", listed=sorted(specs))


#: How far from 1 a quaternion's norm may be in a configuration given to a robot's queries (as in a State's ``q``).
QUATERNION_TOLERANCE = 1e-6


class Robot:
    """A flexible-base mobile manipulator: Pinocchio model, force elements and coordinate index sets.

    Attributes:
        name: Robot name ("planar", "spatial", or the URDF's robot name).
        urdf: The URDF text the model was built from (saved with results so replays can rebuild it).
        params: The xacro parameters used (built-in robots).
        model: The ``pinocchio.Model`` (free-flyer root for tyre bases).
        q_names: Coordinate names in ``v`` order.
        ee_frame: Name of the end-effector frame.
        flexible, base, arm: ``v`` indices of the unactuated flexible coordinates, the actuated base
            coordinates and the arm joints. ``actuated`` = base ∪ arm.
        force_elements: Passive elements (suspension, tyres).
        actuators: The active vibration actuators the robot carries (``"avcb"`` on the base).
        suspension_frames: Frames at the base suspension points (accelerometers, AVCB).
        q0, v0: Default initial state.
        mesh_dirs: Folders besides fbmm's and example-robot-data's that the visual meshes may come from
            (:func:`fbmm.description.resolve_meshes`): the folder of the file the robot was loaded from.

    Every URDF text is checked by fbmm before Pinocchio reads it (:func:`fbmm.description.check_urdf`: finite
    numbers, physical inertias), and the model's mass matrix at ``q0`` must be positive definite
    (:data:`MASS_MATRIX_RCOND`); ``validate`` adds yourdfpy's validator (a result's robot skips it).
    """

    def __init__(self, name: str, urdf: str, *, params: Mapping[str, Any] | None = None, source: str = "",
                 ee_frame: str = "ee", root: str | None = None, q0: np.ndarray | None = None,
                 validate: bool = True, mesh_dirs: Iterable[str | Path] = ()) -> None:
        self.name = name
        self.urdf = urdf
        self.params = dict(params or {})
        self.source = source
        self.mesh_dirs = tuple(Path(d) for d in mesh_dirs)
        if not isinstance(urdf, str):
            raise ModelError(f"{source or name}: the URDF is a {type(urdf).__name__}, not text")
        if root not in (None, "free_flyer", "fixed"):
            raise ParameterError("root", root, "'free_flyer' or 'fixed'")
        if validate:
            validate_urdf(urdf, source or name, root=root)
        else:
            check_urdf(urdf, source or name, root=root)
        tags = parse_force_tags(urdf)
        if root is None:
            root = "free_flyer" if any(TAGS[t.kind].floating for t in tags if t.kind in TAGS) else "fixed"
        if root not in ("free_flyer", "fixed"):
            raise ParameterError("root", root, "'free_flyer' or 'fixed'")
        self.root = root
        try:
            if root == "free_flyer":
                self.model = pin.buildModelFromXML(urdf, pin.JointModelFreeFlyer())
            else:
                self.model = pin.buildModelFromXML(urdf)
        except Exception as exc:  # Pinocchio raises RuntimeError/ValueError on bad URDFs
            raise ModelError(f"{source or name}: Pinocchio cannot build the model ({exc})") from exc
        if not self.model.existFrame(ee_frame):
            raise ModelError(f"{source or name}: end-effector frame {ee_frame!r} not found "
                             f"(frames: {[f.name for f in self.model.frames]})")
        self.ee_frame = ee_frame
        self._visual_model: pin.GeometryModel | None = None
        self.q_names = self._coordinate_names()
        self.force_elements: list[ForceElement] = []
        self.actuators: dict[str, Actuator] = {}
        self.suspension_frames: list[str] = []
        self._build_force_elements(tags)
        self._build_index_sets(tags)
        for el in [*self.force_elements, *self.actuators.values()]:
            el.bind(self)
        self.data = self.model.createData()
        self.q0 = pin.neutral(self.model) if q0 is None else np.array(q0, dtype=float)
        self.v0 = np.zeros(self.model.nv)
        if "payload" in self.params:  # a robot rebuilt from a result's metadata carries its payload again
            self.payload = self.params["payload"]
        self.check_mass_matrix()
        self.task_rows = self._ee_task_rows()

    def check_mass_matrix(self, q: npt.ArrayLike | None = None) -> None:
        """Refuse a model whose mass matrix at ``q`` (default ``q0``) is not positive definite.

        The smallest eigenvalue of M(q) must exceed :data:`MASS_MATRIX_RCOND` times the largest: a body too light
        or too thin for the joints that move it (a moment of inertia of 1e-308, an arm link's all-zero inertia
        about its own axis with nothing beyond it) leaves M singular to rounding, and every step would divide by it.

        Raises:
            ModelError: naming the robot and both eigenvalues.
        """
        if self.model.nv == 0:
            return
        qq = self.q0 if q is None else np.asarray(q, dtype=float)
        M = symmetric(pin.crba(self.model, self.model.createData(), qq))
        w = np.linalg.eigvalsh(M) if np.all(np.isfinite(M)) else np.array([np.nan])
        if not (np.all(np.isfinite(w)) and w[0] > MASS_MATRIX_RCOND * w[-1]):
            raise ModelError(f"{self.source or self.name}: the mass matrix M(q0) is not positive definite "
                             f"(eigenvalues {w[0]:.3g} to {w[-1]:.3g}; fbmm needs the smallest above "
                             f"{MASS_MATRIX_RCOND:g} times the largest): a body has too little mass or inertia for "
                             "the joints that move it")

    # ----------------------------------------------------------------------------------------------
    def _coordinate_names(self) -> list[str]:
        names: list[str] = []
        for jid in range(1, self.model.njoints):
            j = self.model.joints[jid]
            jn = self.model.names[jid]
            if j.nv == 6 and jid == 1 and self.root == "free_flyer":
                names += FREE_FLYER_NAMES
            elif j.nv == 1:
                names.append(jn)
            else:
                names += [f"{jn}[{i}]" for i in range(j.nv)]
        return names

    def _build_force_elements(self, tags: list) -> None:
        for tag in tags:
            spec = TAGS.get(tag.kind)
            if spec is None:
                known = ", ".join(f"fbmm_{k}" for k in TAGS)
                raise ModelError(f"unknown fbmm tag <fbmm_{tag.kind}> (known: {known})")
            self.force_elements.append(spec.factory(dict(tag.attrib)))
        # Bind now so that the frames exist before the AVCB actuator refers to them.
        for el in self.force_elements:
            el.bind(self)
        self._build_avcb()

    def _build_avcb(self) -> None:
        """The base's active actuator from where the elements carry the base (:meth:`ForceElement.base_support`)."""
        supports = [s for s in (el.base_support() for el in self.force_elements) if s is not None]
        points = [name for kind, name in supports if kind == "point"]
        joints = [name for kind, name in supports if kind == "joint"]
        avcb: Actuator | None = None
        if points:
            self.suspension_frames = points
            avcb = PointActuator(points, direction=np.array([0.0, 0.0, 1.0]), name="avcb")
        elif joints:
            avcb = JointActuator(joints, name="avcb")
            self.suspension_frames = [self._child_body_frame(j) for j in joints]
        else:
            self.suspension_frames = []
        others = {k: v for k, v in self.actuators.items() if k != "avcb"}
        self.actuators = ({"avcb": avcb} if avcb is not None else {}) | others  # the AVCB first, as built

    def _child_body_frame(self, joint: str) -> str:
        jid = self.model.getJointId(joint)
        for f in self.model.frames:
            if f.parentJoint == jid and f.type == pin.FrameType.BODY:
                return f.name
        return joint

    def _build_index_sets(self, tags: list) -> None:
        nv = self.model.nv
        flexible: list[int] = []
        base: list[int] = []
        if self.root == "free_flyer":
            flexible = [2, 3, 4]  # heave, roll, pitch ride on the tyres
            base = [0, 1, 5]  # the holonomic drive: x, y, yaw (base frame)
        for el in self.force_elements:
            flexible += [i for i in el.flexible_coordinates(self) if i not in flexible]
        if self.root == "fixed":
            # Prismatic joints before the first suspended joint drive the base (the planar vehicle x).
            first_flex = min(flexible) if flexible else 0
            for jid in range(1, self.model.njoints):
                j = self.model.joints[jid]
                if j.idx_v < first_flex and j.nv == 1 and "P" in j.shortname():
                    base.append(j.idx_v)
        self.flexible: npt.NDArray[np.intp] = np.array(sorted(flexible), dtype=np.intp)
        self.base: npt.NDArray[np.intp] = np.array(sorted(base), dtype=np.intp)
        self.arm: npt.NDArray[np.intp] = np.array([i for i in range(nv) if i not in flexible and i not in base],
                                                  dtype=np.intp)
        self.actuated: npt.NDArray[np.intp] = np.array(sorted([*base, *self.arm]), dtype=np.intp)

    def _ee_task_rows(self) -> list[int]:
        """World axes the EE can move along.

        (x, z) when no joint moves it along world y (a planar x–z robot, checked on the Jacobian at the neutral
        and at random configurations), else (x, y, z).
        """
        if self.root != "fixed":
            return [0, 1, 2]
        rng = np.random.default_rng(0)
        lo = np.where(np.isfinite(self.model.lowerPositionLimit), self.model.lowerPositionLimit, -1.0)
        hi = np.where(np.isfinite(self.model.upperPositionLimit), self.model.upperPositionLimit, 1.0)
        data = self.model.createData()
        for q in [pin.neutral(self.model), *(rng.uniform(np.maximum(lo, -3), np.minimum(hi, 3)) for _ in range(3))]:
            jac = pin.computeFrameJacobian(self.model, data, q, self.ee_frame_id,
                                           pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            if np.any(np.abs(jac[1]) > 1e-12):
                return [0, 1, 2]
        return [0, 2]

    # ----------------------------------------------------------------------------------------------
    @property
    def nq(self) -> int:
        """Configuration size."""
        return self.model.nq

    @property
    def nv(self) -> int:
        """Velocity size."""
        return self.model.nv

    @property
    def ee_frame_id(self) -> int:
        """Pinocchio index of the EE frame."""
        return self.model.getFrameId(self.ee_frame)

    @property
    def payload(self) -> float:
        """A point mass [kg] at the EE frame's origin, carried by the EE's body (0: none).

        Setting it adds ``pin.Inertia(m, c, 0)`` (``c`` the EE frame's position on its joint) to the inertia the
        model was built with and records it in :attr:`params` (``"payload"``), so that a run's result, a recording
        and :func:`load_robot` (its ``payload`` keyword) carry it. Engines and simulators built afterwards see it;
        the model is changed in place, so a shallow copy of this robot shares it.

        Raises:
            ParameterError: a mass that is not finite and >= 0.
        """
        return float(getattr(self, "_payload", 0.0))

    @payload.setter
    def payload(self, mass: float) -> None:
        if isinstance(mass, bool) or not isinstance(mass, int | float) or not (math.isfinite(mass) and mass >= 0.0):
            raise ParameterError("payload", mass, "a finite mass >= 0 [kg]")
        frame = self.model.frames[self.ee_frame_id]
        if not hasattr(self, "_bare_ee_inertia"):
            self._bare_ee_inertia = pin.Inertia(self.model.inertias[frame.parentJoint])
        self.model.inertias[frame.parentJoint] = self._bare_ee_inertia + payload_inertia(self.model, self.ee_frame_id,
                                                                                         float(mass))
        self._payload = float(mass)
        self.params = {**self.params, "payload": float(mass)}

    @property
    def total_mass(self) -> float:
        """Sum of all body masses [kg]."""
        return float(sum(i.mass for i in self.model.inertias))

    @property
    def visual_model(self) -> pin.GeometryModel:
        """Visual geometry (boxes, cylinders, meshes of example-robot-data arms), built on first use.

        Meshes are read only from fbmm's robots, example-robot-data's and :attr:`mesh_dirs`, and only files that are
        meshes (:func:`fbmm.description.resolve_meshes`); Pinocchio is given their checked absolute paths.

        Raises:
            ModelError: a mesh outside those folders, missing, or not a mesh.
        """
        if self._visual_model is None:
            text, files = resolve_meshes(self.urdf, self.source or self.name, self.mesh_dirs)
            try:
                visual = pin.buildGeomFromUrdfString(self.model, text, pin.GeometryType.VISUAL, package_dirs=[])
            except Exception as exc:  # Pinocchio (coal, assimp) raises RuntimeError/ValueError on a bad mesh
                raise ModelError(f"{self.source or self.name}: Pinocchio cannot build the visual model "
                                 f"({exc})") from exc
            checked = set(files)
            for g in visual.geometryObjects:  # every file Pinocchio opened is one fbmm checked
                if g.meshPath and Path(g.meshPath).suffix and Path(g.meshPath).resolve() not in checked:
                    raise ModelError(f"{self.source or self.name}: geometry {g.name!r} reads {g.meshPath!r}, "
                                     "which is not a mesh fbmm resolved")
            self._visual_model = visual
        return self._visual_model

    def frame_id(self, name: str) -> int:
        """Index of frame ``name``; the error lists the frames that exist."""
        if not self.model.existFrame(name):
            raise ModelError(f"frame {name!r} not in robot {self.name!r} "
                             f"(frames: {[f.name for f in self.model.frames]})")
        return self.model.getFrameId(name)

    def ensure_point_frame(self, name: str, link: str, point: np.ndarray) -> int:
        """Index of an operational frame ``name`` at ``point`` of ``link`` (added if missing)."""
        if self.model.existFrame(name):
            return self.model.getFrameId(name)
        if not self.model.existFrame(link):
            raise ModelError(f"link {link!r} not in robot {self.name!r}")
        parent = self.model.frames[self.model.getFrameId(link)]
        placement = parent.placement * pin.SE3(np.eye(3), np.asarray(point, dtype=float))
        frame = pin.Frame(name, parent.parentJoint, placement, pin.FrameType.OP_FRAME)
        fid = self.model.addFrame(frame)
        self.data = self.model.createData()
        return fid

    def add_force_element(self, element: ForceElement) -> ForceElement:
        """Attach ``element`` (bound to this robot) to the passive elements every simulator of the robot applies.

        What the element declares is taken into account as for a built-in one: the coordinates it makes flexible
        (:attr:`flexible`, :attr:`base`, :attr:`arm` are recomputed), where it carries the base (the ``avcb``
        actuator is rebuilt), its stiff directions (:func:`fbmm.stability_estimate`). An element without a
        native twin runs in every engine: the native engine, its controller kernels and its equilibrium solver
        call its :meth:`~ForceElement.compute` back in Python (docs/design.md §4, "Force elements").
        Simulators made before the call keep the elements they were made with.

        Returns:
            the element.

        Raises:
            ParameterError: not a :class:`~fbmm.forces.ForceElement`, or its name is taken by another element
                or actuator of the robot.
            ModelError: the element cannot bind to this robot (a joint or link it names is not in the model).
        """
        if not isinstance(element, ForceElement) or isinstance(element, Actuator | PlaneContact):
            raise ParameterError("element", element, "a fbmm.ForceElement (a passive force element, not an "
                                 "actuator, nor a surface: surfaces are given to the Simulator)")
        taken = [el.name for el in self.force_elements] + list(self.actuators)
        if element.name in taken:
            raise ParameterError("element", element.name, f"a name not yet used by the robot (taken: {taken})")
        element.bind(self)
        self.force_elements.append(element)
        self._build_index_sets([])
        self._build_avcb()
        for act in self.actuators.values():
            act.bind(self)
        self.data = self.model.createData()
        return element

    def create_data(self) -> pin.Data:
        """A fresh ``pinocchio.Data`` for this model."""
        return self.model.createData()

    def _configuration(self, value: Any) -> np.ndarray:
        """``value`` as a configuration of this robot, or a :class:`ParameterError`.

        nq finite floats whose quaternions have unit norm (within :data:`QUATERNION_TOLERANCE`, as a State's ``q``):
        a quaternion of another norm gave Pinocchio's kinematics NaN (1e300 everywhere) or a rotation that is not one.
        """
        q = self._vector("q", value, self.nq)
        if not pin.isNormalized(self.model, q, QUATERNION_TOLERANCE):
            raise ParameterError("q", value, f"a configuration of {self.nq} finite numbers whose quaternions have unit "
                                 f"norm (within {QUATERNION_TOLERANCE:g}; pinocchio.normalize gives one)")
        return q

    def _vector(self, name: str, value: Any, size: int) -> np.ndarray:
        """``value`` as ``size`` finite floats, or a :class:`ParameterError`.

        The robot's queries check before Pinocchio sees an argument: its bindings raise foreign errors on a wrong
        size and return NaN for NaN.
        """
        if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (size,) \
                and np.isfinite(value).all():
            return value
        return check_array(name, value, f"{size} finite real numbers", shape=(size,))

    def ee_position(self, q: np.ndarray) -> np.ndarray:
        """World position of the EE frame [m] at ``q``.

        Raises:
            ParameterError: ``q`` is not nq finite numbers.
        """
        q = self._configuration(q)
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.ee_frame_id].translation.copy()

    def frame_positions(self, qs: npt.ArrayLike, frames: list[int] | list[str]) -> np.ndarray:
        """World positions [m] of frames (indices or names) at every row of ``qs``: shape (rows, frames, 3).

        Batch forward kinematics: in C++ when the native engine is built (one ``pinocchio::forwardKinematics``
        and ``updateFramePlacement`` per row), else the same calls from Python.

        Raises:
            ParameterError: ``qs`` rows are not ``nq`` long or not finite. ModelError: an unknown frame.
        """
        q_all = _rows("qs", qs, self.model.nq, f"finite configurations of nq = {self.model.nq} values (rows)")
        if isinstance(frames, str | bytes) or not isinstance(frames, Sequence) or not all(
                isinstance(f, str) or (isinstance(f, int | np.integer) and not isinstance(f, bool)) for f in frames):
            raise ParameterError("frames", frames, "a sequence of frame names or integer frame indices")
        ids = [self.frame_id(f) if isinstance(f, str) else int(f) for f in frames]
        bad = [f for f in ids if not 0 <= f < self.model.nframes]
        if bad:
            raise ModelError(f"frame index {bad[0]} not in robot {self.name!r} (0 to {self.model.nframes - 1})")
        if available():
            cached = getattr(self, "_native_kinematics", None)
            if cached is None or cached[0] != self.model.nframes:  # ensure_point_frame adds frames
                cached = (self.model.nframes, engine().Kinematics(self.model.saveToString()))
                self._native_kinematics = cached
            flat = np.asarray(cached[1].frame_translations(ids, q_all))
            return flat.reshape(len(q_all), len(ids), 3)
        data = self.model.createData()
        out = np.empty((len(q_all), len(ids), 3))
        for i, q in enumerate(q_all):
            pin.forwardKinematics(self.model, data, q)
            for j, f in enumerate(ids):
                out[i, j] = pin.updateFramePlacement(self.model, data, f).translation
        return out

    def _private_elements(self) -> list[ForceElement]:
        """Copies of the force elements for the robot's own queries.

        The simulator computes and logs ``robot.force_elements`` (their :attr:`~ForceElement.values`); a query
        made meanwhile (a controller solving the equilibrium) must not overwrite what it logs, so every query
        computes on copies taken when it starts (they also see any change made to the elements since).
        """
        return copy.deepcopy(self.force_elements)

    def _passive(self, elements: list[ForceElement], q: np.ndarray, v: np.ndarray, t: float) -> np.ndarray:
        data = self.data
        pin.forwardKinematics(self.model, data, q, v)
        pin.updateFramePlacements(self.model, data)
        pin.computeJointJacobians(self.model, data, q)
        tau = np.zeros(self.nv)
        for el in elements:
            el.compute(self.model, data, q, v, t, tau)
        return tau

    def passive_force(self, q: np.ndarray, v: np.ndarray, t: float = 0.0) -> np.ndarray:
        """Sum of the passive force elements' generalised forces at (q, v) [N or N·m, ``v`` order].

        Computed on private copies of the elements: the elements' :attr:`~ForceElement.values` (what a
        simulation logs) are left as they are.

        Raises:
            ParameterError: ``q`` or ``v`` is not nq / nv finite numbers.
        """
        return self._passive(self._private_elements(), self._configuration(q), self._vector("v", v, self.nv),
                             t)

    def element_values(self, q: np.ndarray, v: np.ndarray | None = None, t: float = 0.0
                       ) -> dict[str, dict[str, np.ndarray]]:
        """Each passive element's channels (e.g. a tyre's ``force`` [N] and ``compression`` [m]) at (q, v).

        Args:
            q: Configuration.
            v: Velocity (default zero).
            t: Time [s].

        Returns:
            ``{element name: {channel: array}}``, computed on private copies of the elements.
        """
        q = self._configuration(q)
        v = np.zeros(self.nv) if v is None else self._vector("v", v, self.nv)
        elements = self._private_elements()
        self._passive(elements, q, v, t)
        return {el.name: {k: np.array(val) for k, val in el.values.items()} for el in elements}

    def potential_energy(self, q: np.ndarray) -> float:
        """Gravity plus elastic energy [J] at ``q`` (gravity from Pinocchio); ``q`` checked as :meth:`ee_position`."""
        q = self._configuration(q)
        e = pin.computePotentialEnergy(self.model, self.data, q)
        pin.framesForwardKinematics(self.model, self.data, q)
        return float(e + sum(el.potential_energy(self.model, self.data, q) for el in self.force_elements))

    def static_equilibrium(self, q: np.ndarray | None = None, tol: float = 1e-10, *,
                           ee_force: npt.ArrayLike | None = None) -> np.ndarray:
        """The configuration where the flexible coordinates balance gravity, the others held at ``q``.

        Solves ``G(q)[flexible] = (τ_passive(q, 0) + J_EE(q)ᵀ f)[flexible]`` with ``scipy.optimize.root``,
        moving only the flexible coordinates (on the configuration manifold, through ``pin.integrate``). The
        passive forces are computed on private copies of the elements (:meth:`passive_force`), so a controller
        may call this during a simulation without changing what the simulator logs.

        Args:
            q: The configuration whose non-flexible coordinates are held (default ``q0``); its flexible
                coordinates are the solver's start.
            tol: The root solver's tolerance.
            ee_force: A constant world force ``f`` [N] on the EE frame's origin (e.g. a surface's force on the
                EE), with ``J_EE`` its translational Jacobian in world axes; None: no external load.

        Raises:
            ModelError: no equilibrium found (e.g. a unilateral base that tips over).
            ParameterError: ``ee_force`` is not 3 finite numbers.
        """
        q_ref = self.q0.copy() if q is None else np.array(self._configuration(q))
        flex = self.flexible
        if flex.size == 0:
            return q_ref
        zeros = np.zeros(self.nv)
        elements = self._private_elements()
        load = None if ee_force is None else check_finite_vector("ee_force", ee_force, 3, "N")
        ee_id = self.ee_frame_id

        def configuration(x: np.ndarray) -> np.ndarray:
            dv = np.zeros(self.nv)
            dv[flex] = x
            return pin.integrate(self.model, q_ref, dv)

        def residual(x: np.ndarray) -> np.ndarray:
            qq = configuration(x)
            g = pin.computeGeneralizedGravity(self.model, self.data, qq)
            tau = self._passive(elements, qq, zeros, 0.0)  # kinematics and joint Jacobians of qq in self.data
            if load is not None:
                jac = pin.getFrameJacobian(self.model, self.data, ee_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
                tau += jac[:3].T @ load
            return (g - tau)[flex]

        sol = optimize.root(residual, np.zeros(flex.size), method="hybr", tol=tol)
        # Judge by the residual, not sol.success: hybr reports "not making good progress" (status 5) when
        # it reaches the root to rounding before its x-tolerance is met (e.g. the planar model from y != 0).
        if not np.all(np.isfinite(sol.x)) or np.max(np.abs(residual(sol.x))) > 1e-6:
            raise ModelError(f"no static equilibrium of {self.name!r} near the given q ({sol.message})")
        return configuration(sol.x)

    def static_equilibria(self, qs: npt.ArrayLike, ee_forces: npt.ArrayLike | None = None) -> np.ndarray:
        """:meth:`static_equilibrium` of many configurations at once (the rows of ``qs``).

        Each row is balanced under the EE force of the same row of ``ee_forces`` [N] (None: no load). With the
        native engine built and only built-in elements (suspension, tyres) this is Newton's method in C++ (the
        equilibrium to rounding; each row starts from the previous row's root and Jacobian, a few microseconds a
        row for the rows of a run); otherwise the Python method row by row.

        Raises:
            ParameterError: ``qs`` is not (rows, nq) finite numbers, or ``ee_forces`` not one finite (3,) force per
                row of ``qs``.
            ModelError: an equilibrium is not found.
        """
        q_all = _rows("qs", qs, self.nq, f"configurations: an array of shape (rows, nq = {self.nq}) of finite numbers")
        forces = None
        if ee_forces is not None:
            forces = _rows("ee_forces", ee_forces, 3,
                           f"one finite (3,) EE force [N] per row of qs, shape ({len(q_all)}, 3)")
            if len(forces) != len(q_all):
                raise ParameterError("ee_forces", f"an array of shape {forces.shape}",
                                     f"one finite (3,) EE force [N] per row of qs, shape ({len(q_all)}, 3) (got shape "
                                     f"{forces.shape})")
        if self.flexible.size == 0:
            return q_all.copy()
        solver = self._native_equilibrium()
        if solver is None:
            return np.array([self.static_equilibrium(q, ee_force=None if forces is None else forces[i])
                             for i, q in enumerate(q_all)])
        try:
            return np.asarray(solver.solve_many(q_all, forces))
        except RuntimeError as exc:
            raise ModelError(f"no static equilibrium of {self.name!r} near one of the given q ({exc})") from exc

    def _native_equilibrium(self) -> Any:
        """The native equilibrium solver of this robot (cached), or None (not built); Python elements called back."""
        key = (*(id(el) for el in self.force_elements), self.payload)
        cached = getattr(self, "_equilibrium_solver", None)
        if cached is not None and cached[0] == key:
            return cached[1]
        if not available():
            return None
        elements = [el.native_element(self.model) for el in self.force_elements]
        solver = engine().EquilibriumSolver(self.model.saveToString(), elements, [int(i) for i in self.flexible],
                                            int(self.ee_frame_id))
        self._equilibrium_solver = (key, solver)
        return solver

    def describe(self) -> str:
        """Human-readable summary: DOFs, masses, frames, force elements."""
        m = self.model
        lines = [f"robot {self.name!r}: nq = {m.nq}, nv = {m.nv}, root = {self.root}, "
                 f"total mass = {self.total_mass:.3f} kg"]
        lines.append("coordinates (v order): " + ", ".join(
            f"{n}[{'flexible' if i in self.flexible else 'base' if i in self.base else 'arm'}]"
            for i, n in enumerate(self.q_names)))
        lines.append("bodies: " + ", ".join(f"{m.names[i]}→{m.inertias[i].mass:g} kg"
                                            for i in range(1, m.njoints)))
        lines.append(f"end-effector frame: {self.ee_frame!r}")
        lines.append("frames: " + ", ".join(f.name for f in m.frames[1:]))
        lines.append("force elements:")
        lines += [f"  {el.describe()}" for el in self.force_elements] or ["  (none)"]
        lines.append("actuators:")
        lines += [f"  {a.describe()}" for a in self.actuators.values()] or ["  (none)"]
        if self.params:
            lines.append("parameters: " + ", ".join(f"{k}={v:g}" if not isinstance(v, bool) else f"{k}={v}"
                                                    for k, v in self.params.items()))
        return "\n".join(lines)

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, nq={self.nq}, nv={self.nv})"


def _default_q0(name: str, model: pin.Model) -> np.ndarray:
    q = pin.neutral(model)
    if name == "planar":
        q[2], q[3] = 1.2, -1.6  # elbow bent, EE below the roof (docs/design.md §3.1)
    elif name == "spatial":
        q[-4:] = [0.0, math.pi / 3, math.pi / 9, math.pi / 9]  # paper eq. (17), our reading
    return q


class RobotLoader(Protocol):
    """What :func:`register_robot` files under a name: ``loader(ee_frame=..., root=..., **params) -> Robot``."""

    def __call__(self, *, ee_frame: str, root: str | None, **params: Any) -> Robot: ...  # noqa: D102


_ROBOTS: dict[str, RobotLoader] = {}


def register_robot(name: str, loader: RobotLoader) -> None:
    """Make ``load_robot(name, ...)`` call ``loader`` (which validates the parameters it is given).

    fbmm registers its built-in robots here (``planar``, ``spatial``) and :mod:`fbmm.mount` the arms it can put on
    a flexible base (``ur5``, ``panda``); a package can add its own.
    """
    _ROBOTS[name] = loader


def robot_names() -> list[str]:
    """The names :func:`load_robot` knows, sorted (a path to a URDF or xacro file is always accepted too)."""
    return sorted(_ROBOTS)


def _load_builtin(name: str, *, ee_frame: str, root: str | None, **params: Any) -> Robot:
    values = validate_params(name, params)
    urdf = process_xacro(builtin_xacro(name), values)
    robot = Robot(name, urdf, params=values, source=f"{name}.urdf.xacro", ee_frame=ee_frame, root=root)
    robot.q0 = _default_q0(name, robot.model)
    robot.check_mass_matrix()
    return robot


for _name in BUILTIN_PARAMS:
    register_robot(_name, functools.partial(_load_builtin, _name))


def payload_inertia(model: pin.Model, frame_id: int, mass: float) -> pin.Inertia:
    """The inertia of a point mass ``mass`` [kg] at frame ``frame_id``'s origin, about its parent joint's frame."""
    return pin.Inertia(float(mass), np.array(model.frames[frame_id].placement.translation), np.zeros((3, 3)))


def load_robot(name_or_path: str | Path, *, ee_frame: str = "ee", root: str | None = None,
               mesh_dirs: Iterable[str | Path] = (), payload: float | None = None, **params: Any) -> Robot:
    """Load a robot by name (:func:`robot_names`: ``"planar"``, ``"spatial"``, ``"ur5"``, ...) or from a file.

    Args:
        name_or_path: A registered name (:func:`register_robot`) or a path to a ``.urdf`` / ``.urdf.xacro``.
        ee_frame: End-effector frame name.
        root: ``"free_flyer"`` or ``"fixed"``; default: free flyer when the file has tyre tags.
        mesh_dirs: Further folders the robot's visual meshes may come from (:attr:`Robot.mesh_dirs`); a robot
            loaded from a file may always use the file's own folder, or its package's
            (:func:`fbmm.description.description_dirs`).
        payload: A point mass at the EE frame [kg] (:attr:`Robot.payload`; not a xacro argument).
        **params: Xacro arguments (built-in robots: validated against :data:`BUILTIN_PARAMS`; the arms of
            :mod:`fbmm.mount`: the base's parameters).

    Raises:
        ParameterError: unknown name, unknown parameter name or bad value.
        ModelError: missing or malformed description.
    """
    key = str(name_or_path)
    loader = _ROBOTS.get(key)
    extra = tuple(Path(d) for d in mesh_dirs)
    if loader is not None:
        robot = loader(ee_frame=ee_frame, root=root, **params)
        robot.mesh_dirs = (*robot.mesh_dirs, *extra)
        if payload is not None:
            robot.payload = payload
        return robot
    path = Path(key)
    if not (path.suffix == ".urdf" or path.name.endswith(".urdf.xacro")):
        raise ParameterError("robot", key, f"one of {robot_names()} or a path to a .urdf/.urdf.xacro file")
    urdf = read_description(path, params)
    try:
        rname = ET.fromstring(urdf.encode()).get("name") or path.stem
    except ET.ParseError:
        rname = path.stem
    robot = Robot(rname, urdf, params=params, source=path.name, ee_frame=ee_frame, root=root,
                  mesh_dirs=(*description_dirs(path), *extra))
    if payload is not None:
        robot.payload = payload
    return robot


def _rows(name: str, value: Any, width: int, valid: str) -> np.ndarray:
    """``value`` as rows of ``width`` finite floats (one row may be given as a vector), or a :class:`ParameterError`."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):  # a ragged sequence
        raise ParameterError(name, "a ragged sequence", valid) from None
    return check_array(name, arr[None, :] if arr.ndim == 1 else arr, valid, shape=(None, width))
