"""Planar humanoid, "box atlas" (paper Section V-B, Fig. 1 and 7; shared systems.md section 2).

Translational dynamics of a point-mass body with two velocity-controlled hands and two fixed feet.
State (deviations from the equilibrium) x = (q_lh - qbar_lh, q_rh - qbar_rh, q_b, v_b) in R^8;
input u = (v_lh, v_rh, f_lf - f_eq, f_rf - f_eq) in R^8, foot forces as (normal, tangential).
The modes are built from the contact model (elastic normal force, viscous tangential force) for
every (left region, right region) pair; pairs with an empty domain are dropped.
"""
from itertools import product

import numpy as np

from ..polytope import Polytope
from ..problem import MpcProblem
from ..pwa import PwaSystem

MASS, GRAVITY, STIFFNESS, DAMPING, FRICTION, H = 1.0, 10.0, 200.0, 1000.0, 0.5, 0.1
QBAR = {"lh": np.array([0.3, 0.0]), "rh": np.array([-0.3, 0.0])}
F_EQ_NORMAL = MASS * GRAVITY / 2  # each foot carries half the weight
N_X, N_U = 8, 8
# index of each 2-vector in x and in u
X_IDX = {"lh": 0, "rh": 2, "qb": 4, "vb": 6}
U_IDX = {"lh": 0, "rh": 2, "lf": 4, "rf": 6}
STATE_NAMES = ("q_lh,x - qbar [m]", "q_lh,y - qbar [m]", "q_rh,x - qbar [m]", "q_rh,y - qbar [m]",
               "q_b,x [m]", "q_b,y [m]", "v_b,x [m/s]", "v_b,y [m/s]")
INPUT_NAMES = ("v_lh,x [m/s]", "v_lh,y [m/s]", "v_rh,x [m/s]", "v_rh,y [m/s]",
               "f_lf,n - f_eq [N]", "f_lf,t [N]", "f_rf,n - f_eq [N]", "f_rf,t [N]")

# Hand regions in world coordinates: a list of (a, b) rows a.q_h <= b, and the contact surface
# (a, b) with a.q <= b inside the obstacle, or None when the hand is free. The paper's wall is at
# x = 0.5 (the left hand reaches 0.55), its table's top at y = 0 with its side at x = -0.35;
# ``regions`` moves them (humanoid_env).
WALL_X, TABLE_Y, HAND_REACH = 0.5, 0.0, 0.55


def regions(wall_x: float = WALL_X, table_y: float = TABLE_Y, reach: float = HAND_REACH) -> dict:
    """The hand regions with the wall at x = ``wall_x``, the table top at y = ``table_y`` (its
    side and the diagonal of its corner moving with it) and the left hand's reach ``reach``;
    the defaults are the paper's."""
    return {
        "lh": [
            ("lh0", [((1, 0), wall_x), ((0, -1), 0.5)], None),
            ("lh1", [((-1, 0), -wall_x), ((1, 0), reach)], ((-1.0, 0.0), -wall_x)),
        ],
        "rh": [
            ("rh0", [((-1, 0), 0.35), ((0, -1), 0.5)], None),
            ("rh1", [((1, 0), -0.35), ((0, -1), 0.0 - table_y)], None),
            ("rh2", [((0, -1), 0.05 - table_y), ((0, 1), table_y), ((1, -1), -0.35 - table_y)],
             ((0.0, 1.0), table_y)),
            ("rh3", [((-1, 0), 0.4), ((1, 0), -0.35), ((-1, 1), 0.35 + table_y)],
             ((1.0, 0.0), -0.35)),
        ],
    }


REGIONS = regions()


class _Rows:
    """Accumulates rows over (x, u) in R^16 with right-hand sides."""

    def __init__(self):
        self.A, self.b = [], []

    def add(self, coeffs: dict, rhs: float):
        row = np.zeros(N_X + N_U)
        for (where, k), v in coeffs.items():
            row[(0 if where == "x" else N_X) + k] += v
        self.A.append(row)
        self.b.append(rhs)

    def box(self, where, k, lo, hi):
        self.add({(where, k): 1.0}, hi)
        self.add({(where, k): -1.0}, -lo)

    def polytope(self):
        return Polytope(np.array(self.A), np.array(self.b))


def _common_constraints(rows: _Rows):
    lh, rh, qb, vb = (X_IDX[k] for k in ("lh", "rh", "qb", "vb"))
    # limb boxes, hand minus body (world): q_h - q_b = qbar_h + dq_h - q_b
    for hand, (lo, hi) in (("lh", ((0.2, -0.2), (0.4, 0.2))), ("rh", ((-0.4, -0.2), (-0.2, 0.2)))):
        for d in range(2):
            off = QBAR[hand][d]
            k = X_IDX[hand] + d
            rows.add({("x", k): 1.0, ("x", qb + d): -1.0}, hi[d] - off)
            rows.add({("x", k): -1.0, ("x", qb + d): 1.0}, -(lo[d] - off))
    for d, lim in enumerate((0.2, 0.1)):
        rows.box("x", qb + d, -lim, lim)
    for d in range(2):
        rows.box("x", vb + d, -1.0, 1.0)
        rows.box("u", U_IDX["lh"] + d, -1.0, 1.0)
        rows.box("u", U_IDX["rh"] + d, -1.0, 1.0)
    for foot in ("lf", "rf"):
        kn, kt = U_IDX[foot], U_IDX[foot] + 1  # (normal, tangential) deviations from f_eq = (5, 0)
        rows.box("u", kn, 0.0 - F_EQ_NORMAL, 2 * MASS * GRAVITY - F_EQ_NORMAL)
        rows.box("u", kt, -MASS * GRAVITY, MASS * GRAVITY)
        # |f_t| <= mu f_n with f_n = F_EQ_NORMAL + df_n
        for s in (1.0, -1.0):
            rows.add({("u", kt): s, ("u", kn): -FRICTION}, FRICTION * F_EQ_NORMAL)


def _hand_region(rows: _Rows, hand, region_rows, surface):
    k, kv = X_IDX[hand], U_IDX[hand]
    for a, b in region_rows:
        a = np.asarray(a, dtype=float)
        rows.add({("x", k): a[0], ("x", k + 1): a[1]}, b - a @ QBAR[hand])
    if surface is not None:
        a, b = np.asarray(surface[0]), surface[1]
        t = np.array([a[1], -a[0]])
        # friction cone: beta |t'v_h| <= mu kappa (b - a.q_h), q_h = qbar + dq
        for s in (1.0, -1.0):
            rows.add({("u", kv): s * DAMPING * t[0], ("u", kv + 1): s * DAMPING * t[1],
                      ("x", k): FRICTION * STIFFNESS * a[0], ("x", k + 1): FRICTION * STIFFNESS * a[1]},
                     FRICTION * STIFFNESS * (b - a @ QBAR[hand]))


def _continuous_dynamics(surfaces):
    """(A, B, c) of xdot = A x + B u + c with the given hand contacts (dict hand -> surface)."""
    A = np.zeros((N_X, N_X))
    B = np.zeros((N_X, N_U))
    c = np.zeros(N_X)
    vb = X_IDX["vb"]
    for hand in ("lh", "rh"):
        for d in range(2):
            B[X_IDX[hand] + d, U_IDX[hand] + d] = 1.0
    for d in range(2):
        A[X_IDX["qb"] + d, vb + d] = 1.0
    # feet: force on the body (-f_t, f_n); the equilibrium parts cancel gravity
    for foot in ("lf", "rf"):
        B[vb, U_IDX[foot] + 1] = -1.0 / MASS
        B[vb + 1, U_IDX[foot]] = 1.0 / MASS
    for hand, surface in surfaces.items():
        if surface is None:
            continue
        a, b = np.asarray(surface[0]), surface[1]
        t = np.array([a[1], -a[0]])
        k, kv = X_IDX[hand], U_IDX[hand]
        # F = kappa (b - a.(qbar + dq)) a - beta t t' v_h
        A[vb:vb + 2, k:k + 2] += -STIFFNESS * np.outer(a, a) / MASS
        c[vb:vb + 2] += STIFFNESS * (b - a @ QBAR[hand]) * a / MASS
        B[vb:vb + 2, kv:kv + 2] += -DAMPING * np.outer(t, t) / MASS
    return A, B, c


def mode_dicts(region_set=None, keep_empty: bool = False) -> list:
    """The modes as dicts (name, A, B, c, domain over (x, u)) of the continuous-time model, for
    every (left region, right region) pair in the paper's order: (lh0, rh0), (lh1, rh0), (lh0,
    rh1), (lh0, rh2), (lh0, rh3); pairs with an empty domain dropped unless ``keep_empty``."""
    region_set = REGIONS if region_set is None else region_set
    modes = []
    for (rn, rrows, rsurf), (ln, lrows, lsurf) in product(region_set["rh"], region_set["lh"]):
        rows = _Rows()
        _common_constraints(rows)
        _hand_region(rows, "lh", lrows, lsurf)
        _hand_region(rows, "rh", rrows, rsurf)
        domain = rows.polytope()
        if not keep_empty and not domain.is_full_dimensional():
            continue
        A, B, c = _continuous_dynamics({"lh": lsurf, "rh": rsurf})
        modes.append(dict(name=f"{ln},{rn}", A=A, B=B, c=c, domain=domain))
    return modes


def system(wall_x: float = WALL_X, table_y: float = TABLE_Y, reach: float = HAND_REACH) -> PwaSystem:
    """The paper's humanoid (defaults), or with the wall and the table moved (``regions``)."""
    modes = mode_dicts(regions(wall_x, table_y, reach))
    # The paper's model is discontinuous where the table top (rh2) meets the table side (rh3):
    # the two contact laws disagree on that diagonal. Keep the model as published, and record it.
    return PwaSystem.from_continuous(modes, H, name="humanoid", allow_discontinuity=True,
                                     state_names=STATE_NAMES, input_names=INPUT_NAMES)


def _cost_matrix():
    """Q = M'M, M x = (q_lh - q_b - qbar_lh, q_rh - q_b - qbar_rh, q_b, v_b) in deviations."""
    M = np.eye(N_X)
    for hand in ("lh", "rh"):
        for d in range(2):
            M[X_IDX[hand] + d, X_IDX["qb"] + d] = -1.0
    return M.T @ M


SAMPLE_BOX = ([-0.3, -0.3, -0.3, -0.3, -0.2, -0.1, -1.0, -1.0],
              [0.25, 0.3, 0.3, 0.3, 0.2, 0.1, 1.0, 1.0])


def problem(N: int = 10, **environment) -> MpcProblem:
    """The paper's problem (horizon N = 10); a shorter ``N`` gives the same system, costs and
    terminal ingredients with a smaller MIQP (the tests' SCIP cross-check). ``environment``:
    wall_x, table_y, reach of ``system`` (a moved wall or table; default the paper's)."""
    return MpcProblem.from_system(system(**environment), N=N, Q=_cost_matrix(), R=np.eye(N_U),
                                  sample_box=SAMPLE_BOX, name="humanoid")


#: Push-recovery initial states of the paper's Fig. 7 (paper order).
FIG7_STATES = {
    "table_top": np.array([0, 0.15, -0.1, 0.15, -0.05, 0.1, -1, -0.5]),
    "table_side": np.array([0.1, -0.1, 0.1, -0.1, 0.1, -0.05, -1, -0.5]),
    "wall": np.array([0, 0, 0, 0, 0, 0, 1, -0.5]),
}


#: The feet's fixed world positions (left, right) and the floor height.
FEET = {"lf": np.array([0.2, -0.5]), "rf": np.array([-0.2, -0.5])}
LIMB_BOXES = {"lh": ((0.2, -0.2), (0.4, 0.2)), "rh": ((-0.4, -0.2), (-0.2, 0.2))}


def draw(ax, x, u=None, wall_x: float = WALL_X, table_y: float = TABLE_Y):
    """The humanoid at state x on matplotlib axes ``ax`` (world coordinates, metres), as in the
    paper's Fig. 7: the body, the limbs to the hands and the feet, each hand's limb box (where the
    hand may be relative to the body), the wall and the table, the floor, the friction cones at
    the feet (and at a hand in contact), and with ``u`` the contact forces of the feet. Returns
    the artists (modemap plot animation removes them between frames). ``wall_x``, ``table_y``:
    the wall and the table where humanoid_env's theta puts them (default the paper's)."""
    from matplotlib.patches import Polygon, Rectangle

    x = np.asarray(x, dtype=float)
    qb = x[4:6]
    hands = {"lh": QBAR["lh"] + x[0:2], "rh": QBAR["rh"] + x[2:4]}
    art = []
    # environment: floor, wall (left hand, x >= 0.5), table (right hand: top y <= 0, side x <= -0.35)
    art.append(ax.add_patch(Rectangle((wall_x, -0.55), 0.12, 1.0, fc="0.85", ec="0.3",
                                      hatch="///")))
    art.append(ax.add_patch(Rectangle((-0.75, -0.5), 0.40, 0.5 + table_y, fc="0.85", ec="0.3",
                                      hatch="\\\\")))
    art.append(ax.plot([-0.75, 0.62], [-0.5, -0.5], color="0.3", lw=2)[0])
    # limb boxes relative to the body
    for hand, (lo, hi) in LIMB_BOXES.items():
        art.append(ax.add_patch(Rectangle(qb + lo, hi[0] - lo[0], hi[1] - lo[1], fill=False,
                                          ec="tab:orange" if hand == "lh" else "tab:green",
                                          ls="--", lw=0.8)))
    # friction cones (mu = FRICTION) at the feet, opening along the contact normal (0, 1)
    cone = 0.08

    def add_cone(p, normal):
        normal = np.asarray(normal, float)
        tangent = np.array([normal[1], -normal[0]])
        tip = np.asarray(p, float)
        a = tip + cone * (normal + FRICTION * tangent)
        b = tip + cone * (normal - FRICTION * tangent)
        art.append(ax.add_patch(Polygon([tip, a, b], closed=True, fc="tab:purple", alpha=0.2,
                                        ec="tab:purple", lw=0.6)))

    for foot, p in FEET.items():
        add_cone(p, (0.0, 1.0))
    if hands["lh"][0] >= wall_x:    # on the wall (inside normal -x): the cone opens into the room
        add_cone(hands["lh"], (-1.0, 0.0))
    if hands["rh"][1] <= table_y and hands["rh"][0] - hands["rh"][1] <= -0.35 - table_y:
        add_cone(hands["rh"], (0.0, 1.0))            # on the table top
    elif hands["rh"][0] <= -0.35 and hands["rh"][1] - hands["rh"][0] <= 0.35 + table_y:
        add_cone(hands["rh"], (1.0, 0.0))            # on the table side
    # limbs and body
    for hand, col in (("lh", "tab:orange"), ("rh", "tab:green")):
        art.append(ax.plot(*np.c_[qb, hands[hand]], color=col, lw=2.5)[0])
        art.append(ax.plot(*hands[hand], "o", color=col, ms=6)[0])
    for p in FEET.values():
        art.append(ax.plot(*np.c_[qb, p], color="0.35", lw=2.5)[0])
    art.append(ax.add_patch(Rectangle(qb - 0.06, 0.12, 0.12, fc="tab:blue", ec="k")))
    if u is not None and np.all(np.isfinite(u)):   # foot forces on the body, (-f_t, f_n) at the foot
        for foot, kn in (("lf", 4), ("rf", 6)):
            fn, ft = F_EQ_NORMAL + float(u[kn]), float(u[kn + 1])
            d = 0.015 * np.array([-ft, fn])
            art.append(ax.annotate("", FEET[foot] + d, FEET[foot],
                                   arrowprops=dict(arrowstyle="->", color="tab:red", lw=1.2)))
    ax.set_xlim(-0.75, 0.65)
    ax.set_ylim(-0.6, 0.45)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    return art
