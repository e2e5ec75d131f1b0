"""Native forms of the built-in controllers (the C++ kernels in ``controllers/native/``).

Each built-in controller class offers ``native_kernel(spec)``, which the native engine calls when a simulator is
built (:class:`fbmm.core.compiled.KernelSpec`): it returns a :class:`fbmm.controller.NativeController` whose
kernel runs inside the engine's step, or None when some part cannot (a trajectory or a force element written in
Python), in which case the controller runs in Python, called back from the engine. A
:class:`~controllers.composite.Composite` of native parts is one native kernel; a Composite with parts written
in Python runs those parts through the callback and the rest natively.

The Python classes stay the user-facing objects and the oracle: every number a kernel uses is derived here
from them (gains after the eq. 8 algebra, index sets, orthonormal axes), and the kernels are tested against
them (``tests/test_native_controllers.py``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from controllers.arm_damping import ArmDamping
from fbmm.controller import NativeController
from fbmm.core.extension import engine
from fbmm.errors import ParameterError

if TYPE_CHECKING:
    from fbmm.core.compiled import KernelSpec

__all__ = ["native_part", "native_kind", "composite_kernel"]

#: What a native part is: the C++ part and its logged signals (key, shape). Its continuous states are the ones its
#: own state layout marks (``Composite.slots()``), under the keys of the Python class's ``state()``.
NativePart = tuple[Any, list[tuple[str, tuple[int, ...]]]]


def _kernels() -> Any:
    engine()  # pinocchio and the engine's types first
    # The compiled module (built with fbmm), loaded only when a native kernel is made, after the engine's types:
    import controllers._kernels as kernels  # type: ignore[import-not-found]

    return kernels


def native_kind(ctrl: Any) -> str | None:
    """Which kernel runs ``ctrl``: the ``native_kind`` its own class declares, else None (it runs in Python).

    The built-in classes declare theirs (``"smic"``, ``"impedance"``, ``"avee"``, ``"avcb"``). Only the class's own
    attribute counts, not one it inherits: a subclass may change the law, so it runs in Python unless it declares
    a kernel itself. (This module cannot look the classes up: they import it.)
    """
    kind = vars(type(ctrl)).get("native_kind")
    return kind if isinstance(kind, str) else None


def _arm_damping_options(damping: ArmDamping, robot: Any) -> dict[str, Any] | None:
    """The numbers of an :class:`~controllers.arm_damping.ArmDamping` for the task kernel, or None.

    None where its ``bind`` would raise (:meth:`~controllers.arm_damping.ArmDamping.ratios`: no flexible
    coordinates, a kind without a ratio): the task then runs in Python, whose reset names the error.
    """
    try:
        zeta = damping.ratios(robot)
    except ParameterError:
        return None
    return {"zeta": zeta.astype(float), "actuated": [int(i) for i in robot.actuated],
            "reaction_threshold": damping.reaction_threshold, "max_damping": damping.max_damping,
            "washout_omega": damping.washout_omega, "highpass": damping.highpass,
            "refresh_period": damping.refresh_period}


def _task_part(ctrl: Any, spec: KernelSpec) -> NativePart | None:
    robot = spec.robot
    damping = None
    if ctrl.arm_damping is not None:
        damping = _arm_damping_options(ctrl.arm_damping, robot)
        if damping is None:
            return None
    endpoint = ctrl.endpoint_correction
    rows = ctrl.task_rows if ctrl.task_rows is not None else list(robot.task_rows)
    traj = ctrl.trajectory.to_native()
    force = ctrl.force.to_native()
    base_path = ctrl.base_path.to_native() if ctrl.base_path is not None else None
    if traj is None or force is None or (ctrl.base_path is not None and base_path is None):
        return None
    if len(rows) != ctrl.dim or (ctrl.base_path is not None and ctrl.base_path.dim != robot.base.size):
        return None  # the Python reset raises the named error
    options = {"rows": [int(r) for r in rows], "trajectory": traj, "force": force, "base_path": base_path,
               "base_kp": ctrl.base_gains[0], "base_kd": ctrl.base_gains[1], "posture_kp": ctrl.posture_gains[0],
               "posture_kd": ctrl.posture_gains[1], "singular_threshold": ctrl.singular_threshold,
               "max_damping": ctrl.max_damping, "force_feedforward": ctrl.force_feedforward,
               "flexible_dynamics": ctrl.dynamics == "flexible", "slow_feedback": ctrl.task_feedback == "slow",
               "equilibrium_period": ctrl.equilibrium_period, "measured_rows": list(ctrl.measured_rows),
               "arm_damping": damping,
               "endpoint": None if endpoint is None else {"omega": endpoint.omega, "gain": endpoint.gain,
                                                          "ramp": endpoint.ramp,
                                                          "contact_only": endpoint.contact_only}}
    if native_kind(ctrl) == "smic":
        g = ctrl.gains
        gains = {"F1": g.F1, "F2": g.F2, "F2_inv": np.linalg.inv(g.F2), "A": g.A, "K1": g.K1, "K2": g.K2,
                 "K3": g.K3, "k": g.k, "alpha": g.alpha, "beta": g.beta, "phi": g.phi, "z0": ctrl.z0}
        return _with_info(_kernels().smic(spec.robot_fields(), options, gains))
    gains = {"M_m": ctrl.M_m, "B_m": ctrl.B_m, "K_m": ctrl.K_m, "K_f": ctrl.K_f}
    return _with_info(_kernels().impedance(spec.robot_fields(), options, gains))


def _with_info(part: Any) -> NativePart:
    """A native part and the signals it logs, as the part itself reports them (``Part.info_layout``)."""
    return part, [(name, () if scalar else (size,)) for name, size, scalar in part.info_layout()]


#: The action modes of an ``"agent"`` part and their kernel codes.
AGENT_MODES = {"force": 0, "residual": 1, "gains": 2}


def _agent_part(ctrl: Any, spec: KernelSpec) -> NativePart | None:
    """The kernel of a held-action part (``native_kind = "agent"``: :class:`sims.gym_control.AgentPart`).

    Such a part has ``mode`` (a key of :data:`AGENT_MODES`), ``arm`` (the v indices residual torques act on) and, in
    the force and gains modes, ``avee`` (the :class:`~controllers.avee.AVEE` whose law and normal it uses). Its
    kernel keeps the held action and the last measurement in the run state (``action``, ``observation``; see
    :attr:`fbmm.controller.NativeController.slots`), where the caller writes the one and reads the other.
    """
    mode = AGENT_MODES.get(getattr(ctrl, "mode", None), None)  # type: ignore[arg-type]
    if mode is None:
        return None
    robot = dict(spec.robot_fields())
    robot["arm"] = [int(i) for i in ctrl.arm]
    offset = -1
    traj = None
    rows: list[int] = []
    normal = np.zeros(3)
    if mode != AGENT_MODES["residual"]:
        if "avee" not in spec.actuators:
            return None
        offset = spec.actuators["avee"][0]
        avee = ctrl.avee
        normal = avee.normal
        traj = avee.trajectory.to_native()
        if traj is None:
            return None
        rows = [int(r) for r in (avee.task_rows if avee.task_rows is not None else spec.robot.task_rows)]
    n_points = 1 + len(spec.robot.suspension_frames)
    return _with_info(_kernels().agent(robot, mode, offset, n_points, normal, traj, rows))


def native_part(ctrl: Any, spec: KernelSpec) -> NativePart | None:
    """The native part of one built-in controller, or None (it runs in Python)."""
    kind = native_kind(ctrl)
    if kind in ("smic", "impedance"):
        return _task_part(ctrl, spec)
    if kind == "avee":
        if "avee" not in spec.actuators:
            return None
        traj = ctrl.trajectory.to_native()
        if traj is None:
            return None
        rows = ctrl.task_rows if ctrl.task_rows is not None else list(spec.robot.task_rows)
        g = ctrl.gains
        return _with_info(_kernels().avee(spec.robot_fields(), ctrl.normal, traj, [int(r) for r in rows], g.K_I,
                                          g.K_D, g.K_P, spec.actuators["avee"][0]))
    if kind == "agent":
        return _agent_part(ctrl, spec)
    if kind == "avcb":
        if "avcb" not in spec.actuators:
            return None
        g = ctrl.gains
        return _with_info(_kernels().avcb(spec.robot_fields(), g.K_I, g.K_D, g.K_P, spec.actuators["avcb"][0],
                                          ctrl.reference_q))
    return None


def composite_kernel(parts: list[Any], spec: KernelSpec, prefixed: bool) -> NativeController | None:
    """One native kernel for ``parts`` (a Composite's, or a single controller's); None if none is native.

    Parts without a native form run in Python through one callback. Logged signals follow the Composite's rule
    (a key an earlier part already logged gets the part's index as prefix; a Python part's keys are known only
    when it runs, so they are checked against every native part's); with ``prefixed`` the continuous states are
    keyed ``<Class>[<index>].<key>`` as ``Composite.state()`` keys them.
    """
    built = [native_part(p, spec) for p in parts]
    if all(b is None for b in built):
        return None
    natives: list[Any] = []
    native_index: list[int] = []
    info: list[tuple[str, tuple[int, ...]]] = []
    used: set[str] = set()
    for i, b in enumerate(built):
        if b is None:
            continue
        natives.append(b[0])
        native_index.append(i)
        for key, shape in b[1]:
            name = f"{i}.{key}" if key in used else key
            used.add(name)
            info.append((name, shape))
    python_parts = [i for i, b in enumerate(built) if b is None]
    python_kernel = spec.python_parts(python_parts, sorted(used)) if python_parts else None
    kernel = _kernels().Composite(natives, [name for name, _ in info], spec.robot.nv, spec.n_active, python_kernel)
    states = []
    slots = []
    for j, name, size, offset, dynamic in kernel.slots():
        i = native_index[j]
        slots.append((i, name, int(offset), int(size)))
        if dynamic:
            prefix = f"{type(parts[i]).__name__}[{i}]." if prefixed else ""
            states.append((prefix + name, int(offset), int(size)))
    return NativeController(kernel, info, states, slots)
