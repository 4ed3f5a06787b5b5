"""modemap.core.hull_upper_bound (cpp/src/convex_envelope.cpp): the convex envelope of vertex
values at a point, the upper bound of the controller's interval order, against scipy's LP."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from modemap import core


def _lp(V, c, x):
    """min c'w s.t. V'w = x, 1'w = 1, w >= 0 (HiGHS); inf if infeasible."""
    ok = np.isfinite(c)
    A = np.vstack([V[ok].T, np.ones(ok.sum())])
    r = linprog(c[ok], A_eq=A, b_eq=np.r_[x, 1.0], bounds=(0, None), method="highs")
    return r.fun if r.status == 0 else np.inf


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8, 9])
def test_envelope_equals_the_lp_and_bounds_a_convex_function(n):
    rng = np.random.default_rng(n)
    checked = 0
    for trial in range(15):
        k = int(rng.integers(n + 2, 12 * (n + 1)))
        V = rng.normal(size=(k, n)) * rng.uniform(0.1, 3.0, size=n)
        M = rng.normal(size=(n, n))
        f = lambda y: float(y @ (M.T @ M) @ y + rng_lin @ y)  # convex
        rng_lin = rng.normal(size=n)
        c = np.array([f(v) for v in V])
        for _ in range(5):
            x = rng.dirichlet(np.full(k, 0.5)) @ V
            u = core.hull_upper_bound(V, c, x, 1e-9)
            opt = _lp(V, c, x)
            assert np.isfinite(u) and np.isfinite(opt)
            assert u >= opt - 1e-8 * (1 + abs(opt))                  # never below the envelope
            assert u <= opt + 1e-7 * (1 + abs(opt)), (trial, u, opt)  # and reaches it
            assert f(x) <= u + 1e-8 * (1 + abs(u))                   # an upper bound of f
            corral = core.hull_upper_bound(V, c, x, 1e-9, 0)         # no pivot: the corral's value
            inside, S, w = core.hull_weights(V, x, 1e-9)
            assert inside and corral == pytest.approx(float(w @ c[S]), rel=1e-12, abs=1e-12)
            assert corral >= u - 1e-12 * (1 + abs(u))
            checked += 1
    assert checked == 75


def test_outside_degenerate_and_unsolved_vertices():
    rng = np.random.default_rng(3)
    V = rng.normal(size=(30, 4))
    c = (V ** 2).sum(1)
    far = V.max(0) + 1.0
    assert core.hull_upper_bound(V, c, far, 1e-9) == np.inf         # outside the hull
    # duplicated vertices, and a flat hull (a 2-D set in 3-D): finite, at or above the LP
    D = np.vstack([V, V[:10]])
    x = V[:5].mean(0)
    assert core.hull_upper_bound(D, np.r_[c, c[:10]], x, 1e-9) == pytest.approx(_lp(V, c, x), rel=1e-7)
    P = np.c_[rng.normal(size=(20, 2)), np.zeros(20)]
    cp = (P ** 2).sum(1)
    xp = P[:6].mean(0)
    u = core.hull_upper_bound(P, cp, xp, 1e-9)
    assert np.isfinite(u) and u >= _lp(P, cp, xp) - 1e-9
    # vertices whose QP was not solved (inf) are priced out where the others give x
    cinf = c.copy()
    cinf[:5] = np.inf
    x = V[5:].mean(0)
    assert core.hull_upper_bound(V, cinf, x, 1e-9) == pytest.approx(_lp(V, cinf, x), rel=1e-7)
    # bad arguments name what is wrong
    with pytest.raises(ValueError, match="values for"):
        core.hull_upper_bound(V, c[:-1], x, 1e-9)
    with pytest.raises(ValueError, match="non-finite point"):
        core.hull_upper_bound(V, c, np.full(4, np.nan), 1e-9)
