"""Gain tuning: the pattern search on problems with a known optimum, the checkpoint, the fast
evaluator against the reference model, the tuned spec file, and one quick real tune."""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from arssmc import cli, tune_eval
from arssmc.core.metrics import compute_metrics
from arssmc.core.sim import simulate
from arssmc.core.spec import load_spec, parse_spec
from arssmc.core.trajectory import load_trajectory
from arssmc.tune.evaluators import DaskEvaluator
from arssmc.tune.objective import Objective
from arssmc.tune.problem import build_problem
from arssmc.tune.search import Checkpoint, Outcome, Param, TuneError, pattern_search
from arssmc.tune.spec_edit import edit_toml_tables, tuned_spec_text

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "profiles" / "paper.toml"
MEGA = ROOT / "tests" / "data" / "mega-adk-untuned.toml"  # hand-picked gains, a fixed input


def batch(f, log=None):
    """A batch evaluator of the plain function ``f`` (feasible everywhere); logs every point."""

    def evaluate(points, bound):
        if log is not None:
            log.extend(points)
        return [Outcome(True, float(f(x))) for x in points]

    return evaluate


def rosenbrock(x):
    return 100.0 * (x[1] - x[0] ** 2) ** 2 + (1.0 - x[0]) ** 2


LOG_OPT = (2.5e-3, 0.7, 3300.0)


def log_quadratic(x):
    return sum((math.log10(v) - math.log10(c)) ** 2 for v, c in zip(x, LOG_OPT))


# ---------------------------------------------------------------------------- parameters
def test_param_log_scaling_round_trips_and_rounds():
    p = Param("k", 1e-3, 1e3, log=True)
    assert p.encode(1.0) == pytest.approx(0.5)
    assert p.decode(0.5) == 1.0
    assert p.decode(0.25) == pytest.approx(10 ** -1.5, rel=1e-6)
    assert p.decode(-1.0) == 1e-3 and p.decode(2.0) == 1e3  # clipped to the box
    assert p.encode(1e9) == 1.0 and p.encode(0.0) == 0.0
    assert p.decode(0.123456789) == float(f"{p.decode(0.123456789):.6g}")  # 6 significant digits
    lin = Param("k", -2.0, 2.0)
    assert lin.encode(0.0) == 0.5 and lin.decode(0.75) == 1.0


def test_param_rejects_bad_bounds():
    with pytest.raises(TuneError, match="bounds.k"):
        Param("k", 1.0, 1.0)
    with pytest.raises(TuneError, match="log-scaled"):
        Param("k", 0.0, 1.0, log=True)


# ---------------------------------------------------------------------------- the search
def test_converges_on_rosenbrock_with_bounds():
    ps = [Param("a", -2.0, 2.0), Param("b", -2.0, 2.0)]
    r = pattern_search(batch(rosenbrock), ps, (-1.2, 1.0), iterations=3000, initial_step=0.1,
                       min_step=1e-9)
    assert r.outcome.feasible and r.outcome.cost < 1e-4
    assert r.x == pytest.approx((1.0, 1.0), abs=1e-2)
    assert r.outcome.cost < r.start.cost


def test_log_scaling_finds_an_optimum_spanning_decades():
    ps = [Param(f"p{i}", 1e-6, 1e6, log=True) for i in range(3)]
    r = pattern_search(batch(log_quadratic), ps, (1.0, 1.0, 1.0), iterations=500)
    assert r.stop.startswith("mesh size")
    for got, want in zip(r.x, LOG_OPT):
        assert got == pytest.approx(want, rel=2e-3)
    # the same budget on a linear scale does not resolve the small parameter
    lin = [Param(f"p{i}", 1e-6, 1e6) for i in range(3)]
    r_lin = pattern_search(batch(log_quadratic), lin, (1.0, 1.0, 1.0), iterations=500)
    assert r_lin.outcome.cost > 100 * r.outcome.cost + 1e-6


def test_respects_bounds_and_ends_on_the_active_bound():
    seen = []
    ps = [Param("a", 0.5, 3.0), Param("b", 1e-2, 10.0, log=True)]
    f = lambda x: (x[0] - 5.0) ** 2 + (math.log(x[1]) - math.log(1e-4)) ** 2  # optimum outside
    r = pattern_search(batch(f, seen), ps, (1.0, 1.0), iterations=300)
    assert all(0.5 <= a <= 3.0 and 1e-2 <= b <= 10.0 for a, b in seen)
    assert r.x == (3.0, 1e-2)


def test_infeasible_start_is_led_to_the_feasible_optimum():
    """Feasible: a <= 1 (and b >= 0.2). The violation grades infeasible points; the optimum
    (1, 0.5) lies on the edge. (With coordinate directions only, a constraint oblique to the
    axes can stall a pattern search on its edge; the tuner's constraints are graded by time.)"""

    def evaluate(points, bound):
        out = []
        for a, b in points:
            excess = max(a - 1.0, 0.0) + max(0.2 - b, 0.0)
            if excess > 0:
                out.append(Outcome(False, math.nan, violation=excess, note="a > 1"))
            else:
                out.append(Outcome(True, (a - 2.0) ** 2 + (b - 0.5) ** 2))
        return out

    ps = [Param("a", 0.0, 4.0), Param("b", 0.0, 4.0)]
    r = pattern_search(evaluate, ps, (3.0, 3.0), iterations=2000, min_step=1e-7)
    assert not r.start.feasible and r.outcome.feasible
    assert r.x[0] <= 1.0
    assert r.x == pytest.approx((1.0, 0.5), abs=1e-4)


def test_path_does_not_depend_on_the_batch_size():
    ps = [Param("a", -2.0, 2.0), Param("b", -2.0, 2.0)]
    runs = [pattern_search(batch(rosenbrock), ps, (-1.2, 1.0), iterations=200, batch=b)
            for b in (1, 3, 8)]
    assert len({(r.x, r.outcome.cost, r.iterations, r.polled) for r in runs}) == 1
    assert runs[0].evaluations <= runs[1].evaluations <= runs[2].evaluations


# ---------------------------------------------------------------------------- checkpoint
class Interrupt(Exception):
    pass


def test_resumes_from_a_checkpoint_to_the_identical_result(tmp_path):
    ps = [Param("a", -2.0, 2.0), Param("b", -2.0, 2.0)]
    opts = dict(iterations=400, initial_step=0.1, batch=2)
    reference = pattern_search(batch(rosenbrock), ps, (-1.2, 1.0), **opts)

    path = tmp_path / "ckpt.jsonl"
    calls = {"n": 0}

    def dying(points, bound):
        calls["n"] += len(points)
        if calls["n"] > 300:
            raise Interrupt
        return batch(rosenbrock)(points, bound)

    with pytest.raises(Interrupt):
        pattern_search(dying, ps, (-1.2, 1.0), checkpoint=Checkpoint(path, "fp"), **opts)
    done = len(path.read_text().splitlines()) - 1
    assert 250 <= done <= 300  # every finished batch was written
    with path.open("a") as fh:  # a torn last line, as after a kill during a write
        fh.write('{"x": [0.1, ')
    resumed = pattern_search(batch(rosenbrock), ps, (-1.2, 1.0), checkpoint=Checkpoint(path, "fp"),
                             **opts)
    assert (resumed.x, resumed.outcome, resumed.iterations, resumed.polled) == \
        (reference.x, reference.outcome, reference.iterations, reference.polled)
    assert resumed.evaluations == reference.evaluations - done  # nothing finished was redone
    assert resumed.history == reference.history
    for line in path.read_text().splitlines():  # the torn line was cut off
        json.loads(line)
    again = pattern_search(batch(rosenbrock), ps, (-1.2, 1.0), checkpoint=Checkpoint(path, "fp"),
                           **opts)
    assert again.evaluations == 0 and again.x == reference.x


def test_checkpoint_of_another_problem_is_refused(tmp_path):
    path = tmp_path / "ckpt.jsonl"
    ps = [Param("a", -2.0, 2.0)]
    pattern_search(batch(lambda x: x[0] ** 2), ps, (1.0,), iterations=3, checkpoint=Checkpoint(path, "one"))
    with pytest.raises(TuneError, match="another tuning problem"):
        pattern_search(batch(lambda x: x[0] ** 2), ps, (1.0,), iterations=3,
                       checkpoint=Checkpoint(path, "two"))


def test_pruned_outcomes_answer_only_lower_bounds():
    o = Outcome(True, 2.0, pruned=True)
    assert o.valid_for(1.5) and o.valid_for(2.0) and not o.valid_for(2.5)
    assert not o.valid_for(math.inf)
    assert o.rank() > Outcome(True, 1e9).rank()
    assert Outcome(True, 1e9).rank() < Outcome(False, math.nan, 1e-9).rank()
    assert Outcome.from_json(json.loads(json.dumps(o.to_json()))) == o
    nf = Outcome(False, math.nan, 0.5, note="x")
    back = Outcome.from_json(json.loads(json.dumps(nf.to_json())))
    assert not back.feasible and back.violation == 0.5 and math.isnan(back.cost)


# ---------------------------------------------------------------------------- evaluator
def _short(spec_path, rate, duration, **kw):
    spec = load_spec(spec_path).with_rate(rate)
    return spec, tune_eval.prepare(spec, load_trajectory("I"), duration, **kw)


@pytest.mark.parametrize("spec_path, rate, duration", [(MEGA, 200.0, 12.0), (PAPER, 2000.0, 3.0)])
def test_compiled_loop_matches_the_reference_model(spec_path, rate, duration):
    """mega-adk: pose-only feedback, noise, estimator, clip, anti-windup, mu cap; paper: true
    velocities, no clip. The compiled law is the reference's float32 path operation for
    operation, so the runs are the same to the last bit; the metrics differ by summation order
    only (numpy sums pairwise)."""
    spec, prep = _short(spec_path, rate, duration)
    g = spec.controller.gains_for("arssmc", "I")
    r = tune_eval.run(prep, g)
    run = simulate(spec, "I", dtype=np.float32, duration_s=duration)
    m = compute_metrics(run, supply_voltage_v=spec.supply.voltage_v)
    assert run.status.state == "ok" and r[0] == tune_eval.OK
    assert r[2:5] == pytest.approx(m.iae, rel=1e-12, abs=1e-18)
    assert r[5:9] == pytest.approx(m.energy_v2s, rel=1e-12)
    assert r[9:13] == pytest.approx(m.tv_v, rel=1e-12)
    assert r[13] == m.saturated_fraction
    assert tuple(r[14:17]) == m.mu_max  # float32 values: bit for bit
    assert r[18] == m.samples


@pytest.mark.parametrize("friction_y", (None, 0.5))
def test_compiled_loop_matches_the_reference_model_on_trajectory_ii(friction_y):
    """Trajectory II (45 s: the x leg, the corner at 20 s, the turn): the zero references and
    the drag folded where an axis stands still, with isotropic drag (every axis's drag in the
    law) and without (friction_y != friction_x: only the heading's), bit for bit as above."""
    spec = load_spec(MEGA).with_rate(200.0)
    if friction_y is not None:
        spec = dataclasses.replace(spec, robot=dataclasses.replace(spec.robot, friction_y=friction_y))
    duration = 45.0
    prep = tune_eval.prepare(spec, load_trajectory("II"), duration)
    r = tune_eval.run(prep, spec.controller.gains_for("arssmc", "II"))
    run = simulate(spec, "II", dtype=np.float32, duration_s=duration)
    m = compute_metrics(run, supply_voltage_v=spec.supply.voltage_v)
    assert run.status.state == "ok" and r[0] == tune_eval.OK
    assert r[2:5] == pytest.approx(m.iae, rel=1e-12, abs=1e-18)
    assert r[5:9] == pytest.approx(m.energy_v2s, rel=1e-12)
    assert tuple(r[14:17]) == m.mu_max


def test_compiled_loop_matches_the_reference_model_with_every_bound_active():
    """Tight bounds and the leakage on (clipped errors, sigma and lambda at their bounds): the
    compiled law is still the reference's float32 path to the last bit."""
    spec = load_spec(MEGA).with_rate(200.0)
    g = dataclasses.replace(spec.controller.gains["arssmc"], error_max=(0.002,) * 3, sigma_max=(0.05, 0.05, 0.02),
                            lambda_max=(0.02, 0.0005, 0.02), lambda_min=(0.001, 0.0, 0.0),
                            lambda0=(0.001, 0.0, 0.0), leakage=(0.5, 2.0, 0.5))
    spec = dataclasses.replace(spec, controller=dataclasses.replace(spec.controller, gains={**spec.controller.gains,
                                                                                          "arssmc": g}))
    prep = tune_eval.prepare(spec, load_trajectory("I"), 12.0)
    r = tune_eval.run(prep, g)
    run = simulate(spec, "I", dtype=np.float32, duration_s=12.0)
    m = compute_metrics(run, supply_voltage_v=spec.supply.voltage_v)
    assert run.status.state == "ok" and r[0] == tune_eval.OK
    assert np.max(np.abs(run.sigma[:, 1])) == pytest.approx(0.05, rel=1e-6)  # the bound was reached
    assert np.max(run.lam[:, 1]) == pytest.approx(0.0005, rel=1e-6)
    assert r[2:5] == pytest.approx(m.iae, rel=1e-12, abs=1e-18)
    assert tuple(r[14:17]) == m.mu_max


def test_compiled_loop_flags_the_sampled_data_condition_and_prunes():
    spec, prep = _short(PAPER, 200.0, 5.0)
    g = spec.controller.gains_for("arssmc", "I")
    h = spec.controller.period_s
    limits = [2 * d / (k * h) for d, k in zip(g.delta, g.kd)]
    r = tune_eval.run(prep, g, limits=limits)
    assert r[0] == tune_eval.CONDITION and r[1] < 1.0  # the paper's gains at 200 Hz
    free = tune_eval.run(prep, g)
    assert free[0] == tune_eval.DIVERGED  # without the check it diverges later
    assert free[1] > r[1]
    spec, prep = _short(MEGA, 200.0, 5.0)
    g = spec.controller.gains_for("arssmc", "I")
    full = tune_eval.run(prep, g)
    cut = tune_eval.run(prep, g, bound=0.5 * full[17])
    assert cut[0] == tune_eval.PRUNED and cut[17] >= 0.5 * full[17] and cut[1] < 5.0


def test_monte_carlo_plant_matches_the_reference_model_with_that_plant(monkeypatch):
    """The compiled loop with a perturbed plant = the reference model whose Plant simulates the
    perturbed robot while the controller keeps the nominal one."""
    import arssmc.core.sim as sim

    spec = load_spec(MEGA)
    p = build_problem(spec, ["I"], 200.0, monte_carlo=2, mc_seed=3, duration_s=4.0)
    assert [s.plant for s in p.scenarios] == [0, 1, 2]
    robot = p.scenarios[2].robot
    assert robot != spec.robot and robot.mass_kg != spec.robot.mass_kg
    assert abs(robot.alpha_n_per_v / spec.robot.alpha_n_per_v - 1) <= 0.1
    x = p.x0()
    r = Objective(p).run_scenario(2, x)
    real_plant = sim.Plant
    monkeypatch.setattr(sim, "Plant", lambda _robot, *a, **k: real_plant(robot, *a, **k))
    run = simulate(spec, "I", dtype=np.float32, duration_s=4.0)
    m = compute_metrics(run, supply_voltage_v=spec.supply.voltage_v)
    assert r[2:5] == pytest.approx(m.iae, rel=1e-4)
    nominal = Objective(p).run_scenario(0, x)
    assert abs(nominal[2] - r[2]) > 1e-3 * r[2]  # the perturbation matters
    with pytest.raises(TuneError, match="numba"):
        build_problem(spec, ["I"], 200.0, monte_carlo=1, backend="python")


def test_python_backend_gives_the_same_outcome():
    spec = load_spec(MEGA)
    prob = {b: build_problem(spec, ["I"], 200.0, duration_s=3.0, backend=b)
            for b in ("numba", "python")}
    x = prob["numba"].x0()
    out = {b: Objective(q).evaluate(x) for b, q in prob.items()}
    assert out["numba"].feasible and out["python"].feasible
    assert out["numba"].cost == pytest.approx(out["python"].cost, rel=1e-4)
    assert prob["numba"].fingerprint() != prob["python"].fingerprint()


@pytest.mark.parametrize("delay, pwm", [(1.0, False), (0.5, True), (1.5, True)])
def test_board_like_actuation_matches_a_plain_loop(delay, pwm):
    """Output delay and 8-bit PWM against a loop written out with the model's public pieces:
    over [t_k, t_k + r h) the plant gets u_{k-q-1}, then u_{k-q} (delay = q + r periods)."""
    from arssmc.core.controllers import make_controller
    from arssmc.core.plant import Plant
    from arssmc.core.scenario import Disturbances

    spec = load_spec(PAPER)  # 2 kHz, true velocities, no noise: 4 RK4 steps per period
    spec = dataclasses.replace(spec, supply=dataclasses.replace(spec.supply, voltage_v=500.0))
    dur = 0.5
    p = build_problem(spec, ["I"], None, duration_s=dur, output_delay=delay, pwm=pwm,
                           fields=["kp"])
    r = Objective(p).run_scenario(0, p.x0())
    c, traj = spec.controller, load_trajectory("I")
    h, n_sub, v = c.period_s, c.plant_substeps, spec.supply.voltage_v
    dist = Disturbances(spec.experiment.disturbance, "I")
    ctl = make_controller("arssmc", c.gains_for("arssmc", "I"), spec.robot, spec.supply,
                          c.anti_windup, h, np.float32)
    plant = Plant(spec.robot, spec.supply, dist, traj.initial_pose)
    q, frac = int(delay), delay - int(delay)
    n_a = max(1, min(n_sub - 1, round(n_sub * frac))) if frac else 0

    def board_volts(u):
        u = min(max(u, -v), v) if pwm else u
        if not pwm:
            return u
        duty = min(255, int(np.rint(np.float32(abs(u)) * np.float32(255.0 / v))))  # ties to even
        return math.copysign(v * duty / 255.0, u) if duty else 0.0

    hist, iae, n = [], np.zeros(3), int(round(dur / h))
    old = np.seterr(all="ignore")
    for k in range(n + 1):
        t = k / c.rate_hz
        st = plant.state
        ref = traj.reference(t)
        out = ctl.step((st[:3], st[3:], dist.f_ex(t)), ref)
        hist.append([board_volts(float(u)) for u in out.u_v])
        if k == n:
            break
        iae += np.abs(np.subtract(ref[0], st[:3])) * h
        get = lambda i: hist[i] if i >= 0 else [0.0] * 4
        if frac:
            plant.advance(get(k - q - 1), t, frac * h, n_a)
        plant.advance(get(k - q), t + frac * h, h - frac * h, n_sub - n_a)
    np.seterr(**old)
    assert r[0] == tune_eval.OK
    assert r[2:5] == pytest.approx(iae, rel=1e-12, abs=1e-18)
    plain = build_problem(spec, ["I"], None, duration_s=dur, fields=["kp"])
    free = Objective(plain).run_scenario(0, p.x0())
    assert abs(free[2] - r[2]) > 1e-3 * r[2]  # the actuation model matters


def test_several_output_delays_are_scenarios():
    p = build_problem(load_spec(MEGA), ["I"], 200.0, output_delay=[1.5, 2.0], pwm=True,
                           duration_s=2.0, fields=["kp"])
    assert [s.label for s in p.scenarios] == ["I/spec/nominal/delay1.5", "I/spec/nominal/delay2"]
    obj = Objective(p)
    one = [Objective(build_problem(load_spec(MEGA), ["I"], 200.0, output_delay=d,
                                             pwm=True, duration_s=2.0, fields=["kp"])).evaluate(p.x0())
           for d in (1.5, 2.0)]
    assert obj.evaluate(p.x0()).cost == pytest.approx((one[0].cost + one[1].cost) / 2, rel=1e-12)
    with pytest.raises(TuneError, match="numba"):
        build_problem(load_spec(MEGA), ["I"], 200.0, output_delay=1.0, backend="python")


# ---------------------------------------------------------------------------- spec file
def test_tuned_spec_keeps_the_file_and_reproduces_the_gains():
    text = MEGA.read_text()
    p = build_problem(load_spec(MEGA), ["I"], 200.0, fields=["kp", "delta"])
    x = (41.5, 42.5, 43.5, 0.25, 0.3, 0.35)
    out = tuned_spec_text(p, text, x, ["first line", "second line"])
    assert out.startswith("# tuned: first line\n# tuned: second line\n# Default MCU profile")
    spec = parse_spec(tomllib.loads(out))
    g = spec.controller.gains_for("arssmc", "I")
    assert g.kp == (41.5, 42.5, 43.5) and g.delta == (0.25, 0.3, 0.35)
    assert g.ki == (20.0, 20.0, 20.0) and g.mu_max == (5.0, 5.0, 5.0)
    assert "kp = [41.5, 42.5, 43.5]" in out and "delta = [0.25, 0.3, 0.35]" in out
    assert out.count("\n") == text.count("\n") + 2  # same lines, in place
    assert tuned_spec_text(p, out, x, ["again"]).startswith("# tuned: again\n# Default")


def test_tuned_profile_keeps_every_comment_and_every_other_line():
    text = MEGA.read_text()
    p = build_problem(load_spec(MEGA), ["I"], 200.0, fields=["kp", "gamma"])
    out = tuned_spec_text(p, text, (41.5, 42.5, 43.5, 6.0, 7.0, 8.0))
    comments = [ln[ln.index("#"):] for ln in text.splitlines() if "#" in ln]
    assert len(comments) > 10 and [c for c in comments if c not in out] == []
    changed = [(a, b) for a, b in zip(text.splitlines(), out.splitlines()) if a != b]
    assert [b.split("#")[0].strip() for _a, b in changed] == ["kp = [41.5, 42.5, 43.5]", "gamma = [6.0, 7.0, 8.0]"]


def test_tuned_spec_for_all_trajectories_supersedes_the_overrides():
    p = build_problem(load_spec(PAPER), ["I", "II"], 200.0, fields=["kd"], duration_s=1.0)
    out = tuned_spec_text(p, PAPER.read_text(), (1.0, 2.0, 3.0))
    spec = parse_spec(tomllib.loads(out))
    assert spec.controller.rate_hz == 200.0 and spec.controller.plant_rate_hz == 8000.0
    for t in ("I", "II"):
        assert spec.controller.gains_for("arssmc", t).kd == (1.0, 2.0, 3.0)
    assert spec.controller.gains_for("arssmc", "II").kp == (142.6, 167.8, 136.7)  # untouched
    assert "# kd = [23.8, 19.2, 16.4]  # tuned: superseded by [controller.arssmc]" in out
    one = build_problem(load_spec(PAPER), ["II"], 200.0, fields=["kd"], duration_s=1.0)
    out = tuned_spec_text(one, PAPER.read_text(), (1.0, 2.0, 3.0))
    spec = parse_spec(tomllib.loads(out))
    assert spec.controller.gains_for("arssmc", "II").kd == (1.0, 2.0, 3.0)
    assert spec.controller.gains_for("arssmc", "I").kd == (23.4, 18.6, 6.74)


def test_user_trajectory_file_without_disturbance(tmp_path):
    path = tmp_path / "square.toml"
    path.write_text('[trajectory]\nname = "sq"\nwaypoints = [[0, 0, 0, 0], [4, 0.2, 0, 0]]\n')
    build_problem(load_spec(MEGA), [str(path)], 200.0)  # 'paper' injects nothing on "sq"
    p = build_problem(load_spec(MEGA), [str(path)], 200.0, disturbances=["none"], fields=["kp"])
    assert p.name(str(path)) == "sq" and p.scenarios[0].duration_s == 4.0
    o = Objective(p).evaluate(p.x0())
    assert o.feasible and o.cost > 0
    out = tuned_spec_text(p, MEGA.read_text(), (30.0, 31.0, 32.0))
    assert parse_spec(tomllib.loads(out)).controller.gains_for("arssmc", "sq").kp == (30.0, 31.0, 32.0)


def test_edit_toml_handles_multiline_arrays_and_missing_keys():
    text = "[a]\nk = [1,\n  2, 3]  # c\nj = 1\n\n[b]\nz = 2\n"
    out = edit_toml_tables(text, {"a": {"k": (4.0, 5.0, 6.0), "new": 7.0}})
    assert tomllib.loads(out) == {"a": {"k": [4.0, 5.0, 6.0], "j": 1, "new": 7.0}, "b": {"z": 2}}
    assert "k = [4.0, 5.0, 6.0]  # c" in out
    with pytest.raises(TuneError, match=r"\[c\]"):
        edit_toml_tables(text, {"c": {"k": 1.0}})



def test_monte_carlo_tune_on_two_dask_workers_equals_the_in_process_evaluation(tmp_path, capsys):
    """The Monte-Carlo tuner on the engine of ``arssmc robustness``: a cluster of 2 worker
    processes, reached by its scheduler's address as with ``--scheduler``, against this
    process. The same outcome for every point of a batch, with and without a bound (pruning),
    the same search (point, cost, path), and from the command line the same tuned spec."""
    distributed = pytest.importorskip("dask.distributed")
    spec = load_spec(MEGA)
    p = build_problem(spec, ["I"], 200.0, monte_carlo=2, mc_seed=4, duration_s=1.5,
                           reference="model")
    assert [s.plant for s in p.scenarios] == [0, 1, 2]
    x0 = p.x0()
    points = [tuple(v * (1.0 + 0.05 * i * (-1) ** j) for j, v in enumerate(x0)) for i in range(4)]
    alone = Objective(p)
    cut = 1.05 * alone.evaluate(x0).cost
    want = {b: [alone.evaluate(x, b) for x in points] for b in (math.inf, cut)}
    assert any(o.pruned for o in want[cut]) and not any(o.pruned for o in want[math.inf])
    in_process = pattern_search(DaskEvaluator(p, workers=0), p.params, x0, iterations=3)
    out = {w: tmp_path / f"tuned-{w}.toml" for w in ("here", "cluster")}
    argv = ["tune", "--spec", str(MEGA), "--trajectory", "I", "--duration", "1.5", "--iterations", "2",
            "--monte-carlo", "2", "--seed", "4", "--reference", "model", "--confirm", "none",
            "--no-progress"]
    assert cli.main(argv + ["--workers", "0", "--out", str(out["here"])]) == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=":0") as cluster:
        with DaskEvaluator(p, scheduler=cluster.scheduler_address) as ev:
            assert ev.batch == 2
            got = {b: ev(points, b) for b in (math.inf, cut)}
            on_cluster = pattern_search(ev, p.params, x0, iterations=3, batch=ev.batch)
        assert cli.main(argv + ["--scheduler", cluster.scheduler_address, "--out", str(out["cluster"])]) == 0
    assert got == want
    assert (on_cluster.x, on_cluster.outcome, on_cluster.polled, on_cluster.history) == \
        (in_process.x, in_process.outcome, in_process.polled, in_process.history)
    assert on_cluster.x != x0
    text = {w: f.read_text().replace(f.name, "OUT") for w, f in out.items()}
    assert text["cluster"] == text["here"]
    assert "the Dask cluster at tcp://" in capsys.readouterr().err


def test_dask_worker_and_scheduler_options_are_checked(tmp_path, capsys):
    base = ["tune", "--spec", str(MEGA), "--trajectory", "I", "--out", str(tmp_path / "o.toml"),
            "--no-progress", "--iterations", "1", "--duration", "0.5", "--reference", "model"]
    assert cli.main(base + ["--workers", "2"]) == 2  # no Monte-Carlo plants: the process pool
    assert "--workers: the local Dask cluster evaluates Monte-Carlo tunes" in capsys.readouterr().err
    assert cli.main(base + ["--monte-carlo", "1", "--workers", "-1"]) == 2
    assert "--workers: expected a number of worker processes >= 0, got -1" in capsys.readouterr().err
    dask = pytest.importorskip("dask")
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        assert cli.main(base + ["--scheduler", "tcp://127.0.0.1:9"]) == 2
    assert "--scheduler: no Dask scheduler answers at 'tcp://127.0.0.1:9'" in capsys.readouterr().err
    assert not (tmp_path / "o.toml").exists()


# ---------------------------------------------------------------------------- command line
def test_option_errors_exit_2(tmp_path, capsys):
    base = ["tune", "--spec", str(MEGA), "--trajectory", "I", "--out", str(tmp_path / "o.toml"),
            "--no-progress", "--jobs", "1", "--iterations", "1", "--duration", "0.5",
            "--reference", "model"]
    assert cli.main(base + ["--weights", "speed=1"]) == 2
    assert "--weights" in capsys.readouterr().err
    assert cli.main(base + ["--bounds", "kp=3"]) == 2
    assert cli.main(base + ["--params", "lam"]) == 2
    assert cli.main(base + ["--controller", "pid"]) == 2  # numba backend: ARSSMC only
    assert "--backend" in capsys.readouterr().err
    assert not (tmp_path / "o.toml").exists()


def test_quick_real_tune_improves_a_bad_start(tmp_path, capsys):
    """mega-adk with 10x too small kp and ki, 4 s of trajectory I, 12 iterations."""
    bad = tmp_path / "bad.toml"
    text = MEGA.read_text()
    text = text.replace("kp = [40.0, 40.0, 40.0]\nki = [20.0, 20.0, 20.0]\nkd = [2.0, 2.0, 2.0]\nkappa",
                        "kp = [4.0, 4.0, 4.0]\nki = [2.0, 2.0, 2.0]\nkd = [2.0, 2.0, 2.0]\nkappa", 1)
    assert "kp = [4.0, 4.0, 4.0]" in text
    bad.write_text(text)
    out = tmp_path / "tuned.toml"
    ck = tmp_path / "ck.jsonl"
    args = ["tune", "--spec", str(bad), "--trajectory", "I", "--duration", "4", "--iterations", "12",
            "--jobs", "2", "--no-progress", "--checkpoint", str(ck), "--out", str(out),
            "--weights", "iae=1,tv=1e-6", "--reference", "model"]
    assert cli.main(args) == 0
    printed = capsys.readouterr().out
    assert "wrote" in printed
    head = [ln for ln in out.read_text().splitlines() if ln.startswith("# tuned:")]
    assert any(ln.startswith("# tuned: command: arssmc tune --spec") for ln in head)
    start = float(next(ln for ln in head if "start cost" in ln).rsplit("start cost ", 1)[1])
    final = float(next(ln for ln in head if ln.startswith("# tuned: final cost:")).split(": ", 2)[2])
    assert final < 0.8 * start
    tuned = load_spec(out)
    g = tuned.controller.gains_for("arssmc", "I")
    assert g != load_spec(bad).controller.gains_for("arssmc", "I")
    run = simulate(tuned, "I", dtype=np.float32, duration_s=4.0)  # the reference model agrees
    m = compute_metrics(run, supply_voltage_v=tuned.supply.voltage_v)
    assert run.status.state == "ok"
    assert sum(m.iae) + 1e-6 * sum(m.tv_v) == pytest.approx(final, rel=1e-4)
    # resuming the finished tune from its checkpoint evaluates nothing and writes the same file
    first = out.read_text()
    assert cli.main(args + ["--jobs", "1"]) == 0
    assert "0 evaluations run" in capsys.readouterr().out
    assert out.read_text() == first


# ---------------------------------------------------------------------------- SIL tier
@pytest.mark.sil
@pytest.mark.parametrize("spec_path, duration", [(MEGA, 20.0), (PAPER, 20.0)])
def test_with_the_firmware_reference_the_evaluator_is_the_sil_core(spec_path, duration, tmp_path):
    """Given the reference the generated core computes (recorded from its host build), the
    compiled loop runs the core's float32 operations (those of the reference controllers'
    float32 path, which the core matches bit for bit) with the core's reference, so a
    closed-loop run equals the SIL run of the core to the last bit. mega-adk: pose feedback
    (the core's own estimator), sensor noise, clip, anti-windup; paper: true velocities, no
    clip (gamma and rho made small: its gains diverge at 200 Hz)."""
    from arssmc.sil import SilBuildError, SilController, closed_loop
    from arssmc_codegen.generate import generate

    text = spec_path.read_text()
    if spec_path == PAPER:
        old = "rho = [24.5, 22.7, 15.5]\ngamma = [31.6, 17.91, 16.21]"
        assert old in text
        text = text.replace(old, "rho = [5.0, 5.0, 5.0]\ngamma = [0.5, 0.5, 0.5]", 1)
    src = tmp_path / "src.toml"
    src.write_text(text)
    try:
        p = build_problem(load_spec(src), ["I"], 200.0, reference="firmware",
                               duration_s=duration, fields=["kp"], margin=1.0)
    except TuneError as exc:
        pytest.skip(str(exc))
    x = p.x0()
    r = Objective(p).run_scenario(0, x)
    assert r[0] == tune_eval.OK
    sp = tmp_path / "at200.toml"
    sp.write_text(tuned_spec_text(p, text, x))
    spec = load_spec(sp)
    generate(spec, tmp_path / "project", trajectory="I")
    try:
        ctl = SilController(tmp_path / "project", build_dir=tmp_path / "build")
    except SilBuildError as exc:
        pytest.skip(str(exc))
    run = closed_loop(spec, "I", ctl, duration_s=duration)
    m = compute_metrics(run, supply_voltage_v=spec.supply.voltage_v)
    assert run.status.state == "ok"
    assert r[2:5] == pytest.approx(m.iae, rel=1e-12)  # summation order only
    assert r[5:9] == pytest.approx(m.energy_v2s, rel=1e-12)
    assert tuple(r[14:17]) == m.mu_max


def test_tuner_pwm_duty_rounds_ties_to_even_as_the_firmware():
    """The tuner's simulated 8-bit PWM takes the firmware's duty: fl(|u| scale) rounded to the
    nearest integer with ties to even (ctl_output.h's ctl_round_byte); at an exact .5 the
    duty is the even neighbour, elsewhere the nearest, and the sign follows u."""
    vsup = 12.0
    scale = np.float32(255.0 / vsup)  # 21.25, exact
    ties = []
    for k in range(0, 255):
        # |u| = (k + 1/2) / 21.25 rounded to float32, then its neighbours: keep the exact ties
        m = np.float32((k + 0.5) / 21.25)
        for cand in (np.nextafter(m, np.float32(0)), m, np.nextafter(m, np.float32(1e9))):
            if float(cand * scale) == k + 0.5:
                ties.append((k, float(cand)))
    ks = {k for k, _ in ties}
    assert len(ks) >= 100 and any(k % 2 for k in ks) and any(k % 2 == 0 for k in ks)
    for k, mag in ties:
        want = k if k % 2 == 0 else k + 1
        assert tune_eval._pwm_volts(mag, vsup, scale) == vsup * want / 255.0
        assert tune_eval._pwm_volts(-mag, vsup, scale) == -vsup * want / 255.0
    # off the ties: the nearest duty
    assert tune_eval._pwm_volts(np.float32(3.0 / 21.25 + 1e-4), vsup, scale) == vsup * 3 / 255.0
    assert tune_eval._pwm_volts(vsup, vsup, scale) == vsup


def test_stress_cases_make_a_diverging_candidate_infeasible():
    """With --stress, a point that diverges on the 1 m step in x is infeasible, whatever
    its tracking cost; the default profile's bounded gains pass the same case."""
    spec = load_spec(ROOT / "profiles" / "mega-adk.toml")  # the shipped, tuned gains
    problem = build_problem(spec, ("I",), fields=("kp",), duration_s=2.0, stress=("step_x_1m",))
    obj = Objective(problem)
    assert obj.evaluate(problem.x0()).feasible
    unbounded = dataclasses.replace(spec.controller.gains["arssmc"], error_max=(math.inf,) * 3,
                                    sigma_max=(math.inf,) * 3, lambda_max=(math.inf,) * 3)
    spec2 = dataclasses.replace(spec, controller=dataclasses.replace(
        spec.controller, gains={**spec.controller.gains, "arssmc": unbounded}))
    p2 = build_problem(spec2, ("I",), fields=("kp",), duration_s=2.0, stress=("step_x_1m",))
    out = Objective(p2).evaluate(p2.x0())
    assert not out.feasible and "stress step_x_1m" in out.note
    assert "stress" in p2.describe() and "stress" not in build_problem(spec, ("I",), fields=("kp",),
                                                                        duration_s=2.0).describe()
    with pytest.raises(Exception) as err:
        build_problem(spec, ("I",), fields=("kp",), stress=("nope",))
    assert "--stress" in str(err.value)


def test_mu_headroom_makes_a_point_whose_mu_reaches_its_cap_infeasible():
    """With --mu-headroom F, a point is infeasible once mu hat passes F mu_max on some axis
    (the note says so and when); with enough leakage the same gains keep mu hat under the line
    and are feasible again."""
    spec = load_spec(MEGA)
    g = dataclasses.replace(spec.controller.gains["arssmc"], mu_max=(2.0, 2.0, 2.0), mu0=(0.5,) * 3,
                            gamma=(20.0, 20.0, 20.0), leakage=(0.0,) * 3)
    spec = dataclasses.replace(spec, controller=dataclasses.replace(
        spec.controller, gains={**spec.controller.gains, "arssmc": g}))
    p_off = build_problem(spec, ("I",), fields=("leakage",), duration_s=6.0, reference="model")
    p_on = build_problem(spec, ("I",), fields=("leakage",), duration_s=6.0, reference="model",
                         mu_headroom=0.9)
    x = p_on.x0()
    off, on = Objective(p_off), Objective(p_on)
    run = off.details(x)[0]
    assert max(run[f"mu_peak_{a}"] for a in ("x", "y", "phi")) >= 1.8  # reaches 0.9 of the cap
    assert off.evaluate(x).feasible
    out = on.evaluate(x)
    assert not out.feasible and "mu hat over 0.9 mu_max at t = " in out.note
    leaky = on.evaluate((20.0,) * 3)  # equilibrium 0.5 + gamma |sdot| / l
    assert leaky.feasible
    assert "mu_headroom" in p_on.describe() and "mu_headroom" not in p_off.describe()
    assert "0.9 mu_max_j" in p_on.feasibility_text()
    with pytest.raises(TuneError) as err:
        build_problem(spec, ("I",), fields=("kp",), mu_headroom=1.5)
    assert "--mu-headroom" in str(err.value)
    # the adaptation's starting values and leakage are tuned only when named
    names = [q.name for q in build_problem(spec, ("I",), duration_s=1.0, reference="model").params]
    assert len(names) == 21 and not any(n.split(".")[0] in ("lambda0", "mu0", "leakage") for n in names)


def test_delay_iae_ratio_makes_a_delay_sensitive_point_infeasible():
    """With --delay-iae-ratio R over output delays 1 and 3.5 periods, a point is infeasible when
    an axis's IAE at 3.5 periods exceeds R times its IAE at 1 (the note names the axis and the
    ratio, the violation grows with the excess); a loose R leaves it feasible; one delay is an
    error."""
    spec = load_spec(ROOT / "profiles" / "mega-adk.toml")  # the shipped gains
    kw = dict(fields=("kp",), duration_s=10.0, reference="model", output_delay=(1.0, 3.5))
    plain = build_problem(spec, ("I",), **kw)
    runs = Objective(plain).details(plain.x0())
    ratios = [runs[1][f"iae_{a}"] / runs[0][f"iae_{a}"] for a in ("x", "y", "phi")]
    worst = max(ratios)
    assert worst > 1.05  # 3.5 periods of delay cost some tracking on some axis
    tight = build_problem(spec, ("I",), delay_iae_ratio=1.0, **kw)
    out = Objective(tight).evaluate(tight.x0())
    axis = ("x", "y", "phi")[ratios.index(worst)]
    assert not out.feasible and f"IAE {axis} at 3.5 periods {worst:.3g}x that at 1 (limit 1x)" in out.note
    assert out.violation == pytest.approx(sum(r - 1.0 for r in ratios if r > 1.0) / 2, rel=1e-9)
    loose = build_problem(spec, ("I",), delay_iae_ratio=worst * 1.01, **kw)
    assert Objective(loose).evaluate(loose.x0()).feasible
    assert "delay_iae_ratio" in tight.describe() and "exceeds 1x its IAE at 1" in tight.feasibility_text()
    with pytest.raises(TuneError) as err:
        build_problem(spec, ("I",), fields=("kp",), delay_iae_ratio=1.5, output_delay=1.0)
    assert "--delay-iae-ratio" in str(err.value)


def test_compiled_law_helpers_equal_the_interpreted_ones():
    """The law's helpers as the compiled loops run them (law32 through numba) and as the
    controllers run them (plain Python over numpy.float32): the same bits on every input class,
    sin/cos's reduction beyond its table and NaN payloads included (the compiled code takes its
    inputs from an array and gives the results' bit patterns: boxing a float32 through a Python
    float would quiet a signalling NaN)."""
    import numba

    from arssmc.core import law32

    b32 = law32.bits32
    sincos = numba.njit(lambda v, i: (b32(law32.sincos32(v[i])[0]), b32(law32.sincos32(v[i])[1])))
    clip = numba.njit(lambda v, i, j: b32(law32.clip_mag32(v[i], v[j])))
    floor = numba.njit(lambda v, i, j: b32(law32.floor32(v[i], v[j])))
    wrap = numba.njit(lambda v, i: b32(law32.wrap32(v[i])))
    rng = np.random.default_rng(3)
    xs = np.concatenate([
        np.array([0.0, -0.0, np.inf, -np.inf, np.nan, -np.nan, 1e-45, 2.0 ** -6, -math.pi / 8, 13.4, 1e6, 3e38],
                 dtype=np.float32),
        rng.uniform(-40.0, 40.0, 500).astype(np.float32),
        rng.integers(0, 2 ** 32, 500, dtype=np.uint64).astype(np.uint32).view(np.float32),
        np.array([0.0, 0.25, np.inf], dtype=np.float32)])  # the bounds, last
    n = len(xs) - 3
    with np.errstate(all="ignore"):
        for i in range(n):
            x = xs[i]
            assert sincos(xs, i) == tuple(b32(v) for v in law32.sincos32(x)), x
            assert wrap(xs, i) == b32(law32.wrap32(x)), x
            for j in range(n, n + 3):
                assert clip(xs, i, j) == b32(law32.clip_mag32(x, xs[j])), (x, xs[j])
                assert floor(xs, i, j) == b32(law32.floor32(x, xs[j])), (x, xs[j])
