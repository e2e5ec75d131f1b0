"""Desired end-effector trajectories and desired contact-force profiles, as small immutable objects.

A :class:`Trajectory` maps time ``t`` [s] to the desired position ``p`` [m], velocity ``v`` [m/s] and
acceleration ``a`` [m/s²], each a new ``(dim,)`` array; a :class:`ForceProfile` maps ``t`` to the desired
force ``f`` [N]. Both are pure numpy and know nothing about robots: ``dim`` is the task dimension (2 for the
planar model, in world (x, z); 3 for the spatial model).

Concrete trajectories: :class:`Constant`, :class:`MinimumJerk` (quintic point-to-point), :class:`Line`
(constant-velocity slide, optionally with smooth speed ramps), :class:`Circle` (optionally with a smooth
angular-speed ramp-up) and :class:`Piecewise` (switches between trajectories at given times).
Force profiles: :class:`ConstantForce` and :class:`ForceRamp` (minimum-jerk shaped).

Every constructor validates its arguments and raises :class:`fbmm.errors.ParameterError` naming the bad one.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Iterable
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from fbmm.core.extension import engine as _native
from fbmm.errors import ParameterError
from fbmm.validation import check_array, check_finite, check_integer, check_nonnegative, check_positive

__all__ = [
    "Trajectory",
    "Constant",
    "MinimumJerk",
    "Line",
    "Circle",
    "Piecewise",
    "Stack",
    "Sum",
    "Jumps",
    "ForceProfile",
    "ConstantForce",
    "ForceRamp",
]

FloatArray = npt.NDArray[np.float64]
TrajectoryPoint = tuple[FloatArray, FloatArray, FloatArray]


# --- validation helpers ---------------------------------------------------------------------------
def _vector(name: str, value: Any, dim: int | None = None) -> FloatArray:
    """A finite 1-D float vector (of length ``dim`` if given), returned as a read-only copy."""
    valid = f"a finite vector of length {dim}" if dim is not None else "a finite 1-D vector of length >= 1"
    arr = check_array(name, value, valid, shape=(dim,), nonempty=True)
    arr.setflags(write=False)
    return arr


def _quintic(tau: float) -> tuple[float, float, float]:
    """Minimum-jerk shape h(τ) = 10τ³ − 15τ⁴ + 6τ⁵ on [0, 1] (clamped outside) and its two derivatives."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    t3 = t2 * tau
    return (10.0 * t3 - 15.0 * t3 * tau + 6.0 * t3 * t2,
            30.0 * t2 - 60.0 * t3 + 30.0 * t3 * tau,
            60.0 * tau - 180.0 * t2 + 120.0 * t3)


def _quintic_integral(tau: float) -> float:
    """∫₀^τ h(s) ds = 2.5τ⁴ − 3τ⁵ + τ⁶ for τ in [0, 1]; equals 1/2 at τ = 1."""
    t4 = tau**4
    return 2.5 * t4 - 3.0 * t4 * tau + t4 * tau * tau


class _TimeWarp:
    """Effective elapsed time w(t) [s] with a smoothly ramped rate.

    The rate ẇ rises 0 → 1 over ``ramp`` s after ``t0`` and, if ``t1`` is given, falls 1 → 0 over the last
    ``ramp`` s before ``t1``; w = 0 before ``t0`` and stays at its final value after ``t1``. The rate follows
    the minimum-jerk shape, so w, ẇ and ẅ are continuous for ``ramp > 0``; with ``ramp = 0`` the rate jumps
    at ``t0`` (and ``t1``). The caller validates ``t1 - t0 >= 2 ramp``.
    """

    __slots__ = ("t0", "t1", "ramp", "total")

    def __init__(self, t0: float, t1: float | None, ramp: float) -> None:
        self.t0 = t0
        self.t1 = t1
        self.ramp = ramp
        # w(t1): the elapsed time minus what the two half-speed ramps lose (ramp/2 each).
        self.total = math.inf if t1 is None else (t1 - t0) - ramp

    def __call__(self, t: float) -> tuple[float, float, float]:
        r = self.ramp
        if t <= self.t0:
            return 0.0, 0.0, 0.0
        if self.t1 is not None:
            if t >= self.t1:
                return self.total, 0.0, 0.0
            if r > 0.0 and t > self.t1 - r:
                sigma = (self.t1 - t) / r
                h, dh, _ = _quintic(sigma)
                return self.total - r * _quintic_integral(sigma), h, -dh / r
        if r > 0.0 and t < self.t0 + r:
            tau = (t - self.t0) / r
            h, dh, _ = _quintic(tau)
            return r * _quintic_integral(tau), h, dh / r
        return (t - self.t0) - 0.5 * r, 1.0, 0.0


# --- trajectories ---------------------------------------------------------------------------------
class Trajectory(abc.ABC):
    """A desired end-effector trajectory: time [s] → position [m], velocity [m/s], acceleration [m/s²].

    Subclasses implement :meth:`evaluate`; calling the object is the same as calling :meth:`evaluate`.
    Instances are immutable: their arrays are read-only and every call returns new arrays.

    Args:
        dim: Task dimension (>= 1; 2 planar, 3 spatial).
    """

    def __init__(self, dim: int) -> None:
        self._dim = check_integer("dim", dim, 1)

    @property
    def dim(self) -> int:
        """Task dimension."""
        return self._dim

    @abc.abstractmethod
    def evaluate(self, t: float) -> TrajectoryPoint:
        """Desired state at time ``t``.

        Args:
            t: Time [s], finite.

        Returns:
            tuple of numpy.ndarray: ``(p, v, a)``, each of shape ``(dim,)``: position [m], velocity [m/s], acceleration
                [m/s²].
        """

    def __call__(self, t: float) -> TrajectoryPoint:
        """Same as :meth:`evaluate`, remembering the last time asked.

        Several controllers of one step (SMIC, AVEE) ask for the same ``t``; the trajectory is immutable, so
        the second call returns copies of the first result instead of evaluating again.
        """
        memo = self.__dict__.get("_memo")
        if memo is not None and memo[0] == t:
            p, v, a = memo[1]
            return p.copy(), v.copy(), a.copy()
        p, v, a = self.evaluate(t)
        self._memo = (t, (p.copy(), v.copy(), a.copy()))
        return p, v, a

    def to_native(self) -> Any:
        """The native engine's twin of this trajectory, or None.

        None for a trajectory written in Python: a controller that uses it then runs in Python.
        """
        return None

    def sample(self, t: npt.ArrayLike) -> TrajectoryPoint:
        """Evaluate at many times (for plots and references).

        Args:
            t: 1-D array of times [s].

        Returns:
            tuple of numpy.ndarray: ``(P, V, A)``, each of shape ``(len(t), dim)`` [m], [m/s], [m/s²].
        """
        times = _times(t)
        out = np.empty((3, times.size, self._dim))
        for i, ti in enumerate(times):
            out[0, i], out[1, i], out[2, i] = self.evaluate(float(ti))
        return out[0], out[1], out[2]


def _times(t: npt.ArrayLike) -> FloatArray:
    return check_array("t", t, "a 1-D array of finite times [s]", shape=(None,))


class Constant(Trajectory):
    """Hold a fixed position: ``p(t) = p``, ``v = a = 0``.

    Args:
        p: Position [m], shape ``(dim,)``.
    """

    def __init__(self, p: npt.ArrayLike) -> None:
        self._p = _vector("p", p)
        super().__init__(self._p.size)

    @property
    def p(self) -> FloatArray:
        """The held position [m] (read-only)."""
        return self._p

    def evaluate(self, t: float) -> TrajectoryPoint:
        """Desired state at ``t`` [s]: ``(p, 0, 0)`` [m, m/s, m/s²]."""
        check_finite("t", t, "s")
        return self._p.copy(), np.zeros(self._dim), np.zeros(self._dim)

    def to_native(self) -> Any:
        """The native twin (``fbmm._engine.Constant``)."""
        return _native().Constant(self._p)

    def __repr__(self) -> str:
        return f"Constant(p={self._p.tolist()})"


class MinimumJerk(Trajectory):
    """Minimum-jerk (quintic) point-to-point motion from ``p0`` at ``t0`` to ``p1`` at ``t1``.

    ``p(t) = p0 + (p1 − p0)·h(τ)``, ``τ = (t − t0)/(t1 − t0)``, ``h = 10τ³ − 15τ⁴ + 6τ⁵``; it holds ``p0``
    before ``t0`` and ``p1`` after ``t1``. Position, velocity and acceleration are continuous everywhere
    (velocity and acceleration are zero at both ends); the jerk jumps at ``t0`` and ``t1``.
    Peak speed ``1.875·|p1 − p0|/(t1 − t0)`` at mid-time.

    Args:
        p0: Start position [m], shape ``(dim,)``.
        p1: End position [m], shape ``(dim,)``.
        t0: Start time [s].
        t1: End time [s], ``t1 > t0``.
    """

    def __init__(self, p0: npt.ArrayLike, p1: npt.ArrayLike, t0: float, t1: float) -> None:
        self._p0 = _vector("p0", p0)
        self._p1 = _vector("p1", p1, self._p0.size)
        self._t0 = check_finite("t0", t0, "s")
        self._t1 = check_finite("t1", t1, "s")
        if not self._t1 > self._t0:
            raise ParameterError("t1", t1, f"> t0 = {self._t0:g} [s]")
        super().__init__(self._p0.size)

    @property
    def p0(self) -> FloatArray:
        """Start position [m] (read-only)."""
        return self._p0

    @property
    def p1(self) -> FloatArray:
        """End position [m] (read-only)."""
        return self._p1

    @property
    def t0(self) -> float:
        """Start time [s]."""
        return self._t0

    @property
    def t1(self) -> float:
        """End time [s]."""
        return self._t1

    def evaluate(self, t: float) -> TrajectoryPoint:
        """Desired state at ``t`` [s]: ``(p, v, a)`` [m, m/s, m/s²]."""
        t = check_finite("t", t, "s")
        T = self._t1 - self._t0
        h, dh, d2h = _quintic((t - self._t0) / T)
        d = self._p1 - self._p0
        return self._p0 + h * d, (dh / T) * d, (d2h / (T * T)) * d

    def to_native(self) -> Any:
        """The native twin (``fbmm._engine.MinimumJerk``)."""
        return _native().MinimumJerk(self._p0, self._p1, self._t0, self._t1)

    def __repr__(self) -> str:
        return (f"MinimumJerk(p0={self._p0.tolist()}, p1={self._p1.tolist()}, t0={self._t0:g}, "
                f"t1={self._t1:g})")


class Line(Trajectory):
    """Constant-velocity slide (e.g. along a surface) starting at ``p0`` at time ``t0``.

    Holds ``p0`` before ``t0``; moves with ``velocity`` from ``t0``; if ``t1`` is given, stops at ``t1`` and
    holds ``p0 + velocity·(t1 − t0 − ramp)`` afterwards. With ``ramp = 0`` the velocity jumps at ``t0`` and
    ``t1`` (the acceleration is zero everywhere, i.e. it omits the impulses); with ``ramp > 0`` the speed
    rises (and falls before ``t1``) smoothly over ``ramp`` s with the minimum-jerk shape, so ``p``, ``v`` and
    ``a`` are continuous, and the cruise position lags the ramp-free line by ``velocity·ramp/2``.

    Args:
        p0: Start position [m], shape ``(dim,)``.
        velocity: Cruise velocity [m/s], shape ``(dim,)``.
        t0: Start time [s].
        t1: Stop time [s], ``t1 >= t0 + 2·ramp`` and ``t1 > t0``; ``None`` (default) never stops.
        ramp: Duration of the speed ramp(s) [s], >= 0 (default 0: no ramp).
    """

    def __init__(self, p0: npt.ArrayLike, velocity: npt.ArrayLike, t0: float, t1: float | None = None,
                 ramp: float = 0.0) -> None:
        self._p0 = _vector("p0", p0)
        self._velocity = _vector("velocity", velocity, self._p0.size)
        self._t0 = check_finite("t0", t0, "s")
        self._ramp = check_nonnegative("ramp", ramp, "s")
        if t1 is None:
            self._t1: float | None = None
        else:
            t1f = check_finite("t1", t1, "s")
            if not t1f > self._t0 or t1f - self._t0 < 2.0 * self._ramp:
                raise ParameterError("t1", t1, f"> t0 = {self._t0:g} and >= t0 + 2·ramp = "
                                     f"{self._t0 + 2.0 * self._ramp:g} [s], or None")
            self._t1 = t1f
        self._warp = _TimeWarp(self._t0, self._t1, self._ramp)
        super().__init__(self._p0.size)

    @property
    def p0(self) -> FloatArray:
        """Start position [m] (read-only)."""
        return self._p0

    @property
    def velocity(self) -> FloatArray:
        """Cruise velocity [m/s] (read-only)."""
        return self._velocity

    @property
    def t0(self) -> float:
        """Start time [s]."""
        return self._t0

    @property
    def t1(self) -> float | None:
        """Stop time [s], or ``None``."""
        return self._t1

    @property
    def ramp(self) -> float:
        """Speed-ramp duration [s]."""
        return self._ramp

    def evaluate(self, t: float) -> TrajectoryPoint:
        """Desired state at ``t`` [s]: ``(p, v, a)`` [m, m/s, m/s²]."""
        w, dw, d2w = self._warp(check_finite("t", t, "s"))
        return self._p0 + w * self._velocity, dw * self._velocity, d2w * self._velocity

    def to_native(self) -> Any:
        """The native twin (``fbmm._engine.Line``)."""
        t1 = 0.0 if self._t1 is None else self._t1
        return _native().Line(self._p0, self._velocity, self._t0, self._t1 is not None, t1, self._ramp)

    def __repr__(self) -> str:
        return (f"Line(p0={self._p0.tolist()}, velocity={self._velocity.tolist()}, t0={self._t0:g}, "
                f"t1={self._t1!r}, ramp={self._ramp:g})")


class Circle(Trajectory):
    """Circular path ``p = centre + R·(cos φ·u + sin φ·v)`` in the plane spanned by ``axis_u``, ``axis_v``.

    Without a ramp, ``φ = phase + 2π(t − t0)/period`` for ``t >= t0`` and ``φ = phase`` before (the point
    rests at its start, and the velocity jumps at ``t0``). With ``ramp > 0`` the angular speed rises from 0 to
    ``2π/period`` over ``ramp`` s with the minimum-jerk shape, so position, velocity and acceleration are
    continuous; after the ramp ``φ = phase + 2π(t − t0 − ramp/2)/period`` (the ramp costs half its duration).
    The speed after the ramp is ``2πR/period``.

    ``axis_u`` and ``axis_v`` are orthonormalised (Gram-Schmidt: ``u`` is normalised, ``v`` loses its
    component along ``u`` and is normalised), so ``φ`` increases from ``u`` towards ``v``.

    Args:
        centre: Centre [m], shape ``(dim,)``, ``dim >= 2``.
        radius: Radius R [m], > 0.
        axis_u: First in-plane direction [-], shape ``(dim,)``, non-zero.
        axis_v: Second in-plane direction [-], shape ``(dim,)``, not parallel to ``axis_u``.
        period: Time per revolution after the ramp [s], > 0.
        t0: Start time [s].
        phase: Start angle [rad] (default 0: start at ``centre + R·u``).
        ramp: Duration of the angular-speed ramp-up [s], >= 0 (default 0).
    """

    def __init__(self, centre: npt.ArrayLike, radius: float, axis_u: npt.ArrayLike, axis_v: npt.ArrayLike,
                 period: float, t0: float, phase: float = 0.0, ramp: float = 0.0) -> None:
        self._centre = _vector("centre", centre)
        dim = self._centre.size
        if dim < 2:
            raise ParameterError("centre", centre, "a finite vector of length >= 2 (a circle needs a plane)")
        self._radius = check_positive("radius", radius, "m")
        u = np.array(_vector("axis_u", axis_u, dim))
        v = np.array(_vector("axis_v", axis_v, dim))
        nu = float(np.linalg.norm(u))
        if not nu > 0.0:
            raise ParameterError("axis_u", axis_u, "a non-zero vector")
        u /= nu
        nv = float(np.linalg.norm(v))
        v_perp = v - float(v @ u) * u
        if not nv > 0.0 or not float(np.linalg.norm(v_perp)) > 1e-9 * nv:
            raise ParameterError("axis_v", axis_v, "a non-zero vector not parallel to axis_u")
        v_perp /= np.linalg.norm(v_perp)
        u.setflags(write=False)
        v_perp.setflags(write=False)
        self._u = u
        self._v = v_perp
        self._period = check_positive("period", period, "s")
        self._t0 = check_finite("t0", t0, "s")
        self._phase = check_finite("phase", phase, "rad")
        self._ramp = check_nonnegative("ramp", ramp, "s")
        self._omega = 2.0 * math.pi / self._period
        self._warp = _TimeWarp(self._t0, None, self._ramp)
        super().__init__(dim)

    @property
    def centre(self) -> FloatArray:
        """Centre [m] (read-only)."""
        return self._centre

    @property
    def radius(self) -> float:
        """Radius [m]."""
        return self._radius

    @property
    def axis_u(self) -> FloatArray:
        """Orthonormalised first axis [-] (read-only)."""
        return self._u

    @property
    def axis_v(self) -> FloatArray:
        """Orthonormalised second axis [-] (read-only)."""
        return self._v

    @property
    def period(self) -> float:
        """Time per revolution after the ramp [s]."""
        return self._period

    @property
    def t0(self) -> float:
        """Start time [s]."""
        return self._t0

    @property
    def phase(self) -> float:
        """Start angle [rad]."""
        return self._phase

    @property
    def ramp(self) -> float:
        """Angular-speed ramp duration [s]."""
        return self._ramp

    @property
    def speed(self) -> float:
        """Path speed after the ramp, ``2πR/period`` [m/s]."""
        return self._radius * self._omega

    def evaluate(self, t: float) -> TrajectoryPoint:
        """Desired state at ``t`` [s]: ``(p, v, a)`` [m, m/s, m/s²]."""
        w, dw, d2w = self._warp(check_finite("t", t, "s"))
        phi = self._phase + self._omega * w
        dphi = self._omega * dw
        d2phi = self._omega * d2w
        c, s = math.cos(phi), math.sin(phi)
        radial = c * self._u + s * self._v
        tangent = -s * self._u + c * self._v
        R = self._radius
        return (self._centre + R * radial,
                (R * dphi) * tangent,
                (R * d2phi) * tangent - (R * dphi * dphi) * radial)

    def to_native(self) -> Any:
        """The native twin (``fbmm._engine.Circle``), with the axes and angular speed computed here."""
        return _native().Circle(self._centre, self._radius, self._u, self._v, self._omega, self._t0, self._phase,
                                self._ramp)

    def __repr__(self) -> str:
        return (f"Circle(centre={self._centre.tolist()}, radius={self._radius:g}, axis_u={self._u.tolist()}, "
                f"axis_v={self._v.tolist()}, period={self._period:g}, t0={self._t0:g}, "
                f"phase={self._phase:g}, ramp={self._ramp:g})")


class Jumps(NamedTuple):
    """Largest discontinuities of a :class:`Piecewise` trajectory at its switch times (Euclidean norms)."""

    position: float
    """Largest position jump [m]."""
    velocity: float
    """Largest velocity jump [m/s]."""
    acceleration: float
    """Largest acceleration jump [m/s²]."""


class Piecewise(Trajectory):
    """Switch between trajectories at given start times.

    Segment ``k`` is used for ``start_k <= t < start_{k+1}`` (the last one for ever after); the first
    segment is also used before its start time. Each segment is evaluated at the absolute time ``t``, so a
    segment's own ``t0`` should normally equal its start time.

    Continuity is the caller's job: nothing here blends segments. Use :meth:`max_jump` to check that the
    segments meet (a jump in position or velocity at a switch is an impulse the controller has to absorb).

    Args:
        segments: Pairs ``(start_time [s], trajectory)``, start times finite and strictly increasing, at least one
            pair, all trajectories of the same ``dim``.
    """

    def __init__(self, segments: Iterable[tuple[float, Trajectory]]) -> None:
        try:
            items = [tuple(item) for item in segments]
        except TypeError as exc:
            raise ParameterError("segments", segments,
                                 "an iterable of (start_time, Trajectory) pairs") from exc
        if not items:
            raise ParameterError("segments", items, "at least one (start_time, Trajectory) pair")
        starts: list[float] = []
        trajs: list[Trajectory] = []
        for k, item in enumerate(items):
            if len(item) != 2 or not isinstance(item[1], Trajectory):
                raise ParameterError(f"segments[{k}]", item, "a (start_time [s], Trajectory) pair")
            start = check_finite(f"segments[{k}] start time", item[0], "s")
            if starts and not start > starts[-1]:
                raise ParameterError(f"segments[{k}] start time", item[0],
                                     f"> the previous start time {starts[-1]:g} [s] (strictly increasing)")
            if trajs and item[1].dim != trajs[0].dim:
                raise ParameterError(f"segments[{k}]", item[1], f"a Trajectory of dim {trajs[0].dim}")
            starts.append(start)
            trajs.append(item[1])
        self._starts = np.array(starts)
        self._starts.setflags(write=False)
        self._trajs = tuple(trajs)
        super().__init__(trajs[0].dim)

    @property
    def starts(self) -> FloatArray:
        """Segment start times [s] (read-only)."""
        return self._starts

    @property
    def segments(self) -> tuple[Trajectory, ...]:
        """The segment trajectories, in order."""
        return self._trajs

    def _index(self, t: float) -> int:
        return max(int(np.searchsorted(self._starts, t, side="right")) - 1, 0)

    def evaluate(self, t: float) -> TrajectoryPoint:
        """Desired state at ``t`` [s] from the active segment: ``(p, v, a)`` [m, m/s, m/s²]."""
        t = check_finite("t", t, "s")
        return self._trajs[self._index(t)].evaluate(t)

    def max_jump(self) -> Jumps:
        """Largest jumps in position, velocity and acceleration over all switch times.

        Each is the norm of (incoming segment − outgoing segment) evaluated at the switch time; all zero for
        a single segment.

        Returns:
            Jumps: ``(position [m], velocity [m/s], acceleration [m/s²])``.
        """
        worst = np.zeros(3)
        for k in range(1, len(self._trajs)):
            t = float(self._starts[k])
            before = self._trajs[k - 1].evaluate(t)
            after = self._trajs[k].evaluate(t)
            for i in range(3):
                worst[i] = max(worst[i], float(np.linalg.norm(after[i] - before[i])))
        return Jumps(float(worst[0]), float(worst[1]), float(worst[2]))

    def to_native(self) -> Any:
        """The native twin (``fbmm._engine.Piecewise``), or None if a segment has none."""
        segments = [tr.to_native() for tr in self._trajs]
        return None if any(x is None for x in segments) else _native().Piecewise(self._starts.tolist(), segments)

    def __repr__(self) -> str:
        inner = ", ".join(f"({s:g}, {tr!r})" for s, tr in zip(self._starts, self._trajs, strict=True))
        return f"Piecewise([{inner}])"


class Stack(Trajectory):
    """Trajectories side by side: the axes of ``parts`` concatenated.

    For example x from a :class:`Line` and z from a :class:`MinimumJerk`.

    Args:
        parts: One or more trajectories; the result has ``dim = Σ part.dim``.
    """

    def __init__(self, parts: Iterable[Trajectory]) -> None:
        items = tuple(parts) if not isinstance(parts, Trajectory) else (parts,)
        if not items or not all(isinstance(p, Trajectory) for p in items):
            raise ParameterError("parts", parts, "one or more Trajectory objects")
        self._parts = items
        super().__init__(sum(p.dim for p in items))

    def evaluate(self, t: float) -> TrajectoryPoint:
        """Desired state at ``t`` [s]: the parts' ``(p, v, a)`` concatenated."""
        pts = [p.evaluate(t) for p in self._parts]
        return (np.concatenate([x[0] for x in pts]), np.concatenate([x[1] for x in pts]),
                np.concatenate([x[2] for x in pts]))

    def to_native(self) -> Any:
        """The native twin (``fbmm._engine.Stack``), or None if a part has none."""
        parts = [p.to_native() for p in self._parts]
        return None if any(x is None for x in parts) else _native().Stack(parts)

    def __repr__(self) -> str:
        return f"Stack([{', '.join(repr(p) for p in self._parts)}])"


class Sum(Trajectory):
    """Sum of trajectories of the same ``dim`` (e.g. a circle plus a constant offset, or a moving frame).

    Args:
        parts: One or more trajectories of equal ``dim``.
    """

    def __init__(self, parts: Iterable[Trajectory]) -> None:
        items = tuple(parts)
        if not items or not all(isinstance(p, Trajectory) for p in items):
            raise ParameterError("parts", parts, "one or more Trajectory objects")
        if any(p.dim != items[0].dim for p in items):
            raise ParameterError("parts", parts, f"trajectories of one dim ({items[0].dim})")
        self._parts = items
        super().__init__(items[0].dim)

    def evaluate(self, t: float) -> TrajectoryPoint:
        """Desired state at ``t`` [s]: the parts' ``(p, v, a)`` summed."""
        p, v, a = self._parts[0].evaluate(t)  # new arrays: safe to accumulate into
        for part in self._parts[1:]:
            dp, dv, da = part.evaluate(t)
            p += dp
            v += dv
            a += da
        return p, v, a

    def to_native(self) -> Any:
        """The native twin (``fbmm._engine.Sum``), or None if a part has none."""
        parts = [p.to_native() for p in self._parts]
        return None if any(x is None for x in parts) else _native().Sum(parts)

    def __repr__(self) -> str:
        return f"Sum([{', '.join(repr(p) for p in self._parts)}])"


# --- force profiles -------------------------------------------------------------------------------
class ForceProfile(abc.ABC):
    """A desired contact-force profile: time [s] → force [N], shape ``(dim,)``.

    Calling the object is the same as calling :meth:`evaluate`. Instances are immutable.

    Args:
        dim: Task dimension (>= 1).
    """

    def __init__(self, dim: int) -> None:
        self._dim = check_integer("dim", dim, 1)

    @property
    def dim(self) -> int:
        """Task dimension."""
        return self._dim

    @abc.abstractmethod
    def evaluate(self, t: float) -> FloatArray:
        """Desired force at time ``t``.

        Args:
            t: Time [s], finite.

        Returns:
            numpy.ndarray: Force [N], a new array of shape ``(dim,)``.
        """

    def __call__(self, t: float) -> FloatArray:
        """Same as :meth:`evaluate`."""
        return self.evaluate(t)

    def to_native(self) -> Any:
        """The native engine's twin of this profile, or None (a profile written in Python)."""
        return None

    def sample(self, t: npt.ArrayLike) -> FloatArray:
        """Evaluate at many times; returns shape ``(len(t), dim)`` [N]."""
        times = _times(t)
        out = np.empty((times.size, self._dim))
        for i, ti in enumerate(times):
            out[i] = self.evaluate(float(ti))
        return out


class ConstantForce(ForceProfile):
    """Constant desired force.

    Args:
        f: Force [N], shape ``(dim,)``.
    """

    def __init__(self, f: npt.ArrayLike) -> None:
        self._f = _vector("f", f)
        super().__init__(self._f.size)

    @property
    def f(self) -> FloatArray:
        """The force [N] (read-only)."""
        return self._f

    def evaluate(self, t: float) -> FloatArray:
        """Desired force at ``t`` [s]: ``f`` [N]."""
        check_finite("t", t, "s")
        return self._f.copy()

    def to_native(self) -> Any:
        """The native twin (``fbmm._engine.ConstantForce``)."""
        return _native().ConstantForce(self._f)

    def __repr__(self) -> str:
        return f"ConstantForce(f={self._f.tolist()})"


class ForceRamp(ForceProfile):
    """Smooth (minimum-jerk shaped) change of the desired force from ``f0`` at ``t0`` to ``f1`` at ``t1``.

    ``f(t) = f0 + (f1 − f0)·h(τ)``, ``τ = (t − t0)/(t1 − t0)``, ``h = 10τ³ − 15τ⁴ + 6τ⁵``; ``f0`` before
    ``t0``, ``f1`` after ``t1``; ``f`` and its first two derivatives are continuous.

    Args:
        f0: Initial force [N], shape ``(dim,)``.
        f1: Final force [N], shape ``(dim,)``.
        t0: Start of the ramp [s].
        t1: End of the ramp [s], ``t1 > t0``.
    """

    def __init__(self, f0: npt.ArrayLike, f1: npt.ArrayLike, t0: float, t1: float) -> None:
        self._f0 = _vector("f0", f0)
        self._f1 = _vector("f1", f1, self._f0.size)
        self._t0 = check_finite("t0", t0, "s")
        self._t1 = check_finite("t1", t1, "s")
        if not self._t1 > self._t0:
            raise ParameterError("t1", t1, f"> t0 = {self._t0:g} [s]")
        super().__init__(self._f0.size)

    @property
    def f0(self) -> FloatArray:
        """Initial force [N] (read-only)."""
        return self._f0

    @property
    def f1(self) -> FloatArray:
        """Final force [N] (read-only)."""
        return self._f1

    @property
    def t0(self) -> float:
        """Start of the ramp [s]."""
        return self._t0

    @property
    def t1(self) -> float:
        """End of the ramp [s]."""
        return self._t1

    def evaluate(self, t: float) -> FloatArray:
        """Desired force at ``t`` [s] [N]."""
        t = check_finite("t", t, "s")
        h, _, _ = _quintic((t - self._t0) / (self._t1 - self._t0))
        return self._f0 + h * (self._f1 - self._f0)

    def to_native(self) -> Any:
        """The native twin (``fbmm._engine.ForceRamp``)."""
        return _native().ForceRamp(self._f0, self._f1, self._t0, self._t1)

    def __repr__(self) -> str:
        return f"ForceRamp(f0={self._f0.tolist()}, f1={self._f1.tolist()}, t0={self._t0:g}, t1={self._t1:g})"
