"""Batch evaluation of tuning candidates: local processes or the Dask engine.

An evaluator is the search's :data:`~arssmc.tune.search.BatchEvaluate`: called with points
and the incumbent's bound, it returns one :class:`~arssmc.tune.search.Outcome` per point, in
order. :class:`Evaluator` spreads them over local processes (each holding its own
:class:`~arssmc.tune.objective.Objective`); :class:`DaskEvaluator` over the engine of
``arssmc robustness`` (a running cluster, or a local one). A point's outcome depends only on
the point and the bound, never on where it ran. Both are context managers.
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from typing import Any

from .objective import Objective
from .problem import TuneProblem
from .search import Outcome


_WORKER: Objective | None = None  # per worker process, set by the pool initializer


def _init_worker(problem: TuneProblem) -> None:
    global _WORKER
    _WORKER = Objective(problem)


def _work(task: tuple[tuple[float, ...], float]) -> Outcome:
    x, bound = task
    return _WORKER.evaluate(x, bound)


class Evaluator:
    """Batch evaluation over ``jobs`` local processes (1: in this process). Use as a context.
    ``batch``: the points evaluated at once."""

    def __init__(self, problem: TuneProblem, jobs: int = 1):
        self.problem = problem
        self.jobs = self.batch = max(1, int(jobs))
        self._local: Objective | None = None
        self._pool: ProcessPoolExecutor | None = None

    @property
    def local(self) -> Objective:
        if self._local is None:
            self._local = Objective(self.problem)
        return self._local

    def __enter__(self) -> "Evaluator":
        if self.jobs > 1:
            self._pool = ProcessPoolExecutor(max_workers=self.jobs, initializer=_init_worker,
                                             initargs=(self.problem,))
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __call__(self, points: list[tuple[float, ...]], bound: float) -> list[Outcome]:
        if self._pool is None:
            return [self.local.evaluate(x, bound) for x in points]
        return list(self._pool.map(_work, [(x, bound) for x in points], chunksize=1))


_DASK_OBJECTIVE: tuple[TuneProblem, Objective] | None = None  # per Dask worker process


def _dask_work(problem: TuneProblem, x: tuple[float, ...], bound: float) -> Outcome:
    """One point on a Dask worker; the worker's :class:`Objective` (its prepared scenarios) is
    built once per problem."""
    global _DASK_OBJECTIVE
    held = _DASK_OBJECTIVE
    if held is None or (held[0] is not problem and held[0].fingerprint() != problem.fingerprint()):
        held = _DASK_OBJECTIVE = (problem, Objective(problem))
    return held[1].evaluate(x, bound)


class DaskEvaluator(Evaluator):
    """Batch evaluation on the engine of ``arssmc robustness`` (:func:`arssmc.robust_engine.dask_client`):
    the running cluster at ``scheduler``, else a ``LocalCluster`` of ``workers`` processes
    (default one per core); ``workers=0``: in this process. A point's outcome depends only on
    the point and the bound, never on the worker that ran it, so a search gives the same
    result on any number of workers. ``batch``: the points evaluated at once (the cluster's
    worker threads). Use as a context."""

    def __init__(self, problem: TuneProblem, scheduler: str | None = None, workers: int | None = None):
        super().__init__(problem, 1)
        self.scheduler = scheduler
        self.workers = workers
        self._client: Any = None
        self._problem_future: Any = None
        self._context: Any = None

    def __enter__(self) -> "DaskEvaluator":
        if self.scheduler is None and self.workers == 0:
            return self
        from ..robust_engine import dask_client

        self._context = dask_client(self.scheduler, self.workers)
        self._client = self._context.__enter__()
        try:
            self._problem_future = self._client.scatter(self.problem, broadcast=True)
            self.batch = max(1, sum(self._client.nthreads().values()))
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc) -> None:
        if self._context is not None:
            self._context.__exit__(*exc)
            self._context = self._client = self._problem_future = None

    def __call__(self, points: list[tuple[float, ...]], bound: float) -> list[Outcome]:
        if self._client is None:
            return [self.local.evaluate(x, bound) for x in points]
        futures = [self._client.submit(_dask_work, self._problem_future, x, bound, pure=False)
                   for x in points]
        return self._client.gather(futures)
