#!/usr/bin/env python3
"""Reproduce the pendulum results of the paper (Section V-A, Figs. 5 and 6) from a map file.

    .venv/bin/python tools/reproduce_pendulum.py [--map maps/pendulum.modemap] [--out docs/img]

Prints (markdown) and writes as JSON (--json FILE):
- the number of selected mode sequences (paper: 17 of 1024);
- the largest number of selected regions that contain one state, against the largest number of
  mode sequences feasible at one state (paper: 6 vs 257), both on a grid of the sample box
  (exact feasibility: the condensed QP of every sequence whose outer bound admits the state);
- the coverage of the exact feasible set X_f: the fraction of random states, feasible for the
  exact hybrid MPC, that the map covers;
- Fig. 5 (top: the map's regions; bottom: the feasible sets of all sequences, each drawn as the
  hull of its support points in 64 directions, i.e. true points of X_f^z) and Fig. 6 (closed loop
  of Algorithm 1 with all QPs and of exact hybrid MPC from the 17 states), and the largest
  distance between the two trajectories.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "python"))

from modemap.controller import ExactController, ReferenceController, run_closed_loop  # noqa: E402
from modemap.coverage import EnumerationOracle  # noqa: E402
from modemap.inner_approximation import LiftedPolytope  # noqa: E402
from modemap.map_file import RegionStack, read_map  # noqa: E402
from modemap.plotting import _pyplot, map_regions, plot_phase_trajectories, plot_regions  # noqa: E402
from modemap.systems import pendulum  # noqa: E402


def overlap_on_grid(mmap, oracle, shape):
    lo, hi = mmap.problem.sample_box
    # cell centres: no grid point falls on a domain boundary such as the wall x1 = 0.1, where
    # (lower-dimensionally) every sequence can be feasible at once
    g1 = lo[0] + (np.arange(shape[0]) + 0.5) * (hi[0] - lo[0]) / shape[0]
    g2 = lo[1] + (np.arange(shape[1]) + 0.5) * (hi[1] - lo[1]) / shape[1]
    best_all, at_all, best_map, at_map = 0, None, 0, None
    for a in g1:
        for b in g2:
            x = np.array([a, b])
            k = len(mmap.candidates(x))
            if k > best_map:
                best_map, at_map = k, x
            f = len(oracle.feasible_sequences(x))
            if f > best_all:
                best_all, at_all = f, x
    return best_map, at_map, best_all, at_all


def map_overlap_fine(mmap, shape=(1200, 1000)):
    """Largest number of map regions containing one state, on a fine grid of cell centres
    (vectorized membership)."""
    lo, hi = mmap.problem.sample_box
    g1 = lo[0] + (np.arange(shape[0]) + 0.5) * (hi[0] - lo[0]) / shape[0]
    g2 = lo[1] + (np.arange(shape[1]) + 0.5) * (hi[1] - lo[1]) / shape[1]
    X = np.array(np.meshgrid(g1, g2, indexing="ij")).reshape(2, -1).T
    count = RegionStack(mmap.sequences, mmap.problem.n).membership(X, 1e-9).sum(axis=1)
    k = int(np.argmax(count))
    return int(count[k]), X[k]


def refine_max(oracle, x, scale, rng, rounds=400):
    """Local random search around the grid's best state for the largest feasible count."""
    best, at = len(oracle.feasible_sequences(x)), x
    for r in range(rounds):
        step = scale * (0.5 ** (r // 100))
        y = at + rng.uniform(-1, 1, size=2) * step
        k = len(oracle.feasible_sequences(y))
        if k > best:
            best, at = k, y
    return best, at


def wall_profile(oracle, wall, x2s, deltas):
    """Max over x2 of the number of feasible sequences at x1 = wall + delta."""
    return {float(d): max(len(oracle.feasible_sequences(np.array([wall + d, b]))) for b in x2s)
            for d in deltas}


def coverage_of_exact(mmap, oracle, samples, seed):
    lo, hi = mmap.problem.sample_box
    X = np.random.default_rng(seed).uniform(lo, hi, size=(samples, 2))
    feasible = covered = 0
    for x in X:
        if oracle(x).status == "optimal":
            feasible += 1
            covered += bool(mmap.candidates(x))
    return feasible, covered


def support_polygons(prob, qps, directions=64):
    ang = np.linspace(0, 2 * np.pi, directions, endpoint=False)
    dirs = np.c_[np.cos(ang), np.sin(ang)]
    polys = []
    for qp in qps:
        lifted = LiftedPolytope(qp, margin=0.0)
        pts = [x for st, x in (lifted.argmax(a) for a in dirs) if st == "optimal"]
        lifted._model = None
        polys.append(np.array(pts))
    return polys


def main(argv=None):
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--map", default=str(ROOT / "maps" / "pendulum.modemap"))
    ap.add_argument("--out", default=str(ROOT / "docs" / "img"))
    ap.add_argument("--grid", default="121,101", help="overlap grid (x1 points, x2 points)")
    ap.add_argument("--coverage-samples", type=int, default=20000)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--json", help="write the numbers here")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    mmap = read_map(args.map)
    prob = mmap.problem
    oracle = EnumerationOracle(prob)
    res = {"map": args.map, "sequences": len(mmap.sequences), "all_sequences": oracle.n_sequences,
           "nonempty_sequences": len(oracle.qps)}

    shape = tuple(int(v) for v in args.grid.split(","))
    bm, am, ba, aa = overlap_on_grid(mmap, oracle, shape)
    lo, hi = prob.sample_box
    ba_ref, aa_ref = refine_max(oracle, aa, 0.005 * (hi - lo), np.random.default_rng(0))
    res.update(max_overlap_map=bm, max_overlap_map_at=am.tolist(), max_feasible_grid=ba,
               max_feasible_grid_at=aa.tolist(), max_feasible_refined=ba_ref,
               max_feasible_refined_at=aa_ref.tolist(), grid=list(shape))

    bm_fine, am_fine = map_overlap_fine(mmap)
    res.update(max_overlap_map_fine=bm_fine, max_overlap_map_fine_at=am_fine.tolist())
    deltas = [-1e-3, -1e-4, 1e-4, 1e-3, 2e-3, 5e-3]
    prof = wall_profile(oracle, 0.1, np.linspace(-0.3, 0.3, 61), deltas)
    res["max_feasible_near_wall"] = {str(k): v for k, v in prof.items()}

    feas, cov = coverage_of_exact(mmap, oracle, args.coverage_samples, seed=123)
    res.update(coverage_samples=args.coverage_samples, exact_feasible=feas, covered=cov,
               coverage=cov / max(feas, 1))

    # Fig. 6: closed loop, Algorithm 1 with all QPs (blue) and exact hybrid MPC (green)
    ref = ReferenceController(mmap)
    ex = ExactController(prob, oracle)
    approx_runs, exact_runs, dist, worst_cost = [], [], 0.0, -np.inf
    for x0 in pendulum.FIG6_STATES:
        a = run_closed_loop(prob, ref, x0, args.steps)
        e = run_closed_loop(prob, ex, x0, args.steps)
        approx_runs.append(a.states)
        exact_runs.append(e.states)
        dist = max(dist, float(np.max(np.linalg.norm(a.states - e.states, axis=1))))
        worst_cost = max(worst_cost, a.cost / e.cost - 1)
    one = ReferenceController(mmap, max_qps=1)
    loss1 = max(run_closed_loop(prob, one, x0, args.steps).cost / e_cost - 1 for x0, e_cost in
                zip(pendulum.FIG6_STATES, [run_closed_loop(prob, ex, x0, args.steps).cost
                                           for x0 in pendulum.FIG6_STATES]))
    res.update(fig6_max_distance=dist, fig6_worst_cost_loss_all_qps=worst_cost,
               fig6_worst_cost_loss_1_qp=loss1)
    plot_phase_trajectories(out / "pendulum_fig6.png",
                            [("exact hybrid MPC", "tab:green", exact_runs, 3.0),
                             ("Algorithm 1, all QPs", "tab:blue", approx_runs, 1.0)],
                            title=f"17 Fig. 6 states: max distance {dist:.2g}",
                            xlabel="q (rad)", ylabel="qdot (rad/s)",
                            regions=map_regions(mmap))

    # Fig. 5: top the map, bottom every feasible set
    plt = _pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(6, 8), sharex=True)
    plot_regions(axes[0], map_regions(mmap))
    axes[0].set_title(f"map: {len(mmap.sequences)} mode sequences (inner approximations)")
    polys = support_polygons(prob, oracle.qps)
    cmap = plt.get_cmap("tab20")
    for k, V in enumerate(polys):
        if len(V) >= 3:
            from scipy.spatial import ConvexHull

            try:
                h = ConvexHull(V)
            except Exception:
                continue
            P = V[h.vertices]
            axes[1].fill(P[:, 0], P[:, 1], color=cmap(k % 20), alpha=0.08, lw=0)
            axes[1].plot(np.r_[P[:, 0], P[0, 0]], np.r_[P[:, 1], P[0, 1]], color=cmap(k % 20), lw=0.3)
    axes[1].set_title(f"feasible sets of all {len(oracle.qps)} mode sequences "
                      f"(hulls of support points)")
    for ax in axes:
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_ylabel("qdot (rad/s)")
    axes[1].set_xlabel("q (rad)")
    fig.tight_layout()
    fig.savefig(out / "pendulum_fig5.png", dpi=150)
    plt.close(fig)
    res["time_s"] = time.perf_counter() - t0

    print("| quantity | this map | paper |\n|---|---|---|")
    print(f"| selected mode sequences | {res['sequences']} of {res['all_sequences']} "
          f"({res['nonempty_sequences']} nonempty) | 17 of 1024 |")
    print(f"| max selected regions containing one state (grid {shape[0]}x{shape[1]}) | "
          f"{bm} at {np.round(am, 4).tolist()}; 1200x1000 grid: {bm_fine} | 6 |")
    print(f"| max feasible sequences at one state (grid; refined) | {ba}; {ba_ref} at "
          f"{np.round(aa_ref, 5).tolist()} | 256-257 |")
    print("| max feasible sequences at x1 = 0.1 + d (over x2) | " +
          ", ".join(f"d={k:g}: {v}" for k, v in prof.items()) + " | - |")
    print(f"| exact-feasible random states covered | {cov} of {feas} ({100 * cov / max(feas, 1):.2f} %) | "
          f"entire X_f |")
    print(f"| Fig. 6: max distance, Algorithm 1 (all QPs) vs exact | {dist:.3g} | indistinguishable |")
    print(f"| Fig. 6: worst closed-loop cost loss, all QPs / 1 QP | {100 * worst_cost:.3g} % / "
          f"{100 * loss1:.3g} % | - |")
    print(f"\n(took {res['time_s']:.0f} s; figures in {out})")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
