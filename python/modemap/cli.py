"""The ``modemap`` command line. Every command that reports numbers takes --json and then prints
exactly one JSON object (or list) on stdout and nothing else. Errors go to stderr with exit code 2.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np


class UsageError(Exception):
    """Bad input on the command line: printed as 'modemap: error: ...' with exit code 2."""


def parse_vector(text: str, n: int | None = None, what: str = "--x0") -> np.ndarray:
    try:
        v = np.array([float(t) for t in text.replace(" ", "").split(",") if t != ""])
    except ValueError:
        raise UsageError(f"{what} must be comma-separated numbers, got {text!r}") from None
    if not np.all(np.isfinite(v)):
        raise UsageError(f"{what} contains NaN or Inf: {text!r}")
    if n is not None and v.size != n:
        raise UsageError(f"{what} has {v.size} entries, the system has state dimension {n}")
    return v


def emit(args, obj, text: str):
    """Print ``obj`` as JSON with --json, else the human-readable ``text``."""
    if getattr(args, "json", False):
        print(json.dumps(obj, default=_to_json))
    else:
        print(text)


def _to_json(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(type(o).__name__)


def _fmt_matrix(M) -> str:
    return np.array2string(np.asarray(M), precision=5, suppress_small=True, max_line_width=120)


# modemap system ---------------------------------------------------------------------------
def cmd_system(args):
    from .systems import load_problem

    prob = load_problem(args.system)
    sys_ = prob.system
    obj = {
        "name": prob.name, "n": sys_.n, "m": sys_.m, "n_modes": sys_.n_modes, "horizon": prob.N,
        "modes": [{"index": i + 1, "name": md.name, "domain_facets": md.domain.n_facets}
                  for i, md in enumerate(sys_.modes)],
        "terminal_set_facets": prob.terminal_set.n_facets,
        "P": prob.P, "K": prob.K, "Q": prob.Q, "R": prob.R,
        "closed_loop_spectral_radius": prob.info.get("closed_loop_spectral_radius"),
        "discontinuities": sys_.discontinuities,
        "sample_box": None if prob.sample_box is None else
        {"lower": prob.sample_box[0], "upper": prob.sample_box[1]},
    }
    lines = [f"system {prob.name}: n = {sys_.n}, m = {sys_.m}, {sys_.n_modes} modes, N = {prob.N}"]
    for md in obj["modes"]:
        lines.append(f"  mode {md['index']} ({md['name']}): domain with {md['domain_facets']} facets")
    lines.append(f"  terminal set X_g: {obj['terminal_set_facets']} facets; "
                 f"spectral radius of A1 + B1 K: {obj['closed_loop_spectral_radius']:.4f}")
    lines.append("  P =\n" + _fmt_matrix(prob.P))
    lines.append("  K =\n" + _fmt_matrix(prob.K))
    for d in sys_.discontinuities:
        lines.append(f"  warning: {d}")
    emit(args, obj, "\n".join(lines))
    return 0


# modemap solve ----------------------------------------------------------------------------
def cmd_solve(args):
    from .hybrid_mpc import solve_miqp
    from .systems import load_problem

    prob = load_problem(args.system)
    x0 = parse_vector(args.x0, prob.n)
    res = solve_miqp(prob, x0, formulation=args.formulation, solver=args.solver,
                     time_limit=args.time_limit)
    obj = res.to_json()
    if res.status in ("optimal", "time_limit") and res.u is not None:
        text = (f"status {res.status}, cost {res.cost:.6g}, solve time {res.solve_time_s:.3f} s\n"
                f"mode sequence {' '.join(str(i + 1) for i in res.z)}\n"
                f"u_0 = {np.round(res.u[0], 6).tolist()}")
    else:
        text = f"status {res.status} ({res.message}), solve time {res.solve_time_s:.3f} s"
    emit(args, obj, text)
    return 0 if res.status != "error" else 1


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="modemap", description=__doc__.split("\n")[0] +
                                " Approximate hybrid MPC with a mode-sequence map.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("system", help="describe a system: dims, modes, facets, P, K")
    s.add_argument("system", help="built-in name (pendulum, humanoid) or a Python file defining problem()")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_system)

    s = sub.add_parser("solve", help="exact hybrid MPC (MIQP, problem (2)) at one state")
    s.add_argument("system", help="built-in name or a Python file defining problem()")
    s.add_argument("--x0", required=True, help="initial state, comma separated")
    s.add_argument("--formulation", choices=["bigm", "convex-hull"], default="convex-hull")
    s.add_argument("--solver", choices=["scip", "gurobi"], default="scip")
    s.add_argument("--time-limit", type=float, default=None, metavar="S", help="seconds")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_solve)

    # further commands register here

    # `demo` and `plot log` (LCM loop, python/modemap/demo.py); after the `plot` group exists.
    from .demo import register as register_demo
    register_demo(sub)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except UsageError as e:
        print(f"modemap: error: {e}", file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError) as e:
        print(f"modemap: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("modemap: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
