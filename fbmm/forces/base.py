"""The force-element concept: something that adds generalised forces to the equations of motion.

An element declares what the rest of fbmm needs from it, so that no module checks an element's type
(docs/design.md §4, "Force elements"): its native twin (:attr:`ForceElement.native_class`,
:meth:`ForceElement.native_args`), the stiff directions the stability estimate bounds the step by
(:meth:`ForceElement.stiff_directions`), the coordinates it makes flexible
(:meth:`ForceElement.flexible_coordinates`), its memory if it keeps one (:meth:`ForceElement.memory_names`,
:meth:`ForceElement.initial_memory`, :meth:`ForceElement.compute_with_memory`; :class:`ElementWithMemory`), and the
URDF tag it is made from (:func:`urdf_tag`). An element may
also give the derivatives of the force it adds (:meth:`ForceElement.tau_derivatives`), which the exact
linearisation of a step uses (:mod:`fbmm.step_jacobian`); :func:`point_jacobians` gives the kinematic
quantities the built-in point elements need for them.
"""

from __future__ import annotations

import copy
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import pinocchio as pin

from fbmm.core.extension import engine  # the loader: the compiled module is loaded only when a twin is asked for
from fbmm.validation import check_finite_vector

if TYPE_CHECKING:
    from fbmm.robot import Robot

__all__ = ["ForceElement", "ElementWithMemory", "point_jacobian", "point_jacobians", "line_between", "two_points",
           "tag_points", "TAG_POINTS", "DERIVATIVE_KINEMATICS", "urdf_tag", "TAGS", "TagSpec"]

RF = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

#: What :meth:`ForceElement.tau_derivatives` may read from ``data``: the kinematics of ``compute`` plus the
#: kinematic Hessians (``computeJointKinematicHessians`` after ``computeJointJacobians``, same ``q``).
DERIVATIVE_KINEMATICS = ("forwardKinematics(q, v)", "updateFramePlacements", "computeJointJacobians",
                         "computeJointKinematicHessians")


def point_jacobian(model: pin.Model, data: pin.Data, frame_id: int) -> np.ndarray:
    """The translational ``LOCAL_WORLD_ALIGNED`` Jacobian of a frame's origin, (3, nv), from ``data``.

    Also (3, 1) for nv = 1, where the binding returns the 6×1 Jacobian as a vector. ``data`` holds the frame
    placements and joint Jacobians of the current ``q``.
    """
    return np.asarray(pin.getFrameJacobian(model, data, frame_id, RF)).reshape(6, model.nv)[:3]


def point_jacobians(model: pin.Model, data: pin.Data, frame_id: int) -> tuple[np.ndarray, np.ndarray]:
    """The translational Jacobian of a frame's origin and its derivative along the configuration.

    Args:
        model, data: the model and a data holding :data:`DERIVATIVE_KINEMATICS` of the current ``q``.
        frame_id: the frame.

    Returns:
        ``J`` (3, nv), ``LOCAL_WORLD_ALIGNED`` (the world velocity of the point is ``J v``), and ``H``
        (3, nv, nv) with ``H[a, i, k] = ∂J[a, i]/∂δq_k`` for the tangent perturbation ``q ⊕ δq`` (Pinocchio's
        kinematic Hessian, ``getFrameKinematicHessian``). Contracted with a world force ``w`` it is
        ``∂(Jᵀw)/∂q = Σ_a w_a H[a]``; with the velocity, ``∂(J v)/∂q = Σ_i H[:, i, :] v_i``.

    Pinocchio 4.1's binding hands the 6×nv×nv tensor over as its column-major buffer with C-order strides, so
    the buffer is read in memory order and reshaped in column-major order (``tests/test_linearise.py`` checks
    the result against central differences of frame Jacobians).
    """
    nv = model.nv
    jac = point_jacobian(model, data, frame_id)
    raw = np.asarray(pin.getFrameKinematicHessian(model, data, frame_id, RF))
    hess = raw.ravel(order="K").reshape((6, nv, nv), order="F")[:3]
    return jac, hess


def line_between(model: pin.Model, data: pin.Data, frame_a: int, frame_b: int) -> tuple[np.ndarray, np.ndarray, float]:
    """The line from frame a's origin to frame b's, for an element that acts along it (``SpringDamper``, ``Maxwell``).

    Returns:
        ``D = J_b − J_a`` (3, nv), the translational Jacobians' difference (the rate of ``p_b − p_a`` is ``D v``),
        ``u = (p_b − p_a)/L`` (zero at ``L = 0``) and the distance ``L``, at the kinematics in ``data``.
    """
    jac = point_jacobian(model, data, frame_b) - point_jacobian(model, data, frame_a)
    d = data.oMf[frame_b].translation - data.oMf[frame_a].translation
    length = float(np.linalg.norm(d))
    return jac, (d / length if length > 0.0 else np.zeros(3)), length


def two_points(link_a: str, point_a: Any, link_b: str, point_b: Any) -> tuple[str, np.ndarray, str, np.ndarray]:
    """A two-point element's ``(link_a, point_a, link_b, point_b)``, checked (points: 3 finite numbers [m])."""
    return (str(link_a), check_finite_vector("point_a", point_a, 3, "m"), str(link_b),
            check_finite_vector("point_b", point_b, 3, "m"))


#: The number attributes of a two-point element's URDF tag that place its points (``tag_points``).
TAG_POINTS = ("xa", "ya", "za", "xb", "yb", "zb")


def tag_points(tag: Mapping[str, str]) -> tuple[str, list[float], str, list[float]]:
    """``(link_a, point_a, link_b, point_b)`` of a two-point element's tag (``link_a=``, ``xa=`` ... ``zb=``)."""
    return (tag["link_a"], [float(tag[a]) for a in TAG_POINTS[:3]], tag["link_b"],
            [float(tag[b]) for b in TAG_POINTS[3:]])


Factory = Callable[[Mapping[str, str]], "ForceElement"]


@dataclass(frozen=True)
class TagSpec:
    """How a URDF tag ``<fbmm_NAME .../>`` becomes an element.

    Attributes:
        factory: Called with the tag's attributes (strings), returns the element.
        numbers: The attributes read as numbers (checked finite by :func:`fbmm.description.check_urdf` before the
            factory sees them).
        floating: The tag makes the robot's root a free flyer when the caller does not choose (tyres: the base
            rides on them).
    """

    factory: Factory
    numbers: tuple[str, ...] = ()
    floating: bool = False


#: The element factories by URDF tag name (``"tyre"`` for ``<fbmm_tyre>``); :func:`urdf_tag` registers one and
#: :class:`fbmm.Robot` and :mod:`fbmm.description` ask this table, never an element's type.
TAGS: dict[str, TagSpec] = {}


def urdf_tag(tag: str, numbers: tuple[str, ...] = (), floating: bool = False) -> Callable[[Factory], Factory]:
    """Register the decorated factory for the URDF tag ``<fbmm_{tag}>`` (:class:`TagSpec`)."""
    def register(factory: Factory) -> Factory:
        TAGS[tag] = TagSpec(factory, tuple(numbers), floating)
        return factory
    return register


class ForceElement(ABC):
    """A force Pinocchio does not model (spring, tyre, contact, actuator).

    Lifecycle: :meth:`bind` once with the robot (resolves joint/frame indices, may add operational
    frames), then :meth:`compute` every step. ``compute`` is called after the simulator has run
    ``forwardKinematics(q, v)``, ``updateFramePlacements`` and ``computeJointJacobians`` on ``data``, and
    *adds* its generalised force [N or N·m, in ``v`` order] into ``tau``. After each call,
    :attr:`values` holds the element's reported forces (channel name → array) for logging.

    What the engine asks of an element (all optional; the defaults are those of an element written only in
    Python): :attr:`native_class` and :meth:`native_args` (its compiled twin, else the native engine calls
    :meth:`compute` back, taking the GIL), :meth:`stiff_directions` (its part in :func:`fbmm.stability_estimate`),
    :meth:`flexible_coordinates` (the coordinates it makes flexible, :attr:`fbmm.Robot.flexible`), its memory
    (:meth:`memory_names`: none by default; see :class:`ElementWithMemory`).
    """

    #: Unique name of the element (used as the log channel prefix).
    name: str

    #: The class of the native twin in the compiled engine (``fbmm._engine``), built from :meth:`native_args`;
    #: None: the element has no twin. A subclass that redefines :meth:`compute` loses the twin of its parent
    #: (its physics differs), unless it names a twin of its own.
    native_class: ClassVar[str | None] = None
    #: The attributes that are physical parameters of the element's law (identifiable by :mod:`fbmm.identify`).
    PARAMETERS: tuple[str, ...] = ()

    def __init__(self, name: str) -> None:
        self.name = name
        self.values: dict[str, np.ndarray] = {}

    def bind(self, robot: Robot) -> None:  # noqa: B027 - optional hook
        """Resolve indices against ``robot`` (default: nothing to do)."""

    @abstractmethod
    def compute(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray, t: float,
                tau: np.ndarray) -> None:
        """Add this element's generalised force at (q, v, t) into ``tau`` (shape (nv,))."""

    # -- memory (docs/design.md §4, "Force elements": an element's memory lives in the State) --------------------
    def memory_names(self) -> tuple[str, ...]:
        """The names of the numbers the element keeps from one step to the next, in order; () (the default): none.

        The simulator gives an element with memory a slice of ``State.element_memory`` (its offset fixed by the
        setup, :attr:`fbmm.core.state.StateLayout.memory`), so that every state of a simulator has its own, copied,
        pickled and restored with the rest of the State; the element object itself keeps nothing from step to step.
        """
        return ()

    @property
    def memory_size(self) -> int:
        """How many numbers :meth:`memory_names` names."""
        return len(self.memory_names())

    def initial_memory(self) -> np.ndarray:
        """The memory of a fresh State (:meth:`fbmm.Simulator.reset`), shape (memory_size,); default zeros."""
        return np.zeros(self.memory_size)

    def compute_with_memory(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray, t: float,
                            dt: float, tau: np.ndarray, memory: np.ndarray, memory_next: np.ndarray) -> None:
        """The step's call of an element with memory: :meth:`compute` with the memory of step ``k``.

        Adds the force at ``(q, v, t)`` with ``memory`` (read only, the State's, shape (memory_size,)) into ``tau``
        and writes the memory of step ``k + 1`` into ``memory_next`` (``dt`` is the step). The engines call it in
        the ``forces`` stage and commit ``memory_next`` with ``q`` and ``v`` in the ``integrate`` stage, so the
        State is never half-stepped. The default (no memory): :meth:`compute`, the memory kept.
        """
        self.compute(model, data, q, v, t, tau)
        memory_next[:] = memory

    def tau_derivatives(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray,
                        t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """``(∂τ_e/∂q, ∂τ_e/∂v)``, each (nv, nv), of the force :meth:`compute` adds at ``(q, v, t)``.

        ``∂/∂q`` is along tangent perturbations ``q ⊕ δq`` (Pinocchio's convention, as ``computeABADerivatives``).
        Called with :data:`DERIVATIVE_KINEMATICS` of ``(q, v)`` in ``data``, after :meth:`compute` at the same
        state (an element may use what ``compute`` found, e.g. whether a contact is made). At a switch of a
        piecewise law (a tyre lifting off) it is the derivative of the branch ``compute`` took.

        The default returns None: no analytic derivative; the exact linearisation then takes central differences
        of this element's ``compute`` alone (:func:`fbmm.step_jacobian.element_derivatives`).
        """
        return None

    def param_derivatives(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray,
                          t: float) -> dict[str, np.ndarray] | None:
        """``∂τ_e/∂p`` (nv) for each of the element's parameters :attr:`PARAMETERS` (attribute name → array).

        The derivative of the force :meth:`compute` adds at ``(q, v, t)`` with respect to the element's own
        parameters (its attributes, e.g. a tyre's ``K1``), for identification (:mod:`fbmm.identify`). Same call
        conditions as :meth:`tau_derivatives` (after :meth:`compute` at this state, the branch it took). The default
        returns None: no analytic derivative; the step then takes central differences of ``compute`` in the
        attribute (:func:`fbmm.step_jacobian.element_param_derivatives`).
        """
        return None

    def potential_energy(self, model: pin.Model, data: pin.Data, q: np.ndarray) -> float:
        """Stored elastic energy [J] at ``q`` (kinematics already computed); 0 for non-conservative ones."""
        return 0.0

    def native_args(self, nv: int) -> tuple[Any, ...]:
        """The arguments of the twin's constructor (:attr:`native_class`) for a model of ``nv`` velocities."""
        raise NotImplementedError(f"{type(self).__name__} names a native twin but gives no native_args")

    def to_native(self, nv: int) -> Any | None:
        """The native engine's twin of this element (bound to the robot), or None when it has none.

        None also for a subclass that redefines :meth:`compute` without naming its own twin: the parent's twin
        would run the parent's physics.
        """
        cls = type(self)
        if cls.native_class is None:
            return None
        owner = next(c for c in cls.__mro__ if "native_class" in vars(c))
        if any(getattr(cls, m) is not getattr(owner, m, None) for m in ("compute", "compute_with_memory")):
            return None
        return getattr(engine(), cls.native_class)(*self.native_args(nv))

    def native_element(self, model: pin.Model) -> Any:
        """This element as the native engine's kernels and equilibrium solver take it.

        Its twin, or else a ``fbmm._engine.PythonElement`` that calls :meth:`compute` back (taking the GIL) on a
        copy of this element with its own ``pinocchio.Data``, so that those calls never touch the values the
        simulator logs.
        """
        twin = self.to_native(model.nv)
        if twin is not None:
            return twin
        return engine().PythonElement(self.name, copy.deepcopy(self).callback(model, model.createData()))

    def memory_callback(self, model: pin.Model, data: pin.Data, dt: float
                        ) -> Callable[[float, np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
        """:meth:`compute_with_memory` as the native engine calls an element with memory back.

        ``(t, q, v, memory) → (τ (nv,), memory of the next step)``, with the kinematics computed as in :meth:`callback`.
        """
        def compute(t: float, q: np.ndarray, v: np.ndarray, memory: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            pin.forwardKinematics(model, data, q, v)
            pin.updateFramePlacements(model, data)
            pin.computeJointJacobians(model, data)
            tau = np.zeros(model.nv)
            memory_next = np.empty(self.memory_size)
            self.compute_with_memory(model, data, q, v, t, dt, tau, np.asarray(memory), memory_next)
            return tau, memory_next

        return compute

    def callback(self, model: pin.Model, data: pin.Data) -> Callable[[float, np.ndarray, np.ndarray], np.ndarray]:
        """``compute`` as the native engine calls a Python element: ``(t, q, v) → τ`` (nv,).

        The callback computes the kinematics :meth:`compute` expects into ``data``, which the caller keeps for
        this element alone.
        """
        def compute(t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
            pin.forwardKinematics(model, data, q, v)
            pin.updateFramePlacements(model, data)
            pin.computeJointJacobians(model, data)
            tau = np.zeros(model.nv)
            self.compute(model, data, q, v, t, tau)
            return tau

        return compute

    def stiff_directions(self, model: pin.Model, data: pin.Data, q: np.ndarray) -> list[tuple[np.ndarray, float]]:
        """The element's stiff directions at ``q``: ``(d, k)`` pairs.

        ``d`` (nv,) is a generalised force direction, ``k`` the stiffness [N/m or N·m/rad] along it.

        :func:`fbmm.stability_estimate` bounds the step by ``2/sqrt(k · dᵀ M⁻¹ d)`` for each (the explicit
        limit of symplectic Euler). Called with ``computeJointJacobians`` and ``updateFramePlacements`` of ``q``
        in ``data``. The default: none (an element that is not a spring).
        """
        return []

    def flexible_coordinates(self, robot: Robot) -> list[int]:
        """The ``v`` indices this element makes flexible (a suspension's joint), once bound; default none."""
        return []

    def base_support(self) -> tuple[str, str] | None:
        """Where this element carries the base, for the base's active actuator (AVCB), or None (it does not).

        ``("joint", name)``: a one-DOF joint (the AVCB pushes along it); ``("point", frame)``: a point frame
        (the AVCB pushes vertically there). :class:`fbmm.Robot` builds its ``avcb`` actuator from these.
        """
        return None

    def describe(self) -> str:
        """One line for ``fbmm info``."""
        return f"{type(self).__name__} {self.name!r}"


class ElementWithMemory(ForceElement):
    """A force element that keeps numbers from one step to the next in the State (docs/design.md §4).

    A subclass names its memory (:meth:`memory_names`, at least one), may give its initial value
    (:meth:`initial_memory`, default zeros), and writes its law once, in :meth:`compute_with_memory`. Its
    :meth:`compute`, which the callers outside a step use (a controller's model of the robot, the static
    equilibria, :meth:`fbmm.Robot.passive_forces`, the native kernels' model), acts with the initial memory.
    """

    @abstractmethod
    def memory_names(self) -> tuple[str, ...]:
        """The names of the element's memory, in order (see :meth:`ForceElement.memory_names`)."""

    @abstractmethod
    def compute_with_memory(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray, t: float,
                            dt: float, tau: np.ndarray, memory: np.ndarray, memory_next: np.ndarray) -> None:
        """Add the force with ``memory`` into ``tau``, the next memory into ``memory_next`` (see the base class)."""

    def compute(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray, t: float,
                tau: np.ndarray) -> None:
        """The force outside a step: with :meth:`initial_memory` (the next memory is discarded)."""
        memory = self.initial_memory()
        self.compute_with_memory(model, data, q, v, t, 0.0, tau, memory, np.empty_like(memory))
