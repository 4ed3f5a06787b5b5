"""The ``modemap`` command line. Every command that reports numbers takes --json and then prints
exactly one JSON object (or list) on stdout and nothing else. Errors go to stderr with exit code 2.
"""
from __future__ import annotations

import argparse
import os
import re
import sys
from pathlib import Path

import numpy as np

from .cli_args import (MAX_SAMPLES, MAX_SIMULATE_STEPS, MAX_TIME_LIMIT,  # noqa: F401
                       MAX_X0_FILE_BYTES, UsageError, check_map_output, check_output_path, emit,
                       add_theta_option, lock_output, problem_state, release_output_locks,
                       parse_vector, positive_seconds, read_states_file, seconds_or_none)
from .coverage import SUPPORT_POINTS_PER_DIM
from .hybrid_mpc import DEFAULT_FORMULATION, DEFAULT_SOLVER, FORMULATIONS, SOLVERS


def _fmt_matrix(M) -> str:
    return np.array2string(np.asarray(M), precision=5, suppress_small=True, max_line_width=120)


# modemap system ---------------------------------------------------------------------------
def cmd_system(args):
    from .systems import load_problem

    prob = load_problem(args.system)
    sys_ = prob.system
    obj = {
        "name": prob.name, "n": sys_.n, "m": sys_.m, "n_modes": sys_.n_modes, "horizon": prob.N,
        "mode_numbering": "1-based",
        "modes": [{"index": i + 1, "name": md.name, "domain_facets": md.domain.n_facets}
                  for i, md in enumerate(sys_.modes)],
        "terminal_set_facets": prob.terminal_set.n_facets,
        "P": prob.P, "K": prob.K, "Q": prob.Q, "R": prob.R,
        "closed_loop_spectral_radius": prob.info.get("closed_loop_spectral_radius"),
        "discontinuities": sys_.discontinuities,
        "sample_box": None if prob.sample_box is None else
        {"lower": prob.sample_box[0], "upper": prob.sample_box[1]},
        "parameters": None if prob.parameters is None else prob.parameters.to_json(),
    }
    lines = [f"system {prob.name}: n = {sys_.n}, m = {sys_.m}, {sys_.n_modes} modes, N = {prob.N}"]
    lines += _parameter_lines(prob)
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


def _parameter_lines(prob) -> list:
    """The parameters of a parametric problem, one line each (system, inspect)."""
    par = prob.parameters
    if par is None:
        return []
    out = [f"  state (x, theta): {par.n_x} states, then {len(par.names)} environment "
           f"parameter(s) (docs/parametric.md)"]
    for k, nm in enumerate(par.names):
        out.append(f"  parameter theta{k + 1} {nm}: in [{par.lower[k]:g}, {par.upper[k]:g}], "
                   f"nominal {par.nominal[k]:g}")
    return out


def add_miqp_options(s, where=""):
    """--formulation, --solver, --time-limit of the exact hybrid MPC (one definition)."""
    s.add_argument("--formulation", choices=FORMULATIONS, default=None,
                   help=f"{where}MIQP formulation (default: condensed with daqp, convex-hull with "
                        "the others; perspective: convex hull with cone-relaxed stage costs)")
    s.add_argument("--solver", choices=SOLVERS, default=None,
                   help=f"{where}daqp: the condensed model tightened at the state, DAQP's branch "
                        "and bound (default); bnb: modemap's branch and bound on the lifted "
                        "formulations; scip, gurobi: through cvxpy")
    s.add_argument("--time-limit", type=positive_seconds, default=None, metavar="S",
                   help="seconds per MIQP (the answer is then marked time_limit, never optimal)")


# modemap solve ----------------------------------------------------------------------------
def cmd_solve(args):
    from .hybrid_mpc import solve_miqp
    from .systems import load_problem

    prob = load_problem(args.system)
    x0 = problem_state(prob, args.x0, args.theta)
    res = solve_miqp(prob, x0, formulation=args.formulation, solver=args.solver,
                     time_limit=args.time_limit)
    obj = res.to_json()
    if res.status in ("optimal", "time_limit") and res.u is not None:
        text = (f"status {res.status}, cost {res.cost:.6g}, solve time {res.solve_time_s:.3f} s\n"
                f"mode sequence {' '.join(str(i + 1) for i in res.z)}\n"
                f"u_0 = {np.round(res.u[0], 6).tolist()}")
    else:
        text = f"status {res.status} ({res.message}), solve time {res.solve_time_s:.3f} s"
        if res.status == "infeasible":
            from .hybrid_mpc import explain_infeasible

            obj["reason"] = explain_infeasible(prob, x0)
            text += f"\n{obj['reason']}"
    emit(args, obj, text)
    return 0 if res.status != "error" else 1


# modemap build / inspect / query / plot coverage / simulate (issue 3) ------------------------
# modemap refine ---------------------------------------------------------------------------
def cmd_refine(args):
    from .evaluation import feasible_states, loss_table
    from .map_file import read_map, write_map
    from .refinement import refine

    states = read_states_file(args.x0_file, None) if args.x0_file else None
    if args.samples < (0 if states else 1):
        raise UsageError(f"--samples must be >= 1 (or >= 0 with --x0-file), got {args.samples}")
    if args.test_states < 0:
        raise UsageError(f"--test-states must be >= 0, got {args.test_states}")
    if not (np.isfinite(args.threshold) and args.threshold >= 0):
        raise UsageError(f"--threshold must be a non-negative number, got {args.threshold}")
    out = check_map_output(args.output)
    if out.exists() and out.resolve() == Path(args.map).resolve():
        raise UsageError(f"-o {args.output} is the input map; write the refined map elsewhere")
    lock_output(out)
    from .progress import Phases

    phases = Phases(prog="modemap refine", enabled=not args.json)
    with phases.phase("loading the map"):
        mmap = read_map(args.map)
    prob = mmap.problem
    before = after = None
    if states is not None:
        bad = [k for k, x in enumerate(states) if len(x) != prob.n]
        if bad:
            raise UsageError(f"--x0-file: state {bad[0] + 1} has {len(states[bad[0]])} entries, the "
                             f"system has state dimension {prob.n}")
    if args.test_states:
        with phases.phase("test states (exact MIQPs)"):
            X, exact, _ = feasible_states(prob, args.test_states, seed=args.seed + 1000,
                                          time_limit=args.time_limit)
        with phases.phase("loss before"):
            before = loss_table(mmap, X, exact)
    with phases.phase("refining", total=args.samples + len(states or []), unit="samples") as ph:
        def progress(k, total, st):
            ph.update(k, f"{st.refined} refined, {st.feasible} feasible")

        refined, st = refine(mmap, args.samples, threshold=args.threshold, seed=args.seed,
                             time_limit=args.time_limit, progress=progress, states=states,
                             reproducible=args.reproducible)
    with phases.phase("writing the map"):
        write_map(refined, out)
    if args.test_states:
        with phases.phase("loss after"):
            after = loss_table(refined, X, exact)
    n_seq = lambda m: len({s.z for s in m.sequences})  # noqa: E731
    obj = {"input": args.map, "output": args.output, "stats": st.to_json(),
           "sequences_before": n_seq(mmap), "sequences_after": n_seq(refined),
           "polytopes_before": len(mmap.sequences), "polytopes_after": len(refined.sequences),
           "test_before": before, "test_after": after}
    lines = [f"{args.output}: {st.refined} of {st.feasible} feasible samples refined "
             f"({st.above_threshold} above {100 * args.threshold:g} % loss, {st.uncovered} "
             f"uncovered); sequences {obj['sequences_before']} -> {obj['sequences_after']}, "
             f"polytopes {obj['polytopes_before']} -> {obj['polytopes_after']}"]
    if before is not None:
        lines.append(f"loss of optimality on {before['states']} seeded test states (mean / max %):")
        for k in before["loss_mean_pct"]:
            fmt = lambda t: ("-" if t["loss_mean_pct"][k] is None else  # noqa: E731
                             f"{t['loss_mean_pct'][k]:.3g} / {t['loss_max_pct'][k]:.3g}")
            lines.append(f"  {k:>3} QPs: before {fmt(before)}, after {fmt(after)}")
        lines.append(f"  not covered: before {before['not_covered']}, after {after['not_covered']}")
    emit(args, obj, "\n".join(lines))
    return 0


#: Per-MIQP time limit of the build's MIQP oracle unless --time-limit says otherwise: a
#: time-limited answer with an incumbent is a feasible (unproven) sequence, so one hard sample
#: cannot stall a build.
BUILD_TIME_LIMIT_S = 10.0


def cmd_build(args):
    import os
    from pathlib import Path

    from .build_record import describe_failures
    from .coverage import BuildInterrupted, SchedulerError, build_map, make_oracle
    from .map_file import read_map
    from .progress import Phases
    from .systems import load_problem

    out = check_map_output(args.output)   # before any work
    if args.samples < 0:
        raise UsageError(f"--samples must be >= 0, got {args.samples}")
    if args.samples > MAX_SAMPLES:
        raise UsageError(f"--samples must be at most {MAX_SAMPLES}, got {args.samples}")
    if args.seed is not None and not 0 <= args.seed < 2**63:
        raise UsageError(f"--seed must be an integer in [0, 2^63), got {args.seed}")
    if not 1 <= args.workers <= 1024:
        raise UsageError(f"--workers must be in [1, 1024], got {args.workers}")
    if args.facet_budget is not None and args.facet_budget < 0:
        raise UsageError(f"--facet-budget must be >= 0 (0: unbounded), got {args.facet_budget}")
    if not 0 <= args.quality_states <= 100_000:
        raise UsageError(f"--quality-states must be in [0, 100000], got {args.quality_states}")
    if args.checkpoint_every <= 0:
        raise UsageError(f"--checkpoint-every must be > 0 seconds, got {args.checkpoint_every}")
    if args.incumbents is not None and not 0 <= args.incumbents <= 1000:
        raise UsageError(f"--incumbents must be in [0, 1000], got {args.incumbents}")
    if args.support_points is not None and not 0 <= args.support_points <= 10000:
        raise UsageError(f"--support-points must be in [0, 10000], got {args.support_points}")
    lock_output(out)
    phases = Phases(prog="modemap build", enabled=not args.no_progress)
    with phases.phase("loading the system"):
        prob = load_problem(args.system)
    if args.facet_budget and args.facet_budget < prob.n + 1:
        raise UsageError(f"--facet-budget {args.facet_budget} is below n + 1 = {prob.n + 1}, the "
                         f"facets of a simplex")
    resume = None
    if args.resume:
        if out.is_file():
            resume = read_map(args.output)
            stored = resume.metadata.get("seed", 0)
            if args.seed is not None and args.seed != stored:
                raise UsageError(f"--seed {args.seed} differs from the seed {stored} of the build "
                                 f"in {args.output}: a resumed build continues its own sample "
                                 f"stream (drop --seed, or build into another file)")
        else:
            print(f"modemap: {args.output} does not exist yet; starting a new build", file=sys.stderr)
    if args.seed is None:
        args.seed = 0
    if args.time_limit is not None and args.time_limit < 0:
        raise UsageError(f"--time-limit must be > 0 seconds or 'none', got {args.time_limit}")
    time_limit = BUILD_TIME_LIMIT_S if args.time_limit is None else (args.time_limit or None)
    with phases.phase("oracle set-up") as ph:
        oracle = make_oracle(prob, args.oracle, args.formulation, args.solver, time_limit,
                             progress=lambda done, total: (setattr(ph, "total", total),
                                                           ph.update(done, "sequences")))
    try:
        b = build_map(prob, args.samples, seed=args.seed, oracle=oracle, checkpoint=args.output,
                      resume_from=resume, workers=args.workers, scheduler=args.scheduler,
                      phases=phases, sampling=args.sampling, facet_budget=args.facet_budget,
                      form=args.region_form, reproducible=args.reproducible,
                      checkpoint_every_s=args.checkpoint_every,
                      **({} if args.incumbents is None else {"incumbents": args.incumbents}),
                      **({} if args.support_points is None
                         else {"support_points": args.support_points}))
    except BuildInterrupted as e:
        import signal

        print(f"modemap: stopped by {signal.Signals(e.signum).name}; {args.output} holds the map of "
              f"the samples processed so far (continue with --resume)", file=sys.stderr)
        return 128 + int(e.signum)
    except KeyboardInterrupt:
        print(f"modemap: interrupted; {args.output} holds the map of the samples processed so far "
              f"(continue with --resume)", file=sys.stderr)
        return 130
    except SchedulerError as e:
        raise UsageError(str(e)) from None
    summary = b.summary()
    summary["output"] = args.output
    summary["file_size"] = os.path.getsize(args.output)
    quality = None
    if args.quality_states:
        from .evaluation import build_quality

        with phases.phase("quality (held-out exact states)", total=args.quality_states,
                          unit="states") as ph:
            quality = build_quality(b.to_map(), args.quality_states, seed=args.seed + 2000,
                                    time_limit=time_limit, progress=lambda k, n: ph.update(k))
        summary["quality"] = quality
    total = phases.total_s()
    summary["phases_s"] = dict(phases.times)
    summary["command_wall_time_s"] = total
    st = summary
    text = (f"{args.output}: {st['polytopes']} polytopes of {st['sequences']} mode sequences "
            + (f"(vertex form: {st['vertices_total']} vertices)"
               if st['form'] == 'vertices' else
               f"(facets mean {st['facets_mean']:.0f}, max {st['facets_max']}; budget "
               f"{st['facet_budget'] or 'none'})") + f", {st['file_size']} bytes\n"
            f"samples: {st['samples']} {'in the domains, of ' + str(st['box_samples']) + ' box draws' if st['sampling'] == 'domains' else 'box draws'}: "
            f"covered {st['covered']}, infeasible {st['infeasible']} + {st['relaxation_infeasible']} "
            f"by relaxation + {st['outside_domains']} outside the domains, grown {st['grown']}, "
            f"incomplete {st['grow_incomplete']} ({st['facet_budget_limited']} at the facet budget), "
            f"degenerate {st['degenerate']}\n"
            f"MIQPs/oracle calls: {st['oracle_calls']} ({st['oracle_time_s']:.1f} s), "
            f"{st['oracle_time_limit']} stopped at the time limit (feasible, not proven optimal; "
            f"{st['unproven_polytopes']} polytopes unproven), {st['oracle_errors']} errors; "
            f"Qhull failures {st['approximation']['hull_failures']} "
            f"(crashes {st['approximation']['hull_crashes']})\n"
            + (f"oracle failures: {describe_failures(b.oracle_failures)}\n"
               if b.oracle_failures else "")
            + (_quality_line(quality, args.output) if quality else "")
            + f"time: {phases.summary_line(total)}")
    if args.json:
        emit(args, summary, text)
    else:
        print(text)
    failures = st["oracle_errors"] + st["oracle_time_limit"]
    if args.strict and failures:
        print(f"modemap: --strict: {st['oracle_errors']} oracle errors and "
              f"{st['oracle_time_limit']} time limits (first: "
              f"{describe_failures(b.oracle_failures, 1)}); {args.output} is written, but this "
              f"build is not a proven map", file=sys.stderr)
        return 3
    return 0


def _quality_line(q, output) -> str:
    """The build's quality report: coverage and loss at held-out states, and what to run next."""
    if not q.get("states"):
        return ("quality: no held-out feasible state found in "
                f"{q.get('infeasible_draws', 0)} draws ({q['time_s']:.1f} s)\n")
    mean, mx = q["loss_mean_pct"], q["loss_max_pct"]
    fmt = lambda v: "-" if v is None else f"{max(v, 0.0):.3g} %"  # noqa: E731 (rounding: -1e-14)
    covered = q["states"] - q["not_covered"]
    line = (f"quality on {q['states']} held-out feasible states (exact MIQPs, seed {q['seed']}, "
            f"{q['time_s']:.1f} s): covered {covered} ({100 * covered / q['states']:.1f} %); "
            f"mean loss 1 QP {fmt(mean.get('1'))}, 10 QPs {fmt(mean.get('10'))}, all "
            f"{fmt(mean.get('all'))} (max {fmt(mx.get('all'))})\n")
    if (mean.get("all") or 0) > 0.1 or covered < q["states"]:
        line += (f"  to lower it: modemap refine {output} -o REFINED.modemap --samples 4000 "
                 f"--threshold 0.01 (optimality-aware refinement; docs/building-maps.md)\n")
    return line


def _stats(values):
    values = list(values)
    if not values:
        return {"min": 0, "mean": 0.0, "max": 0}
    return {"min": int(min(values)), "mean": float(np.mean(values)), "max": int(max(values))}


def cmd_inspect(args):
    import struct

    from .map_file import file_version, lowest_version, read_map

    mmap = read_map(args.map)
    prob = mmap.problem
    with open(args.map, "rb") as f:
        data = f.read()
    (crc,) = struct.unpack_from("<I", data, len(data) - 4)
    version = file_version(data)
    facets = _stats(s.n_facets for s in mmap.sequences)
    verts = _stats(len(s.vertices) for s in mmap.sequences)
    obj = {"path": args.map, "size": os.path.getsize(args.map), "checksum": f"{crc:08x}",
           "format_version": version, "lowest_format_version": lowest_version(mmap),
           "n": prob.n, "m": prob.m, "n_modes": prob.system.n_modes, "horizon": prob.N,
           "mode_names": [md.name for md in prob.system.modes],
           "terminal_set_facets": prob.terminal_set.n_facets,
           "sequences": len(mmap.sequences), "facets": facets, "vertices": verts,
           "vertex_form_regions": sum(s.region is None for s in mmap.sequences),
           "mode_sequences": [[i + 1 for i in s.z] for s in mmap.sequences],
           "mode_numbering": "1-based", "metadata": mmap.metadata}
    lines = [f"{args.map}: {obj['size']} bytes, crc32 {obj['checksum']}, map format version "
             f"{version}",
             f"  system {prob.name}: n = {prob.n}, m = {prob.m}, {prob.system.n_modes} modes, "
             f"N = {prob.N}, X_g with {obj['terminal_set_facets']} facets",
             f"  {len(mmap.sequences)} mode sequences; facets min/mean/max {facets['min']}/"
             f"{facets['mean']:.1f}/{facets['max']}; vertices {verts['min']}/{verts['mean']:.1f}/"
             f"{verts['max']}"
             + (f"; {obj['vertex_form_regions']} in vertex form (conv(vertices), 0 facets)"
                if obj["vertex_form_regions"] else "")]
    lines[2:2] = _parameter_lines(prob)
    md = mmap.metadata
    created = md.get("created") or "(no timestamp: --reproducible)"
    lines.append(f"  built {created} by modemap {md.get('tool_version', '?')}: seed "
                 f"{md.get('seed', '?')}, {md.get('samples', '?')} samples, oracle "
                 f"{(md.get('oracle') or {}).get('oracle', '?')}")
    for k, s in enumerate(mmap.sequences):
        form = "vertex form" if s.region is None else f"{s.n_facets} facets"
        lines.append(f"  [{k}] {' '.join(str(i + 1) for i in s.z)}: {form}, "
                     f"{len(s.vertices)} vertices")
    emit(args, obj, "\n".join(lines))
    return 0


def _states(args, prob):
    if (args.x0 is None) == (args.x0_file is None):
        raise UsageError("give exactly one of --x0 and --x0-file")
    if args.x0 is not None:
        return [problem_state(prob, args.x0, args.theta)], False
    if args.theta is not None:
        raise UsageError("--theta goes with --x0; the rows of --x0-file hold x then theta")
    return read_states_file(args.x0_file, prob.n), True


def cmd_query(args):
    from .map_file import read_map

    mmap = read_map(args.map)
    states, many = _states(args, mmap.problem)
    out, lines = [], []
    for x in states:
        ks = mmap.candidates(x)
        out.append({"x0": x, "mode_numbering": "1-based",
                    "candidates": [{"index": k, "mode_sequence": [i + 1 for i in mmap.sequences[k].z]}
                                   for k in ks]})
        seqs = "; ".join(" ".join(str(i + 1) for i in mmap.sequences[k].z) for k in ks)
        lines.append(f"x0 = {np.round(x, 6).tolist()}: {len(ks)} candidate(s)" + (f": {seqs}" if ks else
                                                                                 " (not covered)"))
    emit(args, out if many else out[0], "\n".join(lines))
    return 0


def cmd_plot_coverage(args):
    from .map_file import read_map
    from .plotting import plot_coverage

    check_output_path(args.output, "PNG")
    mmap = read_map(args.map)
    dims = (0, 1)
    if args.dims is not None:
        d = parse_vector(args.dims, 2, "--dims")
        if not np.all(d == np.round(d)) or not np.all((d >= 1) & (d <= mmap.problem.n)) or d[0] == d[1]:
            raise UsageError(f"--dims must be two different integers in 1..{mmap.problem.n}, got "
                             f"{args.dims!r}")
        dims = tuple(int(v) - 1 for v in d)
    prob = mmap.problem
    at = None if args.at is None else parse_vector(args.at, prob.n, "--at")
    title = None
    if prob.parameters is not None:   # the slice of the map at theta (default the nominal)
        par = prob.parameters
        if args.theta is not None and args.at is not None:
            raise UsageError("--theta and --at both set theta; give --at's x part and --theta")
        if at is None:
            theta = None if args.theta is None else parse_vector(args.theta, None, "--theta")
            try:
                theta = par.check(theta, what="--theta")
            except ValueError as e:
                raise UsageError(str(e)) from None
            at = np.concatenate([np.zeros(par.n_x), theta])
        if any(d >= par.n_x for d in dims):
            raise UsageError(f"--dims must name states (1..{par.n_x}); theta is set by --theta")
        title = (f"{prob.name}: the map at " + ", ".join(
            f"{nm} = {v:g}" for nm, v in zip(par.names, at[par.n_x:])))
    elif args.theta is not None:
        raise UsageError(f"--theta given, but map {args.map} has no parameters")
    info = plot_coverage(mmap, args.output, dims=dims, at=at, label_sequences=args.labels,
                         title=title)
    emit(args, info, f"wrote {args.output}: {info['drawn']} of {info['sequences']} regions drawn")
    return 0


def _controller(args, mmap):
    if args.controller == "python":
        from .controller import ReferenceController

        # simulate reports the candidates of every step: all of them (no lazy membership)
        return ReferenceController(mmap, max_qps=args.max_qps, lazy_membership=False)
    if args.controller == "exact":
        from .controller import ExactController
        from .coverage import make_oracle

        return ExactController(mmap.problem, make_oracle(mmap.problem, args.oracle, args.formulation,
                                                         args.solver, args.time_limit))
    try:
        from . import core
    except ImportError as e:
        raise UsageError(f"--controller cpp needs the compiled module modemap.core, which is not "
                         f"built ({e}); run tools/setup.sh, or use --controller python") from None
    return _CppController(core, args.map, args.max_qps)


class _CppController:
    """modemap.core.Controller behind the ReferenceController step interface."""

    def __init__(self, core, path, max_qps):
        self._ctl = core.Controller(core.load_map(path), max_qps=0 if max_qps is None else max_qps,
                                    lazy_membership=False)   # every step's candidates, all of them

    def reset(self):
        self._ctl.reset()

    def step(self, x):
        from .controller import ControlStep

        r = self._ctl.step(np.asarray(x, dtype=float))
        fb = r["fallback"]
        return ControlStep(np.array(r["u"]), r["z"], r["cost"], r["n_candidates"], r["qps_solved"],
                           None if fb in (None, "none") else str(fb), qps_feasible=r["qps_feasible"],
                           chosen_index=r["chosen_index"], shifted_chosen=r["shifted_chosen"],
                           uncovered=r["uncovered"], state_refused=r["state_refused"],
                           qp_indices=list(r["qp_indices"]), qp_costs=list(r["qp_costs"]))


def cmd_simulate(args):
    from .controller import run_closed_loop
    from .map_file import read_map

    if not 1 <= args.steps <= MAX_SIMULATE_STEPS:
        raise UsageError(f"--steps must be in [1, {MAX_SIMULATE_STEPS}], got {args.steps} (simulate "
                         f"keeps the whole trajectory; for longer runs use modemap-sim)")
    mmap = read_map(args.map)
    prob = mmap.problem
    x0 = problem_state(prob, args.x0, args.theta)
    if args.max_qps is not None and args.max_qps < 1:
        raise UsageError(f"--max-qps must be >= 1, got {args.max_qps}")
    run = run_closed_loop(prob, _controller(args, mmap), x0, args.steps)
    seqs = [None if s.z is None else [i + 1 for i in s.z] for s in run.steps]
    fallbacks = {}
    for s in run.steps:
        if s.fallback:
            fallbacks[s.fallback] = fallbacks.get(s.fallback, 0) + 1
    obj = {"controller": args.controller, "max_qps": args.max_qps, "steps": len(run.steps),
           "total_cost": run.cost, "states": run.states, "inputs": run.inputs,
           "modes": [i + 1 for i in run.modes], "mode_sequences": seqs, "mode_numbering": "1-based",
           "qps_solved": [s.qps_solved for s in run.steps],
           "candidates": [s.n_candidates for s in run.steps],
           "uncovered_steps": sum(1 for s in run.steps if s.uncovered), "fallbacks": fallbacks,
           "final_state": run.states[-1], "error": run.error}
    lines = [f"t={t:4d}  x = {np.round(run.states[t], 5).tolist()}  u = {np.round(run.inputs[t], 5).tolist()}"
             f"  mode {run.modes[t] + 1}  z = {' '.join(map(str, seqs[t])) if seqs[t] else '-'}"
             + (f"  [{run.steps[t].fallback}]" if run.steps[t].fallback else "")
             for t in range(len(run.steps))] if args.verbose else []
    lines.append(f"{args.controller} controller: total cost {run.cost:.6g} over {len(run.steps)} "
                 f"steps; final state {np.round(run.states[-1], 6).tolist()}; QPs "
                 f"{sum(s.qps_solved for s in run.steps)}; uncovered steps {obj['uncovered_steps']}; "
                 f"fallbacks {fallbacks or 'none'}")
    if run.error:
        lines.append(f"stopped early: {run.error}")
    emit(args, obj, "\n".join(lines))
    return 0 if not run.error else 1


class _CmakeDirAction(argparse.Action):
    """--cmake-dir (as pybind11's --cmakedir): prints resources.cmake_dir() and exits, 0, or 1
    with the reason when this install has no CMake package."""

    def __init__(self, option_strings, dest, **kwargs):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        from .resources import cmake_dir

        d = cmake_dir()
        if d is None:
            parser.exit(1, "modemap: error: this install of modemap has no C++ CMake package "
                           "(modemap/lib/cmake/modemap); reinstall it with pip from the wheel or "
                           "the source tree\n")
        print(d)
        parser.exit(0)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="modemap",
        description="Approximate hybrid MPC with a mode-sequence map (Marcucci et al. 2017): "
                    "exact hybrid MPC, map building, inspection, simulation and the LCM demo.",
        epilog="Every command that reports numbers takes --json and then prints one JSON object. "
               "SYSTEM is a built-in name (pendulum, humanoid) or a Python file defining problem().")
    p.add_argument("--cmake-dir", action=_CmakeDirAction,
                   help="print the directory of the C++ library's CMake package (modemapConfig.cmake) "
                        "in this install and exit: cmake -Dmodemap_DIR=$(modemap --cmake-dir)")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_system_command(sub)
    _add_solve_command(sub)
    _add_build_command(sub)
    _add_inspect_command(sub)
    _add_refine_command(sub)
    _add_query_command(sub)
    _add_plot_command(sub)
    _add_simulate_command(sub)
    # `demo` and `plot log` (LCM loop, python/modemap/demo.py); after the `plot` group exists.
    from .demo import register as register_demo
    register_demo(sub)
    return p


def _add_system_command(sub):
    """modemap system."""
    s = sub.add_parser("system", help="describe a system: dims, modes, facets, P, K")
    s.add_argument("system", help="built-in name (pendulum, humanoid) or a Python file defining problem()")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_system)


def _add_solve_command(sub):
    """modemap solve."""
    s = sub.add_parser("solve", help="exact hybrid MPC (MIQP, problem (2)) at one state")
    s.add_argument("system", help="built-in name or a Python file defining problem()")
    s.add_argument("--x0", required=True, help="initial state, comma separated")
    add_theta_option(s)
    add_miqp_options(s)
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_solve)


def _add_build_command(sub):
    """modemap build."""
    s = sub.add_parser("build", help="build a mode-sequence map (Algorithm 2) and write it")
    s.add_argument("system", help="built-in name or a Python file defining problem()")
    s.add_argument("-o", "--output", required=True, help="map file to write (maps/NAME.modemap)")
    s.add_argument("--samples", type=int, default=50000, help="samples in all (default 50000)")
    s.add_argument("--seed", type=int, default=None,
                   help="sampling seed (default 0; with --resume: the map's own, and another "
                        "one is refused)")
    s.add_argument("--resume", action="store_true",
                   help="continue the build saved in OUTPUT (checkpoints are written every 30 s)")
    s.add_argument("--quality-states", type=int, default=100, metavar="K",
                   help="after the build, measure coverage and loss of optimality (1, 10 and all "
                        "QPs) at K seeded feasible states it was not built from (seed + 2000; "
                        "one exact MIQP each; default 100, 0: skip)")
    s.add_argument("--strict", action="store_true",
                   help="exit with status 3 when an oracle call failed or stopped at its time "
                        "limit (the map is written; its metadata lists those states)")
    s.add_argument("--oracle", choices=["auto", "miqp", "enumeration"], default="auto",
                   help="exact hybrid MPC at a sample: MIQP, or enumeration of the s^N condensed "
                        "QPs (auto: enumeration when s^N <= 4096)")
    s.add_argument("--formulation", choices=FORMULATIONS, default=None,
                   help="MIQP formulation (oracle miqp; default: that of modemap solve)")
    s.add_argument("--solver", choices=SOLVERS, default=None,
                   help="MIQP solver (oracle miqp; default: that of modemap solve)")
    s.add_argument("--time-limit", type=seconds_or_none, default=None, metavar="S",
                   help="per MIQP, seconds (default 10; 'none': no limit). An answer at the limit with an "
                        "incumbent is used as a feasible sequence, counted and marked unproven")
    s.add_argument("--workers", type=int, default=1,
                   help="Dask worker processes on this machine solving the MIQPs of the coming "
                        "samples ahead of the loop (oracle miqp; same map as 1 worker)")
    s.add_argument("--scheduler", metavar="tcp://HOST:PORT", default=None,
                   help="use the Dask cluster of this scheduler instead of local workers "
                        "(docs/building-maps.md: how to start one)")
    s.add_argument("--sampling", choices=["domains", "box"], default="domains",
                   help="domains: samples are the box draws some domain admits (default); "
                        "box: every draw of the sample box is a sample")
    s.add_argument("--region-form", choices=["auto", "halfspaces", "vertices"], default="auto",
                   help="how regions are stored: halfspaces (Qhull hull; facets grow as "
                        "k^floor(n/2) with k vertices) or vertices (conv of the vertices, no "
                        "hull); auto: halfspaces up to 3 states, vertices above")
    s.add_argument("--facet-budget", type=int, default=None, metavar="F",
                   help="halfspace form: most facets per polytope; a sequence that would exceed "
                        "it gets another polytope (default 4096; 0: unbounded)")
    s.add_argument("--incumbents", type=int, default=None, metavar="K",
                   help="hand the exact MIQP the sequences of the K stored entries nearest to "
                        "the sample as incumbents (default 4; 0: none; the answer does not "
                        "depend on them, only the time)")
    s.add_argument("--support-points", type=int, default=None, metavar="K",
                   help="vertex form: after each growth, K more vertices in random directions "
                        "(LPs over the lifted set): regions approach X_f^z with fewer MIQPs "
                        "(default %d n for n states; 0: none)" % SUPPORT_POINTS_PER_DIM)
    s.add_argument("--reproducible", action="store_true",
                   help="no timings or timestamps in the map file: the same seed gives the same bytes")
    s.add_argument("--checkpoint-every", type=float, default=30.0, metavar="S",
                   help="seconds between checkpoints (default 30)")
    s.add_argument("--no-progress", action="store_true", help="no progress on stderr")
    s.add_argument("--json", action="store_true", help="print one JSON object (the build summary)")
    s.set_defaults(func=cmd_build)


def _add_inspect_command(sub):
    """modemap inspect."""
    s = sub.add_parser("inspect", help="describe a map file: dims, sequences, facets, metadata")
    s.add_argument("map", help="map file")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_inspect)


def _add_refine_command(sub):
    """modemap refine."""
    s = sub.add_parser("refine", help="optimality-aware refinement: add the optimal sequence "
                       "where the map's best candidate is far from exact MPC")
    s.add_argument("map", help="map file written by modemap build")
    s.add_argument("-o", "--output", required=True, help="refined map file to write")
    s.add_argument("--samples", type=int, default=2000,
                   help="seeded domain states to compare with the exact MIQP (default 2000)")
    s.add_argument("--threshold", type=float, default=0.05,
                   help="refine where the map's best candidate costs more than (1 + T) times the "
                        "optimum (default 0.05)")
    s.add_argument("--seed", type=int, default=1, help="sampling seed (default 1)")
    s.add_argument("--x0-file", help="states to treat first (one comma-separated state per line, "
                   "# comments), e.g. states the map must cover")
    s.add_argument("--test-states", type=int, default=200,
                   help="seeded feasible states (other than the samples) on which the loss is "
                        "measured before and after (default 200; 0: skip)")
    s.add_argument("--time-limit", type=positive_seconds, default=None, metavar="S",
                   help="per exact MIQP (an unproven answer is never acted on)")
    s.add_argument("--reproducible", action="store_true",
                   help="no timings or timestamps in the metadata: the same input and arguments "
                        "give the same bytes (on the same machine and pinned libraries)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_refine)


def _add_query_command(sub):
    """modemap query."""
    s = sub.add_parser("query", help="candidate mode sequences (1-based) of the map at states")
    s.add_argument("map", help="map file")
    s.add_argument("--x0", help="state, comma separated")
    add_theta_option(s)
    s.add_argument("--x0-file", help="CSV with one state per line (JSON output: a list, same "
                                     "order; a parametric map's rows hold x then theta)")
    s.add_argument("--json", action="store_true", help="print JSON")
    s.set_defaults(func=cmd_query)


def _add_plot_command(sub):
    """modemap plot."""
    plot = sub.add_parser("plot", help="figures")
    plot_sub = plot.add_subparsers(dest="plot_kind", required=True, metavar="KIND")
    s = plot_sub.add_parser("coverage", help="the map's inner approximations (paper Fig. 5 top)")
    s.add_argument("map", help="map file")
    s.add_argument("-o", "--output", required=True, help="PNG to write")
    s.add_argument("--dims", help="two 1-based state coordinates to draw (default 1,2)")
    s.add_argument("--at", help="for n > 2: the state the slice passes through (default 0)")
    s.add_argument("--theta", help="a parametric map: draw its slice at these parameters "
                                   "(default the nominal; docs/parametric.md)")
    s.add_argument("--labels", action="store_true", help="write each region's mode sequence")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_plot_coverage)


def _add_simulate_command(sub):
    """modemap simulate."""
    s = sub.add_parser("simulate", help="closed loop of the nominal system with Algorithm 1")
    s.add_argument("map", help="map file")
    s.add_argument("--x0", required=True, help="initial state, comma separated")
    add_theta_option(s)
    s.add_argument("--steps", type=int, default=100, help="control steps (default 100)")
    s.add_argument("--max-qps", type=int, default=None, help="QPs per step (default: all)")
    s.add_argument("--controller", choices=["python", "exact", "cpp"], default="python",
                   help="python: the reference Algorithm 1 in Python (the default), exact: exact "
                        "hybrid MPC at every step, cpp: modemap.core, the C++ controller of "
                        "modemap-controller")
    s.add_argument("--oracle", choices=["auto", "miqp", "enumeration"], default="auto",
                   help="exact hybrid MPC solver for --controller exact")
    add_miqp_options(s, "for --controller exact with the miqp oracle; ")
    s.add_argument("--verbose", "-v", action="store_true",
                   help="print one line per step (t, x, u, mode, sequence, fallback) before the "
                        "summary")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_simulate)


# Options whose value is a comma-separated vector that may start with '-': "--x0 -0.05,0.1" is
# taken as "--x0=-0.05,0.1" (argparse would read "-0.05,0.1" as an option).
_VECTOR_OPTIONS = ("--x0", "--at", "--dims", "--theta")
_NUMBERS = re.compile(r"^-[0-9.][0-9.,eE+\- ]*$")


def _join_negative_vectors(argv):
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a in _VECTOR_OPTIONS and i + 1 < len(argv) and _NUMBERS.match(argv[i + 1]):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def main(argv=None) -> int:
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(_join_negative_vectors(argv))
    try:
        return args.func(args)
    except UsageError as e:
        print(f"modemap: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # stdout closed early (e.g. piped into head): not an error of ours
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except (ValueError, OSError, MemoryError) as e:
        msg = str(e) or type(e).__name__
        if isinstance(e, OSError) and e.filename:
            msg = f"{e.filename}: {e.strerror}"
        print(f"modemap: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("modemap: interrupted", file=sys.stderr)
        return 130
    finally:
        release_output_locks()   # a command's output locks end with it (main may run again)


if __name__ == "__main__":
    sys.exit(main())
