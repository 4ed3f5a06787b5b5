"""Solving the condensed QP (4) in Python, with DAQP (dense dual active set, exact)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .condensing import CondensedQp

_DAQP_STATUS = {1: "solved", 2: "solved", -1: "infeasible", -2: "cycling", -3: "unbounded",
                -4: "max_iterations", -5: "nonconvex", -6: "overdetermined"}


@dataclass
class QpSolution:
    status: str            # "solved", "infeasible", or what went wrong
    u: Optional[np.ndarray]
    cost: float            # q_z(u, x), the full cost (2a); inf unless solved
    lam: Optional[np.ndarray] = None   # multipliers (>= 0) of the rows G u <= w + E x, if solved

    @property
    def solved(self):
        return self.status == "solved"


def solve_condensed(qp: CondensedQp, x) -> QpSolution:
    """min q_z(u, x) s.t. G u <= w + E x, exact to DAQP's tolerances."""
    import daqp

    x = np.asarray(x, dtype=float)
    bu = qp.rhs(x)
    bl = np.full_like(bu, -1e30)
    u, _, flag, info = daqp.solve(2.0 * qp.H, 2.0 * (qp.F @ x + qp.f), qp.G, bu, bl,
                               np.zeros(bu.size, dtype=np.int32))
    status = _DAQP_STATUS.get(int(flag), f"daqp_exitflag_{int(flag)}")
    if status != "solved" or not np.all(np.isfinite(u)):
        return QpSolution(status if status != "solved" else "nonfinite", None, np.inf)
    u = np.array(u)
    viol = float(np.max(qp.G @ u - bu, initial=0.0))
    if viol > 1e-6:
        return QpSolution("constraint_violation", None, np.inf)
    return QpSolution("solved", u, qp.cost(u, x), np.maximum(np.asarray(info["lam"], float), 0.0))
