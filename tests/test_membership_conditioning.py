"""Vertex-form membership is right on ill-conditioned legal regions (issue 26): one vertex far from
the others (1e2 .. 1e8 times the region's size, in random directions) or the whole region scaled
by up to 1e11 must not turn an inside point outside. Checked against an LP (HiGHS) in every
reader: modemap.core.in_hull and hull_nearest, the Python map (StoredSequence.contains), and the
C++ controller's candidates and step (its load-time prefilters included)."""
import numpy as np
import pytest
from scipy.optimize import linprog

from modemap import core
from modemap.map_file import ModeSequenceMap, StoredSequence, read_map, to_bytes
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def region():
    m = read_map(ROOT / "maps" / "humanoid.modemap")
    s = next(s for s in m.sequences if s.vertex_form)
    return m.problem, tuple(s.z), np.asarray(s.vertices, float)


def _lp_inside(V, x) -> bool:
    k = V.shape[0]
    r = linprog(np.zeros(k), A_eq=np.vstack([V.T, np.ones(k)]), b_eq=np.r_[x, 1.0],
                bounds=[(0, None)] * k, method="highs")
    return r.status == 0


def _one_region_map(problem, z, V):
    return ModeSequenceMap(problem, [StoredSequence(z, None, V)], {})


@pytest.mark.parametrize("magnitude", [1e2, 1e4, 3e4, 1e5, 1e6, 1e8])
def test_a_far_vertex_does_not_hide_an_inside_point(region, magnitude):
    problem, z, V0 = region
    n = V0.shape[1]
    x = V0.mean(axis=0)                          # inside conv(V0), hence inside any superset
    rng = np.random.default_rng(int(np.log10(magnitude) * 10))
    directions = [np.ones(n)] + [rng.standard_normal(n) for _ in range(5)]
    for d in directions:
        far = magnitude * np.sqrt(n) * d / np.linalg.norm(d)
        V = np.vstack([V0, far])
        assert _lp_inside(V, x)
        assert core.in_hull(V, x[None], 1e-9)[0], (magnitude, d)
        assert core.hull_nearest(V, x, 0.0)[0] <= 1e-9
        mmap = _one_region_map(problem, z, V)
        assert mmap.sequences[0].contains(x)
        ctl = core.Controller(core.parse_map(to_bytes(mmap)))
        assert ctl.candidates(x) == [0]
        assert ctl.step(x)["n_candidates"] == 1
    # and a point outside the original region, beyond the far vertex's reach, stays outside
    out = V0.max(axis=0) + 0.5 * (V0.max(axis=0) - V0.min(axis=0))
    V = np.vstack([V0, magnitude * np.sqrt(n) * np.ones(n) / np.linalg.norm(np.ones(n))])
    assert core.in_hull(V, out[None], 1e-9)[0] == _lp_inside(V, out)


@pytest.mark.parametrize("scale", [1e3, 1e6, 1e9, 1e11])
def test_a_scaled_region_keeps_its_inside_points(region, scale):
    _, _, V0 = region
    x = V0.mean(axis=0)
    assert core.in_hull(V0 * scale, (x * scale)[None], 1e-9)[0]
    # a point a tenth of the region's width outside along a coordinate stays outside at any scale
    width = V0.max(axis=0) - V0.min(axis=0)
    out = x.copy()
    out[0] = V0[:, 0].max() + 0.1 * width[0]
    assert not core.in_hull(V0 * scale, (out * scale)[None], 1e-9)[0]


def test_points_just_outside_a_simplex_face_are_outside():
    """The tolerance is not loosened by the rounding floor at unit scale: 1e-8 outside a face of
    a unit simplex is outside at tol = 1e-9, 1e-10 outside is inside at tol = 1e-9."""
    rng = np.random.default_rng(3)
    for n in (2, 5, 8):
        V = np.vstack([np.zeros(n), np.eye(n)])
        normal = np.ones(n) / np.sqrt(n)
        centre = np.ones(n) / n                  # the centre of the face x1 + ... + xn = 1
        for _ in range(5):
            w = rng.dirichlet(np.ones(n))        # a point of that face
            assert not core.in_hull(V, (w + 1e-8 * normal)[None], 1e-9)[0]
            assert core.in_hull(V, (w + 1e-10 * normal)[None], 1e-9)[0]
        assert core.in_hull(V, centre[None], 1e-9)[0]
