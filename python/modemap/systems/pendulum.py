"""Inverted pendulum with an elastic wall (paper Section V-A; docs: shared systems.md section 1)."""
import numpy as np

from ..polytope import Polytope
from ..problem import MpcProblem
from ..pwa import PwaSystem

MASS, LENGTH, GRAVITY = 1.0, 1.0, 10.0
WALL_STIFFNESS, WALL_ANGLE, H = 1000.0, 0.1, 0.01
Q_MAX, QDOT_MAX, TORQUE_MAX, Q_MIN = 0.12, 1.0, 4.0, -0.12
STATE_NAMES = ("q [rad]", "qdot [rad/s]")   # angle from the upright, positive towards the wall
INPUT_NAMES = ("tau [N m]",)


def system(wall_angle: float = WALL_ANGLE) -> PwaSystem:
    """The pendulum with its wall at angle ``wall_angle`` (rad; the paper's 0.1)."""
    inertia = MASS * LENGTH ** 2
    B = [[0.0], [1.0 / inertia]]
    free = Polytope.from_box([Q_MIN, -QDOT_MAX, -TORQUE_MAX], [wall_angle, QDOT_MAX, TORQUE_MAX])
    contact = Polytope.from_box([wall_angle, -QDOT_MAX, -TORQUE_MAX], [Q_MAX, QDOT_MAX, TORQUE_MAX])
    modes = [
        dict(name="free", A=[[0, 1], [GRAVITY / LENGTH, 0]], B=B, c=[0, 0], domain=free),
        dict(name="wall", A=[[0, 1], [GRAVITY / LENGTH - WALL_STIFFNESS / inertia, 0]], B=B,
             c=[0, WALL_STIFFNESS * wall_angle / inertia], domain=contact),
    ]
    return PwaSystem.from_continuous(modes, H, name="pendulum", state_names=STATE_NAMES,
                                     input_names=INPUT_NAMES)


def problem(wall_angle: float = WALL_ANGLE) -> MpcProblem:
    return MpcProblem.from_system(system(wall_angle), N=10, Q=np.eye(2), R=np.eye(1),
                                  sample_box=([Q_MIN, -QDOT_MAX], [Q_MAX, QDOT_MAX]), name="pendulum")


#: Closed-loop test states of the paper's Fig. 6.
FIG6_STATES = [np.array([0.095, -0.5 + 0.05 * i]) for i in range(17)]


def draw(ax, x, u=None, wall_angle: float = WALL_ANGLE):
    """The pendulum at state x on matplotlib axes ``ax`` (modemap plot animation): the upper part
    of the rod and the bob, and the wall the tip touches at q = WALL_ANGLE (a vertical surface
    at horizontal distance LENGTH sin(WALL_ANGLE) from the pivot; ``wall_angle``: where
    pendulum_wall's theta puts it)."""
    q = float(x[0])
    tip = LENGTH * np.array([np.sin(q), np.cos(q)])
    xw = LENGTH * np.sin(wall_angle)
    artists = [ax.fill_between([xw, xw + 0.06], 0.75, 1.1, color="0.8", hatch="///", ec="0.4", lw=0),
               ax.plot([xw, xw], [0.75, 1.1], color="0.3", lw=2)[0],
               ax.plot([0, tip[0]], [0, tip[1]], color="tab:blue", lw=3)[0],
               ax.plot(*tip, "o", color="tab:blue", ms=7)[0],
               ax.plot([0, 0], [0.75, 1.1], color="0.6", lw=0.8, ls=":")[0]]
    if u is not None and np.isfinite(u[0]) and abs(u[0]) > 1e-9:  # the torque as an arrow at the bob
        d = 0.02 * float(u[0]) * np.array([np.cos(q), -np.sin(q)])
        artists.append(ax.annotate("", tip + d, tip, arrowprops=dict(arrowstyle="->", color="tab:red")))
    ax.set_xlim(-0.2, 0.2)
    ax.set_ylim(0.75, 1.1)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_xlabel("tip of the pendulum (pivot 1 m below); red: torque")
    return artists
