"""Issue 25 item 4: a user's state and input names (with their units) travel with the map in its
metadata (no format change; both readers validate them: tests/hostile_maps.py) and label the
plots of it; a drawing function comes only from a system the user names (--system), never from
anything inside a map (a map whose metadata says "pendulum" is not drawn as the pendulum)."""
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import modemap
from modemap import plotting
from modemap.coverage import build_map
from modemap.map_file import read_map, write_map
from modemap.simulation import Trajectory

SYSTEM_FILE = '''
import numpy as np
import modemap

STATE_NAMES = ("p [m]", "v [m/s]")
DRAWN = []


def problem():
    box = lambda lo, hi: modemap.Polytope.from_box([lo, -1.5, -2.0], [hi, 1.5, 2.0])
    modes = [dict(name="free", A=[[0, 1], [0, 0]], B=[[0], [1]], domain=box(-0.2, 0.2)),
             dict(name="wall", A=[[0, 1], [-100, 0]], B=[[0], [1]], c=[0, 20], domain=box(0.2, 0.3))]
    system = modemap.PwaSystem.from_continuous(modes, 0.05, name="pendulum",
                                               state_names=STATE_NAMES, input_names=("F [N]",))
    return modemap.MpcProblem.from_system(system, N=4, Q=np.diag([10.0, 1.0]), R=np.eye(1),
                                          sample_box=([-0.2, -1.0], [0.3, 1.0]))


def draw(ax, x, u=None):
    DRAWN.append(float(x[0]))
    return ax.plot([0, x[0]], [0, 0], "k-")
'''


@pytest.fixture(scope="module")
def user(tmp_path_factory):
    """A user's system file (named "pendulum" on purpose) and a small map of it."""
    d = tmp_path_factory.mktemp("names")
    (d / "cart.py").write_text(SYSTEM_FILE)
    from modemap.systems import load_problem

    prob = load_problem(str(d / "cart.py"))
    write_map(build_map(prob, samples=200, seed=0).to_map(), d / "cart.modemap")
    return d


def _traj(T=8):
    X = np.column_stack([np.linspace(0.25, 0.0, T), np.linspace(0.3, 0.0, T)])
    return Trajectory(steps=np.arange(T), states=X, inputs=np.zeros((T, 1)),
                      modes=np.zeros(T, int), pushed=np.zeros(T, bool), sources=np.zeros(T, int),
                      latencies_us=np.full(T, np.nan))


def test_names_are_stored_in_the_metadata_and_read_back(user):
    m = read_map(user / "cart.modemap")
    assert m.metadata["state_names"] == ["p [m]", "v [m/s]"]
    assert m.metadata["input_names"] == ["F [N]"]
    assert tuple(m.problem.system.state_names) == ("p [m]", "v [m/s]")
    # the C++ reader accepts them too, and a plot of the map alone is labelled by them
    import modemap.core

    assert json.loads(modemap.core.load_map(str(user / "cart.modemap")).metadata_json)["state_names"]
    assert plotting.coordinate_names(m.problem.system, m.metadata) == (["p [m]", "v [m/s]"], ["F [N]"])
    info = plotting.animate_log(_traj(), user / "a.gif", mmap=m, max_frames=4)
    assert info["state_names"] == ["p [m]", "v [m/s]"]


def test_a_map_that_says_pendulum_is_not_drawn_as_the_pendulum(user):
    """The map's metadata names the system "pendulum": without --system there is no drawing
    (the state against time instead), with --system FILE the file's own draw() runs."""
    m = read_map(user / "cart.modemap")
    assert m.metadata["system"] == "pendulum"
    info = plotting.animate_log(_traj(), user / "b.gif", mmap=m, max_frames=4)
    assert info["system_drawn"] is False
    from modemap.demo import _animate

    from modemap.progress import Phases

    out = io.StringIO()
    info = _animate(_traj(), user / "c.gif", user / "cart.modemap", 0.05, "t",
                    system_spec=str(user / "cart.py"),
                    phases=Phases(prog="modemap animation", stream=out, tty=True))
    assert info["system_drawn"] is True
    # the progress of the frames (item 5): a bar on a terminal, up to all frames written
    assert "modemap animation: frames" in out.getvalue() and "8/8 frames (100 %)" in out.getvalue(), out.getvalue()


def test_plot_animation_takes_the_drawing_from_system(user, tmp_path):
    """`modemap plot animation LOG --map M --system FILE` on a recorded LCM run: a GIF."""
    from modemap import lcm_loop

    log = tmp_path / "run.lcmlog"
    try:
        r = lcm_loop.run_loop(str(user / "cart.modemap"), [0.25, 0.3], 12, [], lockstep=True,
                              log_path=log)
    except lcm_loop.LcmUnavailable as e:
        pytest.skip(f"LCM unavailable: {e}")
    assert r["log"].states
    out = tmp_path / "run.gif"
    p = subprocess.run([sys.executable, "-m", "modemap.cli", "plot", "animation", str(log), "-o",
                        str(out), "--map", str(user / "cart.modemap"), "--system",
                        str(user / "cart.py"), "--period-ms", "50", "--max-frames", "5"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert out.is_file() and "frames" in p.stdout


@pytest.mark.parametrize("names,why", [(["q"], "must be 2 strings"),
                                       (["", "v"], "1 to 64 characters"),
                                       (["x" * 65, "v"], "1 to 64 characters")])
def test_names_that_a_map_could_not_carry_are_refused_by_the_system(names, why):
    box = modemap.Polytope.from_box([-1, -1, -1], [1, 1, 1])
    with pytest.raises(modemap.pwa.IllPosedSystemError, match=why):
        modemap.PwaSystem.from_continuous([dict(A=[[0, 1], [0, 0]], B=[[0], [1]], domain=box)],
                                          0.1, state_names=names)


def test_demo_success_rule_comes_from_the_system(user, tmp_path, monkeypatch, capsys):
    """`modemap demo FILE --map M --x0 ...` (no scenario): success is the final state in the map's
    terminal set X_g (summary success_rule says so); --tol D is the distance rule; the plot's
    title says there was no push (not "after the push")."""
    from modemap import demo, lcm_loop
    from modemap.cli import main

    m = read_map(user / "cart.modemap")
    Xg = m.problem.terminal_set
    rule_xg = "final state in the terminal set X_g of the map"
    assert demo._reached([0.0, 0.0], 0.0, None, {}, user / "cart.modemap") == (True, rule_xg)
    far = np.array([0.29, 0.0])
    assert not np.all(Xg.A @ far <= Xg.b)
    assert demo._reached(far.tolist(), 0.29, None, {}, user / "cart.modemap") == (False, rule_xg)
    assert demo._reached(far.tolist(), 0.29, 0.3, {}, user / "cart.modemap") == \
        (True, "final distance to the origin <= 0.3")
    assert demo._reached(far.tolist(), 0.29, None, demo.SCENARIOS["pendulum"], None) == \
        (False, f"final distance to the origin <= {demo.SUCCESS_NORM:g}")

    titles = []
    monkeypatch.setattr(demo, "plot_log", lambda *a, **k: titles.append(k["title"]))
    rc = main(["demo", str(user / "cart.py"), "--map", str(user / "cart.modemap"), "--x0",
               "0.25,0.3", "--steps", "60", "--lockstep", "--json", "--out-dir", str(tmp_path)])
    out = capsys.readouterr().out
    if rc == 2 and "LCM" in out:
        pytest.skip("LCM unavailable")
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["success_rule"] == rule_xg
    assert rc == (0 if summary["success"] else 1)
    assert titles and "no push, from x0 = [0.25, 0.3]" in titles[0] and "after the push" not in titles[0]
