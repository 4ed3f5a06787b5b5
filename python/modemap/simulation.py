"""Closed-loop simulation of a PWA system in Python: any policy x -> (u, info), e.g. the exact
hybrid MPC (``exact_mpc_policy``) or the reference Algorithm 1 (modemap.controller)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np


class Trajectory(NamedTuple):
    """A run of the closed loop, one row per state, as the plots take it (modemap.plotting). A
    recorded LCM run gives one (``lcm_loop.LoopLog.trajectory()``). Mode indices are 0-based,
    -1 for none; a tuple, so ``steps, X, U, modes, pushed, sources, lat = traj`` works."""

    steps: np.ndarray          # (T,) step index of each state
    states: np.ndarray         # (T, n)
    inputs: np.ndarray         # (T, m), NaN where no command answered the state
    modes: np.ndarray          # (T,) mode used at step k (-1: none)
    pushed: np.ndarray         # (T,) bool: a push was applied at this state
    sources: np.ndarray        # (T,) command source of the answer (0 map, > 0 fallback, -1 none)
    latencies_us: np.ndarray   # (T,) latency of the answering step, NaN when unknown

    def trajectory(self) -> "Trajectory":
        """Itself: the plots take anything with ``trajectory()`` (this, or a recorded run)."""
        return self


@dataclass
class ClosedLoopResult:
    states: np.ndarray        # (T + 1, n)
    inputs: np.ndarray        # (T, m)
    modes: list               # 0-based mode of the system at each step
    infos: list = field(default_factory=list)
    stopped: str = ""         # why the run stopped early ("" if it ran all steps)

    @property
    def steps(self) -> int:
        return len(self.inputs)

    def stage_cost(self, Q, R) -> float:
        """sum_t |x_t|_Q^2 + |u_t|_R^2 over the applied trajectory."""
        return float(sum(x @ Q @ x + u @ R @ u for x, u in zip(self.states[:-1], self.inputs)))

    def to_json(self) -> dict:
        return {"states": self.states.tolist(), "inputs": self.inputs.tolist(),
                "modes": [int(i) + 1 for i in self.modes], "steps": self.steps,
                "stopped": self.stopped}


def exact_mpc_policy(problem, formulation=None, solver=None, time_limit=None):
    """u = first input of the exact hybrid MPC (2) solution at x; info has cost and sequence.

    The previous step's sequence, shifted and ended in mode 1 (feasible on the nominal system,
    Theorem 1), is handed to the solver as an incumbent."""
    from .hybrid_mpc import solve_miqp   # here: the log readers import this module, not the MIQP

    last = {"z": None}

    def policy(x):
        inc = [] if last["z"] is None else [tuple(last["z"][1:]) + (0,)]
        res = solve_miqp(problem, x, formulation=formulation, solver=solver, time_limit=time_limit,
                         incumbents=inc)
        if not res.has_solution:
            return None, {"status": res.status, "message": res.message}
        last["z"] = res.z
        return res.u[0], {"status": res.status, "cost": res.cost, "z": res.z,
                          "solve_time_s": res.solve_time_s}

    return policy


def closed_loop(problem, policy, x0, steps: int, stop_tol: float = 0.0) -> ClosedLoopResult:
    """Run ``steps`` steps of x+ = PWA(x, policy(x)). Stops early when the policy returns no input,
    when (x, u) leaves every domain, or (if stop_tol > 0) when |x| < stop_tol."""
    sys_ = problem.system
    x = np.asarray(x0, dtype=float).reshape(-1)
    if x.size != sys_.n:
        raise ValueError(f"x0 has {x.size} entries, the system has state dimension {sys_.n}")
    states, inputs, modes, infos = [x], [], [], []
    stopped = ""
    for _ in range(int(steps)):
        u, info = policy(x)
        infos.append(info)
        if u is None:
            stopped = f"policy returned no input ({info.get('status', '?')})"
            break
        u = np.asarray(u, dtype=float).reshape(-1)
        try:
            x, mode = sys_.step(x, u)
        except ValueError as e:
            stopped = str(e)
            break
        states.append(x)
        inputs.append(u)
        modes.append(mode)
        if stop_tol > 0 and np.linalg.norm(x) < stop_tol:
            break
    return ClosedLoopResult(np.array(states), np.array(inputs).reshape(-1, sys_.m), modes, infos,
                            stopped)
