"""What a build writes into its map's metadata and reads back to resume: the counts of
Algorithm 2 (``BuildStats``, metadata "stats") and the build record (``BuildRecord``, metadata
"build"). Both are written by ``to_json`` and read by ``from_json`` here and nowhere else."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
import numpy as np

#: The outcome of one processed sample (MapBuilder's ``recorded_label``).
LABELS = ("covered", "outside_domains", "relaxation_infeasible", "infeasible", "oracle_error",
          "grown", "grow_incomplete", "degenerate")


@dataclass
class BuildStats:
    """Counts of Algorithm 2. samples = covered + outside_domains + relaxation_infeasible +
    infeasible + oracle_errors + grown + grow_incomplete + degenerate. With domain sampling,
    ``samples`` counts the states some domain admits and ``box_samples`` every state drawn from
    the sample box (the others are skipped); with box sampling the two are equal."""

    samples: int = 0
    box_samples: int = 0
    covered: int = 0
    outside_domains: int = 0
    relaxation_infeasible: int = 0
    infeasible: int = 0
    oracle_errors: int = 0
    oracle_time_limit: int = 0
    grown: int = 0
    grow_incomplete: int = 0
    facet_budget_limited: int = 0
    new_polytopes_for_budget: int = 0
    degenerate: int = 0
    oracle_calls: int = 0
    oracle_time_s: float = 0.0
    filter_lps: int = 0
    filter_time_s: float = 0.0
    sampling_lps: int = 0
    sampling_time_s: float = 0.0
    membership_time_s: float = 0.0
    wall_time_s: float = 0.0

    def count(self, label: str):
        """One more sample with this outcome (one of LABELS)."""
        if label == "covered":
            self.covered += 1
        elif label == "outside_domains":
            self.outside_domains += 1
        elif label == "relaxation_infeasible":
            self.relaxation_infeasible += 1
        elif label == "infeasible":
            self.infeasible += 1
        elif label == "oracle_error":
            self.oracle_errors += 1
        elif label == "grown":
            self.grown += 1
        elif label == "grow_incomplete":
            self.grow_incomplete += 1
        elif label == "degenerate":
            self.degenerate += 1
        else:
            raise ValueError(f"unknown sample outcome {label!r}; expected one of {LABELS}")

    def to_json(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_json(cls, obj) -> "BuildStats":
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in obj.items() if k in names})


@dataclass
class BuildRecord:
    """metadata["build"]: where the build stands and the settings a resume must keep.

    ``pending_incumbents``: the incumbents of the current batch's samples not yet processed, by
    box-draw index (a resumed build hands the oracle the same ones). ``unproven_polytopes``: the
    entries no proven-optimal oracle answer grew; ``full_polytopes``: those whose growth hit the
    facet budget. The field order is the order in the file."""

    samples_done: int
    box_samples_done: int
    target_samples: int
    complete: bool
    batch_size: int
    sampling: str
    facet_budget: int        # 0: unbounded
    form: str
    incumbents: int
    support_points: int
    pending_incumbents: dict = field(default_factory=dict)   # box-draw index -> [tuple]
    unproven_polytopes: list = field(default_factory=list)
    full_polytopes: list = field(default_factory=list)
    #: the samples where the oracle gave no proven answer, in sample order, at most
    #: MAX_RECORDED_FAILURES: {"x": state, "status": "error" | "time_limit", "message": ...}
    #: (written only when there is one, so a clean build's file is as before)
    oracle_failures: list = field(default_factory=list)

    def to_json(self) -> dict:
        out = asdict(self)
        out["pending_incumbents"] = {str(i): [list(z) for z in zs]
                                     for i, zs in self.pending_incumbents.items()}
        if not self.oracle_failures:
            del out["oracle_failures"]
        return out

    @classmethod
    def from_json(cls, build) -> "BuildRecord":
        """The record of a map's metadata["build"]; a ValueError when there is none. Maps of
        older builds lack some fields: they get the settings those builds used."""
        if not isinstance(build, dict) or "samples_done" not in build:
            raise ValueError("cannot resume: the map has no build record (was it written by "
                             "'modemap build'?)")
        done = int(build["samples_done"])
        return cls(
            samples_done=done,
            box_samples_done=int(build.get("box_samples_done", done)),
            target_samples=int(build.get("target_samples", done)),
            complete=bool(build.get("complete", True)),
            batch_size=int(build.get("batch_size", 0)),
            sampling=build.get("sampling", "box"),
            facet_budget=build.get("facet_budget", 0) or 0,
            form=build.get("form", "halfspaces"),
            incumbents=build.get("incumbents", 0),
            support_points=build.get("support_points", 0),
            pending_incumbents={int(i): [tuple(int(m) for m in z) for z in zs]
                                for i, zs in build.get("pending_incumbents", {}).items()},
            unproven_polytopes=[int(k) for k in build.get("unproven_polytopes", [])],
            full_polytopes=[int(k) for k in build.get("full_polytopes", [])],
            oracle_failures=[_failure(f) for f in build.get("oracle_failures", [])
                             ][:MAX_RECORDED_FAILURES])

    def settings(self) -> dict:
        """The MapBuilder options a resumed build takes from this record (RESUMED_SETTINGS)."""
        return {k: getattr(self, k) for k in RESUMED_SETTINGS}


#: Oracle failures (errors and time limits) listed in the record; the counts go on beyond it.
MAX_RECORDED_FAILURES = 1000


def oracle_failure(x, status: str, message: str) -> dict:
    """One entry of BuildRecord.oracle_failures."""
    return {"x": [float(v) for v in x], "status": str(status), "message": str(message)[:300]}


def _failure(f) -> dict:
    if not (isinstance(f, dict) and isinstance(f.get("x"), list)):
        raise ValueError("the map's build record has a malformed oracle_failures entry")
    return oracle_failure(f["x"], f.get("status", "error"), f.get("message", ""))


def describe_failures(failures, first: int = 3) -> str:
    """The first few failures for a summary line: 'x = [..] (error: ...); ...'."""
    parts = [f"x = [{', '.join(f'{v:.4g}' for v in f['x'])}] ({f['status']}: {f['message']})"
             for f in failures[:first]]
    more = len(failures) - first
    return "; ".join(parts) + (f"; and {more} more (metadata build.oracle_failures)" if more > 0 else "")


#: MapBuilder options that a resumed build takes from the map's record, not from its caller.
RESUMED_SETTINGS = ("sampling", "facet_budget", "form", "incumbents", "support_points")


def strip_times(obj):
    """Metadata without timings and timestamps (``--reproducible``)."""
    if isinstance(obj, dict):
        return {k: strip_times(v) for k, v in obj.items()
                if not (k.endswith("_time_s") or k == "created" or k == "setup_time_s")}
    return obj


def check_same_problem(stored, problem):
    """Refuse to resume a map built for another system or other MPC settings (ValueError naming
    what differs)."""
    a, b = stored.system, problem.system
    why = None
    if (a.n, a.m, a.n_modes, stored.N) != (b.n, b.m, b.n_modes, problem.N):
        why = (f"dimensions differ (map: n={a.n}, m={a.m}, {a.n_modes} modes, N={stored.N}; "
               f"system: n={b.n}, m={b.m}, {b.n_modes} modes, N={problem.N})")
    else:
        for i, (ma, mb) in enumerate(zip(a.modes, b.modes), start=1):
            if not (np.allclose(ma.A, mb.A) and np.allclose(ma.B, mb.B) and np.allclose(ma.c, mb.c)
                    and ma.domain.A.shape == mb.domain.A.shape
                    and np.allclose(ma.domain.A, mb.domain.A) and np.allclose(ma.domain.b, mb.domain.b)):
                why = f"mode {i} differs"
                break
        else:
            for nm in ("Q", "R", "P"):
                if not np.allclose(getattr(stored, nm), getattr(problem, nm)):
                    why = f"{nm} differs"
            if stored.terminal_set.A.shape != problem.terminal_set.A.shape:
                why = "terminal set differs"
    if why:
        raise ValueError(f"cannot resume: the map was built for a different problem: {why}")


def pending_after(incumbents: dict, box_done: int) -> dict:
    """The incumbents of the samples not yet drawn (box-draw index >= box_done)."""
    return {i: zs for i, zs in incumbents.items() if i >= box_done}

