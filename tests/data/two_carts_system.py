"""Two carts on a rail coupled by a spring, each facing an elastic wall: 4 states, 2 inputs and 3
modes (no contact, left cart on its wall, right cart on its wall). Not one of the paper's systems:
it exercises the exact oracle on a system defined only through the user-facing interface."""
import numpy as np
from modemap import MpcProblem, Polytope, PwaSystem

K_SPRING, K_WALL, WALL, H = 2.0, 80.0, 0.15, 0.05


def problem():
    # x = (p1, p2, v1, v2); u = (f1, f2); the left cart's wall at p1 = -WALL, the right's at +WALL
    lo = [-WALL - 0.08, -WALL, -1.0, -1.0, -3.0, -3.0]
    hi = [WALL, WALL + 0.08, 1.0, 1.0, 3.0, 3.0]

    def dom(p1lo, p1hi, p2lo, p2hi):
        return Polytope.from_box([p1lo, p2lo] + lo[2:], [p1hi, p2hi] + hi[2:])

    A_free = np.array([[0, 0, 1, 0], [0, 0, 0, 1],
                       [-K_SPRING, K_SPRING, 0, 0], [K_SPRING, -K_SPRING, 0, 0]], dtype=float)
    B = np.array([[0, 0], [0, 0], [1, 0], [0, 1]], dtype=float)
    A_left = A_free.copy()
    A_left[2, 0] -= K_WALL
    A_right = A_free.copy()
    A_right[3, 1] -= K_WALL
    modes = [
        dict(name="free", A=A_free, B=B, c=[0, 0, 0, 0], domain=dom(-WALL, WALL, -WALL, WALL)),
        dict(name="left wall", A=A_left, B=B, c=[0, 0, -K_WALL * WALL, 0],
             domain=dom(-WALL - 0.08, -WALL, -WALL, WALL)),
        dict(name="right wall", A=A_right, B=B, c=[0, 0, 0, K_WALL * WALL],
             domain=dom(-WALL, WALL, WALL, WALL + 0.08)),
    ]
    sys_ = PwaSystem.from_continuous(modes, H, name="two_carts")
    return MpcProblem.from_system(sys_, N=6, Q=np.diag([20.0, 20.0, 1.0, 1.0]), R=np.eye(2),
                                  sample_box=(lo[:4], hi[:4]))
