"""Cart between two elastic walls: 3 modes, 2 inputs (force, and a small direct velocity input)."""
import numpy as np
from modemap import MpcProblem, Polytope, PwaSystem

K_WALL, D, H = 100.0, 0.2, 0.05

def problem():
    lo_u, hi_u = [-2, -1], [2, 1]
    def dom(xlo, xhi):
        return Polytope.from_box([xlo, -1.5] + lo_u, [xhi, 1.5] + hi_u)
    B = [[0, 0.5], [1, 0]]
    modes = [
        dict(name="free", A=[[0, 1], [0, 0]], B=B, c=[0, 0], domain=dom(-D, D)),
        dict(name="right", A=[[0, 1], [-K_WALL, 0]], B=B, c=[0, K_WALL * D], domain=dom(D, D + 0.1)),
        dict(name="left", A=[[0, 1], [-K_WALL, 0]], B=B, c=[0, -K_WALL * D], domain=dom(-D - 0.1, -D)),
    ]
    sys_ = PwaSystem.from_continuous(modes, H, name="cart")
    return MpcProblem.from_system(sys_, N=6, Q=np.diag([10.0, 1.0]), R=np.diag([1.0, 5.0]),
                                  sample_box=([-D - 0.1, -1.5], [D + 0.1, 1.5]))
