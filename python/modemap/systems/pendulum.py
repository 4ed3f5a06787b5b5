"""Inverted pendulum with an elastic wall (paper Section V-A; docs: shared systems.md section 1)."""
import numpy as np

from ..polytope import Polytope
from ..problem import MpcProblem
from ..pwa import PwaSystem

MASS, LENGTH, GRAVITY = 1.0, 1.0, 10.0
WALL_STIFFNESS, WALL_ANGLE, H = 1000.0, 0.1, 0.01
Q_MAX, QDOT_MAX, TORQUE_MAX, Q_MIN = 0.12, 1.0, 4.0, -0.12


def system() -> PwaSystem:
    inertia = MASS * LENGTH ** 2
    B = [[0.0], [1.0 / inertia]]
    free = Polytope.from_box([Q_MIN, -QDOT_MAX, -TORQUE_MAX], [WALL_ANGLE, QDOT_MAX, TORQUE_MAX])
    contact = Polytope.from_box([WALL_ANGLE, -QDOT_MAX, -TORQUE_MAX], [Q_MAX, QDOT_MAX, TORQUE_MAX])
    modes = [
        dict(name="free", A=[[0, 1], [GRAVITY / LENGTH, 0]], B=B, c=[0, 0], domain=free),
        dict(name="wall", A=[[0, 1], [GRAVITY / LENGTH - WALL_STIFFNESS / inertia, 0]], B=B,
             c=[0, WALL_STIFFNESS * WALL_ANGLE / inertia], domain=contact),
    ]
    return PwaSystem.from_continuous(modes, H, name="pendulum")


def problem() -> MpcProblem:
    return MpcProblem.from_system(system(), N=10, Q=np.eye(2), R=np.eye(1),
                                  sample_box=([Q_MIN, -QDOT_MAX], [Q_MAX, QDOT_MAX]), name="pendulum")


#: Closed-loop test states of the paper's Fig. 6.
FIG6_STATES = [np.array([0.095, -0.5 + 0.05 * i]) for i in range(17)]
