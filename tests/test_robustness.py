"""arssmc robustness: the baselines' compiled loop, the per-sample draws, the Dask engine, the
output directory (resume), bad input, and the command."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from arssmc import baseline_eval, robust_engine, tune_eval
from arssmc.cli import main
from arssmc.core.errors import SpecError
from arssmc.core.metrics import compute_metrics
from arssmc.robust_engine import Study, evaluate_chunk, run_study
from arssmc.robust_replay import replay_model
from arssmc.robust_sample import draw
from arssmc.robust_store import Store
from arssmc.core.sim import simulate
from arssmc.core.spec import _Reader, load_spec, parse_robustness, parse_spec
from arssmc.core.trajectory import load_trajectory

REPO = Path(__file__).resolve().parents[1]
MEGA = REPO / "profiles" / "mega-adk.toml"


@pytest.fixture(scope="module")
def spec():
    return load_spec(MEGA)


def _robustness(spec, **doc):
    return parse_robustness(_Reader(doc, "robustness"), spec)


def _study(spec, samples=6, chunk=2, duration=3.0, seed=5, **doc):
    return Study(spec, _robustness(spec, **doc), ("I",), ("arssmc", "arsmc", "pid"), samples, seed,
                 duration, chunk)


def _rows(table):
    """Rows with NaN replaced by a marker, so that equal tables compare equal."""
    return [{k: ("nan" if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()}
            for r in table.to_pylist()]


# ---------------------------------------------------------------------------- compiled baselines
@pytest.mark.parametrize("trajectory, duration", [("I", 6.0), ("II", 22.0)])
@pytest.mark.parametrize("kind", ["arsmc", "pid"])
def test_compiled_baselines_match_the_reference_model_bit_for_bit(spec, kind, trajectory, duration):
    """ARSMC and PID in the compiled loop against the reference model's float32 path (mega-adk:
    pose-only feedback with the estimator, noise, clip, anti-windup, mu cap; trajectory II's
    zero references and folded drag): the same run, so mu bit for bit and the IAE equal up to
    the summation order of the metrics (numpy sums pairwise)."""
    prep = tune_eval.prepare(dataclasses.replace(spec, controller=dataclasses.replace(
        spec.controller, kind="arssmc")), load_trajectory(trajectory), duration)
    g = spec.controller.gains_for(kind, trajectory)
    r = baseline_eval.run(prep, kind, baseline_eval.fold_gains(spec, kind, g))
    run = simulate(spec, trajectory, kind=kind, dtype=np.float32, duration_s=duration)
    m = compute_metrics(run, supply_voltage_v=spec.supply.voltage_v)
    assert run.status.state == "ok" and r[0] == tune_eval.OK
    assert r[2:5] == pytest.approx(m.iae, rel=1e-12, abs=1e-18)
    assert r[5:9] == pytest.approx(m.energy_v2s, rel=1e-12)
    assert r[13] == m.saturated_fraction
    assert tuple(r[14:17]) == m.mu_max
    assert r[18] == m.samples


_ERR_BOUND = (2e-3, 2e-3, 3e-5)  # m, m, rad: about half the largest error of trajectory I
_INT_BOUND = (5e-4, 5e-4, 1e-5)  # m s, m s, rad s: a fraction of the largest integral of the error
_UNBOUNDED = {"arsmc": dict(error_max=(math.inf,) * 3, integral_max=(math.inf,) * 3, leakage=(0.0,) * 3),
              "pid": dict(integral_error_max=(math.inf,) * 3, integral_max=(math.inf,) * 3)}


def _with_gains(spec, kind, **fields):
    """``spec`` whose ``kind`` gains on every trajectory are trajectory I's with ``fields`` replaced."""
    g = dataclasses.replace(spec.controller.gains_for(kind, "I"), **fields)
    c = spec.controller
    overrides = {k: v for k, v in c.overrides.items() if k != kind}
    return dataclasses.replace(spec, controller=dataclasses.replace(
        c, gains={**c.gains, kind: g}, overrides=overrides)), g


def _compiled_and_reference(spec, kind, fields, duration=6.0):
    s, g = _with_gains(spec, kind, **fields)
    prep = tune_eval.prepare(dataclasses.replace(s, controller=dataclasses.replace(
        s.controller, kind="arssmc")), load_trajectory("I"), duration)
    r = baseline_eval.run(prep, kind, baseline_eval.fold_gains(s, kind, g))
    run = simulate(s, "I", kind=kind, dtype=np.float32, duration_s=duration)
    return r, run


@pytest.fixture(scope="module")
def unbounded_runs(spec):
    return {kind: _compiled_and_reference(spec, kind, fields) for kind, fields in _UNBOUNDED.items()}


@pytest.mark.parametrize("kind, bounds", [
    ("arsmc", "error_max"), ("arsmc", "integral_max"), ("arsmc", "leakage"),
    ("arsmc", "error_max+integral_max+leakage"),
    ("pid", "integral_error_max"), ("pid", "integral_max"), ("pid", "integral_error_max+integral_max"),
])
def test_compiled_baselines_follow_the_reference_model_bit_for_bit_when_their_bounds_are_reached(
        spec, unbounded_runs, kind, bounds):
    """The error clip, the projection of the integral and the leakage of mu (each alone and all
    at once) on trajectory I with bounds the unbounded run exceeds on every axis: mu bit for bit
    and the IAE up to the metrics' summation order, and the run differs from the unbounded one."""
    values = {"error_max": _ERR_BOUND, "integral_error_max": _ERR_BOUND, "integral_max": _INT_BOUND,
              "leakage": (5.0, 5.0, 5.0)}
    bounds = bounds.split("+")
    fields = dict(_UNBOUNDED[kind], **{b: values[b] for b in bounds})
    r, run = _compiled_and_reference(spec, kind, fields)
    m = compute_metrics(run, supply_voltage_v=spec.supply.voltage_v)
    assert run.status.state == "ok" and r[0] == tune_eval.OK
    assert r[2:5] == pytest.approx(m.iae, rel=1e-12, abs=1e-18)
    assert r[5:9] == pytest.approx(m.energy_v2s, rel=1e-12)
    assert r[13] == m.saturated_fraction
    assert tuple(r[14:17]) == m.mu_max
    assert r[18] == m.samples
    # each bound is reached on every axis (the unbounded run goes beyond it) and changes the run
    r_free, run_free = unbounded_runs[kind]
    err = np.abs(run_free.error)
    if "error_max" in bounds or "integral_error_max" in bounds:
        assert np.all(err.max(axis=0) > 1.5 * np.array(_ERR_BOUND))
    if "integral_max" in bounds:
        assert np.all(np.abs(np.cumsum(run_free.error, axis=0) / run_free.rate_hz).max(axis=0)
                      > 1.5 * np.array(_INT_BOUND))
    if "leakage" in bounds:
        assert np.all(r[14:17] < 0.5 * r_free[14:17])
    assert np.all(np.abs(r[2:4] - r_free[2:4]) > 1e-3 * r_free[2:4])


# ---------------------------------------------------------------------------- sampling
def test_a_sample_depends_only_on_the_seed_and_its_index(spec):
    rob = _robustness(spec, mass_kg=0.2, latency_periods=[0, 1, 2], disturbances=["spec", "none"])
    forward = [draw(spec, rob, 9, i) for i in range(6)]
    backward = [draw(spec, rob, 9, i) for i in reversed(range(6))][::-1]
    assert forward == backward
    assert len({c.robot.mass_kg for c in forward}) == 6
    assert draw(spec, rob, 10, 0).robot.mass_kg != forward[0].robot.mass_kg
    for c in forward:
        assert abs(c.robot.mass_kg / spec.robot.mass_kg - 1) <= 0.2
        assert c.latency_periods in (0, 1, 2) and c.disturbance in ("spec", "none")


def test_wheel_radius_and_supply_errors_act_on_the_plants_motor_forces(spec):
    rob = _robustness(spec, **{k: 0.0 for k in ("mass_kg", "inertia_kgm2", "friction", "alpha_n_per_v",
                                                 "beta_kg_per_s")}, wheel_radius_m={"min": 0.055, "max": 0.055},
                      supply_voltage_v={"min": 10.8, "max": 10.8})
    c = draw(spec, rob, 1, 0)
    r = spec.robot
    assert c.robot.mass_kg == r.mass_kg and c.robot.wheel_radius_m == 0.055
    assert c.robot.alpha_n_per_v == pytest.approx(r.alpha_n_per_v / 1.1 * 0.9, rel=1e-12)
    assert c.robot.beta_kg_per_s == pytest.approx(r.beta_kg_per_s / 1.21, rel=1e-12)


def test_compiled_sample_equals_the_reference_model_replay_of_that_sample(spec):
    """What the engine runs for a sample (its plant, noise stream and factor, latency, F_ex) is
    what the reference model runs with the sample's plant-side spec and the nominal controller."""
    study = _study(spec, samples=1, duration=4.0, sensor_noise={"min": 2.0, "max": 3.0},
                   latency_periods=[1], f_ex_n={"min": 1.5, "max": 2.0})
    c = draw(spec, study.robustness, study.seed, 0)
    assert c.latency_periods == 1 and c.noise_factor >= 2.0
    for kind in study.controllers:
        row = robust_engine.run_one(study, c, "I", kind)
        run = replay_model(study, c, "I", kind)
        m = compute_metrics(run, supply_voltage_v=spec.supply.voltage_v)
        assert row["status"] == "ok" and run.status.state == "ok"
        assert (row["iae_x"], row["iae_y"], row["iae_phi"]) == pytest.approx(m.iae, rel=1e-10)


# ---------------------------------------------------------------------------- bad input
def test_a_distribution_reaching_a_negative_mass_is_refused_with_the_field_named(spec, tmp_path, capsys):
    doc = tomllib.loads(MEGA.read_text())
    doc["robustness"] = {"mass_kg": 1.5}
    with pytest.raises(SpecError, match=r"^robustness\.mass_kg: the distribution reaches mass_kg = -3 kg"):
        parse_spec(doc)
    doc["robustness"] = {"friction": {"min": -0.01, "max": 0.02}}
    with pytest.raises(SpecError, match=r"^robustness\.friction: .* expected a value >= 0"):
        parse_spec(doc)
    rc = main(["robustness", "--spec", str(MEGA), "--trajectory", "I", "--samples", "2",
               "--spread", "mass_kg=-7:7", "--workers", "0", "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err
    assert rc == 2 and "--spread.mass_kg: the distribution reaches mass_kg = -7 kg" in err
    assert not (tmp_path / "s").exists()  # refused before anything ran
    rc = main(["robustness", "--spec", str(MEGA), "--trajectory", "I", "--samples", "2",
               "--controllers", "arssmc,lqr", "--workers", "0", "--out", str(tmp_path / "s")])
    assert rc == 2 and "--controllers" in capsys.readouterr().err


def test_failed_and_raising_runs_are_recorded_with_their_reason(spec, monkeypatch):
    study = _study(spec, samples=2, failure_error_m=1e-5)
    rows = evaluate_chunk(study, 0, 2)
    assert len(rows) == 6 and all(r["status"] == "failed" for r in rows)
    assert all("beyond 1e-05 m" in r["reason"] and r["t_fail_s"] < 3.0 for r in rows)

    def broken(prep, kind, table):
        raise FloatingPointError("kernel refused")

    monkeypatch.setattr(baseline_eval, "run", broken)
    rows = evaluate_chunk(_study(spec, samples=1), 0, 1)
    by = {r["controller"]: r for r in rows}
    assert by["arssmc"]["status"] == "ok"
    assert by["pid"]["status"] == "error" and by["pid"]["reason"] == "FloatingPointError: kernel refused"
    assert by["pid"]["mass_kg"] == by["arssmc"]["mass_kg"]  # the sample's conditions are kept


# ---------------------------------------------------------------------------- engine and store
def test_interrupted_study_resumes_to_the_result_of_an_uninterrupted_one(spec, tmp_path):
    study = _study(spec, samples=6, chunk=2)
    whole = Store(tmp_path / "whole", study)
    run_study(study, whole, workers=0, progress=False)

    part = Store(tmp_path / "part", study)

    def stop_after_first(_start):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_study(study, part, workers=0, progress=False, on_chunk=stop_after_first)
    assert sorted(p.name for p in (tmp_path / "part" / "chunks").glob("*.parquet")) == \
        ["chunk-00000000-00000002.parquet"]
    again = Store(tmp_path / "part", study)
    counts = run_study(study, again, workers=0, progress=False)
    assert counts == {"chunks": 3, "resumed": 1, "ran": 2, "samples_ran": 4}
    assert _rows(again.table()) == _rows(whole.table())
    assert again.table().num_rows == 6 * 3
    with pytest.raises(SpecError, match="^--out: .* holds another study"):
        Store(tmp_path / "part", dataclasses.replace(study, seed=6))


def test_two_dask_workers_give_the_in_process_result(spec, tmp_path):
    """A cluster of 2 worker processes, reached by its scheduler's address as with
    ``--scheduler tcp://HOST:8786``, chunks finishing in any order, against this process
    alone: the same rows, bit for bit."""
    distributed = pytest.importorskip("dask.distributed")
    study = _study(spec, samples=4, chunk=1, duration=1.5)
    alone = Store(tmp_path / "alone", study)
    run_study(study, alone, workers=0, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=":0") as cluster:
        assert len(cluster.workers) == 2
        on_cluster = Store(tmp_path / "cluster", study)
        counts = run_study(study, on_cluster, scheduler=cluster.scheduler_address, progress=False)
    assert counts["ran"] == 4
    assert _rows(on_cluster.table()) == _rows(alone.table())
    assert {r["status"] for r in alone.table().to_pylist()} == {"ok"}


def test_command_writes_tables_parquet_and_figures(tmp_path, capsys):
    import pyarrow.parquet as pq

    out = tmp_path / "study"
    rc = main(["robustness", "--spec", str(MEGA), "--trajectory", "I", "--samples", "3", "--chunk", "2",
               "--duration", "2", "--spread", "0.1,disturbances=spec|none", "--workers", "0",
               "--no-progress", "--worst", "1", "--replay", "0", "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0
    assert "| I | arssmc | 3 | 0.00 % (0) |" in text and "Most robust on trajectory I:" in text
    table = pq.read_table(out / "samples.parquet")
    assert table.num_rows == 9 and set(table.column("controller").to_pylist()) == {"arssmc", "arsmc", "pid"}
    for f in ("summary.md", "summary.json", "iae_distributions.png", "worst_paths.png"):
        assert (out / f).stat().st_size > 0
