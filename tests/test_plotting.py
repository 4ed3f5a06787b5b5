"""Figures a user reads: names and units, the mode domains, the overlap panel, the log plot and
the closed-loop animation (python/modemap/plotting.py)."""
import os
from pathlib import Path

import numpy as np
import pytest

from modemap import plotting
from modemap.map_file import read_map

ROOT = Path(__file__).resolve().parents[1]
PENDULUM_MAP = Path(os.environ.get("MODEMAP_TEST_PENDULUM_MAP", ROOT / "maps" / "pendulum.modemap"))


@pytest.fixture(scope="module")
def pmap():
    if not PENDULUM_MAP.is_file():
        pytest.skip(f"no pendulum map at {PENDULUM_MAP}")
    return read_map(PENDULUM_MAP)


def test_names_and_units_of_a_map_file(pmap):
    # A map file does not carry the names: they come from the built-in system of its name.
    xs, us = plotting.coordinate_names(pmap.problem.system, pmap.metadata)
    assert xs == ["q [rad]", "qdot [rad/s]"] and us == ["tau [N m]"]


def test_names_of_an_unknown_system_default_to_x_u(pmap):
    import copy

    sys2 = copy.copy(pmap.problem.system)
    sys2.name = "my_robot"
    assert plotting.coordinate_names(sys2, {}) == (["x1", "x2"], ["u1"])
    assert plotting.coordinate_names(sys2, {"state_names": ["a [m]", "b [m/s]"]})[0] == ["a [m]", "b [m/s]"]


def test_state_names_are_checked():
    from modemap.pwa import IllPosedSystemError
    from modemap.systems import pendulum

    with pytest.raises(IllPosedSystemError, match="state_names must be 2 strings"):
        from modemap.pwa import PwaSystem

        PwaSystem(pendulum.system().modes, name="p", state_names=("q [rad]",))


def test_mode_string():
    assert plotting.mode_string((1, 1, 0, 0, 0)) == "2x2 1x3"
    assert plotting.mode_string((0,) * 10) == "1x10"


def test_domain_shadow_of_the_pendulum_modes(pmap):
    """free: q in [-0.12, 0.1], wall: q in [0.1, 0.12], both qdot in [-1, 1] (u eliminated)."""
    free, wall = pmap.problem.system.modes
    for md, (q0, q1) in ((free, (-0.12, 0.1)), (wall, (0.1, 0.12))):
        V = plotting.domain_polygon(md)
        assert V is not None and len(V) == 4
        np.testing.assert_allclose([V[:, 0].min(), V[:, 0].max(), V[:, 1].min(), V[:, 1].max()],
                                   [q0, q1, -1.0, 1.0], atol=1e-7)


def test_coverage_plot_overlap_panel(pmap, tmp_path):
    info = plotting.plot_coverage(pmap, tmp_path / "c.png")
    assert (tmp_path / "c.png").stat().st_size > 20000
    assert info["sequences"] == info["drawn"] == len(pmap.sequences)
    assert info["mode_numbering"] == "1-based"
    # The zoom box lies in the sample box, and the count it reports is real: some state in the
    # box is in max_overlap regions, none in more.
    x0, x1, y0, y1 = info["overlap_box"]
    assert -0.12 <= x0 < x1 <= 0.12 and -1 <= y0 < y1 <= 1
    rng = np.random.default_rng(0)
    P = np.column_stack([rng.uniform(x0, x1, 20000), rng.uniform(y0, y1, 20000)])
    counts = sum(np.all(P @ s.region.A.T <= s.region.b + 1e-12, axis=1).astype(int) for s in pmap.sequences)
    # (a grid can miss a thin sliver: at most one less than the sampled maximum, never more)
    assert counts.max() - 1 <= info["max_overlap"] <= counts.max()
    assert info["max_overlap"] >= 2
    # The pendulum's overlap is at the wall (q = 0.1).
    assert x0 <= 0.1 <= x1


def test_coverage_plot_of_a_vertex_form_map(pmap, tmp_path):
    """A vertex-form map (conv(vertices); the pendulum's regions are these hulls) draws the same
    polygons and the same overlap count as the halfspace map."""
    pytest.importorskip("modemap.core")
    from modemap.map_file import with_vertex_form

    vmap = with_vertex_form(pmap)
    for s, v in zip(pmap.sequences, vmap.sequences):
        P = plotting.polygon_2d(*plotting.region_halfspaces(s))
        Q = plotting.polygon_2d(*plotting.region_halfspaces(v))
        area = plotting._polygon_area
        assert area(P) > 0 and abs(area(P) - area(Q)) <= 1e-6 * area(P) + 1e-9
        np.testing.assert_allclose(P.mean(axis=0), Q.mean(axis=0), atol=1e-6)
    a = plotting.plot_coverage(pmap, tmp_path / "h.png")
    b = plotting.plot_coverage(vmap, tmp_path / "v.png")
    assert b["drawn"] == a["drawn"] == len(pmap.sequences)
    assert b["max_overlap"] == a["max_overlap"] and b["overlap_box"] == pytest.approx(a["overlap_box"])


def test_vertex_form_slice_in_3d():
    """n > 2: the slice of conv(vertices) through ``at`` traced by support LPs: for the cube
    [-1, 1]^3 every slice x3 = c (|c| < 1) is the square [-1, 1]^2; outside, nothing."""
    import itertools

    from modemap.map_file import StoredSequence

    cube = StoredSequence((0,), None, np.array(list(itertools.product((-1.0, 1.0), repeat=3))))
    for c in (0.0, 0.5, -0.9):
        D, d = plotting.region_halfspaces(cube, (0, 1), np.array([0.0, 0.0, c]))
        V = plotting.polygon_2d(D, d, (0, 1), np.array([0.0, 0.0, c]))
        np.testing.assert_allclose(sorted(map(tuple, np.round(V, 9))),
                                   [(-1, -1), (-1, 1), (1, -1), (1, 1)], atol=1e-7)
    assert plotting.region_halfspaces(cube, (0, 1), np.array([0.0, 0.0, 1.5])) is None
    # an octahedron's slice at x3 = 0.5 is the diamond |x1| + |x2| <= 0.5
    octa = StoredSequence((0,), None, np.vstack([np.eye(3), -np.eye(3)]))
    D, d = plotting.region_halfspaces(octa, (0, 1), np.array([0.0, 0.0, 0.5]))
    V = plotting.polygon_2d(D, d, (0, 1), np.array([0.0, 0.0, 0.5]))
    assert len(V) == 4
    np.testing.assert_allclose(np.abs(V).sum(axis=1), 0.5, atol=1e-7)


def _demo_log(tmp_path):
    from modemap import lcm_loop

    if not PENDULUM_MAP.is_file():
        pytest.skip(f"no pendulum map at {PENDULUM_MAP}")
    try:
        r = lcm_loop.run_loop(str(PENDULUM_MAP), [0.095, 0.3], 60, pushes=[(20, [0.0, 0.7])],
                              lockstep=True)
    except lcm_loop.LcmUnavailable as e:
        pytest.skip(f"LCM unavailable: {e}")
    return r["log"]


def test_log_plot_and_animation(pmap, tmp_path):
    log = _demo_log(tmp_path)
    png = plotting.plot_log(log, tmp_path / "log.png", system=pmap.problem.system,
                            metadata=pmap.metadata)
    assert Path(png).stat().st_size > 20000
    info = plotting.animate_log(log, tmp_path / "run.gif", mmap=pmap, max_frames=8, fps=10)
    from PIL import Image

    with Image.open(tmp_path / "run.gif") as im:
        assert im.format == "GIF" and im.n_frames == info["frames"]
        assert im.size[0] >= 800
    # 61 states, every 8th, plus the last one.
    assert info["stride"] == 8 and info["frames"] == 9
    with pytest.raises(ValueError, match="two different coordinates"):
        plotting.animate_log(log, tmp_path / "x.gif", mmap=pmap, dims=(0, 0))


def test_a_slice_that_highs_cannot_decide_is_not_drawn_and_not_a_traceback(monkeypatch):
    """`plot coverage maps/humanoid.modemap` ended in an LpError traceback: a slice at the edge of
    a vertex-form region's range where HiGHS answers "unknown". Such a slice is not drawn."""
    from modemap import polytope
    from modemap.map_file import StoredSequence
    from modemap.plotting import region_halfspaces

    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    seq = StoredSequence((0,), None, V)
    D, d = region_halfspaces(seq, (0, 1), at=np.array([0, 0, 0.5]))
    assert D.shape[1] == 3 and np.all(D[:, 2] == 0)
    assert np.all(D @ np.array([0.1, 0.1, 0.5]) <= d + 1e-12)        # a point of the slice
    assert np.any(D @ np.array([0.6, 0.1, 0.5]) > d)                 # beyond x1 + x2 = 0.5

    def unknown(*args, **kwargs):
        raise polytope.LpError("HiGHS failed (status 4): model_status is Unknown")

    monkeypatch.setattr(polytope, "solve_lp", unknown)
    assert region_halfspaces(seq, (0, 1), at=np.array([0, 0, 0.5])) is None


def test_a_figure_that_cannot_be_written_leaves_no_truncated_file(tmp_path, monkeypatch):
    """A full disk while the PNG is written (ENOSPC) leaves the previous file as it was, no
    0-byte PNG and no temporary file; the error names the path and the reason."""
    import errno

    import matplotlib.figure

    from modemap import plotting

    out = tmp_path / "coverage.png"
    plotting.plot_coverage(read_map(PENDULUM_MAP), out)
    before = out.read_bytes()
    assert before[:8] == b"\x89PNG\r\n\x1a\n"
    real = matplotlib.figure.Figure.savefig

    def full(self, fname, *args, **kwargs):
        fname.write(b"\x89PNG partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", full)
    with pytest.raises(OSError) as e:
        plotting.plot_coverage(read_map(PENDULUM_MAP), out)
    assert str(out) in str(e.value) and "No space left" in str(e.value)
    assert out.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["coverage.png"]
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", real)
    fresh = tmp_path / "new.png"
    plotting.plot_coverage(read_map(PENDULUM_MAP), fresh)
    assert fresh.stat().st_mode & 0o777 == 0o666 & ~_umask()


def _umask() -> int:
    import os

    m = os.umask(0)
    os.umask(m)
    return m


def test_a_trajectory_of_the_simulation_layer_plots_without_lcm(pmap, tmp_path):
    """modemap.simulation.Trajectory is what the plots take (a recorded LCM run gives one through
    LoopLog.trajectory()): a closed loop stepped in Python plots and animates the same way."""
    from PIL import Image

    from modemap.simulation import Trajectory

    T = 12
    X = np.column_stack([np.linspace(0.09, 0.0, T), np.linspace(0.3, 0.0, T)])
    traj = Trajectory(steps=np.arange(T), states=X, inputs=np.zeros((T, 1)),
                      modes=np.r_[np.zeros(T - 1, int), -1], pushed=np.zeros(T, bool),
                      sources=np.zeros(T, int), latencies_us=np.full(T, np.nan))
    steps, X2, *_ = traj                                  # still a tuple
    assert np.array_equal(steps, np.arange(T)) and X2 is X and traj.trajectory() is traj
    png = plotting.plot_log(traj, tmp_path / "traj.png", system=pmap.problem.system)
    with Image.open(png) as im:
        assert im.size == (1045, 770)                     # 9.5 x 7 in at 110 dpi
    info = plotting.animate_log(traj, tmp_path / "traj.gif", mmap=pmap, max_frames=4, fps=10)
    assert info["frames"] == 5 and info["stride"] == 3   # 12 states, every 3rd, plus the last
