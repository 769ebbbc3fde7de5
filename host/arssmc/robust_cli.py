"""``arssmc robustness``: a Monte-Carlo study of the controllers over sampled robots and conditions.

What a study varies comes from the spec's ``[robustness]`` table (:class:`arssmc.core.spec.Robustness`;
without one: the defaults, +-20 % on the robot's parameters), changed by ``--spread``. The
samples run on Dask (:mod:`arssmc.robust_engine`), their rows land in ``--out`` as they finish
(:mod:`arssmc.robust_store`; the same command resumes an interrupted study), then the report
(:mod:`arssmc.robust_report`): ``samples.parquet``, ``summary.md`` / ``summary.json``,
``iae_distributions.png``, ``worst_paths.png`` (the worst samples replayed on the reference
model), and ``board_vs_model.md``: the ``--replay K`` (default 1) worst samples of each
controller on the emulated board, beside the model.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING

from .core.errors import SpecError

from .core.spec import (CONTROLLER_KINDS, ROBUSTNESS_PARAMETERS, Robustness, Spec, _Reader, load_spec,
                   parse_robustness)

_log = logging.getLogger(__name__)

# the tolerances of the model-against-emulated-board test (hil_tests/test_hil_rig.py)
BOARD_IAE_REL = 0.35
BOARD_PATH_M = 0.006
BOARD_PATH_RAD = 0.003

if TYPE_CHECKING:  # the engine imports dask: only when a study runs
    from .robust_engine import Study


def parse_spread(text: str | None, spec: Spec) -> Robustness:
    """``--spread``: ``S`` (every robot parameter uniform on 1 +- S) and/or ``FIELD=VALUE`` items,
    VALUE a spread ``S``, a range ``LOW:HIGH`` or a choice ``A|B|...`` (numbers, or the
    disturbance scenarios ``spec|none``), on top of the spec's ``[robustness]`` table."""
    base = spec.robustness or parse_robustness(_Reader({}, "robustness"), spec)
    if not text:
        return base
    doc: dict = {}
    for item in (x.strip() for x in text.split(",") if x.strip()):
        key, sep, val = item.partition("=")
        if not sep:
            try:
                s = float(key)
            except ValueError:
                raise SpecError("--spread", f"expected S or FIELD=VALUE items, got {item!r}") from None
            doc.update({p: s for p in ROBUSTNESS_PARAMETERS})
            continue
        key = key.strip()
        try:
            if "|" in val:
                parts = [v.strip() for v in val.split("|")]
                doc[key] = parts if key == "disturbances" else [float(v) for v in parts]
            elif ":" in val:
                lo, hi = val.split(":", 1)
                doc[key] = {"min": float(lo), "max": float(hi)}
            else:
                doc[key] = [val.strip()] if key == "disturbances" else float(val)
        except ValueError:
            raise SpecError(f"--spread.{key}", f"expected S, LOW:HIGH or A|B, got {val!r}") from None
    return parse_robustness(_Reader(doc, "--spread"), spec, base)


def _split(text: str) -> tuple[str, ...]:
    return tuple(dict.fromkeys(t.strip() for t in text.split(",") if t.strip()))


def build_study(args) -> "Study":
    from .core.profiles import resolve_spec_path
    from .robust_engine import Study
    from .core.scenario import Disturbances
    from .core.trajectory import load_trajectory

    spec = load_spec(resolve_spec_path(args.spec))
    trajs = ("I", "II") if args.trajectory == "all" else _split(args.trajectory)
    if not trajs:
        raise SpecError("--trajectory", "expected at least one trajectory")
    kinds = _split(args.controllers)
    for k in kinds:
        if k not in CONTROLLER_KINDS:
            raise SpecError("--controllers", f"expected some of {', '.join(CONTROLLER_KINDS)}, got {k!r}")
        spec.controller.gains_for(k, "")
    rob = parse_spread(args.spread, spec)
    for t in trajs:  # bad trajectory names and disturbance windows fail before any worker starts
        tr = load_trajectory(t)
        if "spec" in rob.disturbances:
            Disturbances(spec.experiment.disturbance, tr.name)
    if args.samples < 1:
        raise SpecError("--samples", f"expected a count >= 1, got {args.samples}")
    return Study(spec, rob, trajs, kinds, int(args.samples), int(args.seed), args.duration,
                 int(args.chunk))


def run_cli(args) -> int:
    from .robust_engine import run_study
    from .robust_report import plot_distributions, summarize, write_summary
    from .robust_store import Store

    study = build_study(args)
    out = Path(args.out)
    store = Store(out, study)
    where = (f"the cluster at {args.scheduler}" if args.scheduler else
             ("this process" if args.workers == 0 else "a local Dask cluster"))
    _log.info(f"robustness: {study.samples} samples x {len(study.trajectories)} trajectory(ies) x "
              f"{len(study.controllers)} controller(s) of {study.spec.name}, seed {study.seed}, on {where}")
    t0 = time.monotonic()
    try:
        counts = run_study(study, store, scheduler=args.scheduler, workers=args.workers,
                           progress=not args.no_progress)
    except KeyboardInterrupt:
        _log.warning(f"interrupted: the finished chunks are in {out / 'chunks'}; rerun the same command "
                     "to resume")
        raise
    wall = time.monotonic() - t0
    table = store.table()
    import pyarrow.parquet as pq

    pq.write_table(table, out / "samples.parquet")
    summaries = summarize(table)
    header = [f"spec {study.spec.name} ({study.spec.sha256[:12]}), trajectories "
              f"{', '.join(study.trajectories)}, controllers {', '.join(study.controllers)}, "
              f"{study.samples} samples, seed {study.seed}, duration "
              f"{study.duration_s if study.duration_s is not None else 'the trajectory'}"
              + (" s" if study.duration_s is not None else "") + ".",
              f"A run fails when it diverges or a tracking error exceeds "
              f"{min(study.robustness.failure_error_m, study.spec.experiment.divergence_error_m):g} m "
              f"(rad for phi); IAE statistics are over the completed runs (m s, rad s).",
              "Distributions: " + describe_robustness(study.robustness) + "."]
    md = write_summary(out, summaries, header)
    print(md.read_text(encoding="utf-8"))
    files = [plot_distributions(table, out / "iae_distributions.png")]
    if args.worst > 0:
        files.append(_worst_paths(study, table, args.worst, out / "worst_paths.png"))
    if args.replay > 0:
        files.append(_board_replays(study, table, args.replay, out))
    print(f"{counts['ran']} chunk(s) run, {counts['resumed']} resumed from {out}, {wall:.1f} s "
          f"({_rate(study, counts, wall)})")
    for f in files:
        print(f"wrote {f}")
    print(f"wrote {out / 'samples.parquet'}")
    return 0


def _rate(study, counts, wall: float) -> str:
    n = counts["samples_ran"]
    return f"{n} samples, {n / wall:.2f} samples/s" if wall > 0 and n else "nothing to run"


def describe_robustness(r: Robustness) -> str:
    from .core.spec import Distribution

    def d(x: Distribution) -> str:
        if x.shape == "uniform":
            return "nominal" if not x.spread else f"x(1 +- {x.spread:g})"
        if x.shape == "normal":
            return f"x(1 + {x.spread:g} N(0,1), |N| <= 3)"
        if x.shape == "range":
            return f"{x.low:g} .. {x.high:g}"
        return " | ".join(f"{v:g}" for v in x.values)

    parts = [f"{n} {d(getattr(r, n))}" for n in (*ROBUSTNESS_PARAMETERS, "supply_voltage_v", "sensor_noise",
                                                  "latency_periods", "output_delay_periods", "f_ex_n")]
    return ", ".join(parts) + f", disturbances {' | '.join(r.disturbances)}"


def _worst_paths(study, table, k: int, path: Path) -> Path:
    from .robust_replay import replay_model
    from .robust_report import plot_paths, worst_samples
    from .robust_sample import draw

    replays = []
    for t in study.trajectories:
        for kind in study.controllers:
            for row in worst_samples(table, t, kind, k):
                c = draw(study.spec, study.robustness, study.seed, row["sample"])
                run = replay_model(study, c, t, kind)
                state = (f"{row['status']} at {row['t_fail_s']:.3g} s" if row["status"] != "ok" else
                         f"IAE {row['iae_x'] + row['iae_y'] + row['iae_phi']:.3g}")
                note = (f"\nmodel replay without its {c.output_delay_periods:.3g}-period output delay"
                        if c.output_delay_periods else "")
                replays.append({"title": f"{kind} on {t}, sample {row['sample']}: {state}{note}",
                                "run": run})
    return plot_paths(replays, path)


def _board_replays(study, table, k: int, out: Path) -> Path:
    """The ``k`` worst samples of each controller on the emulated board beside the model
    (the compiled evaluator's IAE and the reference model's path); ``board_vs_model.md``."""
    import numpy as np

    from .core.metrics import compute_metrics
    from .robust_replay import replay_board, replay_model
    from .robust_report import worst_samples
    from .robust_sample import draw

    lines = ["# Worst samples: emulated board against the model", "",
             f"Agreement as in the model-against-board tests: IAE within {100 * BOARD_IAE_REL:.0f} % per "
             f"axis, paths within {1000 * BOARD_PATH_M:g} mm and {1000 * BOARD_PATH_RAD:g} mrad.", "",
             "| trajectory | controller | sample | model status | board status | IAE model (x, y, phi) | "
             "IAE board (x, y, phi) | path deviation (mm, mm, mrad) | agree |",
             "|---|---|---|---|---|---|---|---|---|"]
    work = out / "board"
    for t in study.trajectories:
        for kind in study.controllers:
            for row in worst_samples(table, t, kind, k):
                c = draw(study.spec, study.robustness, study.seed, row["sample"])
                try:
                    board = replay_board(study, c, t, kind, work)
                except Exception as exc:  # recorded, the study stands
                    lines.append(f"| {t} | {kind} | {row['sample']} | {row['status']} | error: "
                                 f"{type(exc).__name__}: {str(exc).splitlines()[0][:80]} | | | | |")
                    continue
                model = replay_model(study, c, t, kind)
                mb = compute_metrics(board, study.spec.supply.voltage_v)
                mm = compute_metrics(model, study.spec.supply.voltage_v)
                n = min(len(model.t), len(board.t))
                dev = np.abs(model.pose[:n] - board.pose[:n]).max(axis=0) if n else np.full(3, math.nan)
                same = (model.status.state == board.status.state)
                agree = same and all(abs(a - b) <= BOARD_IAE_REL * max(a, b) for a, b in zip(mm.iae, mb.iae)) \
                    and dev[0] < BOARD_PATH_M and dev[1] < BOARD_PATH_M and dev[2] < BOARD_PATH_RAD
                iae_k = (row["iae_x"], row["iae_y"], row["iae_phi"])
                lines.append(
                    f"| {t} | {kind} | {row['sample']} | {model.status.state} (evaluator: {row['status']}, "
                    f"IAE {', '.join(f'{v:.4g}' for v in iae_k)}) | {board.status.state} | "
                    f"{', '.join(f'{v:.4g}' for v in mm.iae)} | {', '.join(f'{v:.4g}' for v in mb.iae)} | "
                    f"{1000 * dev[0]:.2f}, {1000 * dev[1]:.2f}, {1000 * dev[2]:.2f} | "
                    f"{'yes' if agree else 'no'} |")
    path = out / "board_vs_model.md"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(path.read_text(encoding="utf-8"))
    return path
