"""Seeded random small PWA systems, well-posed by construction, for differential tests of the
exact oracle: n = 2-4 states, m = 1-2 inputs, s = 2-3 modes, made like the paper's systems (a
free mode around the origin and elastic walls on the first coordinate that push on the second).

Each wall is continuous with the free mode on its contact plane (x1 = +-w): the wall's dynamics
are the free mode's plus -h k (x1 -+ w) on the second state. Defined only through the user-facing
interface (PwaSystem.from_continuous, MpcProblem.from_system), as a user would."""
import itertools

import numpy as np

from modemap import MpcProblem, Polytope, PwaSystem


def random_problem(seed: int) -> MpcProblem:
    rng = np.random.default_rng([seed, 2026])
    n = int(rng.integers(2, 5))
    m = int(rng.integers(1, 3))
    s = int(rng.integers(2, 4))
    N = int(rng.integers(5, 8)) if s == 2 else int(rng.integers(4, 6))
    h = 0.1
    # a random chain of integrators with random couplings (controllable for almost every draw)
    Ac = 0.3 * rng.standard_normal((n, n))
    for i in range(n - 1):
        Ac[i, i + 1] += 1.0
    Bc = rng.standard_normal((n, m))
    Bc[-1] += 1.0
    w = float(rng.uniform(0.1, 0.3))          # walls at x1 = +-w
    depth = float(rng.uniform(0.05, 0.15))    # how far a wall can be pressed in
    k = float(rng.uniform(20.0, 100.0))       # wall stiffness
    bound = float(rng.uniform(0.8, 1.5))      # |x_i| <= bound for the other states
    umax = float(rng.uniform(4.0, 8.0))
    lo = np.r_[-w, -bound * np.ones(n - 1), -umax * np.ones(m)]
    hi = np.r_[w, bound * np.ones(n - 1), umax * np.ones(m)]

    def box(x1lo, x1hi):
        a, b = lo.copy(), hi.copy()
        a[0], b[0] = x1lo, x1hi
        return Polytope.from_box(a, b)

    modes = [dict(name="free", A=Ac, B=Bc, c=np.zeros(n), domain=box(-w, w))]
    walls = [(+1.0, "right wall"), (-1.0, "left wall")][:s - 1]
    for side, name in walls:
        A = Ac.copy()
        A[1, 0] -= k                           # the wall pushes on the second state ...
        c = np.zeros(n)
        c[1] = k * side * w                    # ... in proportion to x1 - side w (continuous)
        dom = box(w, w + depth) if side > 0 else box(-w - depth, -w)
        modes.append(dict(name=name, A=A, B=Bc, c=c, domain=dom))
    sys_ = PwaSystem.from_continuous(modes, h, name=f"random{seed}")
    x_lo = np.r_[-w - depth * (s > 2), -bound * np.ones(n - 1)]
    x_hi = np.r_[w + depth, bound * np.ones(n - 1)]
    Q = np.diag(rng.uniform(0.5, 5.0, n))
    return MpcProblem.from_system(sys_, N=N, Q=Q, R=np.eye(m), sample_box=(x_lo, x_hi))


def enumerate_optimum(problem, x):
    """(cost, z) of problem (2) at x by solving the condensed QP of every one of the s^N
    sequences (the definition of (2)); (inf, None) when none is feasible."""
    from modemap.condensing import condense
    from modemap.qp import solve_condensed

    cache = problem.info.setdefault("_enumeration_qps", {})
    best, arg = np.inf, None
    for z in itertools.product(range(problem.system.n_modes), repeat=problem.N):
        qp = cache.get(z)
        if qp is None:
            qp = cache[z] = condense(problem, z)
        r = solve_condensed(qp, x)
        if r.solved and (arg is None or r.cost < best - 1e-12 * max(1.0, abs(best))):
            best, arg = r.cost, z
    return best, arg
