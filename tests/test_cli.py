"""The modemap command line: --json output, exit codes and error messages."""
import json
import subprocess
import sys

import pytest


def run(*args):
    p = subprocess.run([sys.executable, "-m", "modemap.cli", *args], capture_output=True, text=True,
                       timeout=300)
    return p.returncode, p.stdout, p.stderr


def test_solve_json_has_the_documented_fields():
    code, out, err = run("solve", "pendulum", "--x0", "0.095,0.3", "--json")
    assert code == 0, err
    obj = json.loads(out)
    assert obj["status"] == "optimal"
    assert obj["cost"] == pytest.approx(146.3005, rel=1e-4)
    assert obj["mode_sequence"] == [1, 1, 2, 2, 2, 2, 2, 2, 2, 2]
    assert len(obj["u"]) == 10 and len(obj["u"][0]) == 1
    assert len(obj["x"]) == 11 and len(obj["x"][0]) == 2
    assert obj["solve_time_s"] > 0


def test_solve_infeasible_state_exits_zero_with_status():
    code, out, _ = run("solve", "pendulum", "--x0", "0.12,1", "--json", "--formulation", "bigm")
    assert code == 0 and json.loads(out)["status"] == "infeasible"


@pytest.mark.parametrize("x0, message", [("0.1", "1 entries, the system has state dimension 2"),
                                         ("a,b", "comma-separated numbers"),
                                         ("nan,0", "NaN")])
def test_solve_bad_input_is_a_clear_error(x0, message):
    code, out, err = run("solve", "pendulum", "--x0", x0, "--json")
    assert code == 2 and out == "" and message in err


def test_unknown_system_is_a_clear_error():
    code, _, err = run("system", "quadrotor")
    assert code == 2 and "unknown system 'quadrotor'" in err


def test_system_json_reports_facets_and_gains():
    code, out, err = run("system", "pendulum", "--json")
    assert code == 0, err
    obj = json.loads(out)
    assert obj["n"] == 2 and obj["m"] == 1 and obj["n_modes"] == 2
    assert obj["terminal_set_facets"] == 45
    assert [md["domain_facets"] for md in obj["modes"]] == [6, 6]
    assert obj["K"][0][0] == pytest.approx(-19.74, abs=6e-3)


def test_user_system_file(tmp_path):
    f = tmp_path / "my_system.py"
    f.write_text(
        "import numpy as np\n"
        "from modemap import MpcProblem, Polytope, PwaSystem\n"
        "from modemap.pwa import Mode\n"
        "def problem():\n"
        "    d1 = Polytope.from_box([-2, -1], [1, 1]); d2 = Polytope.from_box([1, -1], [2, 1])\n"
        "    s = PwaSystem([Mode([[1.1]], [[1.0]], [0], d1), Mode([[0.6]], [[1.0]], [0.5], d2)])\n"
        "    return MpcProblem.from_system(s, N=4, Q=np.eye(1), R=np.eye(1))\n")
    code, out, err = run("solve", str(f), "--x0", "1.5", "--json")
    assert code == 0, err
    obj = json.loads(out)
    assert obj["status"] == "optimal" and obj["mode_sequence"][0] == 2
