r"""Composable cost terms of a plan (issue 30): each a weighted residual of a node's state and control.

A node's running cost is ``ℓ(x, u, t) = ½ Σ_terms ‖W (r(x, u, t))‖²`` over the terms of a :class:`Costs`, with
``t`` the node's start time; its derivatives are the Gauss–Newton ones, ``ℓ_x = R_xᵀ r``, ``ℓ_xx = R_xᵀ R_x``
(``R_x = ∂r/∂dx`` on the tangent ``dx = (δq, δv)``), and the same in ``u``. Every quantity comes from Pinocchio
or the force elements' own derivatives:

* :class:`EEPosition`: the EE frame's world position on a trajectory, some rows (``R_q`` the frame's
  ``LOCAL_WORLD_ALIGNED`` Jacobian);
* :class:`ContactForce`: a surface's normal force ``f_n(q, v)`` about a desired value (the surface's own
  :meth:`~fbmm.forces.PlaneContact.normal_force_derivatives`; zero with no gradient out of contact);
* :class:`BaseVibration`: the flexible coordinates' velocities (``robot.flexible``);
* :class:`BaseDeflection`: the flexible coordinates' deflection from their quasi-static equilibrium, linearised:
  ``−K⁻¹ r_s(q)`` with ``r_s`` the static generalised force on them (passive elements and surfaces at zero
  velocity, minus gravity: zero at equilibrium) and ``K`` its stiffness in them at the robot's ``q0`` (fixed);
* :class:`Posture`: some coordinates of the configuration about a reference (``q_ref(t) ⊖ q`` on their rows; e.g.
  the drive holding the vehicle on its path);
* :class:`Effort`: the control about a reference (e.g. the torques that hold the start pose);
* :class:`StaticEffort`: the control about the torques that hold the present configuration against gravity and
  the surfaces' present normal forces (``g(q) − Σ τ_s(q, v)`` on the commanded joints): what the joints spend
  beyond holding the pose, so that a task that must push on a surface is not charged for the push.

The weights are per row, non-negative and finite; a term may be switched on from a time (``start``) and off at
another (``stop``), so that the contact force is asked for only after the planned contact.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from fbmm.errors import ParameterError
from fbmm.step_jacobian import element_derivatives, own_derivative

if TYPE_CHECKING:
    from fbmm.ocp.plant import Plant

__all__ = ["Cost", "Costs", "EEPosition", "ContactForce", "BaseVibration", "BaseDeflection", "Posture", "Effort",
           "StaticEffort", "check_weight"]

RF = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def check_weight(name: str, weight: Any, size: int) -> np.ndarray:
    """``weight`` as ``size`` non-negative finite numbers (a scalar is repeated), or a :class:`ParameterError`."""
    try:
        w = np.broadcast_to(np.asarray(weight, dtype=float), (size,)).copy()
    except (TypeError, ValueError):
        raise ParameterError(name, weight, f"a non-negative finite number or {size} of them") from None
    if not np.all(np.isfinite(w)) or np.any(w < 0.0):
        raise ParameterError(name, weight, f"a non-negative finite number or {size} of them (a weight < 0 would "
                             "reward the error)")
    return w


@dataclass
class Kinematics:
    """What the terms read at a node: the state, and Pinocchio's data with kinematics, Jacobians and Hessians."""

    q: np.ndarray
    v: np.ndarray
    data: pin.Data


class Cost:
    """A weighted residual ``W r(x, u, t)`` with its Jacobians (subclasses implement :meth:`residual`).

    Args:
        weight: Per-row weights (non-negative; a scalar for every row).
        start, stop: The term acts for node times ``start <= t < stop`` [s].
    """

    size = 0

    def __init__(self, weight: Any, start: float = -np.inf, stop: float = np.inf) -> None:
        self.weight = check_weight(f"{type(self).__name__}.weight", weight, self.size)
        self.start, self.stop = float(start), float(stop)

    def active(self, t: float) -> bool:
        """Whether the term acts at node time ``t``."""
        return self.start <= t < self.stop

    def bind(self, plant: Plant) -> None:  # noqa: B027 - optional hook
        """Called once with the plant (a term that needs the robot's frames or surfaces looks them up here)."""

    def residual(self, plant: Plant, kin: Kinematics, u: np.ndarray, t: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``r``, ``∂r/∂dx`` (size, 2nv) and ``∂r/∂u`` (size, nu), unweighted."""
        raise NotImplementedError


def _at(reference: Any, t: float) -> Any:
    """A reference at ``t``: ``reference(t)`` for a callable, else the reference itself."""
    return reference(t) if callable(reference) else reference


class _RowsTerm(Cost):
    """A term over some rows, about a reference (a value or ``t -> value``)."""

    def __init__(self, rows: Sequence[int], reference: Any, weight: Any = 1.0, start: float = -np.inf,
                 stop: float = np.inf) -> None:
        self.rows = [int(r) for r in rows]
        self.size = len(self.rows)
        super().__init__(weight, start, stop)
        self.reference = reference


class EEPosition(_RowsTerm):
    """The EE frame's world position about ``target(t)`` (a :class:`fbmm.trajectory.Trajectory` of the rows).

    Args:
        target: ``t -> (p, v, a)`` over the rows ``rows`` (a trajectory of their dimension).
        rows: World rows (0 = x, 1 = y, 2 = z) the target gives.
        weight: Per row [1/m].
    """

    def __init__(self, target: Callable[[float], Any], rows: Sequence[int] = (0, 1, 2), weight: Any = 1.0,
                 start: float = -np.inf, stop: float = np.inf) -> None:
        super().__init__(rows, target, weight, start, stop)
        self.target = target

    def residual(self, plant: Plant, kin: Kinematics, u: np.ndarray, t: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """See :meth:`Cost.residual`."""
        fid = plant.robot.ee_frame_id
        p = kin.data.oMf[fid].translation[self.rows]
        jac = pin.getFrameJacobian(plant.robot.model, kin.data, fid, RF)[:3][self.rows]
        rx = np.zeros((self.size, plant.ndx))
        rx[:, :plant.nv] = jac
        return p - np.asarray(self.target(t)[0], dtype=float), rx, np.zeros((self.size, plant.nu))


class ContactForce(Cost):
    """A surface's normal force [N] about ``desired`` (its own derivatives; none out of contact).

    Args:
        desired: The normal force asked for [N].
        surface: The surface's name (default: the plant's first surface).
        weight: [1/N].
    """

    size = 1

    def __init__(self, desired: float, surface: str | None = None, weight: Any = 1.0, start: float = -np.inf,
                 stop: float = np.inf) -> None:
        super().__init__(weight, start, stop)
        self.desired = float(desired)
        self.surface_name = surface
        self._surface: Any = None
        self.index = 0

    def bind(self, plant: Plant) -> None:
        """See :meth:`Cost.bind`."""
        surfaces = plant.sim.setup.surfaces
        names = [c.name for c in surfaces]
        if not surfaces or (self.surface_name is not None and self.surface_name not in names):
            raise ParameterError("surface", self.surface_name, f"a surface of the plant: {names}")
        index = 0 if self.surface_name is None else names.index(self.surface_name)
        self._surface = copy.deepcopy(surfaces[index])
        self.index = index  # the surface's row in Measurement.surface_forces

    def measured(self, measurement: Any) -> float | None:
        """The normal force the measurement's sensor reads on this term's surface [N], or None out of contact."""
        forces = np.asarray(measurement.surface_forces)
        contacts = np.asarray(measurement.surface_contacts)
        if self._surface is None or forces.shape[0] <= self.index or not bool(contacts[self.index]):
            return None
        return float(forces[self.index] @ self._surface.normal)

    def residual(self, plant: Plant, kin: Kinematics, u: np.ndarray, t: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """See :meth:`Cost.residual`."""
        fn, dq, dv = self._surface.normal_force_derivatives(plant.robot.model, kin.data, kin.q, kin.v)
        rx = np.concatenate([dq, dv])[None, :]
        return np.array([fn - self.desired]), rx, np.zeros((1, plant.nu))


class _FlexibleTerm(Cost):
    """A term with one row per flexible coordinate (``robot.flexible``), its weight checked when bound."""

    def __init__(self, weight: Any = 1.0, start: float = -np.inf, stop: float = np.inf) -> None:
        self.size = int(np.size(weight))
        self._raw = weight
        super().__init__(weight, start, stop)

    def bind(self, plant: Plant) -> None:
        """See :meth:`Cost.bind`."""
        self.flexible = [int(i) for i in plant.robot.flexible]
        self.size = len(self.flexible)
        self.weight = check_weight(f"{type(self).__name__}.weight", self._raw, self.size)


class BaseVibration(_FlexibleTerm):
    """The velocities of the flexible coordinates (``robot.flexible``: suspension, heave, roll, pitch).

    Args:
        weight: One per flexible coordinate, or a scalar [s/m or s/rad].
    """

    def residual(self, plant: Plant, kin: Kinematics, u: np.ndarray, t: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """See :meth:`Cost.residual`."""
        rx = np.zeros((self.size, plant.ndx))
        rx[np.arange(self.size), plant.nv + np.asarray(self.flexible)] = 1.0
        return kin.v[self.flexible].copy(), rx, np.zeros((self.size, plant.nu))


class BaseDeflection(_FlexibleTerm):
    """The flexible coordinates' deflection from quasi-static equilibrium (module docstring) [m or rad].

    The static load is what :mod:`fbmm.run_metrics`' equilibrium holds: the passive elements (suspension, tyres)
    and the surfaces' normal forces at ``(q, 0)``, gravity, the other coordinates held; ``K`` is
    ``−∂r_s/∂q`` over the flexible coordinates from the passive elements and gravity at ``robot.q0`` (the
    surfaces' force is a load, as in the metric), fixed when the term is bound; the residual is ``d = −K⁻¹ r_s(q)``
    (``r_s ≈ −K d`` about the equilibrium) and ``R_q = −K⁻¹ ∂r_s/∂q`` its exact derivative.

    Args:
        weight: One per flexible coordinate, or a scalar [1/m or 1/rad].
    """

    def bind(self, plant: Plant) -> None:
        """See :meth:`Cost.bind`."""
        super().bind(plant)
        setup = plant.sim.setup
        self._passive = copy.deepcopy(setup.passive)
        self._surfaces = copy.deepcopy(setup.surfaces)
        self._data = plant.robot.model.createData()
        _, dq = self._static(plant, np.asarray(plant.robot.q0, dtype=float), self._passive)
        stiffness = -dq[np.ix_(self.flexible, self.flexible)]
        self._k_inv = np.linalg.inv(stiffness)

    def _static(self, plant: Plant, q: np.ndarray, elements: Sequence[Any]) -> tuple[np.ndarray, np.ndarray]:
        """``r_s(q)`` (nv) and ``∂r_s/∂q`` (nv, nv) of ``elements`` and gravity at zero velocity."""
        model, data = plant.robot.model, self._data
        zero = np.zeros(model.nv)
        pin.forwardKinematics(model, data, q, zero)
        pin.updateFramePlacements(model, data)
        pin.computeJointJacobians(model, data)
        pin.computeJointKinematicHessians(model, data)
        tau = -np.asarray(pin.computeGeneralizedGravity(model, data, q))
        dq = -np.asarray(pin.computeGeneralizedGravityDerivatives(model, data, q))
        for el in elements:
            el.compute(model, data, q, zero, 0.0, tau)
            out = el.tau_derivatives(model, data, q, zero, 0.0) if own_derivative(el, "tau_derivatives") else None
            dq = dq + (out[0] if out is not None else element_derivatives(el, model, q, zero, 0.0)[0])
        return tau, dq

    def residual(self, plant: Plant, kin: Kinematics, u: np.ndarray, t: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """See :meth:`Cost.residual`."""
        tau, dq = self._static(plant, kin.q, [*self._passive, *self._surfaces])
        rx = np.zeros((self.size, plant.ndx))
        rx[:, :plant.nv] = -self._k_inv @ dq[self.flexible]  # d = −K⁻¹ r_s: r_s ≈ −K d about the equilibrium
        return -self._k_inv @ tau[self.flexible], rx, np.zeros((self.size, plant.nu))


class Posture(_RowsTerm):
    """Velocity-coordinate rows of ``q ⊖ q_ref(t)`` (Pinocchio's ``difference``), e.g. the drive's excursion.

    Args:
        rows: The velocity coordinates (indices into ``v``, as ``robot.base``).
        reference: ``q_ref`` (nq), or ``t -> q_ref``.
        weight: Per row [1/m or 1/rad].
    """

    def residual(self, plant: Plant, kin: Kinematics, u: np.ndarray, t: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """See :meth:`Cost.residual`."""
        model = plant.robot.model
        ref = np.asarray(_at(self.reference, t), dtype=float)
        rx = np.zeros((self.size, plant.ndx))
        rx[:, :plant.nv] = pin.dDifference(model, ref, kin.q, pin.ArgumentPosition.ARG1)[self.rows]
        return pin.difference(model, ref, kin.q)[self.rows], rx, np.zeros((self.size, plant.nu))


class Effort(Cost):
    """The control about a reference ``u_ref`` (default zero).

    Args:
        weight: Per control [1/(N·m) or 1/N].
        size: The number of controls (``plant.nu``).
        reference: ``u_ref`` (size,), or ``t -> u_ref``.
    """

    def __init__(self, weight: Any, size: int, reference: Any = None, start: float = -np.inf,
                 stop: float = np.inf) -> None:
        self.size = int(size)
        super().__init__(weight, start, stop)
        self.reference = reference

    def residual(self, plant: Plant, kin: Kinematics, u: np.ndarray, t: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """See :meth:`Cost.residual`."""
        ref = _at(self.reference, t)
        r = np.asarray(u, dtype=float) - (0.0 if ref is None else np.asarray(ref, dtype=float))
        return r, np.zeros((self.size, plant.ndx)), np.eye(self.size, plant.nu)


class StaticEffort(Cost):
    r"""The control about the torques that hold the present configuration: ``r = u − Sᵀ (g(q) − Σ_s τ_s(q, v))``.

    ``g`` is gravity's generalised force (Pinocchio's ``computeGeneralizedGravity``), ``τ_s`` each surface's
    penalty force on the robot (its :meth:`~fbmm.forces.PlaneContact.compute`; the friction the step solves is not
    part of it) and ``S`` the plant's commanded joints (``plant.S_tau``; an active actuator's rows have reference 0).
    An :class:`Effort` about a fixed reference (the torques holding the start pose) charges a contact task for the
    torques its own desired force needs, which the plan then trades against that force: a steady force error. This
    term charges only what is spent beyond the static balance of the force the surface applies, so the force is
    set by the force and position terms alone. Its Jacobians: ``R_q = −Sᵀ (∂g/∂q − Σ ∂τ_s/∂q)`` (Pinocchio's
    ``computeGeneralizedGravityDerivatives``, the surfaces' :meth:`~fbmm.forces.PlaneContact.tau_derivatives`),
    ``R_v = Sᵀ Σ ∂τ_s/∂v``, ``R_u = I``.

    Args:
        weight: Per control [1/(N·m) or 1/N].
        size: The number of controls (``plant.nu``).
    """

    def __init__(self, weight: Any, size: int, start: float = -np.inf, stop: float = np.inf) -> None:
        self.size = int(size)
        super().__init__(weight, start, stop)

    def bind(self, plant: Plant) -> None:
        """See :meth:`Cost.bind`."""
        if plant.nu != self.size:
            raise ParameterError("StaticEffort.size", self.size, f"the plant's number of controls, {plant.nu}")
        self._surfaces = copy.deepcopy(list(plant.sim.setup.surfaces))
        self._gravity_data = plant.robot.model.createData()

    def residual(self, plant: Plant, kin: Kinematics, u: np.ndarray, t: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """See :meth:`Cost.residual`."""
        model, nv = plant.robot.model, plant.nv
        hold = np.array(pin.computeGeneralizedGravity(model, self._gravity_data, kin.q))
        d_q = np.array(pin.computeGeneralizedGravityDerivatives(model, self._gravity_data, kin.q))
        d_v = np.zeros((nv, nv))
        for srf in self._surfaces:
            tau = np.zeros(nv)
            srf.compute(model, kin.data, kin.q, kin.v, t, tau)
            out = srf.tau_derivatives(model, kin.data, kin.q, kin.v, t) \
                if own_derivative(srf, "tau_derivatives") else None
            dq, dv = out if out is not None else element_derivatives(srf, model, kin.q, kin.v, t)[:2]
            hold -= tau
            d_q -= dq
            d_v -= dv
        s_t = plant.S_tau.T
        rx = np.zeros((self.size, plant.ndx))
        rx[:, :nv], rx[:, nv:] = -s_t @ d_q, -s_t @ d_v
        return np.asarray(u, dtype=float) - s_t @ hold, rx, np.eye(self.size, plant.nu)


class Costs:
    """A sum of terms evaluated at a node (the running or the terminal cost).

    Args:
        plant: The plant (binds the terms).
        terms: The terms.
    """

    def __init__(self, plant: Plant, terms: Sequence[Cost]) -> None:
        self.plant = plant
        self.terms = list(terms)
        for term in self.terms:
            if not isinstance(term, Cost):
                raise ParameterError("terms", term, "fbmm.ocp.Cost terms (EEPosition, ContactForce, ...)")
            term.bind(plant)
        self.data = plant.robot.model.createData()

    def kinematics(self, x: np.ndarray) -> Kinematics:
        """Pinocchio's kinematics of ``x`` (placements, Jacobians, Hessians) for the terms."""
        model, data = self.plant.robot.model, self.data
        q, v = self.plant.split(x)
        pin.forwardKinematics(model, data, q, v)
        pin.updateFramePlacements(model, data)
        pin.computeJointJacobians(model, data)
        pin.computeJointKinematicHessians(model, data)
        return Kinematics(q, v, data)

    def evaluate(self, x: np.ndarray, u: np.ndarray, t: float, derivatives: bool = False
                 ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """``(ℓ, r, R_x, R_u)``: the cost and its stacked weighted residual and Jacobians at node time ``t``."""
        plant = self.plant
        kin = self.kinematics(x)
        rs, rxs, rus = [np.zeros(0)], [np.zeros((0, plant.ndx))], [np.zeros((0, plant.nu))]
        for term in self.terms:
            if not term.active(t):
                continue
            r, rx, ru = term.residual(plant, kin, u, t)
            rs.append(term.weight * r)
            if derivatives:
                rxs.append(term.weight[:, None] * rx)
                rus.append(term.weight[:, None] * ru)
        r = np.concatenate(rs)
        return 0.5 * float(r @ r), r, np.vstack(rxs), np.vstack(rus)
