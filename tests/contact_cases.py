"""Shared contact cases of the linearisation tests (not a test module)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

import fbmm
from fbmm.forces import PlaneContact


def two_contacts(mus: tuple[float, float],
                 seed: int = 5) -> tuple[fbmm.Robot, np.ndarray, np.ndarray, list[PlaneContact]]:
    """The spatial robot with the EE 2 mm into a roof ``w`` and link3 2 mm into a wall ``s`` (friction ``mus``).

    Returns the robot, a state ``(q, v)`` near its static equilibrium with a random velocity, and the surfaces:
    two contacts with friction active at once, the joint solve's coupled case.
    """
    robot = fbmm.load_robot("spatial")
    model, data = robot.model, robot.model.createData()
    rng = np.random.default_rng(seed)
    q = pin.integrate(model, robot.static_equilibrium(robot.q0), 0.02 * rng.standard_normal(model.nv))
    v = 0.2 * rng.standard_normal(model.nv)
    pin.framesForwardKinematics(model, data, q)
    surfaces = []
    for name, frame, normal, mu in (("w", "ee", [0, 0, -1.0], mus[0]), ("s", "link3", [1.0, 0, 0], mus[1])):
        pos = data.oMf[model.getFrameId(frame)].translation
        surfaces.append(PlaneContact(pos + 0.002 * np.array(normal), normal, 2000.0, 5.0, mu, frame=frame, name=name))
    return robot, q, v, surfaces
