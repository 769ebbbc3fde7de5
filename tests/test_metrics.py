"""Metric definitions on signals with known integrals (left-rectangle rule, h = 1/rate)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from arssmc.core.metrics import compute_metrics, covered_samples, error_norm, tracking_error


def fake_run(n=1000, rate_hz=100.0, err=(0.0, 0.0, 0.0), u=None, u_cmd=None, state="ok",
             time_s=None, reason=None):
    """A RunResult-like object: pose = ref - err, voltages as given (default zero)."""
    t = np.arange(n) / rate_hz
    ref = np.column_stack([np.cos(t), np.sin(t), 0.1 * t])
    err = np.broadcast_to(np.asarray(err, dtype=float), (n, 3)) if not callable(err) else err(t)
    u = np.zeros((n, 4)) if u is None else np.asarray(u, dtype=float)
    return SimpleNamespace(
        spec_name="fake", spec_sha256="0" * 64, board="model", controller="arssmc", trajectory="I",
        rate_hz=rate_hz, duration_s=n / rate_hz, t=t, pose=ref - err, vel=np.zeros((n, 3)), ref=ref,
        u_cmd=u if u_cmd is None else np.asarray(u_cmd, dtype=float), u=u,
        sigma=np.zeros((n, 3)), lam=np.tile(np.arange(n)[:, None] * 0.01, (1, 3)),
        mu=np.tile(np.sin(np.arange(n) / 50.0)[:, None], (1, 3)),
        status=SimpleNamespace(state=state, time_s=time_s, reason=reason))


def test_constant_error_integrals():
    n, rate = 1000, 100.0  # T = 10 s
    run = fake_run(n, rate, err=(0.2, -0.1, 0.05))
    m = compute_metrics(run)
    T = n / rate
    assert m.ise == pytest.approx((0.04 * T, 0.01 * T, 0.0025 * T))
    assert m.iae == pytest.approx((0.2 * T, 0.1 * T, 0.05 * T))
    # ITAE of a constant: |e| sum_k t_k h = |e| h^2 n (n-1)/2 (left rectangle, t_0 = 0)
    h = 1 / rate
    s = h * h * n * (n - 1) / 2
    assert m.itae == pytest.approx((0.2 * s, 0.1 * s, 0.05 * s))
    assert m.max_abs_error == pytest.approx((0.2, 0.1, 0.05))
    assert m.samples == n and m.covered_s == pytest.approx(T)


def test_end_sample_is_not_integrated():
    # the simulator's convention: N + 1 samples t_k = k h, k = 0..N, for a run of T = N h
    n, rate = 1001, 100.0
    run = fake_run(n, rate, err=(0.2, 0.0, 0.0))
    run.duration_s = 10.0
    u = np.zeros((n, 4))
    u[-1, 0] = 7.0  # the end sample counts in the peak and the TV, not in the energy
    run.u = run.u_cmd = u
    m = compute_metrics(run)
    assert m.samples == 1000 and m.covered_s == pytest.approx(10.0)
    assert m.ise[0] == pytest.approx(0.04 * 10.0) and m.iae[0] == pytest.approx(0.2 * 10.0)
    assert m.energy_v2s[0] == 0.0 and m.tv_v[0] == 7.0 and m.max_abs_u_v[0] == 7.0


def test_ramp_itae_converges_to_integral():
    # e = t: ITAE = int_0^T t^2 dt = T^3/3; left rectangle sum = h^3 (n-1) n (2n-1)/6
    n, rate = 2000, 200.0
    run = fake_run(n, rate, err=lambda t: np.column_stack([t, 0 * t, -t]))
    m = compute_metrics(run)
    h = 1 / rate
    exact_sum = h**3 * (n - 1) * n * (2 * n - 1) / 6
    assert m.itae[0] == pytest.approx(exact_sum, rel=1e-12)
    assert m.itae[2] == pytest.approx(exact_sum, rel=1e-12)
    T = n * h
    assert m.itae[0] == pytest.approx(T**3 / 3, rel=2e-3)
    assert m.itae[1] == 0.0
    assert m.iae[0] == pytest.approx(T**2 / 2, rel=2e-3)


def test_error_is_ref_minus_pose_and_norm():
    run = fake_run(10, err=(3.0, 4.0, 0.0))
    e = tracking_error(run)
    assert np.allclose(e, [3.0, 4.0, 0.0])
    assert np.allclose(error_norm(run), 5.0)
    assert error_norm(run).shape == (10,)


def test_energy_of_constant_and_tv_of_square_wave():
    n, rate = 400, 100.0
    k = np.arange(n)
    square = np.where((k // 50) % 2 == 0, 1.0, -1.0)  # 8 half-periods -> 7 jumps of 2 V
    u = np.column_stack([np.full(n, 3.0), square, 5 * square, np.zeros(n)])
    m = compute_metrics(fake_run(n, rate, u=u))
    T = n / rate
    assert m.energy_v2s[0] == pytest.approx(9.0 * T)
    assert m.energy_v2s[1] == pytest.approx(1.0 * T)
    assert m.tv_v == pytest.approx((0.0, 7 * 2.0, 7 * 10.0, 0.0))
    assert m.max_abs_u_v == pytest.approx((3.0, 1.0, 5.0, 0.0))


def test_metrics_use_applied_voltage_saturation_uses_commanded():
    n = 100
    u_cmd = np.zeros((n, 4))
    u_cmd[:25, 2] = 30.0  # 25 samples over a 12 V supply on wheel 3
    u_cmd[10:40, 0] = -12.5  # overlapping 10..24, adds 25..39
    u_cmd[50:60, 1] = 12.0  # exactly at the limit: not saturated
    u = np.clip(u_cmd, -12, 12)
    m = compute_metrics(fake_run(n, u=u, u_cmd=u_cmd), supply_voltage_v=12.0)
    assert m.saturated_fraction == pytest.approx(40 / 100)
    assert m.max_abs_u_v == pytest.approx((12.0, 12.0, 12.0, 0.0))
    assert math.isnan(compute_metrics(fake_run(n, u=u, u_cmd=u_cmd)).saturated_fraction)


def test_diverged_run_is_measured_up_to_divergence():
    n, rate = 1000, 100.0
    err = np.full((n, 3), 0.1)
    err[501:] = np.nan  # the run holds garbage after its divergence at t = 5.00 s
    run = fake_run(n, rate, err=err, state="diverged", time_s=5.0, reason="|e| > 2 m")
    assert covered_samples(run) == 501  # samples 0..500, t_500 = 5.00 s crossed the bound
    m = compute_metrics(run)
    assert m.samples == 500 and m.covered_s == pytest.approx(5.0)  # integrals over [0, 5 s)
    assert m.ise[0] == pytest.approx(0.01 * 5.0)
    assert all(math.isfinite(v) for v in m.ise + m.iae + m.itae)
    assert m.lambda_final == pytest.approx((5.0, 5.0, 5.0))


def test_truncated_arrays_and_nonfinite_rows():
    run = fake_run(300, 100.0, err=(0.1, 0, 0), state="diverged", time_s=10.0)  # arrays end earlier
    assert covered_samples(run) == 300
    err = np.zeros((300, 3))
    err[200, 1] = np.inf
    run = fake_run(300, 100.0, err=err)
    assert covered_samples(run) == 200  # never past the first non-finite sample


def test_adaptive_summary():
    m = compute_metrics(fake_run(1000))
    assert m.lambda_final == pytest.approx((9.99,) * 3)
    assert m.mu_max == pytest.approx((1.0,) * 3, abs=1e-3)
    assert m.mu_final == pytest.approx((math.sin(999 / 50),) * 3)


def test_metrics_is_frozen():
    m = compute_metrics(fake_run(10))
    with pytest.raises(AttributeError):
        m.ise = (0, 0, 0)  # type: ignore[misc]
