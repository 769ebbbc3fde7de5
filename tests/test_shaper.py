"""The reference shaper (arssmc.core.shaper): limits, pass-through, steps, the spec table, the
feasibility check, the model and the compiled tuner loop; the generated core bit for bit (SIL)."""

from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from arssmc.core.errors import SpecError
from arssmc.core.shaper import ACCEL_FRACTION, SPEED_FRACTION, ReferenceShaper, motor_limits, shaper_limits
from arssmc.core.sim import simulate
from arssmc.core.spec import load_spec, parse_spec
from arssmc.core.trajcheck import check, top_speeds
from arssmc.core.trajectory import PiecewiseLinear, load_trajectory

ROOT = Path(__file__).resolve().parents[1]
MEGA = ROOT / "profiles" / "mega-adk.toml"
H = 0.005


def _on(spec, **kw):
    sh = dataclasses.replace(spec.controller.shaper, enabled=True, **kw)
    return dataclasses.replace(spec, controller=dataclasses.replace(spec.controller, shaper=sh))


@pytest.fixture(scope="module")
def spec():
    return load_spec(MEGA)


def _step(axis: int, size: float, duration_s: float = 10.0) -> PiecewiseLinear:
    end = [0.0, 0.0, 0.0]
    end[axis] = size
    return PiecewiseLinear("step", [[0.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [1.0 + H, *end]],
                           duration_s=duration_s)


def _shape(shaper, traj, n):
    rows = [shaper.step(traj.reference(k * H)) for k in range(n)]
    return (np.array([[float(v) for v in r[0]] for r in rows]), np.array([[float(v) for v in r[1]] for r in rows]),
            np.array([[float(v) for v in r[2]] for r in rows]))


def test_default_limits_are_a_third_of_the_motors(spec):
    speeds, accels = motor_limits(spec)
    assert speeds == pytest.approx(top_speeds(spec), rel=1e-12)  # the feasibility check's top speeds
    # x from rest: all four wheels at the supply, M a = 4 alpha V / 2 (the closed-form g+)
    assert accels[0] == pytest.approx(2 * spec.robot.alpha_n_per_v * 12.0 / spec.robot.mass_kg, rel=1e-12)
    v, a = shaper_limits(_on(spec))
    assert v == pytest.approx([SPEED_FRACTION * s for s in speeds]) and a == pytest.approx([ACCEL_FRACTION * s for s in accels])
    v2, a2 = shaper_limits(_on(spec, speed_max=(0.2, 0.3, 1.0)))
    assert v2 == (0.2, 0.3, 1.0) and a2 == a


@pytest.mark.parametrize("dtype", (np.float64, np.float32))
def test_a_reference_within_the_limits_passes_unchanged(spec, dtype):
    """Trajectory I (0.4 m/s at most) and the legs of trajectory II: the shaper's output is the
    reference itself, sample for sample (float32: its float32 rounding)."""
    sh = ReferenceShaper.from_spec(_on(spec), dtype)
    tr = load_trajectory("I")
    for k in range(2000):
        r = tr.reference(k * H)
        got = sh.step(r)
        want = tuple(tuple(dtype(v) for v in part) for part in r)
        assert tuple(tuple(float(v) for v in p) for p in got) == tuple(tuple(float(v) for v in p) for p in want), k


@pytest.mark.parametrize("dtype", (np.float64, np.float32))
def test_a_step_is_followed_within_the_limits_without_overshoot(spec, dtype):
    """A 1 m step in x: the shaped reference accelerates at A, cruises at V, approaches without
    overshoot, and takes the reference again; its speed and acceleration never exceed the limits."""
    s = _on(spec)
    (vmax, _, _), (amax, _, _) = shaper_limits(s)
    pos, vel, acc = _shape(ReferenceShaper.from_spec(s, dtype), _step(0, 1.0), 2000)
    assert np.max(np.abs(vel[:, 0])) <= vmax * (1 + 1e-6)
    assert np.max(np.abs(acc[:, 0])) <= amax * (1 + 1e-6)
    assert np.max(pos[:, 0]) <= 1.0 + 1e-6  # no overshoot
    assert np.all(np.diff(pos[:, 0]) >= -1e-7)  # monotone
    assert np.max(vel[:, 0]) == pytest.approx(vmax, rel=1e-6)  # it cruised at the limit
    k_back = int(np.argmax((pos[:, 0] == 1.0) & (vel[:, 0] == 0.0)))
    # accelerate V/A, cruise, then approach at the rate K = A/V from 2 V^2/A short of the target
    t_cruise = (1.0 - vmax ** 2 / amax) / vmax
    assert 1.0 + t_cruise < k_back * H < 1.0 + t_cruise + 12 * vmax / amax, k_back * H
    assert np.all(pos[k_back:, 0] == 1.0) and np.all(vel[k_back:, 0] == 0.0)  # then the reference itself
    assert np.all(pos[:, 1:] == 0.0) and np.all(vel[:, 1:] == 0.0)  # the other axes untouched


def test_float32_path_follows_the_float64_one(spec):
    s = _on(spec)
    p64, v64, _ = _shape(ReferenceShaper.from_spec(s, np.float64), _step(2, math.pi), 1200)
    p32, v32, _ = _shape(ReferenceShaper.from_spec(s, np.float32), _step(2, math.pi), 1200)
    assert np.max(np.abs(p64 - p32)) < 1e-4 and np.max(np.abs(v64 - v32)) < 1e-3


def test_the_spec_table_is_validated_with_the_field_named():
    doc = load_spec(MEGA).raw
    ok = parse_spec({**doc, "controller": {**doc["controller"], "shaper": {"enabled": True, "accel_max": [1, 2, 3]}}})
    assert ok.controller.shaper.enabled and ok.controller.shaper.accel_max == (1.0, 2.0, 3.0)
    assert ok.controller.shaper.speed_max is None
    assert not load_spec(MEGA).controller.shaper.enabled  # off unless asked for
    for bad, field in (({"speed_max": [1, 0, 1]}, "controller.shaper.speed_max[1]"),
                       ({"enabled": 1}, "controller.shaper.enabled"),
                       ({"jerk_max": 1}, "controller.shaper.jerk_max")):
        with pytest.raises(SpecError, match=field.replace("[", r"\[").replace("]", r"\]")):
            parse_spec({**doc, "controller": {**doc["controller"], "shaper": bad}})


def test_trajectory_ii_is_feasible_once_shaped(spec):
    """Trajectory II's corners are velocity steps (26.7 V at 20 s on the 12 V supply); its
    shaped reference needs less than the supply everywhere."""
    raw = check(spec, load_trajectory("II"), 45.0)
    shaped = check(_on(spec), load_trajectory("II"), 45.0)
    assert not raw.feasible and raw.failure[0] == pytest.approx(20.0)
    assert shaped.feasible and shaped.shaped and shaped.max_voltage[0] < 0.75 * 12.0
    assert "shaped reference of trajectory II" in shaped.report()


def test_with_the_shaper_a_step_no_longer_winds_the_controller_up(spec):
    """ARSSMC on a 1 m x step (model): without the shaper the output saturates for a tenth of
    the run, lambda hat reaches its cap and the robot overshoots by 9 cm; shaped, the command
    stays inside the supply, lambda hat and the integral stay small, the overshoot below 1 mm."""
    from arssmc import stress

    case = stress.make_case(spec, "step_x_1m")
    out = {}
    for name, s in (("off", spec), ("on", _on(spec))):
        res, zmax = stress.run_case(s, "arssmc", case)
        f = stress.summarize(res, case, zmax, stress.own_band(res, case))
        out[name] = (f, float(np.max(np.abs(res.u_cmd))), float(np.max(res.pose[:, 0]) - 1.0), res)
    off, on = out["off"], out["on"]
    assert off[1] > 100.0 and off[0]["lam_abs_max"] == pytest.approx(10.0) and off[2] > 0.05
    assert on[1] < 12.0 and on[0]["lam_abs_max"] < 1.0 and on[0]["integral_max"] < 0.1 and on[2] < 0.001
    assert not on[0]["diverged"] and on[0]["t_back_s"] < 3.0
    res = on[3]
    assert res.ref_ctl is not None and np.max(res.ref_ctl[:, 0]) <= 1.0 and res.ref[-1, 0] == 1.0


def test_compiled_loop_matches_the_reference_model_with_the_shaper(spec):
    """The tuner's compiled loop is given the shaped reference: the same run as the model's
    float32 run with the shaper, to the last bit (mu) and the summation order (IAE)."""
    from arssmc import tune_eval
    from arssmc.core.metrics import compute_metrics

    s = _on(spec)
    s = dataclasses.replace(s, experiment=dataclasses.replace(
        s.experiment, disturbance=dataclasses.replace(s.experiment.disturbance, kind="none")))
    tr = _step(2, math.pi / 2, 4.0)
    prep = tune_eval.prepare(s, tr, 4.0)
    r = tune_eval.run(prep, s.controller.gains_for("arssmc", tr.name))
    run = simulate(s, tr, dtype=np.float32, duration_s=4.0)
    m = compute_metrics(run, supply_voltage_v=s.supply.voltage_v)
    assert run.status.state == "ok" and r[0] == tune_eval.OK
    assert r[2:5] == pytest.approx(m.iae, rel=1e-12, abs=1e-18)
    assert tuple(r[14:17]) == m.mu_max
    assert not np.array_equal(prep.cref, prep.ref)  # the controller's reference was shaped


# ---------------------------------------------------------------------------- SIL
sil = pytest.mark.skipif(shutil.which("g++") is None, reason="no host g++ on PATH")


@pytest.mark.sil
@sil
@pytest.mark.parametrize("traj", ("II", "step_phi"))
def test_core_shaper_is_the_float32_shaper_bit_for_bit(spec, traj, tmp_path):
    """The core with the shaper gives, at every sample, the float32 shaper of the reference the
    core without it computes (its own compiled reference), bit for bit; the shaping was active."""
    from arssmc.sil import SilController
    from arssmc_codegen.generate import generate

    tr = load_trajectory("II") if traj == "II" else _step(2, math.pi, 6.0)
    n = 9000 if traj == "II" else 1200
    s_on = _on(spec)
    generate(s_on, tmp_path / "on", None, tr)
    generate(spec, tmp_path / "off", None, tr)
    on = SilController(tmp_path / "on", build_dir=tmp_path / "lib_on")
    off = SilController(tmp_path / "off", build_dir=tmp_path / "lib_off")
    py = ReferenceShaper.from_spec(s_on, np.float32)
    shaped = 0
    for k in range(n):
        pos, vel, _ = tr.reference(k * H)
        on.step((pos, vel, 0.0))
        off.step((pos, vel, 0.0))
        raw = off.reference()
        want = tuple(tuple(float(v) for v in p) for p in py.step(raw))
        assert tuple(tuple(float(v) for v in p) for p in on.reference()) == want, k
        shaped += want != tuple(tuple(float(v) for v in p) for p in raw)
    assert shaped > 100


@pytest.mark.sil
@sil
def test_law_bit_exact_with_the_shaper_through_a_step(spec, tmp_path):
    """A float32 model run of a 90 degree heading step with the shaper, replayed into the core:
    every output equals the float32 controller's given the core's (shaped) reference."""
    from arssmc.core.controllers import make_controller
    from arssmc.sil import SilController
    from arssmc_codegen.generate import generate

    s = _on(dataclasses.replace(spec, experiment=dataclasses.replace(
        spec.experiment, disturbance=dataclasses.replace(spec.experiment.disturbance, kind="none")),
        controller=dataclasses.replace(spec.controller, feedback="pose_velocity")))
    tr = _step(2, math.pi / 2, 3.0)
    generate(s, tmp_path / "p", None, tr)
    run = simulate(s, tr, dtype=np.float32, duration_s=3.0)
    core = SilController(tmp_path / "p", build_dir=tmp_path / "lib")
    c = s.controller
    py = make_controller("arssmc", c.gains_for("arssmc", tr.name), s.robot, s.supply, c.anti_windup,
                         c.period_s, np.float32)
    accelerating = 0
    for k in range(len(run.t)):
        meas = (tuple(run.pose[k]), tuple(run.vel[k]), 0.0)
        o = core.step(meas)
        ref = tuple(tuple(float(v) for v in part) for part in core.reference())
        p = py.step(meas, ref)
        assert {n: tuple(map(float, getattr(o, n))) for n in p._fields} == {n: tuple(map(float, getattr(p, n))) for n in p._fields}, k
        accelerating += ref[2][2] != 0.0
    assert accelerating > 10  # the shaped heading's acceleration fed the law


@pytest.mark.sil
@sil
def test_a_held_period_steps_the_shaper_too(spec, tmp_path):
    """Periods without a usable pose (ctl_hold) advance the shaper with the tick, so the shaped
    reference after them is the one of an unbroken run: the float32 shaper of every tick."""
    import ctypes

    from arssmc.sil import CtlOut, SilController
    from arssmc_codegen.generate import generate

    s_on = _on(spec)
    tr = _step(0, 1.0, 3.0)
    generate(s_on, tmp_path / "on", None, tr)
    generate(spec, tmp_path / "off", None, tr)
    on = SilController(tmp_path / "on", build_dir=tmp_path / "lib_on")
    off = SilController(tmp_path / "off", build_dir=tmp_path / "lib_off")
    on._lib.ctl_hold.argtypes = [ctypes.c_void_p, ctypes.POINTER(CtlOut)]
    on._lib.ctl_hold.restype = None
    py = ReferenceShaper.from_spec(s_on, np.float32)
    held = CtlOut()
    for k in range(500):
        pos, vel, _ = tr.reference(k * H)
        off.step((pos, vel, 0.0))
        want = tuple(tuple(float(v) for v in p) for p in py.step(off.reference()))
        if 200 <= k < 260 and k % 3:  # two of every three periods held, during the shaped approach
            on._lib.ctl_hold(on._state, ctypes.byref(held))
            assert held.tick == k
            continue
        on.step((pos, vel, 0.0))
        assert on.last.tick == k
        assert tuple(tuple(float(v) for v in p) for p in on.reference()) == want, k


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_a_heading_that_jumps_by_a_whole_turn_is_not_slewed(spec, dtype):
    """The reference's heading reduced modulo 2 pi (a jump of 2 pi between two samples, as the
    board's table holds a heading of many turns): the shaper takes the difference modulo 2 pi,
    so it follows at once instead of slewing a whole turn back."""
    sh = ReferenceShaper.from_spec(_on(spec), dtype)
    rate = 1.0
    h = spec.controller.period_s
    for k in range(200):
        phi = math.remainder(rate * k * h + 3.0, 2.0 * math.pi)  # crosses +pi once
        out = sh.step(((0.0, 0.0, phi), (0.0, 0.0, rate), (0.0, 0.0, 0.0)))
        assert abs(math.remainder(float(out[0][2]) - phi, 2.0 * math.pi)) < 1e-5, k
        assert abs(float(out[1][2]) - rate) < 1e-5, k
