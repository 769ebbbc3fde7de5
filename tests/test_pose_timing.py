"""The rig's pose-timing injection (arssmc.rig.Jitter) and the model's stale samples
(arssmc.core.sim pose_drops, VelocityEstimator.hold)."""

from __future__ import annotations

import numpy as np
import pytest

from arssmc.core.estimator import VelocityEstimator
from arssmc.core.sim import simulate
from arssmc.core.spec import load_spec
from arssmc.core.profiles import resolve_spec_path
from arssmc.rig import JITTER_STANDARD, Jitter

H = 0.005
N = 4000


@pytest.fixture(scope="module")
def plan():
    return JITTER_STANDARD.schedule(N, H)


def test_jitter_offsets_stay_within_1_5_ms_and_the_stream_keeps_its_order(plan):
    assert len(plan) == N + 1
    m = np.array([p[0] for p in plan])
    off = m - H * np.arange(N + 1)
    assert off.min() >= -1.5e-3 - 1e-12 and off.max() <= 1.5e-3 + 1e-12
    assert off.min() < -1.0e-3 and off.max() > 1.0e-3  # the range is used
    sends = [s for _, s in plan if s is not None]
    assert sends == sorted(sends)
    assert all(s >= t for t, s in plan if s is not None)  # never sent before it is measured


def test_jitter_drops_and_pairs_are_about_1_percent_and_isolated(plan):
    dropped = [k for k, (_, s) in enumerate(plan) if s is None]
    # held back, then written together with the next pose
    paired = [k for k in range(N) if plan[k][1] is not None and plan[k][1] > plan[k][0]
              and plan[k][1] == plan[k + 1][1]]
    assert 0.005 * N <= len(dropped) <= 0.015 * N, len(dropped)
    assert 0.005 * N <= len(paired) <= 0.015 * N, len(paired)
    assert 0 not in dropped and 0 not in paired
    events = sorted(dropped + paired)
    assert min(b - a for a, b in zip(events, events[1:])) >= 3  # two poses on time in between


def test_jitter_is_seeded():
    a = Jitter(1.5e-3, 0.01, 0.01, seed=3).schedule(500, H)
    assert a == Jitter(1.5e-3, 0.01, 0.01, seed=3).schedule(500, H)
    assert a != Jitter(1.5e-3, 0.01, 0.01, seed=4).schedule(500, H)
    assert Jitter().schedule(10, H) == [(k * H, k * H) for k in range(11)]


def test_estimator_hold_predicts_the_pose_by_its_velocity_in_float32():
    est = VelocityEstimator(20.0, H, np.float32)
    est.update((0.0, 0.0, 0.0))
    v = est.update((0.001, -0.002, 0.0005))
    q = est._p
    assert est.hold() == v
    h = np.float32(H)
    assert est._p == tuple(h * v[i] + q[i] for i in range(3))
    assert all(type(x) is np.float32 for x in est._p)
    v2 = est.update((0.002, -0.004, 0.001))  # the difference is taken from the prediction
    a, b = np.float32(est.constants["a"]), np.float32(est.constants["b"])
    p = tuple(np.float32(x) for x in (0.002, -0.004, 0.001))
    assert v2 == tuple(a * v[i] + b * (p[i] - (h * v[i] + q[i])) for i in range(3))


def test_a_dropped_pose_holds_the_models_outputs_and_steps_on_after():
    spec = load_spec(resolve_spec_path("mega-adk"))
    drops = {100, 101, 250}
    base = simulate(spec, "I", dtype=np.float32, duration_s=2.0)
    run = simulate(spec, "I", dtype=np.float32, duration_s=2.0, pose_drops=drops)
    assert run.status.state == "ok"
    assert np.array_equal(run.u_cmd[:100], base.u_cmd[:100])  # identical up to the first drop
    for k in drops:
        last = max(j for j in range(k) if j not in drops)
        for name in ("u_cmd", "sigma", "lam", "mu", "sigmadot"):
            assert np.array_equal(getattr(run, name)[k], getattr(run, name)[last]), (k, name)
    assert not np.array_equal(run.u_cmd[102], run.u_cmd[99])  # the law steps again
    assert np.array_equal(run.ref, base.ref)  # the reference advances with the sample
    assert np.abs(run.error - base.error).max() < 1e-3  # three held samples: tracking unchanged
