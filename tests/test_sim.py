"""Closed-loop runs: eq. 30 identity, divergence at 200 Hz, tracking at 2 kHz, float32, sensor."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import arssmc
from arssmc.core.sensor import PoseSensor
from arssmc.core.sim import RunResult, simulate
from arssmc.core.spec import Sensor, load_spec

PAPER = Path(arssmc.__file__).parent / "profiles" / "paper.toml"


@pytest.fixture(scope="module")
def spec():
    return load_spec(PAPER)


def _replace(spec, section, **kw):
    return dataclasses.replace(spec, **{section: dataclasses.replace(getattr(spec, section), **kw)})


def _no_disturbance(spec):
    d = dataclasses.replace(spec.experiment.disturbance, kind="none")
    return _replace(spec, "experiment", disturbance=d)


def _eq30_residual(spec, rate):
    r = simulate(spec, "I", kind="arssmc", rate_hz=rate, duration_s=1.5)
    assert r.status.state == "ok"
    g = spec.controller.gains_for("arssmc", "I")
    kd, delta = np.array(g.kd), np.array(g.delta)
    h = 1.0 / rate
    sdd = (r.sigmadot[2:] - r.sigmadot[:-2]) / (2 * h)  # central differences of sigmadot
    rhs = -kd * (r.lam[1:-1] * r.sigma[1:-1]
                 + r.mu[1:-1] * np.clip(r.sigmadot[1:-1] / delta, -1.0, 1.0))
    return r.t[1:-1], sdd - rhs, np.abs(sdd).max(axis=0)


def test_closed_loop_satisfies_eq30(spec):
    """Plant = model, xi = 0, F_ex = 0, true velocity fed back: sigma'' = -kd (lam sigma + mu sat).

    Tolerance: the residual is the zero-order hold's. The law's acceleration w(t) is held for a
    period h while it would drift, so the plant's acceleration lags by ~h |dw/dt| / 2 and
    sigma'' is off by ~kd h |dw/dt| / 2: first order in h (Heun and the central difference are
    second order). So we check (1) the residual halves when h halves, (2) on the smooth x axis
    a Richardson combination 2 r(h/2) - r(h) removes it (< 1e-5 of a 2e-3 residual), (3) at
    20 kHz it is below 4 % of max|sigma''| on y (measured 3.2 %, the initial transient:
    |sigma''| up to 146) and below 3e-3 on x (measured 2.0e-3 = kd h |jerk|/2 with the
    figure-eight's jerk), (4) phi, never excited, stays at rounding level.
    """
    s = _no_disturbance(spec)
    t10, r10, _ = _eq30_residual(s, 10_000)
    t20, r20, m20 = _eq30_residual(s, 20_000)
    e10, e20 = np.abs(r10).max(axis=0), np.abs(r20).max(axis=0)
    for j in (0, 1):
        assert 1.7 < e10[j] / e20[j] < 2.3, (j, e10, e20)
    common = r20[1::2][: len(r10)]
    np.testing.assert_allclose(t20[1::2][: len(r10)], t10)
    assert np.abs(2 * common[:, 0] - r10[:, 0]).max() < 1e-5
    assert e20[1] < 0.04 * m20[1]
    assert e20[0] < 3e-3
    assert e20[2] < 1e-9


def test_paper_gains_diverge_at_200_hz(spec):
    r = simulate(spec, "I", kind="arssmc", rate_hz=200)
    assert r.status.state == "diverged"
    assert 1.0 < r.status.time_s < 10.0  # measured 4.505 s (|u_1| crosses 1e4 V)
    assert "divergence_voltage_v" in r.status.reason and "u_" in r.status.reason
    assert r.rate_hz == 200.0 and len(r.t) == round(r.status.time_s * 200) + 1
    assert r.t[-1] == pytest.approx(r.status.time_s)
    for a in (r.pose, r.vel, r.ref, r.u_cmd, r.u, r.sigma, r.lam, r.mu, r.sigmadot):
        assert len(a) == len(r.t) and np.isfinite(a).all()


def test_non_finite_run_is_stopped_not_returned(spec):
    s = _replace(spec, "experiment", divergence_error_m=1e300, divergence_voltage_v=1e300)
    r = simulate(s, "I", kind="arssmc", rate_hz=200)
    assert r.status.state == "diverged" and "non-finite" in r.status.reason
    for a in (r.t, r.pose, r.vel, r.u_cmd, r.u, r.sigma, r.lam, r.mu, r.sigmadot):
        assert np.isfinite(a).all()


def test_arssmc_tracks_trajectory_i_at_2khz(spec):
    """Measured max |e|: (7.8e-4, 1.6e-2, 2.5e-3); the 1.6 cm in y is the start, where the
    robot at rest meets a 0.4 m/s reference; after 2 s all axes stay below 2.5e-3."""
    r = simulate(spec, "I")
    assert isinstance(r, RunResult)
    assert r.status.state == "ok" and r.status.time_s is None and r.status.reason is None
    assert (r.board, r.controller, r.trajectory, r.rate_hz, r.duration_s) == ("model", "arssmc", "I",
                                                                            2000.0, 63.0)
    assert r.spec_name == "paper" and r.spec_sha256 == spec.sha256
    assert r.t.shape == (126_001,) and r.t[-1] == 63.0 and r.pose.shape == (126_001, 3)
    assert r.u_cmd.shape == r.u.shape == (126_001, 4)
    np.testing.assert_array_equal(r.u, r.u_cmd)  # the paper profile does not clip
    e = np.abs(r.error)
    assert e.max() < 0.02
    assert e[r.t >= 2.0].max() < 3e-3
    iae = e.sum(axis=0) / r.rate_hz
    assert np.all(iae < 0.012)  # measured (6.2e-3, 8.5e-3, 2.0e-3); paper Table 2: (9.7, 7.1, 2.1)e-3


def test_float32_stays_close_to_float64(spec):
    """Measured over 10 s: |pose diff| <= 5e-8 m, |u diff| <= 0.011 V of ~340 V."""
    a = simulate(spec, "I", dtype=np.float32, duration_s=10.0)
    b = simulate(spec, "I", dtype=np.float64, duration_s=10.0)
    assert a.status.state == b.status.state == "ok" and a.dtype == "float32"
    assert np.abs(a.pose - b.pose).max() < 1e-6
    assert np.abs(a.u_cmd - b.u_cmd).max() < 0.1


def test_clip_and_freeze_on_a_real_supply(spec):
    s = _replace(_replace(spec, "supply", voltage_v=24.0, saturate=True), "controller",
                 anti_windup="freeze")
    r = simulate(s, "I", duration_s=3.0)
    assert r.status.state == "ok"
    assert np.abs(r.u).max() == 24.0 and np.abs(r.u_cmd).max() > 24.0
    np.testing.assert_array_equal(r.u, np.clip(r.u_cmd, -24.0, 24.0))


@pytest.mark.parametrize("kind", ["arsmc", "pid"])
def test_baselines_run(spec, kind):
    r = simulate(spec, "II", kind=kind, duration_s=5.0)
    assert r.status.state == "ok" and r.controller == kind and r.trajectory == "II"
    assert np.abs(r.error).max() < 0.05
    if kind == "pid":
        assert not r.mu.any() and not r.sigma.any()


def test_pose_feedback_with_estimator(spec):
    s = _replace(spec, "controller", feedback="pose")
    r = simulate(s, "I", duration_s=3.0)
    assert r.status.state == "ok" and np.abs(r.error).max() < 0.03


def test_user_trajectory_run(spec, tmp_path):
    p = tmp_path / "line.toml"
    p.write_text('[trajectory]\nname = "line"\nwaypoints = [[0, 0, 0, 0], [2, 0.1, 0, 0]]\n')
    r = simulate(_no_disturbance(spec), str(p))
    assert r.trajectory == "line" and r.duration_s == 2.0 and r.status.state == "ok"


def test_sensor_noise_quantisation_latency():
    st = (1.0, 2.0, 0.5, 0.1, 0.2, 0.3)
    clean = PoseSensor(Sensor(0.0, 0.0, 0.0, 0.0, 0, 1), "pose_velocity")
    assert clean.measure(0.0, st) == ((1.0, 2.0, 0.5), (0.1, 0.2, 0.3))
    assert PoseSensor(Sensor(0.0, 0.0, 0.0, 0.0, 0, 1), "pose").measure(0.0, st)[1] is None
    noisy = PoseSensor(Sensor(0.01, 0.002, 0.0, 0.0, 0, 7))
    xs = np.array([noisy.measure(0.0, st)[0] for _ in range(4000)])
    np.testing.assert_allclose(xs.mean(axis=0), (1.0, 2.0, 0.5), atol=1e-3)
    np.testing.assert_allclose(xs.std(axis=0), (0.01, 0.01, 0.002), rtol=0.06)
    again = PoseSensor(Sensor(0.01, 0.002, 0.0, 0.0, 0, 7))
    assert again.measure(0.0, st)[0] == tuple(xs[0])  # same seed, same draws
    noisy.reset()
    assert noisy.measure(0.0, st)[0] == tuple(xs[0])  # seeded: reset replays the sequence
    q = PoseSensor(Sensor(0.0, 0.0, 0.25, 0.1, 0, 1))
    pose = q.measure(0.0, (1.13, -0.3, 0.26, 0, 0, 0))[0]
    assert pose == pytest.approx((1.25, -0.25, 0.3))
    lag = PoseSensor(Sensor(0.0, 0.0, 0.0, 0.0, 2, 1))
    got = [lag.measure(k, (float(k), 0, 0, 0, 0, 0))[0][0] for k in range(5)]
    assert got == [0.0, 0.0, 0.0, 1.0, 2.0]


def test_sensor_latency_in_the_loop(spec):
    s = _replace(spec, "sensor", latency_periods=1)
    r = simulate(s, "I", duration_s=2.0)
    assert r.status.state == "ok" and np.abs(r.error).max() < 0.02  # measured 1.6e-2 (start)
