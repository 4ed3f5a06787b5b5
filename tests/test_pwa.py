"""PwaSystem validation: each ill-posed system is refused with a message naming the fault."""
import numpy as np
import pytest

from modemap import IllPosedSystemError, MpcProblem, Polytope, PwaSystem
from modemap.pwa import Mode


def box(lo, hi):
    return Polytope.from_box(lo, hi)


def two_mode(A2=None, c2=None, dom1=None, dom2=None, A1=None, B=None, c1=None):
    """A scalar system with a wall at x = 1 (like the pendulum), continuous by default."""
    A1 = np.array([[1.1]]) if A1 is None else A1
    B = np.array([[1.0]]) if B is None else B
    A2 = np.array([[0.6]]) if A2 is None else A2
    c2 = np.array([0.5]) if c2 is None else c2  # 1.1 x = 0.6 x + 0.5 at x = 1
    c1 = np.zeros(1) if c1 is None else c1
    dom1 = box([-2, -1], [1, 1]) if dom1 is None else dom1
    dom2 = box([1, -1], [2, 1]) if dom2 is None else dom2
    return [Mode(A1, B, c1, dom1, "free"), Mode(A2, B, c2, dom2, "contact")]


def test_well_posed_system_is_accepted_and_steps():
    sys_ = PwaSystem(two_mode())
    x, mode = sys_.step(np.array([1.5]), np.array([0.0]))
    assert mode == 1 and x[0] == pytest.approx(0.6 * 1.5 + 0.5)
    with pytest.raises(ValueError, match="outside every domain"):
        sys_.step(np.array([5.0]), np.array([0.0]))


def test_from_continuous_is_explicit_euler():
    sys_ = PwaSystem.from_continuous(
        [dict(A=[[0, 1], [2, 0]], B=[[0], [1]], c=[0, 0], domain=box([-1, -1, -1], [1, 1, 1]))], h=0.1)
    np.testing.assert_allclose(sys_.modes[0].A, [[1, 0.1], [0.2, 1]])
    np.testing.assert_allclose(sys_.modes[0].B, [[0], [0.1]])


@pytest.mark.parametrize("modes, pattern", [
    (lambda: two_mode(A2=np.eye(2)), r"mode 2: A has shape \(2, 2\), expected \(1, 1\)"),
    (lambda: two_mode(dom2=box([1, -1, 0], [2, 1, 1])), r"mode 2: domain is a polytope in R\^3, expected R\^2"),
    (lambda: two_mode(dom2=Polytope(np.array([[1.0, 0], [-1, 0]]), np.array([1.0, -2.0]))),
     r"mode 2 \(contact\): domain D_2 is empty"),
    (lambda: two_mode(dom2=box([0.5, -1], [2, 1])), r"modes 1 \(free\) and 2 \(contact\): domains overlap"),
    (lambda: two_mode(c2=np.array([0.7])), r"modes 1 \(free\) and 2 \(contact\): the map is discontinuous.*x1\+ differs by 0.2"),
    (lambda: two_mode(c1=np.array([0.1])), r"mode 1: c_1 must be 0"),
    (lambda: two_mode(dom1=box([0, -1], [1, 1]), dom2=box([1, -1], [2, 1])),
     r"mode 1: the origin \(x, u\) = 0 is not interior to D_1: constraint 3 \(-1\*x1 <= 0\)"),
    (lambda: two_mode(B=np.zeros((1, 1))), r"mode 1: \(A_1, B_1\) is not stabilizable: eigenvalue 1.1"),
    (lambda: two_mode(dom2=box([1, -1], [np.inf, 1])), r"NaN or Inf"),
])
def test_ill_posed_systems_are_refused(modes, pattern):
    with pytest.raises((IllPosedSystemError, ValueError), match=pattern):
        PwaSystem(modes())


def test_unbounded_domain_is_refused():
    dom = Polytope(np.array([[-1.0, 0.0], [0, 1], [0, -1]]), np.array([1.0, 1, 1]))  # x >= -1 only
    with pytest.raises(IllPosedSystemError, match="unbounded"):
        PwaSystem([Mode(np.array([[1.1]]), np.array([[1.0]]), np.zeros(1), dom)])


def test_discontinuity_can_be_allowed_and_is_recorded():
    sys_ = PwaSystem(two_mode(c2=np.array([0.7])), allow_discontinuity=True)
    assert len(sys_.discontinuities) == 1 and "differs by 0.2" in sys_.discontinuities[0]


def test_problem_weights_are_validated():
    sys_ = PwaSystem(two_mode())
    with pytest.raises(IllPosedSystemError, match="R must be symmetric positive definite"):
        MpcProblem.from_system(sys_, N=3, Q=np.eye(1), R=np.zeros((1, 1)))
    with pytest.raises(IllPosedSystemError, match=r"Q has shape \(2, 2\), expected \(1, 1\)"):
        MpcProblem.from_system(sys_, N=3, Q=np.eye(2), R=np.eye(1))
    with pytest.raises(IllPosedSystemError, match="horizon N must be at least 1"):
        MpcProblem.from_system(sys_, N=0, Q=np.eye(1), R=np.eye(1))
