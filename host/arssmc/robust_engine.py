"""Evaluate the samples of a robustness study: compiled closed loops, chunks on Dask workers.

A :class:`Study` is everything a result depends on (spec, distributions, trajectories,
controllers, number of samples, seed, duration). :func:`evaluate_chunk` runs samples
``start .. stop - 1``: each sample's conditions (:func:`arssmc.robust_sample.draw`) on every
trajectory with every controller, closed loop in float32 as on the board, through the
compiled evaluators (:func:`arssmc.tune_eval.run` for ARSSMC, :func:`arssmc.baseline_eval.run`
for ARSMC and PID) on a scenario prepared once per worker and adjusted per sample (the
plant's parameters, the noise stream, latency, output delay, F_ex, the failure bound). A
run that raises is a row with status ``"error"`` and its reason; nothing is dropped.

:func:`run_study` spreads the chunks over a Dask cluster (``dask.distributed``,
:func:`dask_client`, also the engine of ``arssmc tune --monte-carlo``): a ``LocalCluster``
with one single-threaded worker process per core unless a scheduler address is given, or
this process alone (``workers=0``). Each finished chunk is written at once to
the output directory (:mod:`arssmc.robust_store`), so an interrupted study resumes with the
chunks that are missing. A sample's rows depend only on the study and its index, never on
the worker that ran it or the number of workers.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import sys
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Callable, Iterator

import numpy as np

from . import __version__
from .robust_sample import Conditions, draw
from .core.errors import SpecError
from .core.spec import Robustness, Spec

RESULT_COLUMNS = ("sample", "trajectory", "controller", "status", "reason", "t_fail_s", "iae_x",
                  "iae_y", "iae_phi", "energy_v2s", "tv_v", "sat_fraction", "mu_peak_x",
                  "mu_peak_y", "mu_peak_phi")
STATUSES = ("ok", "failed", "error")


@dataclass(frozen=True)
class Study:
    """One robustness study (module docstring). ``chunk``: samples per task and per file."""

    spec: Spec
    robustness: Robustness
    trajectories: tuple[str, ...]
    controllers: tuple[str, ...]
    samples: int
    seed: int = 1
    duration_s: float | None = None
    chunk: int = 50

    def describe(self) -> dict:
        """Everything the results depend on (the fingerprint hashes it)."""
        return {"arssmc": __version__, "spec": self.spec.name, "spec_sha256": self.spec.sha256,
                "robustness": dataclasses.asdict(self.robustness),
                "trajectories": list(self.trajectories), "controllers": list(self.controllers),
                "samples": self.samples, "seed": self.seed, "duration_s": self.duration_s,
                "chunk": self.chunk}

    def fingerprint(self) -> str:
        text = json.dumps({k: v for k, v in self.describe().items() if k != "samples"},
                          sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()

    def chunks(self) -> list[tuple[int, int]]:
        """``(start, stop)`` of every chunk, in order."""
        return [(a, min(a + self.chunk, self.samples)) for a in range(0, self.samples, self.chunk)]

    def duration_of(self, trajectory) -> float:
        return float(self.duration_s if self.duration_s is not None
                     else (self.spec.experiment.duration_s or trajectory.duration_s))


# ---------------------------------------------------------------------------- one worker
_CACHE: dict[tuple, Any] = {}  # per process: prepared scenarios and folded gains of a study


def _base(study: Study, trajectory: str, disturbance: str):
    """The scenario of (trajectory, disturbance) prepared once per process, the Disturbances,
    and the folded constants of every controller."""
    key = (study.fingerprint(), trajectory, disturbance)
    hit = _CACHE.get(key)
    if hit is not None:
        return hit
    from . import baseline_eval, tune_eval
    from .core.scenario import Disturbances
    from .core.trajectory import load_trajectory

    spec = study.spec
    traj = load_trajectory(trajectory)
    # the prepared scenario does not depend on the law (tune_eval.prepare names ARSSMC only)
    as_arssmc = dataclasses.replace(spec, controller=dataclasses.replace(spec.controller, kind="arssmc"))
    prep = tune_eval.prepare(as_arssmc, traj, study.duration_of(traj), None,
                             "none" if disturbance == "none" else None)
    d = spec.experiment.disturbance
    dist = Disturbances(dataclasses.replace(d, kind="none") if disturbance == "none" else d, traj.name)
    laws = {}
    for kind in study.controllers:
        g = spec.controller.gains_for(kind, traj.name)
        laws[kind] = g if kind == "arssmc" else baseline_eval.fold_gains(spec, kind, g, dist.psi_rad,
                                                                         dist.lever_m)
    if len(_CACHE) > 16:
        _CACHE.clear()
    _CACHE[key] = (prep, dist, laws)
    return _CACHE[key]


def sample_prepared(study: Study, prep, dist, c: Conditions):
    """``prep`` adjusted to sample ``c``: its plant, noise stream, latency, output delay,
    F_ex factor and the failure bound (``tune_eval.Prepared`` fields)."""
    from .core.plant import plant_params

    s = study.spec.sensor
    n = prep.ref.shape[0]
    sd = np.array([s.position_noise_m, s.position_noise_m, s.angle_noise_rad]) * c.noise_factor
    if np.any(sd > 0):  # the stream of sensor.PoseSensor with the sample's seed
        blocks = -(-n // 1024)
        noise = np.random.default_rng(c.noise_seed).standard_normal((blocks * 1024, 3))[:n] * sd
    else:
        noise = np.zeros((n, 3))
    iflags = prep.iflags.copy()
    iflags[2] = c.latency_periods
    scal = prep.scal.copy()
    scal[1] = min(study.robustness.failure_error_m, study.spec.experiment.divergence_error_m)
    scal[4] *= c.f_ex_factor
    scal[8] = c.output_delay_periods
    return dataclasses.replace(prep, p=plant_params(c.robot, dist.psi_rad, dist.lever_m), noise=noise,
                               iflags=iflags, scal=scal, fex=prep.fex * c.f_ex_factor)


def run_one(study: Study, c: Conditions, trajectory: str, kind: str) -> dict:
    """One run -> a row of :data:`RESULT_COLUMNS` (without the conditions)."""
    from . import baseline_eval, tune_eval

    row: dict[str, Any] = {"sample": c.index, "trajectory": trajectory, "controller": kind}
    try:
        prep, dist, laws = _base(study, trajectory, c.disturbance)
        p = sample_prepared(study, prep, dist, c)
        if kind == "arssmc":
            r = tune_eval.run(p, laws[kind])
        else:
            r = baseline_eval.run(p, kind, laws[kind])
    except Exception as exc:  # recorded with its reason, never lost
        row.update(status="error", reason=f"{type(exc).__name__}: {exc}", t_fail_s=math.nan)
        for k in RESULT_COLUMNS[6:]:
            row[k] = math.nan
        return row
    ok = int(r[0]) == tune_eval.OK
    bound = p.scal[1]
    row.update(status="ok" if ok else "failed",
               reason="" if ok else (f"diverged or a tracking error beyond {bound:g} m (rad) at "
                                     f"t = {r[1]:.4g} s"),
               t_fail_s=float(r[1]), iae_x=float(r[2]), iae_y=float(r[3]), iae_phi=float(r[4]),
               energy_v2s=float(np.sum(r[5:9])), tv_v=float(np.sum(r[9:13])), sat_fraction=float(r[13]),
               mu_peak_x=float(r[14]), mu_peak_y=float(r[15]), mu_peak_phi=float(r[16]))
    return row


def evaluate_chunk(study: Study, start: int, stop: int) -> list[dict]:
    """The rows of samples ``start .. stop - 1``: per sample, per trajectory, per controller,
    with the sample's conditions (:data:`arssmc.robust_sample.CONDITION_COLUMNS`)."""
    rows = []
    for i in range(start, stop):
        try:
            c = draw(study.spec, study.robustness, study.seed, i)
        except Exception as exc:  # a sample that cannot be drawn is still a row per run
            for t in study.trajectories:
                for kind in study.controllers:
                    rows.append({"sample": i, "trajectory": t, "controller": kind, "status": "error",
                                 "reason": f"{type(exc).__name__}: {exc}"})
            continue
        cols = c.columns()
        for t in study.trajectories:
            for kind in study.controllers:
                rows.append({**run_one(study, c, t, kind), **cols})
    return rows


# ---------------------------------------------------------------------------- the cluster
def run_study(study: Study, store, *, scheduler: str | None = None, workers: int | None = None,
              progress: bool = True, on_chunk: Callable[[int], None] | None = None) -> dict:
    """Evaluate the chunks of ``study`` that ``store`` (:class:`arssmc.robust_store.Store`) does
    not hold yet and write each one as it finishes. ``scheduler``: a Dask scheduler address
    (``tcp://HOST:8786``); else ``workers`` worker processes on a LocalCluster (default: one
    per core), or 0 to run in this process. Returns counts: ``chunks``, ``resumed`` (already in
    the store), ``ran`` (chunks) and ``samples_ran``."""
    todo = [ch for ch in study.chunks() if not store.has(ch)]
    resumed = len(study.chunks()) - len(todo)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=study.samples, initial=study.samples - sum(b - a for a, b in todo),
                   desc="robustness", unit="sample", file=sys.stderr, dynamic_ncols=True)

    def finished(ch, rows):
        store.write(ch, rows)
        if bar is not None:
            bar.update(ch[1] - ch[0])
        if on_chunk is not None:
            on_chunk(ch[0])

    try:
        if scheduler is None and workers == 0:
            for ch in todo:
                finished(ch, evaluate_chunk(study, *ch))
        elif todo:
            _on_dask(study, todo, finished, scheduler, workers)
    finally:
        if bar is not None:
            bar.close()
    return {"chunks": len(study.chunks()), "resumed": resumed, "ran": len(todo),
            "samples_ran": sum(b - a for a, b in todo)}


@contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None) -> Iterator[Any]:
    """A ``dask.distributed`` client for the time of the ``with``: on the running cluster at
    ``scheduler`` (``tcp://HOST:8786``), else on a ``LocalCluster`` of ``workers``
    single-threaded worker processes (default: one per core), closed on leaving. A scheduler
    that does not answer is a :class:`SpecError` naming ``--scheduler``."""
    from dask.distributed import Client, LocalCluster

    cluster = None
    if scheduler is None:
        n = workers or os.cpu_count() or 1
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=":0", silence_logs=40)
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler)
        except (OSError, TimeoutError, ValueError) as exc:
            raise SpecError("--scheduler", f"no Dask scheduler answers at {scheduler!r} ({exc}); "
                                           "expected the address of a running one, tcp://HOST:8786") from None
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _on_dask(study: Study, todo, finished, scheduler: str | None, workers: int | None) -> None:
    from dask.distributed import as_completed

    with dask_client(scheduler, workers) as client:
        fut_study = client.scatter(study, broadcast=True)
        futures = {client.submit(evaluate_chunk, fut_study, a, b, pure=False): (a, b) for a, b in todo}
        for fut in as_completed(futures):
            finished(futures[fut], fut.result())
