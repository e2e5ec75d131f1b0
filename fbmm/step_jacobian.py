r"""The Jacobian of one step of the physics, from Pinocchio's analytical derivatives (docs/design.md §4, §8, §10).

One step of :mod:`fbmm.core.reference` with the command held is a map of the *plant state*

.. math:: z = (\delta q,\ v,\ p,\ \alpha) \mapsto z^+, \qquad \text{input } u = (\tau_{cmd},\ u_{active}),

with ``δq`` a tangent perturbation of the configuration (``q ⊕ δq``, Pinocchio's convention), ``v`` the velocity,
``p`` the accelerometer points' world velocities of the previous step and ``α`` the filtered accelerations (both
``n_points × 3``, row-major), ``u`` the held command: ``tau_cmd`` (nv) and the active-actuator commands in the
simulator's actuator order. :class:`StepLinearisation` gives ``A = ∂z⁺/∂z``, ``B = ∂z⁺/∂u`` and the derivatives
of the forces the step leaves for the force sensor's one-step latency (each surface's friction and the AVEE
force). What each part comes from:

* **ABA**: ``computeABADerivatives(q, v, τ)`` gives ``∂a/∂q``, ``∂a/∂v`` and ``M⁻¹ = ∂a/∂τ``; the generalised force
  ``τ(q, v, u)`` is chained through it: ``da/dq = ∂a/∂q + M⁻¹ ∂τ/∂q``, and so on.
* **Force elements** (suspension, tyres, the surfaces' normal penalty, the actuators): their own
  :meth:`~fbmm.forces.ForceElement.tau_derivatives` and :meth:`~fbmm.forces.Actuator.command_derivative`, computed
  from frame Jacobians and Pinocchio's kinematic Hessians (:func:`fbmm.forces.base.point_jacobians`). An element
  whose class gives no derivative — or a subclass that overrides ``compute`` without overriding the derivative —
  is differentiated by central differences of its ``compute`` alone (:func:`element_derivatives`: a kinematics
  pass per evaluation, no dynamics).
* **Coulomb friction** (the joint solve of :func:`fbmm.forces.friction.solve_friction`): by the implicit-function
  theorem at the solve's fixed point (:meth:`StepLinearisation._friction_analytic`): each contact's force is the
  radial projection onto its cone of the force that stops its slip, so its derivative in the configuration (the
  contact Jacobians through their kinematic Hessians, ``M⁻¹`` through ``∂(M x)/∂q`` of the RNEA derivatives),
  in ``w = v + dt·a_free`` (the only way the solve sees ``v`` and ``a_free``, so ``∂/∂v = ∂/∂w`` and
  ``∂/∂a_free = dt·∂/∂w``), in each contact's normal force and in its ``μ`` is one small linear solve
  (``friction="fd"``: central differences of the solve alone instead, as before; the two agree within the
  differences' error, 1e-6 of the largest entry, sliding and sticking, one contact or two: ``tests/test_identify.py``).
* **Integration**: ``v⁺ = v + dt·a``, ``q⁺ = q ⊕ dt·v⁺``, so ``δq⁺ = D₀ δq + dt·D₁ δv⁺`` with
  ``D₀, D₁ = dIntegrate(q, dt·v⁺, ARG0 / ARG1)``.
* **Accelerometers**: ``p⁺ = J_p v`` for each point (``∂(J_p v)/∂q`` from the kinematic Hessian) and
  ``α⁺ = α + a_f((p⁺ − p)/dt − α)`` once a previous velocity exists (``a_f`` the filter gain).

At a switch of a piecewise law (a tyre lifting off, a contact opening, stick against slip) the derivative is
that of the branch the step takes; the discrete facts of the step (which contacts are made, which actuators are
gated on) are those of the point of linearisation.

Not yet here: force elements with memory (:class:`fbmm.ElementWithMemory`, ``State.element_memory``), whose
memory would be a block of ``z`` of its own; a setup with one is refused (:class:`fbmm.errors.SimulationError`
naming the element) rather than linearised as if the memory were held.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from fbmm.core.compiled import NativeEngine
from fbmm.errors import ParameterError, SimulationError
from fbmm.forces import Actuator, ForceElement, PlaneContact, PointActuator
from fbmm.forces.base import point_jacobian, point_jacobians
from fbmm.forces.friction import solve_friction
from fbmm.linalg import pinv_symmetric
from fbmm.robot import payload_inertia

if TYPE_CHECKING:
    from fbmm.core.setup import Setup

__all__ = ["StepJacobian", "StepLinearisation", "StepParameter", "PAYLOAD", "element_derivatives",
           "element_param_derivatives", "own_derivative"]

RF = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
ARG0, ARG1 = pin.ArgumentPosition.ARG0, pin.ArgumentPosition.ARG1


@dataclass
class StepJacobian:
    """The derivatives of one step at a point (see the module docstring for ``z`` and ``u``).

    Attributes:
        q, v: Where the step starts.
        q_next, v_next: Where it ends.
        A: ``∂z⁺/∂z`` (nz, nz). B: ``∂z⁺/∂u`` (nz, nu); ``δq⁺`` is a tangent at ``q_next``.
        latency_z, latency_u: Derivatives of the latency forces the step leaves, (3·n_surfaces + 3, nz) and
            (…, nu): each surface's friction (world, 3 each, zero for a surface without an active contact), then
            the AVEE force (world, 3).
        friction_fd: Whether friction was differentiated (a contact with friction was active).
        P: ``∂z⁺/∂p`` (nz, n_params) for the parameters asked for (:class:`StepParameter`), or None.
        latency_p: ``∂/∂p`` of the latency forces (n_latency, n_params), or None.
        latency: The latency forces themselves (n_latency), or None: what the force sensor reads of this step
            at the next.
    """

    q: np.ndarray
    v: np.ndarray
    q_next: np.ndarray
    v_next: np.ndarray
    A: np.ndarray
    B: np.ndarray
    latency_z: np.ndarray
    latency_u: np.ndarray
    friction_fd: bool
    P: np.ndarray | None = None
    latency_p: np.ndarray | None = None
    latency: np.ndarray | None = None


@dataclass(frozen=True)
class StepParameter:
    """A model parameter the step is differentiated in: attribute ``attr`` shared by the elements ``elements``.

    One value held by several elements (the four tyres' ``K1``) is one parameter. ``attr`` is one of each
    element's :attr:`~fbmm.forces.ForceElement.PARAMETERS` (a surface's ``stiffness``, ``damping``, ``mu``).

    Attributes:
        elements: The names of the elements (passive elements or surfaces of the setup).
        attr: The attribute.
    """

    elements: tuple[str, ...]
    attr: str


#: The robot's EE payload (:attr:`fbmm.Robot.payload`, a point mass [kg] at the EE frame) as a step parameter.
#: It acts through the model's inertia, not a force element: ``∂a/∂m = −M⁻¹ Y(q, v, a) ∂π/∂m`` with ``Y``
#: Pinocchio's joint-torque regressor and ``π`` the EE body's ten inertial parameters, and the friction solve's
#: dependence on ``M`` by central differences of the solve. Python path only (``engine="auto"`` takes it there).
PAYLOAD = StepParameter(("robot",), "payload")


def _is_payload(par: StepParameter) -> bool:
    return par.elements == PAYLOAD.elements and par.attr == PAYLOAD.attr


def _owner(cls: type, name: str) -> type | None:
    for klass in cls.__mro__:
        if name in vars(klass):
            return klass
    return None


def own_derivative(element: ForceElement, method: str) -> bool:
    """Whether ``element``'s derivative ``method`` belongs to its law.

    It does when it is defined by the class that defines its ``compute``, or by a subclass of it; a subclass that
    overrides ``compute`` alone inherits a derivative of another law, which is not used.
    """
    own, law = _owner(type(element), method), _owner(type(element), "compute")
    return own is not None and law is not None and issubclass(own, law)


def element_derivatives(element: ForceElement, model: pin.Model, q: np.ndarray, v: np.ndarray, t: float,
                        eps: float = 1e-6, command: np.ndarray | None = None
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``∂τ_e/∂q``, ``∂τ_e/∂v`` (and ``∂τ_e/∂u`` for an actuator's ``command``) by central differences.

    The element's ``compute`` alone, on a deep copy with its own ``pinocchio.Data`` (the kinematics of
    ``compute``'s contract at each perturbed state; no dynamics): steps ``eps`` along each tangent direction of
    ``q``, ``eps·max(1, |v_k|)`` along ``v`` and ``eps·max(1, |u_k|)`` along the command. A gated actuator keeps
    its gate's contact state of the point.
    """
    el = copy.deepcopy(element)
    data = model.createData()
    nv = model.nv
    u0 = None if command is None else np.array(command, dtype=float)

    def tau(qq: np.ndarray, vv: np.ndarray, uu: np.ndarray | None) -> np.ndarray:
        pin.forwardKinematics(model, data, qq, vv)
        pin.updateFramePlacements(model, data)
        pin.computeJointJacobians(model, data)
        if uu is not None and isinstance(el, Actuator):
            el.set_command(uu)
        out = np.zeros(nv)
        el.compute(model, data, qq, vv, t, out)
        return out

    dq, dv = np.zeros((nv, nv)), np.zeros((nv, nv))
    for k in range(nv):
        e = np.zeros(nv)
        e[k] = eps
        dq[:, k] = (tau(pin.integrate(model, q, e), v, u0) - tau(pin.integrate(model, q, -e), v, u0)) / (2 * eps)
        h = eps * max(1.0, abs(v[k]))
        e[k] = h
        dv[:, k] = (tau(q, v + e, u0) - tau(q, v - e, u0)) / (2 * h)
    du = None
    if u0 is not None:
        du = np.zeros((nv, u0.size))
        for k in range(u0.size):
            h = eps * max(1.0, abs(u0[k]))
            e = np.zeros(u0.size)
            e[k] = h
            du[:, k] = (tau(q, v, u0 + e) - tau(q, v, u0 - e)) / (2 * h)
    return dq, dv, du


def element_param_derivatives(element: ForceElement, model: pin.Model, q: np.ndarray, v: np.ndarray, t: float,
                              attr: str, eps: float = 1e-6) -> np.ndarray:
    """``∂τ_e/∂p`` (nv) for the element's attribute ``attr`` by central differences of its ``compute`` alone.

    On a deep copy with its own data (the kinematics of ``compute``'s contract at ``(q, v)``), the attribute
    stepped by ``eps·max(1, |p|)``.
    """
    el = copy.deepcopy(element)
    data = model.createData()
    pin.forwardKinematics(model, data, q, v)
    pin.updateFramePlacements(model, data)
    pin.computeJointJacobians(model, data)
    p0 = float(getattr(el, attr))
    h = eps * max(1.0, abs(p0))
    out = []
    for value in (p0 + h, p0 - h):
        setattr(el, attr, value)
        tau = np.zeros(model.nv)
        el.compute(model, data, q, v, t, tau)
        out.append(tau)
    setattr(el, attr, p0)
    return (out[0] - out[1]) / (2 * h)


def _central(fn: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, steps: np.ndarray,
             perturb: Callable[[np.ndarray, int, float], np.ndarray]) -> np.ndarray:
    """Columns ``(fn(x0 ⊕ h_k e_k) − fn(x0 ⊕ −h_k e_k)) / 2h_k``."""
    cols = [(fn(perturb(x0, k, h)) - fn(perturb(x0, k, -h))) / (2 * h) for k, h in enumerate(steps)]
    return np.column_stack(cols) if cols else np.zeros((0, 0))


class StepLinearisation:
    """Linearises single steps of one simulator setup (its own copies of the elements and its own data).

    Two implementations of the same derivatives: the **native** twin (``Engine.linearise`` of the C++ engine,
    ``fbmm/native/src/linearise.cpp``: the same z, u, parameters and latency forces, the step itself by the native
    engine's own stages) and this class's Python code. ``engine="auto"`` takes the native one when the setup has
    it: the extension is built, every passive element, surface and actuator has a native twin with its derivative
    (the built-in suspension, tyres, plane contacts, joint and point actuators; a Python element or a subclass has
    none) and the friction is differentiated analytically. ``tests/test_native_linearise.py`` holds the two equal.
    The native twin is built from this object's element copies and rebuilt when one of their
    :attr:`~fbmm.forces.ForceElement.PARAMETERS` changes (what :mod:`fbmm.identify` sets); any other attribute
    changed afterwards needs a new StepLinearisation. After :meth:`jacobian`, :attr:`data` holds
    :data:`~fbmm.forces.base.DERIVATIVE_KINEMATICS` of the step's ``(q, v)`` on both paths; the element copies'
    ``values`` and contact states are those of the step on the Python path only.

    Args:
        setup: The simulator's setup (:attr:`fbmm.Simulator.setup`).
        eps: Relative step of the finite differences that remain (elements without a derivative; friction with
            ``friction="fd"``).
        friction: How the friction solve is differentiated: ``"analytic"`` (the implicit-function theorem at the
            solve's fixed point, :meth:`_friction_analytic`) or ``"fd"`` (central differences of the solve).
        engine: ``"auto"``, ``"native"`` (an error when the setup has no native linearisation) or ``"python"``.

    Raises:
        ParameterError: another ``friction`` or ``engine``.
        SimulationError: the setup has a force element with memory (not supported yet, see the module docstring);
            ``engine="native"`` for a setup without a native linearisation (the message says why).
    """

    def __init__(self, setup: Setup, eps: float = 1e-6, friction: str = "analytic", engine: str = "auto") -> None:
        if friction not in ("analytic", "fd"):
            raise ParameterError("friction", friction, "'analytic' (implicit-function derivative of the solve) or "
                                 "'fd' (central differences of the solve)")
        if engine not in ("auto", "native", "python"):
            raise ParameterError("engine", engine, "'auto' (the native linearisation when the setup has one), "
                                 "'native' or 'python'")
        with_memory = [el.name for el in setup.passive if el.memory_size > 0]
        if with_memory:
            raise SimulationError(f"the step's linearisation does not support force elements with memory yet "
                                  f"({', '.join(repr(n) for n in with_memory)} keep(s) State.element_memory; "
                                  "docs/design.md §4): linearise a setup without them")
        self.setup = setup
        self.eps = float(eps)
        self.friction = friction
        self.model = setup.model
        # the same model without gravity: its RNEA at zero velocity is M(q)·x, whose q-derivative ∂(M x)/∂q the
        # analytic friction derivative needs (∂M⁻¹ = −M⁻¹ ∂M M⁻¹)
        self._model0 = self.model.copy()
        self._model0.gravity = pin.Motion.Zero()
        self._data0 = self._model0.createData()
        self._ee_frame = setup.robot.ee_frame_id  # the payload's frame and the body that carries it
        self._ee_joint = self.model.frames[self._ee_frame].parentJoint
        self._model0_key = self._inertia_key()
        self._reg = self.model.createData()
        self.data = self.model.createData()
        self._dyn = self.model.createData()
        self._fric = self.model.createData()
        self._fric_m = self.model.createData()
        # one deep copy, so that each actuator's gate is this copy's surface
        self.passive, self.surfaces, self.actuators = copy.deepcopy((setup.passive, setup.surfaces, setup.actuators))
        # the actuators the EE force sensor reads (one frame each: one command column, a force along its direction)
        self.sensed = [act for act in (self.actuators[a.name] for a in setup.sensed) if isinstance(act, PointActuator)]
        nv, n_pts = self.model.nv, len(setup.accel_ids)
        self.nz = 2 * nv + 6 * n_pts
        self.nu = nv + setup.layout.n_active
        self.n_latency = 3 * len(self.surfaces) + 3
        self._native: Any = None
        self._native_params: tuple[float, ...] = ()
        self._twins: list[Any] = []  # more twins of the same parameters (native_twins), one per thread
        self._twins_params: tuple[float, ...] = ()
        self.engine = "python"
        if engine != "python":
            why = self._build_native() if friction == "analytic" else "friction='fd' is the Python path's"
            if why is None:
                self.engine = "native"
            elif engine == "native":
                raise SimulationError(f"this setup has no native linearisation: {why}")

    # -- the native twin --------------------------------------------------------------------------------
    def _parameters(self) -> tuple[float, ...]:
        return (*(float(getattr(el, a)) for el in (*self.passive, *self.surfaces) for a in el.PARAMETERS),
                *self._inertia_key())

    def _inertia_key(self) -> tuple[float, ...]:
        """The mass of the EE's body: what :attr:`fbmm.Robot.payload` changes in the model, in place."""
        return (float(self.model.inertias[self._ee_joint].mass),)

    def _sync_model(self) -> None:
        """The gravity-free copy's inertias made the model's again, if the model's changed (the payload)."""
        key = self._inertia_key()
        if key != self._model0_key:
            for j in range(self.model.njoints):
                self._model0.inertias[j] = pin.Inertia(self.model.inertias[j])
            self._model0_key = key

    def _payload_column(self, q: np.ndarray, v: np.ndarray, a: np.ndarray, minv: np.ndarray) -> np.ndarray:
        """``∂a/∂m`` of the free acceleration ``a`` at ``(q, v)`` in the payload (:data:`PAYLOAD`)."""
        model, fid, jid = self.model, self._ee_frame, self._ee_joint
        reg = np.asarray(pin.computeJointTorqueRegressor(model, self._reg, q, v, a))
        d_pi = np.asarray(payload_inertia(model, fid, 1.0).toDynamicParameters())
        return -minv @ (reg[:, 10 * (jid - 1):10 * jid] @ d_pi)

    def _friction_payload(self, active: list[PlaneContact], q: np.ndarray, w: np.ndarray,
                          fn: np.ndarray) -> np.ndarray:
        """Central difference of the friction solve in the payload, at the slip input ``w`` and forces held."""
        model, fid, jid = self.model, self._ee_frame, self._ee_joint
        bare = pin.Inertia(model.inertias[jid])
        h = self.eps * max(1.0, float(bare.mass))
        out = []
        try:
            for sign in (1.0, -1.0):
                model.inertias[jid] = bare + payload_inertia(model, fid, sign * h)
                out.append(self._friction(self._friction_setup(active, q), w, fn))
        finally:
            model.inertias[jid] = bare
        return (out[0] - out[1]) / (2 * h)

    def _new_twin(self) -> Any:
        """A native engine of this object's copies and their present values, with no controller.

        Raises:
            ImportError, SimulationError: no native twin (no compiled engine, or an element without one).
        """
        twin_setup = dataclasses.replace(
            self.setup, passive=self.passive, surfaces=self.surfaces, actuators=self.actuators,
            sensed=list(self.sensed), elements=[*self.passive, *self.surfaces],
            controller=None)
        return NativeEngine(twin_setup)._eng

    def _build_native(self) -> str | None:
        """Build the native twin from this object's copies; None, or why there is none."""
        try:
            eng = self._new_twin()
        except (ImportError, SimulationError) as exc:
            return str(exc)
        missing = list(eng.without_derivatives())
        if missing:
            return f"no native derivative of {', '.join(repr(m) for m in missing)}"
        self._native = eng
        self._native_params = self._parameters()
        return None

    def _native_engine(self) -> Any:
        """The native twin, rebuilt if a parameter of an element changed since it was built."""
        if self._parameters() != self._native_params:
            self._build_native()
        return self._native

    def native_twins(self, n: int) -> list[Any]:
        """``n`` native twins of the elements' present values (the first :meth:`_native_engine`'s).

        For ``n`` threads: an engine serves one call at a time, so each thread takes its own. Only where the native
        path exists (:attr:`engine` ``"native"``).
        """
        first = self._native_engine()
        if self._twins_params != self._native_params:
            self._twins, self._twins_params = [], self._native_params
        while len(self._twins) < n - 1:
            self._twins.append(self._new_twin())
        return [first, *self._twins[:n - 1]]

    def _element_indices(self, params: Sequence[StepParameter]) -> list[tuple[list[int], str]]:
        order = {el.name: i for i, el in enumerate([*self.passive, *self.surfaces])}
        out = []
        for par in params:
            unknown = [n for n in par.elements if n not in order]
            if unknown:
                raise ParameterError("params", par.elements, f"names of passive elements or surfaces among "
                                     f"{sorted(order)}")
            out.append(([order[n] for n in par.elements], par.attr))
        return out

    def _jacobian_native(self, q: np.ndarray, v: np.ndarray, tau_cmd: np.ndarray, active_cmd: np.ndarray, t: float,
                         has_prev: bool, params: Sequence[StepParameter]) -> StepJacobian:
        if not all(np.all(np.isfinite(x)) for x in (q, v, tau_cmd, active_cmd)):
            return self._not_finite(q, v, len(params))  # as the Python path's arithmetic gives
        eng = self._native_engine()
        d = eng.linearise(np.asarray(q, dtype=float), np.asarray(v, dtype=float), np.asarray(tau_cmd, dtype=float),
                          np.asarray(active_cmd, dtype=float), float(t), bool(has_prev), self._element_indices(params))
        model, data = self.model, self.data
        pin.forwardKinematics(model, data, q, v)
        pin.updateFramePlacements(model, data)
        pin.computeJointJacobians(model, data)
        pin.computeJointKinematicHessians(model, data)
        n_par = len(params)
        return StepJacobian(np.array(q), np.array(v), d["q_next"], d["v_next"], d["A"], d["B"], d["latency_z"],
                            d["latency_u"], bool(d["friction"]), d["P"] if n_par else None,
                            d["latency_p"] if n_par else None, d["latency"])

    def _not_finite(self, q: np.ndarray, v: np.ndarray, n_par: int) -> StepJacobian:
        """The step of a state or command that is not finite: every block NaN (what the Python path computes)."""
        nz, nu, nl = self.nz, self.nu, self.n_latency

        def nan(*shape: int) -> np.ndarray:
            return np.full(shape, np.nan)

        return StepJacobian(np.array(q, dtype=float), np.array(v, dtype=float), nan(self.model.nq),
                            nan(self.model.nv), nan(nz, nz), nan(nz, nu), nan(nl, nz), nan(nl, nu), False,
                            nan(nz, n_par) if n_par else None, nan(nl, n_par) if n_par else None, nan(nl))

    def node(self, q: np.ndarray, v: np.ndarray, tau_cmd: np.ndarray, active_cmd: np.ndarray, t: float,
             n_steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
        """``n_steps`` steps with the command held and the chained derivatives of ``(δq, v)``.

        Returns ``(q_next, v_next, F_x, F_u, friction)`` with ``F_x = A_n ⋯ A_1`` (2nv, 2nv) and
        ``F_u = Σ_i A_n ⋯ A_{i+1} B_i`` (2nv, nu) of the ``(δq, v)`` blocks (the accelerometer blocks do not enter
        the dynamics); one native call on the native path.

        Raises:
            SimulationError: the node starts from, or reaches, a state that is not finite (a
                :class:`~fbmm.errors.StateError` for a start or command the native boundary refuses).
        """
        if self.engine == "native":  # a start or command that is not finite: the boundary's StateError
            try:
                qn, vn, fx, fu, fr = self._native_engine().linearise_node(
                    np.asarray(q, dtype=float), np.asarray(v, dtype=float), np.asarray(tau_cmd, dtype=float),
                    np.asarray(active_cmd, dtype=float), float(t), int(n_steps))
            except RuntimeError as exc:  # the node became non-finite on the way
                raise SimulationError(str(exc)) from None
            return qn, vn, fx, fu, bool(fr)
        nv = self.model.nv
        fx, fu = np.eye(2 * nv), np.zeros((2 * nv, self.nu))
        friction = False
        for i in range(int(n_steps)):
            jac = self.jacobian(q, v, tau_cmd, active_cmd, t + i * self.setup.dt)
            a_i = jac.A[:2 * nv, :2 * nv]
            fx = a_i @ fx
            fu = a_i @ fu + jac.B[:2 * nv]
            q, v = jac.q_next, jac.v_next
            friction = friction or jac.friction_fd
            if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
                raise SimulationError(f"the planning step became non-finite at step {i}")
        return q, v, fx, fu, friction

    # -- the blocks of z --------------------------------------------------------------------------------
    @property
    def slices(self) -> dict[str, slice]:
        """Where ``dq``, ``v``, ``prev`` (point velocities) and ``acc`` (filtered accelerations) sit in ``z``."""
        nv, n3 = self.model.nv, 3 * len(self.setup.accel_ids)
        return {"dq": slice(0, nv), "v": slice(nv, 2 * nv), "prev": slice(2 * nv, 2 * nv + n3),
                "acc": slice(2 * nv + n3, 2 * nv + 2 * n3)}

    def _derivatives(self, el: ForceElement, q: np.ndarray, v: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        if own_derivative(el, "tau_derivatives"):
            out = el.tau_derivatives(self.model, self.data, q, v, t)
            if out is not None:
                return out
        dq, dv, _ = element_derivatives(el, self.model, q, v, t, self.eps)
        return dq, dv

    def _command_derivative(self, act: Actuator, q: np.ndarray, v: np.ndarray, t: float) -> np.ndarray:
        if own_derivative(act, "command_derivative"):
            out = act.command_derivative(self.model, self.data, q)
            if out is not None:
                return out
        du = element_derivatives(act, self.model, q, v, t, self.eps, command=act.command)[2]
        assert du is not None
        return du

    def _normal_force(self, c: PlaneContact, q: np.ndarray, v: np.ndarray, t: float
                      ) -> tuple[np.ndarray, np.ndarray]:
        """``∂f_n/∂q``, ``∂f_n/∂v`` of a surface (its own derivative, or central differences of its compute)."""
        if own_derivative(c, "normal_force_derivatives"):
            return c.normal_force_derivatives(self.model, self.data, q, v)[1:]
        model, nv = self.model, self.model.nv
        probe, data = copy.deepcopy(c), model.createData()

        def fn(qq: np.ndarray, vv: np.ndarray) -> float:
            pin.forwardKinematics(model, data, qq, vv)
            pin.updateFramePlacements(model, data)
            pin.computeJointJacobians(model, data)
            probe.compute(model, data, qq, vv, t, np.zeros(nv))
            return float(probe.values["normal_force"][0])

        dq, dv = np.zeros(nv), np.zeros(nv)
        for k in range(nv):
            e = np.zeros(nv)
            e[k] = self.eps
            dq[k] = (fn(pin.integrate(model, q, e), v) - fn(pin.integrate(model, q, -e), v)) / (2 * self.eps)
            h = self.eps * max(1.0, abs(v[k]))
            e[k] = h
            dv[k] = (fn(q, v + e) - fn(q, v - e)) / (2 * h)
        return dq, dv

    def _normal_force_param(self, c: PlaneContact, q: np.ndarray, v: np.ndarray, t: float, attr: str) -> float:
        """``∂f_n/∂p`` of a surface's attribute (its own derivative, or central differences of its compute)."""
        if own_derivative(c, "normal_force_param_derivatives"):
            out = c.normal_force_param_derivatives(self.model, self.data, q, v)
            if attr in out:
                return float(out[attr])
        probe, data, model = copy.deepcopy(c), self.model.createData(), self.model
        pin.forwardKinematics(model, data, q, v)
        pin.updateFramePlacements(model, data)
        pin.computeJointJacobians(model, data)
        p0 = float(getattr(probe, attr))
        h = self.eps * max(1.0, abs(p0))
        vals = []
        for value in (p0 + h, p0 - h):
            setattr(probe, attr, value)
            probe.compute(model, data, q, v, t, np.zeros(model.nv))
            vals.append(float(probe.values["normal_force"][0]))
        return (vals[0] - vals[1]) / (2 * h)

    def _friction_mu(self, active: list[PlaneContact], q: np.ndarray, w: np.ndarray, fn: np.ndarray,
                     names: tuple[str, ...]) -> np.ndarray:
        """Central difference of the solve in a friction coefficient shared by the active surfaces ``names``."""
        minv, views = self._friction_setup(active, q)
        chosen = [view for view in views if view.name in names]
        if not chosen:
            return np.zeros(self.model.nv + 3 * len(active))
        mu0 = [view.mu for view in chosen]
        h = self.eps * max(1.0, max(abs(m) for m in mu0))
        out = []
        for sign in (1.0, -1.0):
            for view, m in zip(chosen, mu0, strict=True):
                view.mu = m + sign * h
            out.append(self._friction((minv, views), w, fn))
        return (out[0] - out[1]) / (2 * h)

    # -- friction ---------------------------------------------------------------------------------------
    def _friction_setup(self, active: list[PlaneContact], q: np.ndarray) -> tuple[np.ndarray, list[PlaneContact]]:
        """What the solve needs of the configuration: ``M⁻¹`` and contact views holding their Jacobians at ``q``.

        ``M⁻¹`` is symmetrised from its upper triangle, as the engines do.
        """
        model, data = self.model, self._fric
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        minv = pin.computeMinverse(model, self._fric_m, q)
        minv = np.triu(minv) + np.triu(minv, 1).T
        views = []
        for c in active:
            view = copy.copy(c)
            view.jacobian = point_jacobian(model, data, c.frame_id).copy()
            views.append(view)
        return minv, views

    def _friction(self, setup: tuple[np.ndarray, list[PlaneContact]], w: np.ndarray, fn: np.ndarray) -> np.ndarray:
        """``(Δa, f_1, …, f_m)`` stacked: the joint Coulomb solve for the slip input ``w = v + dt·a_free``."""
        minv, views = setup
        for view, f_n in zip(views, fn, strict=True):
            view.values = {"normal_force": np.array([f_n]), "penetration": np.zeros(1), "friction": np.zeros(3),
                           "force": np.zeros(3), "sticking": np.zeros(1)}
        forces = solve_friction(views, w, np.zeros(self.model.nv), minv, self.setup.dt)
        delta = np.zeros(self.model.nv)
        for view, f in zip(views, forces, strict=True):
            delta = delta + minv @ (view.jacobian.T @ f)
        return np.concatenate([delta, *forces])

    def _friction_derivatives(self, active: list[PlaneContact], q: np.ndarray, w: np.ndarray, fn: np.ndarray
                              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The solve's value and its central differences in ``δq``, ``w`` and the normal forces.

        The solve sees ``w`` only through the tangential slips ``s = T w`` (``T``: the contacts' tangent rows of their
        Jacobians stacked), so it is differenced in ``s`` (2 per contact) and ``∂/∂w = ∂/∂s · T``; a slip ``δs`` is
        realised as ``δw = T⁺ δs``. A tangent direction the robot cannot move along (a zero row of ``T``, as world y
        on the planar robot) never enters.
        """
        model, eps = self.model, self.eps
        setup = self._friction_setup(active, q)
        value = self._friction(setup, w, fn)

        def along_q(x: np.ndarray, k: int, h: float) -> np.ndarray:
            e = np.zeros(model.nv)
            e[k] = h
            return pin.integrate(model, x, e)

        def along(x: np.ndarray, k: int, h: float) -> np.ndarray:
            out = x.copy()
            out[k] += h
            return out

        d_q = _central(lambda qq: self._friction(self._friction_setup(active, qq), w, fn), q,
                       np.full(model.nv, eps), along_q)
        tangent = np.vstack([view.tangents @ view.jacobian for view in setup[1]])
        lift = np.linalg.pinv(tangent)
        slip = tangent @ w
        d_s = _central(lambda ss: self._friction(setup, w + lift @ (ss - slip), fn), slip,
                       eps * np.maximum(1.0, np.abs(slip)), along)
        d_fn = _central(lambda ff: self._friction(setup, w, ff), fn, eps * np.maximum(1.0, np.abs(fn)), along)
        return value, d_q, d_s @ tangent, d_fn

    def _friction_analytic(self, active: list[PlaneContact], q: np.ndarray, w: np.ndarray, fn: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        r"""The solve's value and its derivatives in ``δq``, ``w``, the normal forces and the ``μ`` of each contact.

        By the implicit-function theorem at the solve's fixed point (docs/design.md §12): per contact,
        :math:`f_i = \Pi_i(f^*_i)`, :math:`f^*_i = -G_{ii}^+ r_i/\Delta t`,
        :math:`r_i = s_i + \Delta t \sum_{j \ne i} G_{ij} f_j`, :math:`s_i = T_i w`, with :math:`\Pi_i` the
        radial projection onto the cone of radius :math:`L_i = \mu_i f_{n,i}` (identity inside; outside
        :math:`\partial\Pi = (L/|f^*|)(I - \hat u\hat u^T)` and :math:`\partial\Pi/\partial L = \hat u`).
        Linearising every contact's equation gives a linear system ``K δf = rhs`` in the tangential forces
        (``K = I`` for one contact); the configuration enters through ``T_i`` (the kinematic Hessian of the
        contact frame, in ``self.data``), through ``M⁻¹`` (``∂M⁻¹ = −M⁻¹ ∂M M⁻¹``, ``∂(M x)/∂q`` from the RNEA
        derivatives of the gravity-free model at zero velocity) and through the pseudo-inverse of ``G_ii``
        (Golub–Pereyra, constant rank). The branch (stick or slip) is the point's, as for every piecewise law.

        Returns:
            ``value = (Δa, f_1, …, f_m)``, ``∂value/∂δq``, ``∂value/∂w``, ``∂value/∂f_n`` and ``∂value/∂μ``
            (one column per contact).
        """
        model, data, nv, dt = self.model, self.data, self.model.nv, self.setup.dt
        minv, views = self._friction_setup(active, q)
        value = self._friction((minv, views), w, fn)
        n = len(active)
        basis = [view.tangents for view in views]  # E_i (2, 3), orthonormal rows
        t_rows, d_t = [], []
        for view, e in zip(views, basis, strict=True):
            jac, hess = point_jacobians(model, data, view.frame_id)
            t_rows.append(e @ jac)  # T_i (2, nv)
            d_t.append(np.einsum("ab,bjk->ajk", e, hess))  # ∂T_i/∂δq_k
        f = [e @ value[nv + 3 * i:nv + 3 * i + 3] for i, e in enumerate(basis)]  # tangential forces (2)
        y = [minv @ t.T for t in t_rows]  # M⁻¹ T_iᵀ (nv, 2)
        gram = [[t_rows[i] @ y[j] for j in range(n)] for i in range(n)]
        # ∂(M x)/∂q for x = each column of M⁻¹T_jᵀ and x = Δa
        m0, d0 = self._model0, self._data0
        zero = np.zeros(nv)

        def dmx(x: np.ndarray) -> np.ndarray:
            return np.array(pin.computeRNEADerivatives(m0, d0, q, zero, x)[0])

        z_y = [[dmx(y[j][:, b]) for b in range(2)] for j in range(n)]
        z_a = dmx(value[:nv])

        def d_gram(i: int, j: int) -> np.ndarray:
            """∂G_ij/∂δq (2, 2, nv)."""
            out = np.einsum("ajk,jb->abk", d_t[i], y[j]) + np.einsum("ma,bmk->abk", y[i], d_t[j])
            out -= np.einsum("ma,bmk->abk", y[i], np.stack(z_y[j]))
            return out

        n_dir = 2 * nv + 2 * n  # columns: δq, w, f_n, μ
        rhs = np.zeros((2 * n, n_dir))
        coupling = np.eye(2 * n)
        for i in range(n):
            g_inv = pinv_symmetric(gram[i][i], rcond=1e-10)
            null = np.eye(2) - gram[i][i] @ g_inv
            r = t_rows[i] @ w + sum((dt * (gram[i][j] @ f[j]) for j in range(n) if j != i), np.zeros(2))
            f_star = -g_inv @ r / dt
            limit = views[i].mu * fn[i]
            mag = float(np.linalg.norm(f_star))
            if mag <= limit:
                proj, unit = np.eye(2), np.zeros(2)
            else:
                unit = f_star / mag
                proj = (limit / mag) * (np.eye(2) - np.outer(unit, unit))
            # δf*_i = −δ(G⁺) r/dt − G⁺ (δs + dt Σ_j δG_ij f_j + dt Σ_j G_ij δf_j)/dt
            dg = d_gram(i, i)
            d_ginv = (-np.einsum("ab,bck,cd->adk", g_inv, dg, g_inv)
                      + np.einsum("ab,bck,cd->adk", g_inv @ g_inv, dg, null)
                      + np.einsum("ab,bck,cd->adk", null, dg, g_inv @ g_inv))
            ds_q = np.einsum("ajk,j->ak", d_t[i], w)
            for j in range(n):
                if j != i:
                    ds_q = ds_q + dt * np.einsum("abk,b->ak", d_gram(i, j), f[j])
                    coupling[2 * i:2 * i + 2, 2 * j:2 * j + 2] = proj @ g_inv @ gram[i][j]
            rows = slice(2 * i, 2 * i + 2)
            rhs[rows, :nv] = proj @ (-np.einsum("abk,b->ak", d_ginv, r) - g_inv @ ds_q) / dt
            rhs[rows, nv:2 * nv] = -proj @ g_inv @ t_rows[i] / dt
            rhs[rows, 2 * nv + i] = unit * views[i].mu
            rhs[rows, 2 * nv + n + i] = unit * fn[i]
        df = rhs if n == 1 else np.linalg.solve(coupling, rhs)
        # Δa = Σ M⁻¹ T_iᵀ f_i; the world forces E_iᵀ f_i
        out = np.zeros((nv + 3 * n, n_dir))
        out[:nv, :nv] = -minv @ z_a
        for i in range(n):
            out[:nv, :nv] += minv @ np.einsum("ajk,a->jk", d_t[i], f[i])
            out[:nv] += y[i] @ df[2 * i:2 * i + 2]
            out[nv + 3 * i:nv + 3 * i + 3] = basis[i].T @ df[2 * i:2 * i + 2]
        return value, out[:, :nv], out[:, nv:2 * nv], out[:, 2 * nv:2 * nv + n], out[:, 2 * nv + n:]

    # -- one step ---------------------------------------------------------------------------------------
    def jacobian(self, q: np.ndarray, v: np.ndarray, tau_cmd: np.ndarray, active_cmd: np.ndarray, t: float,
                 has_prev: bool = True, params: Sequence[StepParameter] = ()) -> StepJacobian:
        """The derivatives of the step from ``(q, v)`` at time ``t`` [s] under the held command.

        Args:
            q, v: The state the step starts from.
            tau_cmd: The held joint command (nv; only the actuated coordinates act).
            active_cmd: The held active-actuator commands (the simulator's actuator order).
            t: The step's time [s] (passed to the elements).
            has_prev: Whether the accelerometers have a previous velocity (every step after the first).
            params: Parameters to differentiate in as well (``P``, ``latency_p``): each element's
                :meth:`~fbmm.forces.ForceElement.param_derivatives` (central differences of its ``compute`` when it
                has none) through ABA, the friction solve (central differences, as for the state; ``μ`` by
                central differences of the solve) and the integrator.
        """
        payload = [j for j, par in enumerate(params) if _is_payload(par)]
        if self.engine == "native" and not payload:
            return self._jacobian_native(q, v, tau_cmd, active_cmd, t, has_prev, params)
        self._sync_model()
        s = self.setup
        model, data, dyn = self.model, self.data, self._dyn
        nv, dt = model.nv, s.dt
        sl = self.slices
        nz, nu = self.nz, self.nu
        pin.forwardKinematics(model, data, q, v)
        pin.updateFramePlacements(model, data)
        pin.computeJointJacobians(model, data)
        pin.computeJointKinematicHessians(model, data)
        # generalised force and its derivatives: dτ = Kq δq + Kv δv + Bu δu
        tau = np.zeros(nv)
        k_q, k_v = np.zeros((nv, nv)), np.zeros((nv, nv))
        for el in [*self.passive, *self.surfaces]:
            el.compute(model, data, q, v, t, tau)
            dq, dv = self._derivatives(el, q, v, t)
            k_q += dq
            k_v += dv
        n_par = len(params)
        d_tau_p = np.zeros((nv, n_par))
        own: dict[str, dict[str, np.ndarray] | None] = {}  # each element's param_derivatives, once per step
        for j, par in enumerate(params):
            for el in [*self.passive, *self.surfaces]:
                if el.name in par.elements and par.attr != "mu":
                    if el.name not in own:
                        own[el.name] = el.param_derivatives(model, data, q, v, t) \
                            if own_derivative(el, "param_derivatives") else None
                    table = own[el.name]
                    d_tau_p[:, j] += np.asarray(table[par.attr], dtype=float) if table and par.attr in table \
                        else element_param_derivatives(el, model, q, v, t, par.attr, self.eps)
        tau += np.where(s.mask > 0.0, tau_cmd, 0.0)
        b_u = np.zeros((nv, nu))
        b_u[:, :nv] = np.diag((s.mask > 0.0).astype(float))
        offset = nv
        cursor = 0
        for act in self.actuators.values():
            act.set_command(active_cmd[cursor:cursor + act.size])
            cursor += act.size
            act.compute(model, data, q, v, t, tau)
            dq, dv = self._derivatives(act, q, v, t)
            k_q += dq
            k_v += dv
            b_u[:, offset:offset + act.size] = self._command_derivative(act, q, v, t)
            offset += act.size
        # ABA and the chain through τ
        d_aq, d_av, minv = (np.array(m) for m in pin.computeABADerivatives(model, dyn, q, v, tau))
        a_free = np.array(dyn.ddq)
        da_z = np.zeros((nv, nz))
        da_z[:, sl["dq"]] = d_aq + minv @ k_q
        da_z[:, sl["v"]] = d_av + minv @ k_v
        da_u = minv @ b_u
        da_p = minv @ d_tau_p
        if payload:
            column = self._payload_column(q, v, a_free, minv)
            for j in payload:
                da_p[:, j] += column
        a = a_free
        lat_z, lat_u = np.zeros((self.n_latency, nz)), np.zeros((self.n_latency, nu))
        lat_p = np.zeros((self.n_latency, n_par))
        lat_val = np.zeros(self.n_latency)
        active = [c for c in self.surfaces if c.in_contact and c.mu > 0.0]
        if active:
            fn = np.array([c.values["normal_force"][0] for c in active])
            w = v + dt * a_free
            if self.friction == "analytic":
                value, d_q, d_w, d_fn, d_mu = self._friction_analytic(active, q, w, fn)
            else:
                value, d_q, d_w, d_fn = self._friction_derivatives(active, q, w, fn)
            a = a_free + value[:nv]
            dw_z = dt * da_z
            dw_z[:, sl["v"]] += np.eye(nv)
            dfn_z = np.zeros((len(active), nz))
            for i, c in enumerate(active):
                dfn_z[i, sl["dq"]], dfn_z[i, sl["v"]] = self._normal_force(c, q, v, t)
            dfr_z = d_w @ dw_z + d_fn @ dfn_z
            dfr_z[:, sl["dq"]] += d_q
            dfr_u = d_w @ (dt * da_u)
            dfr_p = d_w @ (dt * da_p)
            for j, par in enumerate(params):
                if _is_payload(par):
                    dfr_p[:, j] += self._friction_payload(active, q, w, fn)
                elif par.attr == "mu" and self.friction == "analytic":
                    dfr_p[:, j] += sum((d_mu[:, i] for i, c in enumerate(active) if c.name in par.elements),
                                       np.zeros(nv + 3 * len(active)))
                elif par.attr == "mu":
                    dfr_p[:, j] += self._friction_mu(active, q, w, fn, par.elements)
                else:
                    dfn_p = np.array([self._normal_force_param(c, q, v, t, par.attr) if c.name in par.elements
                                      else 0.0 for c in active])
                    dfr_p[:, j] += d_fn @ dfn_p
            da_z = da_z + dfr_z[:nv]
            da_u = da_u + dfr_u[:nv]
            da_p = da_p + dfr_p[:nv]
            for i, c in enumerate(active):
                j = 3 * s.surface_index[c.name]
                rows = slice(nv + 3 * i, nv + 3 * i + 3)
                lat_z[j:j + 3] = dfr_z[rows]
                lat_u[j:j + 3] = dfr_u[rows]
                lat_p[j:j + 3] = dfr_p[rows]
                lat_val[j:j + 3] = value[rows]
        for act in self.sensed:
            if act.active:
                lat_u[-3:, nv + self._actuator_offset(act.name)] += act.direction
                lat_val[-3:] += act.values["force"][0] * act.direction
        # integration
        v_next = v + dt * a
        q_next = pin.integrate(model, q, dt * v_next)
        d0 = pin.dIntegrate(model, q, dt * v_next, ARG0)
        d1 = pin.dIntegrate(model, q, dt * v_next, ARG1)
        dv_z = dt * da_z
        dv_z[:, sl["v"]] += np.eye(nv)
        dv_u = dt * da_u
        a_mat, b_mat = np.zeros((nz, nz)), np.zeros((nz, nu))
        a_mat[sl["dq"]] = dt * d1 @ dv_z
        a_mat[sl["dq"], sl["dq"]] += d0
        b_mat[sl["dq"]] = dt * d1 @ dv_u
        a_mat[sl["v"]] = dv_z
        b_mat[sl["v"]] = dv_u
        # accelerometers: the point velocities of this step and the filter
        rows_p = []
        for fid in s.accel_ids:
            jac, hess = point_jacobians(model, data, fid)
            blk = np.zeros((3, nz))
            blk[:, sl["dq"]] = np.einsum("aik,i->ak", hess, v)
            blk[:, sl["v"]] = jac
            rows_p.append(blk)
        dp = np.vstack(rows_p) if rows_p else np.zeros((0, nz))
        a_mat[sl["prev"]] = dp
        n3 = dp.shape[0]
        if has_prev:
            alpha = s.alpha
            a_mat[sl["acc"]] = (alpha / dt) * dp
            a_mat[sl["acc"], sl["prev"]] -= (alpha / dt) * np.eye(n3)
            a_mat[sl["acc"], sl["acc"]] += (1.0 - alpha) * np.eye(n3)
        else:
            a_mat[sl["acc"], sl["acc"]] = np.eye(n3)
        p_mat = None
        if n_par:
            p_mat = np.zeros((nz, n_par))
            dv_p = dt * da_p
            p_mat[sl["dq"]] = dt * d1 @ dv_p
            p_mat[sl["v"]] = dv_p
        return StepJacobian(np.array(q), np.array(v), q_next, v_next, a_mat, b_mat, lat_z, lat_u, bool(active),
                            p_mat, lat_p if n_par else None, lat_val)

    def _actuator_offset(self, name: str) -> int:
        offset = 0
        for key, act in self.actuators.items():
            if key == name:
                return offset
            offset += act.size
        raise KeyError(name)
