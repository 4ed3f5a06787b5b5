"""The planar humanoid (paper Section V-B) in a family of environments (issue 22,
docs/parametric.md): theta = (w, t), the wall's x position w in [0.45, 0.55] m (paper: 0.5) and
the table height offset t in [-0.05, 0.05] m (paper: 0); the left hand reaches x = 0.60.

Every domain row and every contact force is affine in (w, t) (``humanoid.regions``), so E_i and
the theta columns of the domains are the exact differences of the model at unit steps of w and t
(the rows are the same rows in the same order at every theta). A (left, right) region pair is a
mode when its domain over (x, u, theta) has an interior: nonempty for some theta."""
import numpy as np

from ..polytope import Polytope
from ..problem import MpcProblem
from ..pwa import PwaSystem
from . import humanoid

PARAMETER_NAMES = ("w: wall x [m]", "t: table height offset [m]")
PARAMETER_BOX = ([0.45, -0.05], [0.55, 0.05])
NOMINAL = [humanoid.WALL_X, humanoid.TABLE_Y]
REACH = 0.60


def system() -> PwaSystem:
    at = {key: humanoid.mode_dicts(humanoid.regions(w, t, REACH), keep_empty=True)
          for key, (w, t) in {"0": (0.0, 0.0), "w": (1.0, 0.0), "t": (0.0, 1.0)}.items()}
    lo, hi = (np.asarray(v, dtype=float) for v in PARAMETER_BOX)
    modes = []
    for m0, mw, mt in zip(at["0"], at["w"], at["t"]):
        D = m0["domain"]
        # b(theta) = b0 + G theta  <=>  [D_xu, -G] (x, u, theta) <= b0
        G = np.column_stack([mw["domain"].b - D.b, mt["domain"].b - D.b])
        assert np.array_equal(mw["domain"].A, D.A) and np.array_equal(mt["domain"].A, D.A)
        dom = Polytope(np.hstack([D.A, -G]), D.b)
        lifted = Polytope(np.vstack([dom.A, np.hstack([np.zeros((4, D.dim)),
                                                        np.vstack([np.eye(2), -np.eye(2)])])]),
                          np.concatenate([dom.b, hi, -lo]))
        if not lifted.is_full_dimensional():
            continue
        E = np.column_stack([mw["c"] - m0["c"], mt["c"] - m0["c"]])
        modes.append(dict(name=m0["name"], A=m0["A"], B=m0["B"], c=m0["c"], E=E, domain=dom))
    return PwaSystem.from_continuous(modes, humanoid.H, name="humanoid_env",
                                     allow_discontinuity=True, state_names=humanoid.STATE_NAMES,
                                     input_names=humanoid.INPUT_NAMES,
                                     parameter_names=PARAMETER_NAMES, parameter_box=PARAMETER_BOX,
                                     parameter_nominal=NOMINAL)


def fixed_problem(w: float, t: float, N: int = 10) -> MpcProblem:
    """The fixed humanoid with the wall at w and the table offset t (and the reach 0.60): the
    slice of ``problem`` at theta = (w, t)."""
    return humanoid.problem(N=N, wall_x=w, table_y=t, reach=REACH)


def problem(N: int = 10) -> MpcProblem:
    return MpcProblem.from_system(system(), N=N, Q=humanoid._cost_matrix(), R=np.eye(humanoid.N_U),
                                  sample_box=humanoid.SAMPLE_BOX, name="humanoid_env")


def draw(ax, x, u=None):
    """The humanoid at the state (x, w, t) with the wall and the table where theta puts them
    (humanoid.draw)."""
    x = np.asarray(x, dtype=float)
    return humanoid.draw(ax, x[:humanoid.N_X], u, wall_x=float(x[humanoid.N_X]),
                         table_y=float(x[humanoid.N_X + 1]))
