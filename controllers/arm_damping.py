"""Arm damping: damp the flexible base through the reaction of the manipulator's own motion (issue 18).

With no actuator on the base, the only forces on the flexible coordinates (heave/roll/pitch on tyres, the
planar suspension ``y``) that a controller commands are the *reactions* of the actuated coordinates' motion.
The flexible rows of the equations of motion (``f`` flexible, ``a`` actuated: the drive and the arm)

    M_ff a_f + M_fa a_a + h_f = τ_pass,f + (Jᵀ F_ext)_f

show that the actuated accelerations act on the base as the generalised force ``ρ = −M_fa a_a`` [N or N·m]
(the joint-space coupling block of Pinocchio's CRBA; for a free-flyer base it is the base's rows of the
centroidal momentum map, Nenchev's "coupling inertia" of the reaction null space). This class decides
which ``ρ`` the base should feel:

    ρ_des = −D · HP(v_f − S v_a) ,    D = diag(2 ζ_j √(K_jj M_jj)) ,    S = −K_ff⁻¹ K_fa ,

an added damping ratio ``ζ_j`` per flexible coordinate (heave, roll, pitch) on the base's deflection rate about
the quasi-static equilibrium of the current arm pose (``K`` the stiffness of the static residual, from
:func:`static_stiffness`; ``S`` how the equilibrium moves with the drive and the arm), high-passed (``HP``).
There is no stiffness term and no slow component: an inertial reaction cannot hold a force for long (a sustained
``ρ`` needs a sustained acceleration). It uses the measured state and the model only (no accelerometer).

:class:`~controllers.task.TaskSpaceController` (``arm_damping=``) adds to its own solution the accelerations
``a_d = N (M_fa N)^# (−ρ_des)`` in the null space ``N`` of the EE task over drive and arm, and lets its base-path
and posture PDs regulate about a washed-out shift so they do not undo them (docs/controllers.md, "Damping the base
through the arm"). :func:`coupling_in_task_null_space` gives the numbers that say whether a robot has the
redundancy for it.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from fbmm.errors import ParameterError
from fbmm.forces import ForceElement
from fbmm.robot import Robot, symmetric
from fbmm.validation import check_nonnegative, check_positive

__all__ = ["ArmDamping", "CouplingNumbers", "KINDS", "coupling_in_task_null_space", "flexible_kinds",
           "static_stiffness"]

RF = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

#: The kinds of flexible coordinate the damping ratios are given for.
KINDS = ("heave", "roll", "pitch")


class ArmDamping:
    """The damping reaction the base should feel, for the redundancy resolution of a task controller.

    Args:
        zeta: Damping ratio ``ζ_j`` [-] to add to each flexible coordinate: one number for all, or a mapping
            from the coordinate's kind (``"heave"``, ``"roll"``, ``"pitch"``; :func:`flexible_kinds`) to its ratio.
        reaction_threshold: Smallest singular value [kg·m] of the coupling in the task's null space below which
            its pseudo-inverse is damped (Nakamura–Hanafusa, as the task's).
        max_damping: Damping factor [kg·m] at a singular coupling.
        washout: Frequency ``f_w`` [Hz] below which the base-path and posture PDs bring the robot back from the
            damping motion (above it they leave it alone); > 0.
        highpass: Cut-off ``f_h`` [Hz] of the first-order high-pass on the deflection rate the damping acts on
            (0: none). An inertial reaction cannot be sustained: a demand with a slow component drives the base
            away (the drive has to keep accelerating), so the demand is kept above ``f_h``, below the base modes.
        refresh_period: How often [s] the base's stiffness and quasi-static rate map are recomputed.
    """

    def __init__(self, zeta: float | Mapping[str, float], *, reaction_threshold: float = 0.5,
                 max_damping: float = 0.5, washout: float = 0.1, highpass: float = 0.3,
                 refresh_period: float = 0.05) -> None:
        if isinstance(zeta, Mapping):
            bad = sorted(set(zeta) - set(KINDS))
            if bad:
                raise ParameterError("zeta", dict(zeta), f"a mapping with keys among {list(KINDS)} (not {bad})")
            self.zeta_by_kind = {k: check_nonnegative(f"zeta[{k!r}]", x) for k, x in zeta.items()}
        else:
            x = check_nonnegative("zeta", zeta)
            self.zeta_by_kind = dict.fromkeys(KINDS, x)
        self.zeta = np.zeros(0)
        self.reaction_threshold = check_positive("reaction_threshold", reaction_threshold, "kg·m")
        self.max_damping = check_nonnegative("max_damping", max_damping, "kg·m")
        self.washout = check_positive("washout", washout, "Hz")
        self.washout_omega = 2.0 * math.pi * self.washout
        self.highpass = check_nonnegative("highpass", highpass, "Hz")
        self.refresh_period = check_positive("refresh_period", refresh_period, "s")
        self.flexible = np.zeros(0, dtype=np.intp)

    def ratios(self, robot: Robot) -> np.ndarray:
        """The damping ratio ``ζ_j`` of each flexible coordinate of ``robot`` (``robot.flexible`` order).

        Raises:
            ParameterError: a robot without flexible coordinates, or one with a kind that has no ratio.
        """
        if robot.flexible.size == 0:
            raise ParameterError("robot", robot.name, "a robot with flexible coordinates")
        kinds = flexible_kinds(robot)
        missing = [k for k in kinds if k not in self.zeta_by_kind]
        if missing:
            raise ParameterError("zeta", self.zeta_by_kind, f"a damping ratio for every flexible coordinate of "
                                 f"{robot.name!r} (kinds {kinds}; missing {missing})")
        return np.array([self.zeta_by_kind[k] for k in kinds])

    def bind(self, robot: Robot) -> None:
        """Bind to ``robot``: private copies of its springs (nothing shared with the simulator)."""
        self.zeta = self.ratios(robot)
        self.model = robot.model
        self.flexible = robot.flexible
        self.actuated = robot.actuated
        self._passive = copy.deepcopy(robot.force_elements)
        self._data = robot.model.createData()
        n_f = self.flexible.size
        self.rate_map = np.zeros((n_f, self.actuated.size))
        self.damping = np.zeros(n_f)
        self._t_map = -math.inf
        self.slow_rate = np.zeros(n_f)  # the high-pass's state: the low-passed deflection rate
        self._t_last: float | None = None

    def stiffness(self, q: np.ndarray) -> np.ndarray:
        """:func:`static_stiffness` at ``q`` with this controller's own copies of the springs."""
        return static_stiffness(self.model, self._data, self._passive, self.flexible, q)

    def refresh(self, q: np.ndarray, m_ff: np.ndarray) -> None:
        """Recompute ``S = −K_ff⁻¹ K_fa`` and the damping ``D_j = 2 ζ_j √(K_jj M_jj)`` at ``q``."""
        k = self.stiffness(q)
        k_ff = k[:, self.flexible]
        self.rate_map = -np.linalg.solve(k_ff, k[:, self.actuated])
        self.damping = 2.0 * self.zeta * np.sqrt(np.maximum(np.diag(k_ff), 0.0) * np.diag(m_ff))

    def reaction(self, t: float, q: np.ndarray, v: np.ndarray, m_ff: np.ndarray,
                 v_actuated: np.ndarray | None = None) -> np.ndarray:
        """Desired reaction ``ρ_des = −D·HP(v_f − S v_a)`` on the flexible coordinates [N or N·m].

        ``v_f − S v_a`` is the base's deflection rate about the quasi-static equilibrium of the current arm pose
        (without ``S`` the damping would fight the base's slow tilt as the arm moves); ``HP`` the first-order
        high-pass at ``highpass`` Hz (explicit Euler; its state ``slow_rate``).

        Args:
            t: Time [s] (the stiffness and ``S`` are refreshed every ``refresh_period``).
            q, v: Measured configuration and velocity.
            m_ff: The flexible block of the mass matrix at ``q`` [kg or kg·m²].
            v_actuated: The actuated velocities ``v_a`` the quasi-static rate is taken from, in
                ``robot.actuated`` order (default ``v[robot.actuated]``).
        """
        if t - self._t_map >= self.refresh_period:
            self.refresh(q, m_ff)
            self._t_map = t
        v_a = v[self.actuated] if v_actuated is None else v_actuated
        rate = v[self.flexible] - self.rate_map @ v_a
        if self.highpass > 0.0:
            if self._t_last is None:
                self.slow_rate = rate.copy()  # start with no high-passed rate
            else:
                self.slow_rate = self.slow_rate + (t - self._t_last) * 2.0 * math.pi * self.highpass * (
                    rate - self.slow_rate)
            rate = rate - self.slow_rate
        self._t_last = t
        return -self.damping * rate

    def __repr__(self) -> str:
        return (f"ArmDamping(zeta={self.zeta_by_kind}, washout={self.washout:g} Hz, "
                f"reaction_threshold={self.reaction_threshold:g})")


def static_stiffness(model: pin.Model, data: pin.Data, elements: Sequence[ForceElement], flexible: np.ndarray,
                     q: np.ndarray, step: float = 1e-6) -> np.ndarray:
    """``∂r/∂q`` (n_f × nv) of the flexible coordinates' static residual ``r(q) = G(q)_f − τ_pass(q, 0)_f``.

    ``r = 0`` is the static equilibrium (:meth:`fbmm.Robot.static_equilibrium`); its derivative is the stiffness
    the flexible coordinates feel (gravity from Pinocchio, the springs from ``elements``). Central differences of
    ``step`` on the configuration manifold (``pin.integrate``); ``data`` is overwritten.
    """
    nv = model.nv
    zeros = np.zeros(nv)

    def residual(qq: np.ndarray) -> np.ndarray:
        pin.forwardKinematics(model, data, qq, zeros)
        pin.updateFramePlacements(model, data)
        pin.computeJointJacobians(model, data, qq)
        tau = np.zeros(nv)
        for el in elements:
            el.compute(model, data, qq, zeros, 0.0, tau)
        return (pin.computeGeneralizedGravity(model, data, qq) - tau)[flexible]

    out = np.zeros((len(flexible), nv))
    for j in range(nv):
        dq = np.zeros(nv)
        dq[j] = step
        out[:, j] = (residual(pin.integrate(model, q, dq)) - residual(pin.integrate(model, q, -dq))) / (2 * step)
    return out


def flexible_kinds(robot: Robot) -> list[str]:
    """What each flexible coordinate of ``robot`` is: ``"heave"``, ``"roll"`` or ``"pitch"``.

    A free-flyer tyre base: heave, roll, pitch (Pinocchio's local z, x, y). A suspension joint: its motion
    subspace at the neutral configuration (world frame) — a translation along z is heave, a rotation about x
    roll, about y pitch.

    Raises:
        ParameterError: a flexible coordinate that is none of the three.
    """
    if robot.root == "free_flyer":
        return list(KINDS)
    model = robot.model
    data = model.createData()
    q = pin.neutral(model)
    pin.computeJointJacobians(model, data, q)
    out = []
    for i in robot.flexible:
        jid = next(j for j in range(1, model.njoints) if model.joints[j].idx_v <= i < model.joints[j].idx_v
                   + model.joints[j].nv)
        col = pin.getJointJacobian(model, data, jid, pin.ReferenceFrame.WORLD)[:, i]
        lin, ang = col[:3], col[3:]
        if np.linalg.norm(ang) < 1e-9 and abs(abs(lin[2]) - np.linalg.norm(lin)) < 1e-9 and lin[2] != 0:
            out.append("heave")
        elif abs(abs(ang[0]) - np.linalg.norm(ang)) < 1e-9 and ang[0] != 0:
            out.append("roll")
        elif abs(abs(ang[1]) - np.linalg.norm(ang)) < 1e-9 and ang[1] != 0:
            out.append("pitch")
        else:
            raise ParameterError("robot", robot.name, f"flexible coordinates that are heave, roll or pitch "
                                 f"({robot.q_names[i]!r} is none of them)")
    return out


@dataclass(frozen=True)
class CouplingNumbers:
    """How much of the base a task-constrained robot can push on (:func:`coupling_in_task_null_space`).

    Attributes:
        null_dim: Dimension of the EE task's null space in the actuated coordinates.
        rank: Rank of the coupling ``M_fa N`` restricted to that null space (≤ number of flexible coordinates).
        singular_values: Singular values of ``M_fa N`` [kg or kg·m] (orthonormal ``N``).
        flexible_inertia: Diagonal of ``M_ff`` [kg or kg·m²], for scale.
    """

    null_dim: int
    rank: int
    singular_values: tuple[float, ...]
    flexible_inertia: tuple[float, ...]


def coupling_in_task_null_space(robot: Robot, q: np.ndarray, task_rows: list[int], *,
                                columns: np.ndarray | None = None, generalised: bool = False,
                                tol: float = 1e-6) -> CouplingNumbers:
    """Rank and singular values of the base coupling within the null space of the EE position task.

    Args:
        robot: The robot.
        q: Configuration.
        task_rows: World rows of the EE position task.
        columns: The ``v`` indices the controller may move (default: ``robot.actuated``, the drive and the arm).
        generalised: Use the generalised Jacobian ``J_a − J_f M_ff⁻¹ M_fa`` (the ``dynamics="flexible"`` task)
            instead of the rigid-base one.
        tol: Singular values below ``tol`` count as zero.
    """
    model = robot.model
    data = model.createData()
    mass = symmetric(pin.crba(model, data, q))
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    jac = pin.getFrameJacobian(model, data, robot.ee_frame_id, RF)[:3][task_rows]
    f = robot.flexible
    cols = robot.actuated if columns is None else np.asarray(columns, dtype=np.intp)
    m_fa = mass[np.ix_(f, cols)]
    j_task = jac[:, cols]
    if generalised:
        j_task = j_task - jac[:, f] @ np.linalg.solve(mass[np.ix_(f, f)], m_fa)
    _, s, vt = np.linalg.svd(j_task)
    null = vt[int(np.sum(s > tol)):].T
    sv = np.linalg.svd(m_fa @ null, compute_uv=False) if null.size else np.zeros(0)
    return CouplingNumbers(null_dim=int(null.shape[1]), rank=int(np.sum(sv > tol)),
                           singular_values=tuple(float(x) for x in sv),
                           flexible_inertia=tuple(float(x) for x in np.diag(mass[np.ix_(f, f)])))
