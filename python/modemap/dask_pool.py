"""Steps 2-4 of coming samples on a dask.distributed cluster (``modemap build --workers`` and
``--scheduler``). The loop of modemap.coverage applies the answers in sample order, so the map is
the one of a serial build; a task that does not come back is decided in the main process."""
from __future__ import annotations

import dataclasses

import numpy as np

from .feasibility import FeasibilityFilter, decide
from .oracles import make_oracle

# The filter and the oracle of the build a worker process serves, set up by its first task.
_WORKER: dict = {}


class SchedulerError(RuntimeError):
    """The Dask scheduler given by --scheduler cannot be reached."""


def _worker_decide(key, problem, spec, seed, lp_prefilter, check_domains, x, incumbents=()):
    """A Dask task: steps 2-4 at x. The filter and the oracle are set up once per worker process
    (``key`` names the build) and kept for the following tasks."""
    st = _WORKER.get(key)
    if st is None:
        _WORKER.clear()
        # the workers use the filter's LPs only (the vectorized outer bound runs in the loop)
        st = _WORKER[key] = (FeasibilityFilter(problem, np.random.default_rng([seed, 1]),
                                               outer_bound=False),
                             make_oracle(problem, **spec))
    return decide(st[0], st[1], lp_prefilter, x, check_domains, incumbents)


class DaskPool:
    """A local cluster of ``workers`` single-threaded processes, or the scheduler at
    ``address``. ``spec``: the oracle's ``worker_spec()`` (``make_oracle`` keywords).
    ``submit(x, incumbents)`` returns a future of ``feasibility.decide``'s answer."""

    def __init__(self, problem, spec: dict, seed, lp_prefilter, check_domains, workers=1,
                 address=None, connect_timeout_s=10.0):
        import logging
        import uuid

        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise SchedulerError("Dask is not installed: pip install 'dask[distributed]' "
                                 "(tools/setup.sh installs it)") from None
        self.cluster = None
        if address is None:
            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                        dashboard_address="127.0.0.1:0",  # no fixed port
                                        silence_logs=logging.ERROR)
            self.client = Client(self.cluster)
        else:
            try:
                self.client = Client(address, timeout=f"{connect_timeout_s}s")
            except (OSError, TimeoutError, ValueError) as e:
                raise SchedulerError(f"cannot reach the Dask scheduler at {address}: "
                                     f"{type(e).__name__}: {e}") from None
        self.threads = max(1, sum(self.client.nthreads().values()))
        # a task not back after this long (a lost or stuck worker) is decided in the main process
        self.task_timeout_s = 60.0 + 3.0 * (spec.get("time_limit") or 60.0)
        # the problem's private caches ("_..." keys) are rebuilt in the worker, not shipped
        prob = dataclasses.replace(problem, info={k: v for k, v in problem.info.items()
                                                  if not str(k).startswith("_")})
        self._problem = self.client.scatter(prob, broadcast=True, hash=False)
        self._args = (uuid.uuid4().hex, self._problem, spec, seed, lp_prefilter, check_domains)
        self.remote_failures = 0

    def submit(self, x, incumbents=()):
        return self.client.submit(_worker_decide, *self._args, x, list(incumbents), pure=False)

    def close(self):
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()
