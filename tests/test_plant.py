"""The Newton-Euler plant against the controller's model f + g u + xi, and its RK4 kernel."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

import arssmc
from arssmc.core import kinematics as K
from arssmc.core import plant as P
from arssmc.core.scenario import Disturbances
from arssmc.core.spec import Disturbance, XiTerm, load_spec

PAPER = Path(arssmc.__file__).parent / "profiles" / "paper.toml"


@pytest.fixture(scope="module")
def spec():
    return load_spec(PAPER)


def _dist(psi=0.0, h=0.0, kind="paper", traj="I"):
    d = Disturbance(kind=kind, f_ex_n=1.5, f_ex_start_s=7.0, f_ex_end_s=10.0, f_ex_angle_rad=psi,
                    f_ex_lever_m=h,
                    xi=(XiTerm(0, "step", 0.3, 0.0, 1.0, 2.0), XiTerm(1, "sine", 0.5, 2.0, 0.0, 5.0),
                        XiTerm(2, "sine", -0.2, 3.0, 0.5, math.inf)))
    return Disturbances(d, traj)


def test_newton_euler_equals_f_plus_g_u_plus_xi(spec):
    """Independent implementations agree: plant (wheel forces, eqs. 11-18) vs kinematics f, g."""
    rng = np.random.default_rng(11)
    for _ in range(40):
        psi, lev = rng.uniform(-1.5, 1.5), rng.uniform(-0.1, 0.2)
        d = _dist(psi, lev, kind="custom")
        p = P.Plant(spec.robot, spec.supply, d)
        t = rng.uniform(0.0, 12.0)
        q = rng.normal(size=3) * (1, 1, 3)
        qd = rng.normal(size=3)
        u = rng.normal(scale=20.0, size=4)
        acc = p.acceleration(t, (*q, *qd), u)
        fex = d.f_ex(t)
        want = (np.array(K.f_vector(q, qd, spec.robot, fex, psi, lev))
                + K.g_matrix(q[2], spec.robot) @ u + np.array(d.xi(t)))
        np.testing.assert_allclose(acc, want, rtol=1e-10, atol=1e-10)


def _plain_rk4(p, state, u, t0, h, n):
    """Textbook RK4 over Plant.acceleration (disturbances evaluated at each stage time)."""
    y = np.array(state, dtype=float)

    def deriv(t, y):
        return np.concatenate([y[3:], p.acceleration(t, y, u)])

    dt = h / n
    for k in range(n):
        t = t0 + k * dt
        k1 = deriv(t, y)
        k2 = deriv(t + dt / 2, y + dt / 2 * k1)
        k3 = deriv(t + dt / 2, y + dt / 2 * k2)
        k4 = deriv(t + dt, y + dt * k3)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return y


@pytest.mark.parametrize("t0", [0.0, 0.9995, 6.9996, 9.9991])  # windows open/close inside the step
def test_kernel_equals_textbook_rk4(spec, t0):
    """The unrolled kernel vs a textbook RK4 over Plant.acceleration (a separate code path)."""
    d = _dist(0.4, 0.05, kind="custom")
    p = P.Plant(spec.robot, spec.supply, d, (0.2, -0.1, 0.5), (0.3, 0.1, -0.2))
    u = (3.0, -5.0, 7.0, 1.0)
    start = p.state
    p.advance(u, t0, 1e-3, 4)
    np.testing.assert_allclose(p.state, _plain_rk4(p, start, u, t0, 1e-3, 4), rtol=1e-12, atol=1e-13)


def test_rk4_fourth_order(spec):
    """Halving the step cuts the error ~16x (smooth input: constant u, smooth sine xi)."""
    d = Disturbances(Disturbance("custom", 0.0, 0.0, 0.0, 0.0, 0.0,
                                 (XiTerm(0, "sine", 2.0, 3.0, -1.0, math.inf),
                                  XiTerm(2, "sine", 1.0, 5.0, -1.0, math.inf))), "I")
    u = (30.0, -10.0, 20.0, 40.0)

    def run(n):
        p = P.Plant(spec.robot, spec.supply, d, (0.0, 0.0, 0.3), (0.1, 0.0, 2.0))
        p.advance(u, 0.0, 1.0, n)
        return np.array(p.state)

    ref = run(4096)
    e1 = np.abs(run(32) - ref).max()
    e2 = np.abs(run(64) - ref).max()
    assert 12.0 < e1 / e2 < 20.0, (e1, e2)


def test_clip_only_when_saturating(spec):
    on = dataclasses.replace(spec.supply, saturate=True, voltage_v=12.0)
    off = dataclasses.replace(spec.supply, saturate=False, voltage_v=12.0)
    u = (30.0, -30.0, 5.0, -12.5)
    assert P.Plant(spec.robot, on).clip(u) == (12.0, -12.0, 5.0, -12.0)
    assert P.Plant(spec.robot, off).clip(u) == u
    p = P.Plant(spec.robot, on)
    assert p.advance(u, 0.0, 1e-3, 2) == (12.0, -12.0, 5.0, -12.0)


def test_zero_input_at_rest_stays_at_rest(spec):
    p = P.Plant(spec.robot, spec.supply, None, (1.0, 2.0, 0.5))
    p.advance((0, 0, 0, 0), 0.0, 1.0, 10)
    assert p.state == (1.0, 2.0, 0.5, 0.0, 0.0, 0.0)
