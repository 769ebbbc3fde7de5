"""SIL: the generated control core (host build, ctypes) against the float32 Python reference.

The Python float32 path of :mod:`arssmc.core.controllers` is the firmware's arithmetic operation
for operation (folded constants, evaluation order, and the firmware's own sin/cos polynomial
:func:`arssmc.core.controllers.sincos32` instead of a libm), so wherever both see the same inputs
they agree to the last bit. The paper profile (paper gains, 2 kHz, velocity feedback, no
supply clip) on whole runs of trajectories I (63 s) and II (120 s). Three comparisons, each
with its tolerance explained:

1. **Law, bit for bit** (windows of 25 s). The Python float32 controller is fed the same
   measurements *and the reference the core computed itself*. Then every output (u, sigma,
   lambda, mu, sigmadot) must be identical to the last bit: the core performs the
   reference's float32 operations in the same order (``-ffp-contract=off``: no fused
   multiply-add) and evaluates sin/cos of phi with the same polynomial.
2. **Open loop, end to end** (whole runs). The measurement sequence of the Python float32
   closed-loop run is replayed into the core, which uses its *own* compiled reference (tick
   count: the table of fixed-point pieces, each output converted to float32 once) while
   the Python controller got ``float32(reference(t))`` computed in float64. The
   references differ by float32 ulps (<= 5e-7 m; checked here too), and the law's gains
   amplify an ulp of position error (3e-8 m at 0.3 m, 2.4e-7 m at 2 m) by ``kp`` ~ 120 into
   sigmadot and by ``mu/delta`` ~ 100 and ``M/(2 alpha)`` ~ 34 into volts: up to ~0.1-0.2 V at
   the voltage peaks of ~350 V. Tolerances: ``max |du| <= 2e-3 max|u|``,
   sigma/lambda/mu/sigmadot within ``2e-3`` of their run's peak.
3. **Closed loop with the plant** (whole runs). The core drives the Python plant
   (:func:`arssmc.sil.closed_loop`) and is compared with the Python float32 closed loop. The
   reference's ulp differences perturb the loop at the float32 noise level only; the loop is
   stable, so the trajectories stay together: pose within 1e-5 m/rad (1 % of the tracking
   error's peak), IAE/ISE/max error per axis within 1e-3 relative, wheel energy within 1e-4,
   final lambda/mu within 1e-3 of their peak (lambda changes sign). Total variation of u, a sum of sample-to-sample changes, is
   dominated by float32 rounding noise (volts, docs/paper.md) and the core's own float32
   reference adds to that noise: its tolerance is 35 %.

The core's sin/cos itself is checked bit for bit against :func:`arssmc.core.controllers.sincos32`
on arguments covering every reduction path, and its duty rounding against the same rule in
numpy (on the replays) and against the float add it replaced (every float32 duty).

Time: the two float32 model runs (~20 s) are shared by all tests of this file.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from arssmc.core.controllers import make_controller
from arssmc.core.metrics import compute_metrics
from arssmc.core.scenario import Disturbances
from arssmc.sil import SilBuildError, SilController, build_core_library, closed_loop, core_include_dirs
from arssmc.core.sim import simulate
from arssmc.core.spec import load_spec
from arssmc.core.trajectory import load_trajectory
from arssmc_codegen.generate import generate

pytestmark = [pytest.mark.sil,
              pytest.mark.skipif(shutil.which("g++") is None, reason="no host g++ on PATH")]

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "profiles" / "paper.toml"
TRAJS = ("I", "II")
WINDOW_S = 25.0  # bit-exact law check: covers F_ex (7-10 s) and, for II, the corner at 20 s


@pytest.fixture(scope="module")
def spec():
    return load_spec(PAPER)


@pytest.fixture(scope="module")
def projects(spec, tmp_path_factory):
    base = tmp_path_factory.mktemp("sil")
    out = {}
    for traj in TRAJS:
        generate(spec, base / traj, None, traj)
        out[traj] = base / traj
    return out


@pytest.fixture(scope="module")
def model_runs(spec):
    """The Python float32 closed loop of each trajectory (measurements and reference outputs)."""
    return {traj: simulate(spec, traj, dtype=np.float32) for traj in TRAJS}


def _includes(project: Path) -> list[str]:
    """-I flags of a driver that includes the project's control_core.cpp."""
    return [arg for d in core_include_dirs(project) for arg in ("-I", str(d))]


def _sil(projects, traj, tmp_path) -> SilController:
    return SilController(projects[traj], build_dir=tmp_path / "lib")


def _measurements(spec, run):
    dist = Disturbances(spec.experiment.disturbance, run.trajectory)
    for k in range(len(run.t)):
        yield k, (tuple(run.pose[k]), tuple(run.vel[k]), dist.f_ex(float(run.t[k])))


def test_model_runs_are_complete(model_runs):
    for traj, run in model_runs.items():
        assert run.status.state == "ok", (traj, run.status)
        assert len(run.t) == round(run.duration_s * run.rate_hz) + 1


@pytest.mark.parametrize("traj", TRAJS)
def test_law_bit_exact_given_the_same_reference(spec, projects, model_runs, traj, tmp_path):
    run = model_runs[traj]
    sil = _sil(projects, traj, tmp_path)
    dist = Disturbances(spec.experiment.disturbance, traj)
    py = make_controller("arssmc", spec.controller.gains_for("arssmc", traj), spec.robot, spec.supply,
                         spec.controller.anti_windup, spec.controller.period_s, np.float32,
                         dist.psi_rad, dist.lever_m)
    n = int(WINDOW_S * run.rate_hz) + 1
    for k, meas in _measurements(spec, run):
        if k >= n:
            break
        o = sil.step(meas)
        assert sil.last.tick == k
        ref = tuple(tuple(float(v) for v in part) for part in sil.reference())
        p = py.step(meas, ref)
        for name in ("u_v", "sigma", "lam", "mu", "sigmadot"):
            a, b = getattr(o, name), getattr(p, name)
            assert tuple(float(v) for v in a) == tuple(float(v) for v in b), (k, name, a, b)


@pytest.mark.parametrize("traj", TRAJS)
def test_open_loop_replay_whole_trajectory(spec, projects, model_runs, traj, tmp_path):
    run = model_runs[traj]
    sil = _sil(projects, traj, tmp_path)
    tr = load_trajectory(traj)
    n = len(run.t)
    got = {name: np.zeros((n, w)) for name, w in (("u", 4), ("sigma", 3), ("lam", 3), ("mu", 3),
                                                   ("sigmadot", 3), ("ref", 3), ("ref_vel", 3),
                                                   ("ref_acc", 3))}
    for k, meas in _measurements(spec, run):
        o = sil.step(meas)
        got["u"][k] = o.u_v
        got["sigma"][k], got["lam"][k], got["mu"][k], got["sigmadot"][k] = o.sigma, o.lam, o.mu, o.sigmadot
        rp, rv, ra = sil.reference()
        got["ref"][k], got["ref_vel"][k], got["ref_acc"][k] = rp, rv, ra
    # the compiled reference: within the table's bound and the float32 rounding of the float64
    # model (I: test_figure_eight_reference_precision; II: linear pieces, positions up to 2 m
    # whose ulp is 2.4e-7, slopes to half an ulp, acceleration +0)
    acc = np.array([tr.reference(float(t))[2] for t in run.t[::50]])
    bounds = EIGHT_BOUNDS if traj == "I" else (5e-7, 1e-8, 0.0)
    assert np.abs(got["ref"] - run.ref).max() <= bounds[0]
    assert np.abs(got["ref_vel"] - run.ref_vel).max() <= bounds[1]
    assert np.abs(got["ref_acc"][::50] - acc).max() <= bounds[2]
    # the law's outputs over the whole run
    du = np.abs(got["u"] - run.u_cmd)
    umax = np.abs(run.u_cmd).max()
    assert du.max() <= 2e-3 * umax, (du.max(), umax)
    assert np.sqrt((du ** 2).mean()) <= 2e-4 * umax
    for name in ("sigma", "lam", "mu", "sigmadot"):
        ref = getattr(run, name)
        scale = np.abs(ref).max(axis=0)
        err = np.abs(got[name] - ref).max(axis=0)
        assert np.all(err <= 2e-3 * np.maximum(scale, 1e-12)), (name, err, scale)


# Largest error of the core's figure eight against the float64 model (EightTrajectory), over
# whole runs: the table's fixed-point bound (arssmc_codegen.reftable: 7.8e-9 m, 8.7e-9 m/s,
# 1.0e-8 m/s^2), the one rounding to float32 (half an ulp: 1.5e-8 below 0.5 m and m/s) and the
# degree-5 pieces' truncation (trajectory.EightTrajectory.polynomials: 2.8e-12 m, 1.4e-9 m/s,
# 5.6e-7 m/s^2). Measured about 1.8e-8 m, 1.85e-8 m/s, 5.9e-7 m/s^2 at 200 and 2000 Hz, the
# same over the hour: the time index is an exact integer, so the error does not grow.
EIGHT_BOUNDS = (2.5e-8, 2.6e-8, 7e-7)  # pos (m), vel (m/s), acc (m/s^2)


def test_figure_eight_bounds_cover_the_table_bound():
    """EIGHT_BOUNDS are at least the table's bound plus the float32 rounding and the truncation."""
    from arssmc_codegen.reftable import compile_table

    tr = load_trajectory("I")
    b = compile_table(tr.polynomials(), 200.0).error_bounds()
    for bound, name, rest in zip(EIGHT_BOUNDS, ("pos", "vel", "acc"), (1.5e-8 + 3e-12, 1.5e-8 + 1.4e-9, 3e-8 + 5.6e-7)):
        assert b[name] + rest <= bound <= 1.6 * (b[name] + rest), (name, b[name], bound)


@pytest.mark.parametrize("rate, seconds, every", [(200.0, 63.0, 1), (500.0, 63.0, 1),
                                                  (2000.0, 63.0, 1), (200.0, 3600.0, 37)])
def test_figure_eight_reference_precision(spec, rate, seconds, every, tmp_path):
    s = spec.with_rate(rate)
    generate(s, tmp_path / "p", None, "I")
    sil = SilController(tmp_path / "p", build_dir=tmp_path / "lib")
    tr = load_trajectory("I")
    zero = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    worst = np.zeros(3)
    for k in range(int(round(seconds * rate)) + 1):
        sil.step(zero)
        if k % every:
            continue
        want = tr.reference(k / rate)
        o = sil.last
        for i, part in enumerate((o.ref_pos, o.ref_vel, o.ref_acc)):
            worst[i] = max(worst[i], abs(part[0] - want[i][0]), abs(part[1] - want[i][1]))
            assert part[2] == 0.0 and not np.signbit(part[2])  # phi: +0
    assert np.all(worst <= EIGHT_BOUNDS), worst


@pytest.mark.parametrize("traj", TRAJS)
def test_closed_loop_with_the_plant(spec, projects, model_runs, traj, tmp_path):
    ref_run = model_runs[traj]
    sil = _sil(projects, traj, tmp_path)
    run = closed_loop(spec, traj, sil)
    assert run.status.state == "ok" and run.board == "sil"
    assert len(run.t) == len(ref_run.t)
    err_scale = np.abs(ref_run.error).max()
    assert np.abs(run.pose - ref_run.pose).max() <= min(1e-5, 0.01 * err_scale)
    m, r = compute_metrics(run), compute_metrics(ref_run)
    for name in ("iae", "ise", "max_abs_error"):
        a, b = np.array(getattr(m, name)), np.array(getattr(r, name))
        assert np.all(np.abs(a - b) <= 1e-3 * np.abs(b) + 1e-12), (name, a, b)
    a, b = np.array(m.energy_v2s), np.array(r.energy_v2s)
    assert np.all(np.abs(a - b) <= 1e-4 * b), (a, b)
    a, b = np.array(m.tv_v), np.array(r.tv_v)
    assert np.all(np.abs(a - b) <= 0.35 * b), (a, b)
    for name in ("lam", "mu"):  # lambda changes sign: relative to the run's peak
        a, b = getattr(run, name)[-1], getattr(ref_run, name)[-1]
        peak = np.abs(getattr(ref_run, name)).max(axis=0)
        assert np.all(np.abs(a - b) <= 1e-3 * peak + 1e-9), (name, a, b, peak)
    assert np.abs(run.u_cmd - ref_run.u_cmd).max() <= 5e-3 * np.abs(ref_run.u_cmd).max()


def test_reset_restarts_the_reference_and_states(projects, tmp_path):
    sil = _sil(projects, "I", tmp_path)
    meas = ((0.29, 0.01, 0.0), (0.0, 0.3, 0.0), 0.0)
    first = sil.step(meas)
    for _ in range(100):
        sil.step(meas)
    assert sil.last.tick == 100
    sil.reset()
    again = sil.step(meas)
    assert sil.last.tick == 0 and again == first
    assert sil.reference()[0] == pytest.approx((0.3, 0.0, 0.0), abs=1e-7)


def test_pose_only_feedback_runs_the_estimator(spec, tmp_path):
    """With feedback = "pose" the core estimates the velocity exactly as estimator.py (float32)."""
    from dataclasses import replace

    from arssmc.core.estimator import VelocityEstimator

    s = replace(spec, controller=replace(spec.controller, feedback="pose"))
    generate(s, tmp_path / "p", None, "II")
    sil = SilController(tmp_path / "p", build_dir=tmp_path / "lib")
    est = VelocityEstimator(s.controller.estimator_cutoff_hz, s.controller.period_s, np.float32)
    rng = np.random.default_rng(3)
    for k in range(500):
        pose = (0.001 * k + 1e-4 * rng.standard_normal(), 2e-4 * k, 0.01 * np.sin(k / 50.0))
        sil.step((pose, None, 0.0))
        assert tuple(float(v) for v in sil.last.vel) == tuple(float(v) for v in est.update(pose)), k


def test_library_cache_and_build_errors(projects, tmp_path):
    lib1 = build_core_library(projects["I"], tmp_path / "c")
    mtime = lib1.stat().st_mtime_ns
    assert build_core_library(projects["I"], tmp_path / "c") == lib1
    assert lib1.stat().st_mtime_ns == mtime  # not rebuilt
    broken = tmp_path / "broken"
    shutil.copytree(projects["I"], broken, ignore=shutil.ignore_patterns(".pio"))
    core = broken / "src" / "control_core.cpp"
    core.write_text(core.read_text() + "\nstatic int unused_variable_x;\n")
    with pytest.raises(SilBuildError) as info:
        build_core_library(broken, tmp_path / "b")
    assert "-Werror" in str(info.value) or "error" in str(info.value)
    with pytest.raises(SilBuildError):
        build_core_library(tmp_path / "nothing", tmp_path / "n")


def _duty(u_applied, vmax) -> int:
    """The core's duty: |u| * float32(255 / V) rounded in float32, then to the nearest integer
    (ties to even), i.e. within half a count (and a float32 rounding) of |u| 255 / V."""
    return int(np.rint(np.abs(np.float32(u_applied)) * np.float32(255.0 / vmax)))


def _replay_bit_exact(spec, project, kind, traj, duration_s, tmp_path):
    """Replay a short float32 model run into the core and into a fresh Python controller fed
    the core's reference: outputs identical, flags, duties and directions consistent."""
    run = simulate(spec, traj, kind, dtype=np.float32, duration_s=duration_s)
    sil = SilController(project, build_dir=tmp_path / "lib")
    dist = Disturbances(spec.experiment.disturbance, traj)
    py = make_controller(kind, spec.controller.gains_for(kind, traj), spec.robot, spec.supply,
                         spec.controller.anti_windup, spec.controller.period_s, np.float32,
                         dist.psi_rad, dist.lever_m)
    vmax = spec.supply.voltage_v
    frozen = saturated = 0
    for k, meas in _measurements(spec, run):
        was_sat = py._sat  # the reference's anti-windup input for this sample
        o = sil.step(meas)
        ref = tuple(tuple(float(v) for v in part) for part in sil.reference())
        p = py.step(meas, ref)
        for name in ("u_v", "sigma", "lam", "mu", "sigmadot"):
            assert tuple(map(float, getattr(o, name))) == tuple(map(float, getattr(p, name))), (k, name)
        assert sil.integral_states() == py.integral_states(), (k, "integral")
        last = sil.last
        assert tuple(last.u_applied_v) == pytest.approx([min(vmax, max(-vmax, u)) for u in o.u_v], abs=0)
        is_sat = any(abs(u) > vmax for u in o.u_v)
        assert bool(last.flags & 0x01) == is_sat
        expect_frozen = (spec.controller.anti_windup == "freeze" and kind != "pid" and k > 0 and was_sat)
        assert bool(last.flags & 0x02) == expect_frozen, k
        frozen += expect_frozen
        saturated += is_sat
        assert list(last.duty) == [_duty(u, vmax) for u in last.u_applied_v]
        assert all(abs(abs(u) * 255.0 / vmax - d) <= 0.5 + 1e-4 for u, d in zip(last.u_applied_v, last.duty))
        assert last.dir_bits == sum(1 << i for i, u in enumerate(last.u_applied_v) if u < 0)
    return frozen, saturated


@pytest.mark.parametrize("kind", ("arsmc", "pid"))
def test_baselines_bit_exact(spec, kind, tmp_path):
    for traj in TRAJS:
        generate(spec, tmp_path / traj, kind, traj)
        _replay_bit_exact(spec, tmp_path / traj, kind, traj, 3.0, tmp_path / f"b{traj}")


@pytest.mark.parametrize("kind", ("arssmc", "arsmc"))
def test_clip_and_anti_windup_freeze_bit_exact(spec, kind, tmp_path):
    """A 12 V supply that clips (the paper's robot needs far more) with anti-windup "freeze":
    the saturation, frozen-adaptation flags, duties and directions follow the reference."""
    from dataclasses import replace

    s = replace(spec, supply=replace(spec.supply, saturate=True),
                controller=replace(spec.controller, anti_windup="freeze"))
    generate(s, tmp_path / "p", kind, "I")
    frozen, saturated = _replay_bit_exact(s, tmp_path / "p", kind, "I", 2.0, tmp_path)
    assert frozen > 100 and saturated > 100  # the paths were exercised


@pytest.mark.parametrize("friction_y", (0.02, 0.5))
@pytest.mark.parametrize("kind", ("arssmc", "arsmc"))
def test_drift_model_variants_bit_exact(spec, kind, friction_y, tmp_path):
    """The allocation's other branches: F_ex at an angle with a lever (every drift constant
    non-zero) on an isotropic robot (drag in the world frame) and on one with friction_y !=
    friction_x (drag in the body frame); both trajectories, so the heading's drag is folded at
    compile time (I), by testing its +0 velocity reference (II, 0-20 s) or not at all (II, after 20 s)."""
    from dataclasses import replace

    d = spec.experiment.disturbance
    s = replace(spec, robot=replace(spec.robot, friction_y=friction_y),
                experiment=replace(spec.experiment,
                                   disturbance=replace(d, f_ex_angle_rad=0.4, f_ex_lever_m=0.05)))
    for traj, duration_s in (("I", 3.0), ("II", 21.0)):  # II: phi's reference turns at 20 s
        generate(s, tmp_path / traj, kind, traj)
        _replay_bit_exact(s, tmp_path / traj, kind, traj, duration_s, tmp_path / f"b{traj}")


_DUTY_DRIVER = r"""
/* ctl_duty (the core's duty from the bits of |u|) against the low byte of
 * fl(fl(|u| CTL_PWM_SCALE) + 2^23) (the float multiply and the float add that define it) for
 * every binary32 |u| in [+0, CTL_VMAX]; with the float path (CTL_PWM_INT 0) also
 * ctl_round_byte against the low byte of fl(d + 2^23) for every binary32 d in [+0, 256).
 * Prints the mismatches and the number of values checked of each, then the largest
 * fl(|u| CTL_PWM_SCALE) (the rounding's precondition: below 256). */
#include <stdio.h>
#include "control_core.cpp"

int main(void)
{
    unsigned long bad = 0, n = 0, bad_round = 0, n_round = 0;
    uint32_t dmax = 0;
    for (uint32_t ub = 0; ub <= CTL_VMAX_BITS; ++ub, ++n) {
        const volatile float d = ctl_float(ub) * CTL_PWM_SCALE;
        const uint8_t want = (uint8_t)(ctl_bits(d + 8388608.0f) & 0xffu);
        bad += ctl_duty(ub) != want;
        dmax = ctl_bits(d) > dmax ? ctl_bits(d) : dmax;
    }
#if !CTL_PWM_INT
    const uint32_t end = ctl_bits(256.0f);
    for (uint32_t db = 0; db < end; ++db, ++n_round) {
        const volatile float d = ctl_float(db);
        const uint8_t want = (uint8_t)(ctl_bits(d + 8388608.0f) & 0xffu);
        bad_round += ctl_round_byte(ctl_float(db)) != want;
    }
#endif
    printf("%lu %lu %lu %lu %.9g\n", bad, n, bad_round, n_round, (double)ctl_float(dmax));
    return 0;
}
"""

# supplies whose 255 / V has an 8-bit significand (21.25 = 170 2^-3, 51 = 204 2^-2: ctl_duty in
# integers) and two whose has not (34.459461..., 22.972973...: a float multiply)
PWM_SUPPLIES = ((12.0, True), (5.0, True), (7.4, False), (11.1, False))


@pytest.fixture(scope="module")
def pwm_projects(spec, tmp_path_factory):
    """A project of the paper spec for each supply of PWM_SUPPLIES (trajectory I)."""
    from dataclasses import replace

    base = tmp_path_factory.mktemp("pwm")
    for vmax, _ in PWM_SUPPLIES:
        generate(replace(spec, supply=replace(spec.supply, voltage_v=vmax)), base / f"{vmax:g}", None, "I")
    return {vmax: base / f"{vmax:g}" for vmax, _ in PWM_SUPPLIES}


@pytest.mark.parametrize("vmax, integer", PWM_SUPPLIES)
def test_duty_is_the_float_rounding_for_every_voltage(pwm_projects, vmax, integer, tmp_path):
    """The duty of every one of the ~1.1e9 binary32 |u| in [+0, CTL_VMAX] (ctl_duty: in
    integers from the bits of |u| when 255 / V has an 8-bit significand, else fl(|u| 255 / V)
    rounded by ctl_round_byte) is the low byte of fl(fl(|u| 255 / V) + 2^23), the float32
    multiply and add that define it; ctl_round_byte is that add for every binary32 d in
    [+0, 256), and fl(|u| 255 / V) < 256 (the AVR build is checked on simavr below)."""
    import subprocess

    src = tmp_path / "duty_driver.cpp"
    src.write_text(_DUTY_DRIVER)
    exe = tmp_path / "duty_driver"
    project = pwm_projects[vmax]
    assert f"#define CTL_PWM_INT {int(integer)} " in (project / "src" / "config.h").read_text()
    subprocess.run(["g++", "-std=c++11", "-O2", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror",
                    "-Wno-unused-function", *_includes(project), str(src), "-o", str(exe)],
                   check=True, capture_output=True, text=True)
    bad, n, bad_round, n_round, dmax = subprocess.run([str(exe)], capture_output=True, text=True,
                                                      check=True).stdout.split()
    assert int(n) == int(np.array(np.float32(vmax)).view(np.uint32)) + 1 and int(bad) == 0
    assert int(n_round) == (0 if integer else int(np.array(np.float32(256.0)).view(np.uint32)))
    assert int(bad_round) == 0
    assert 255.0 <= float(dmax) < 256.0


_AVR_DUTY_DRIVER = r"""
/* ctl_duty on the emulated ATmega2560 (built as the firmware), 64 values a request
 * (GPIOR1 = 1: g_in holds bit patterns of |u|; GPIOR1 = 2: g_out holds their duties).
 * Region 1 marks the 64 calls. */
#include <avr/io.h>
#include "control_core.cpp"

volatile uint32_t g_in[64];
volatile uint8_t g_out[64];

int main(void)
{
    for (;;) {
        GPIOR1 = 1;
        GPIOR0 = 1;
        for (uint8_t i = 0; i < 64u; ++i) {
            g_out[i] = ctl_duty(g_in[i]);
        }
        GPIOR0 = 0x81;
        GPIOR1 = 2;
    }
}
"""


def _duty_test_values(vmax) -> np.ndarray:
    """Bit patterns of |u| in [+0, vmax] for the AVR check: +-300 ulps around every duty's
    rounding tie (k + 1/2) / S, the ends of every binade from 2^-27 up and, in each, the M
    (significand) where M s (s: S's 8 leading significand bits) crosses 2^31, M whose M s is a
    tie of the rounding to 24 bits, zero, the ends of the subnormals, 100k uniform patterns."""
    rng = np.random.default_rng(5)
    s32 = np.float32(255.0 / vmax)
    top = int(np.array(np.float32(vmax)).view(np.uint32))
    sig = 0x80 | (int(np.array(s32).view(np.uint32)) >> 16) & 0x7F
    m_cross = -(-(2 ** 31) // sig)  # the first M with M sig >= 2^31
    parts = [np.arange(0, 64), np.arange(0x7FFFC0, 0x800040), rng.integers(0, top + 1, 100_000)]
    ties = np.array((np.arange(256) + 0.5) / np.float64(s32), dtype=np.float32).view(np.uint32)
    parts.append((ties[:, None].astype(np.int64) + np.arange(-300, 301)).ravel())
    for eu in range(100, (top >> 23) + 1):
        lo = (eu << 23) - 2 ** 23  # bit pattern of 2^(eu - 127) minus M's leading bit
        parts += [lo + 2 ** 23 + np.arange(-64, 64), lo + m_cross + np.arange(-64, 64)]
        m = rng.integers(2 ** 23, 2 ** 24, 40_000)
        p = m * sig
        parts.append(lo + m[np.where(p >= 2 ** 31, p % 256 == 128, p % 128 == 64)][:500])
    u = np.unique(np.concatenate([np.asarray(x, dtype=np.int64) for x in parts]))
    return u[(u >= 0) & (u <= top)].astype(np.uint32)


@pytest.mark.emulator
@pytest.mark.parametrize("vmax, integer", PWM_SUPPLIES[::2])
def test_avr_duty_is_the_float_rounding(pwm_projects, vmax, integer, tmp_path):
    """ctl_duty built for the AVR as in the firmware (-Os -flto, with ctl_fastfp.S) gives
    numpy's rint(float32(|u|) float32(255 / V)) on ~300k |u| (every duty's rounding tie and
    the values around it, every binade's ends, the crossing of the product's binade, ties of
    its rounding to 24 bits, random); cycles per call are printed."""
    from arssmc import sil

    why = sil.avr_tools_missing()
    if why:
        pytest.skip(why)
    proj = pwm_projects[vmax]
    work = tmp_path / "avr"
    work.mkdir()
    (work / "drv.cpp").write_text(_AVR_DUTY_DRIVER)
    drv = sil.build_avr_driver(work, [work / "drv.cpp", proj / sil.AVR_FASTFP], "duty",
                               include_dirs=sil.core_include_dirs(proj))
    u = _duty_test_values(vmax)
    n = len(u)
    ub = np.concatenate([u, np.zeros((-n) % 64, dtype=np.uint32)])
    (work / "in.bin").write_bytes(ub.astype("<u4").tobytes())
    raw = np.frombuffer(drv.run(4 * 64, 64, work / "in.bin", work / "out.bin", "running on simavr"),
                        dtype=np.uint8).reshape(-1, 64 + 32)
    got = raw[:, :64].ravel()[:n]
    cycles = raw[:, 64:68].copy().view("<u4").ravel()
    d = u.view(np.float32) * np.float32(255.0 / vmax)
    want = np.rint(d).astype(np.uint8)
    bad = np.nonzero(got != want)[0]
    assert n > 250_000 and len(bad) == 0, (len(bad), [(hex(int(u[i])), int(got[i]), int(want[i]))
                                                      for i in bad[:5]])
    assert np.count_nonzero(d % np.float32(1.0) == np.float32(0.5)) > 200  # the duty's ties
    print(f"\n  ctl_duty on the AVR ({vmax:g} V, integer path {integer}): "
          f"{cycles.mean() / 64:.1f} cycles per call (mean of 64)")


_SINCOS_DRIVER = r"""
/* calls the core's static ctl_sincos (the translation unit is included) on binary32 inputs
 * read from stdin as hex bit patterns, one a line; prints the bit patterns of sin and cos */
#include <stdio.h>
#include "control_core.cpp"

int main(void)
{
    unsigned long u;
    while (scanf("%lx", &u) == 1) {
        const ctl_sc r = ctl_sincos(ctl_float((uint32_t)u));
        printf("%08lx %08lx\n", (unsigned long)ctl_bits(r.s), (unsigned long)ctl_bits(r.c));
    }
    return 0;
}
"""


def test_sincos_is_the_python_polynomial_bit_for_bit(projects, tmp_path):
    """ctl_sincos (host build) = controllers.sincos32 on every reduction path: |x| <= 2^-6 (the
    tiny pair), |x| <= pi/8 (the short pair), |x| <= pi/4,
    the table (up to 17 pi/4), beyond it (rounded n), the boundaries, zeros, huge, inf, NaN."""
    import subprocess

    from arssmc.core.controllers import SINCOS_LIMITS, SINCOS_SHORT_LIMIT, SINCOS_TINY_LIMIT, sincos32

    src = tmp_path / "sincos_driver.cpp"
    src.write_text(_SINCOS_DRIVER)
    exe = tmp_path / "sincos_driver"
    subprocess.run(["g++", "-std=c++11", "-O2", "-ffp-contract=off", "-Wall", "-Wextra",
                    "-Wno-unused-function", *_includes(projects["I"]), str(src), "-o", str(exe)],
                   check=True, capture_output=True, text=True)
    rng = np.random.default_rng(11)
    xs = [np.float32(v) for v in (0.0, -0.0, 1e-30, -1e-38, 1e-45, 0.5, -0.5, 1.0, 3.0, -3.0, 6.283185,
                                  100.0, -1234.5, 4e6, 3e38, np.inf, -np.inf, np.nan)]
    for lim in (SINCOS_TINY_LIMIT, SINCOS_SHORT_LIMIT, *SINCOS_LIMITS):  # both sides of every boundary
        b = np.float32(lim)
        xs += [b, np.nextafter(b, np.float32(0)), np.nextafter(b, np.float32(np.inf)), -b]
    xs += list(rng.uniform(-15, 15, 4000).astype(np.float32))
    xs += list(rng.uniform(-2.0 ** -5, 2.0 ** -5, 2000).astype(np.float32))  # the tiny pair and past it
    xs += list((rng.standard_normal(1000) * 10.0 ** rng.uniform(-6, 4, 1000)).astype(np.float32))
    bits = [int(np.array(x, dtype=np.float32).view(np.uint32)) for x in xs]
    out = subprocess.run([str(exe)], input="".join(f"{b:08x}\n" for b in bits), capture_output=True,
                         text=True, check=True).stdout.split()
    assert len(out) == 2 * len(xs)
    for i, x in enumerate(xs):
        with np.errstate(all="ignore"):  # huge, inf, NaN
            s, c = sincos32(x)
        got = (int(out[2 * i], 16), int(out[2 * i + 1], 16))
        want = tuple(int(np.array(v, dtype=np.float32).view(np.uint32)) for v in (s, c))
        if np.isnan(x) or np.isinf(x):
            assert all(np.isnan(np.array(g, dtype=np.uint32).view(np.float32)) for g in got), x
            continue
        assert got == want, (float(x), [hex(g) for g in got], [hex(w) for w in want])


BOUNDS = {  # tight enough that every bound is reached on a 2 s run of trajectory I with a glitch
    "arssmc": dict(error_max=(0.002, 0.002, 0.002), sigma_max=(0.05, 0.05, 0.02), lambda_max=(0.02, 0.0005, 0.02),
                   lambda_min=(0.001, 0.0, 0.0), lambda0=(0.001, 0.0, 0.0), leakage=(0.5, 2.0, 0.5), mu0=(0.5, 0.0, 0.2)),
    "arsmc": dict(error_max=(0.002, 0.002, 0.002), integral_max=(0.0005, 0.0005, 0.0005), leakage=(0.5, 2.0, 0.5),
                  mu0=(0.5, 1.0, 0.2)),
    "pid": dict(integral_error_max=(0.002, 0.002, 0.002), integral_max=(0.001, 0.001, 0.001)),
}


@pytest.mark.parametrize("kind", ("arssmc", "arsmc", "pid"))
def test_bounds_and_leakage_bit_exact_through_a_pose_glitch(kind, tmp_path):
    """The default profile (velocity measured) with every bound tight and the leakage on, replayed through a 5 m
    pose glitch: the core's outputs equal the float32 reference's bit for bit, and the bounds
    were active (clipped errors, projected states)."""
    from dataclasses import replace

    base = load_spec(ROOT / "profiles" / "mega-adk.toml")
    g = replace(base.controller.gains[kind], **BOUNDS[kind])
    s = replace(base, controller=replace(base.controller, kind=kind, feedback="pose_velocity", gains={**base.controller.gains, kind: g}))
    generate(s, tmp_path / "p", kind, "I")
    run = simulate(s, "I", kind, dtype=np.float32, duration_s=2.0, pose_glitch=(0.5, (5.0, 0.0, 0.0)))
    sil = SilController(tmp_path / "p", build_dir=tmp_path / "lib")
    dist = Disturbances(s.experiment.disturbance, "I")
    py = make_controller(kind, g, s.robot, s.supply, s.controller.anti_windup, s.controller.period_s,
                         np.float32, dist.psi_rad, dist.lever_m)
    z_at_bound = sig_at_bound = lam_at_floor = lam_at_cap = 0
    for k, meas in _measurements(s, run):
        o = sil.step(meas)
        ref = tuple(tuple(float(v) for v in part) for part in sil.reference())
        p = py.step(meas, ref)
        assert {n: tuple(map(float, getattr(o, n))) for n in p._fields} == {n: tuple(map(float, getattr(p, n))) for n in p._fields}, k
        z = py.integral_states()
        assert sil.integral_states() == z, (k, "integral")
        if kind == "arssmc":
            sig_at_bound += any(abs(v) == pytest.approx(m, rel=1e-6) for v, m in zip(o.sigma, g.sigma_max))
            lam_at_floor += float(o.lam[0]) == pytest.approx(0.001, rel=1e-6)
            lam_at_cap += float(o.lam[1]) == pytest.approx(0.0005, rel=1e-6)
        else:
            z_at_bound += any(abs(v) == pytest.approx(m, rel=1e-5) for v, m in zip(z, g.integral_max))
    if kind == "arssmc":
        assert sig_at_bound > 10 and lam_at_floor > 0 and lam_at_cap > 10
    else:
        assert z_at_bound > 10
