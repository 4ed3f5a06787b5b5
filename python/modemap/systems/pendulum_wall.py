"""The paper's pendulum (Section V-A) with the wall angle as an environment parameter
(issue 22, docs/parametric.md): d in [0.07, 0.11] rad (the paper's wall is at 0.1; the angle limit
stays 0.12). The contact force k (q - d) makes the wall mode affine in d: E = [0; k / (m l^2)]."""
import numpy as np

from ..polytope import Polytope
from ..problem import MpcProblem
from ..pwa import PwaSystem
from . import pendulum
from .pendulum import (GRAVITY, H, INPUT_NAMES, LENGTH, MASS, Q_MAX, Q_MIN, QDOT_MAX,
                       STATE_NAMES, TORQUE_MAX, WALL_ANGLE, WALL_STIFFNESS)

WALL_ANGLE_BOX = (0.07, 0.11)
PARAMETER_NAMES = ("d [rad]",)   # the wall's angle from the upright


def system() -> PwaSystem:
    inertia = MASS * LENGTH ** 2
    B = [[0.0], [1.0 / inertia]]
    # domains over (q, qdot, tau, d): free where q <= d, wall where q >= d
    box = Polytope.from_box([Q_MIN, -QDOT_MAX, -TORQUE_MAX, WALL_ANGLE_BOX[0]],
                            [Q_MAX, QDOT_MAX, TORQUE_MAX, WALL_ANGLE_BOX[1]])
    side = np.array([[1.0, 0.0, 0.0, -1.0]])
    free = Polytope(np.vstack([box.A, side]), np.concatenate([box.b, [0.0]]))
    wall = Polytope(np.vstack([box.A, -side]), np.concatenate([box.b, [0.0]]))
    modes = [
        dict(name="free", A=[[0, 1], [GRAVITY / LENGTH, 0]], B=B, c=[0, 0], E=[[0.0], [0.0]],
             domain=free),
        dict(name="wall", A=[[0, 1], [GRAVITY / LENGTH - WALL_STIFFNESS / inertia, 0]], B=B,
             c=[0, 0], E=[[0.0], [WALL_STIFFNESS / inertia]], domain=wall),
    ]
    return PwaSystem.from_continuous(modes, H, name="pendulum_wall", state_names=STATE_NAMES,
                                     input_names=INPUT_NAMES, parameter_names=PARAMETER_NAMES,
                                     parameter_box=WALL_ANGLE_BOX, parameter_nominal=[WALL_ANGLE])


def problem() -> MpcProblem:
    return MpcProblem.from_system(system(), N=10, Q=np.eye(2), R=np.eye(1),
                                  sample_box=([Q_MIN, -QDOT_MAX], [Q_MAX, QDOT_MAX]),
                                  name="pendulum_wall")


def draw(ax, x, u=None):
    """The pendulum at the state (q, qdot, d) with the wall at the angle d (pendulum.draw)."""
    x = np.asarray(x, dtype=float)
    return pendulum.draw(ax, x[:2], u, wall_angle=float(x[2]))
