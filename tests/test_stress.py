"""Bounded, recovering control on the default profile: steps, an over-speed path, pose glitches.

Model runs (float64; ARSSMC also float32, the firmware's arithmetic) of every stress case
(arssmc.stress) for every controller: no run diverges, every adaptive estimate and integral
state stays inside the bounds of the spec, and the errors come back to the nominal band.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from arssmc import stress
from arssmc.core.spec import load_spec

MEGA = Path(__file__).resolve().parents[1] / "profiles" / "mega-adk.toml"


@pytest.fixture(scope="module")
def spec():
    return load_spec(MEGA)


def _bounds(spec, kind):
    g = spec.controller.gains[kind]
    if kind == "arssmc":
        return max(g.lambda_max), max(g.mu_max), max(g.sigma_max)
    if kind == "arsmc":
        return max(g.lam), max(g.mu_max), max(g.integral_max)
    return 0.0, 0.0, max(g.integral_max)


# time back in the nominal band must be below this (s after the reference is feasible again)
RECOVERY_S = {"step_x_1m": 6.0, "step_y_0.5m": 6.0, "step_phi_90deg": 8.0, "step_phi_180deg": 8.5,
              "path_2x_3s": 11.0, "glitch_5m": 9.0, "glitch_100m": 9.0}


FAST = {("arssmc", "step_phi_180deg"), ("arssmc", "glitch_100m"), ("arsmc", "path_2x_3s"), ("pid", "step_x_1m")}


@pytest.mark.parametrize("kind, case", [
    pytest.param(k, c, marks=() if (k, c) in FAST else pytest.mark.slow)
    for k in ("arssmc", "arsmc", "pid") for c in stress.CASES])
def test_no_controller_diverges_and_every_state_stays_bounded(spec, kind, case):
    m = stress.measure(spec, kind, case)
    lam_max, mu_max, int_max = _bounds(spec, kind)
    assert not m["diverged"], m["reason"]
    assert m["lam_abs_max"] <= lam_max * (1 + 1e-6)
    assert m["mu_max"] <= mu_max * (1 + 1e-6)
    assert m["integral_max"] <= int_max * (1 + 1e-6)
    assert m["t_back_s"] < RECOVERY_S[case]


@pytest.mark.parametrize("case", ("glitch_100m", pytest.param("step_phi_90deg", marks=pytest.mark.slow),
                                  pytest.param("step_phi_180deg", marks=pytest.mark.slow)))
def test_arssmc_float32_path_recovers_like_float64(spec, case):
    a = stress.measure(spec, "arssmc", case)
    b = stress.measure(spec, "arssmc", case, dtype=np.float32)
    assert not b["diverged"] and math.isfinite(b["t_back_s"])
    assert b["peak_error"] == pytest.approx(a["peak_error"], rel=0.05)


def test_without_the_bounds_the_paper_law_diverges_on_a_heading_step(spec):
    """The case the bounds exist for: the same profile with error_max, sigma_max and lambda_max
    infinite (the paper's law) diverges on the 180 degree step."""
    from dataclasses import replace

    g = replace(spec.controller.gains["arssmc"], error_max=(math.inf,) * 3, sigma_max=(math.inf,) * 3,
                lambda_max=(math.inf,) * 3)
    s = replace(spec, controller=replace(spec.controller, gains={**spec.controller.gains, "arssmc": g}))
    m = stress.measure(s, "arssmc", "step_phi_180deg")
    assert m["diverged"] or not math.isfinite(m["t_back_s"])


@pytest.mark.slow
def test_twenty_minute_soak_keeps_the_estimates_bounded_and_flat(spec):
    """Trajectory I repeated for 20 minutes: lambda hat stays in [0, lambda_max], mu hat at most
    mu_max, neither drifts by more than 1 % of its bound per 10 minutes after the first 5,
    and the tracking of the last 5 minutes is as good as that of a single lap (IAE per lap)."""
    from arssmc.soak import soak

    r = soak(spec, "arssmc", 1200.0)
    g = spec.controller.gains["arssmc"]
    assert r["status"] == "ok"
    assert all(v <= m * (1 + 1e-6) for v, m in zip(r["lam_abs_max"], g.lambda_max))
    assert all(v <= m * (1 + 1e-6) for v, m in zip(r["mu_max"], g.mu_max))
    assert all(abs(s) * 10 <= 0.01 * m for s, m in zip(r["lam_slope_per_min"], g.lambda_max))
    assert all(abs(s) * 10 <= 0.01 * m for s, m in zip(r["mu_slope_per_min"], g.mu_max))
    per_lap = [v / (300.0 / (2 * math.pi)) for v in r["iae_last_window"]]
    assert all(v < 0.02 for v in per_lap)


def test_summary_of_a_board_run_with_diag_gaps_is_not_a_divergence(spec):
    """A board run's estimates are NaN between DIAG frames (not measured): the summary takes
    the maxima over the measured periods and does not call the run diverged; an infinite
    estimate is a divergence."""
    from types import SimpleNamespace

    from arssmc.core.sim import Status

    case = stress.make_case(spec, "step_x_1m")
    t = np.arange(0.0, case.duration_s + 1e-9, 0.005)
    lam = np.full((len(t), 3), np.nan)
    mu = np.full((len(t), 3), np.nan)
    lam[::25] = (0.5, -2.0, 0.1)
    mu[::25] = (1.0, 4.0, 2.0)
    ref = np.zeros((len(t), 3))
    res = SimpleNamespace(t=t, ref=ref, pose=ref.copy(), lam=lam, mu=mu, controller="arssmc",
                          status=Status("ok"))
    f = stress.summarize(res, case, 0.5)
    assert not f["diverged"] and f["lam_abs_max"] == 2.0 and f["mu_max"] == 4.0
    lam[50] = (np.inf, 0.0, 0.0)
    assert stress.summarize(res, case, 0.5)["diverged"]
