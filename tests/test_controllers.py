"""ARSSMC / ARSMC / PID against hand computations with numpy (pinv, f_vector); estimator."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

import arssmc
from arssmc.core import kinematics as K
from arssmc.core.controllers import make_controller
from arssmc.core.estimator import VelocityEstimator
from arssmc.core.spec import ArsmcGains, ArssmcGains, PidGains, load_spec

PAPER = Path(arssmc.__file__).parent / "profiles" / "paper.toml"
H = 5e-4


@pytest.fixture(scope="module")
def spec():
    return load_spec(PAPER)


def _gains(**kw):
    base = dict(kp=(3.0, 4.0, 5.0), ki=(1.0, 0.5, 0.25), kd=(2.0, 2.0, 4.0), kappa=(0.5, 0.25, 1.0),
                rho=(2.0, 3.0, 4.0), gamma=(5.0, 6.0, 7.0), delta=(0.5, 0.5, 0.25))
    base.update(kw)
    return ArssmcGains(**base)


def _u_model(robot, pose, vel, fex, w, psi=0.0, lev=0.0):
    """g+(phi) (w - f), by numpy's pinv and kinematics.f_vector."""
    f = np.array(K.f_vector(pose, vel, robot, fex, psi, lev))
    return np.linalg.pinv(K.g_matrix(pose[2], robot)) @ (np.asarray(w) - f)


def _sat(x):
    return np.clip(x, -1.0, 1.0)


MEAS0 = ((0.1, -0.2, 0.3), (0.05, 0.1, -0.2), 1.5)
REF0 = ((0.12, -0.15, 0.25), (0.0, 0.2, 0.1), (0.3, -0.1, 0.2))
MEAS1 = ((0.11, -0.19, 0.29), (0.06, 0.12, -0.1), 1.5)
REF1 = ((0.125, -0.14, 0.26), (0.01, 0.21, 0.12), (0.25, -0.05, 0.1))


def _arssmc_expected(g, robot, steps, psi=0.0, lev=0.0):
    """Straight from design.md: Heun on (z, sigma, lam, mu), output from the new states."""
    kp, ki, kd, kap = (np.array(v) for v in (g.kp, g.ki, g.kd, g.kappa))
    rho, gam, dl = np.array(g.rho), np.array(g.gamma), np.array(g.delta)

    def F(s, e, ed):
        z, sig, lam, mu = s
        sd = kp * e + ki * z + kd * ed - kap * sig
        return np.array([e, sd, rho * sig * sd, gam * np.abs(sd)])

    s = np.array([np.zeros(3), np.zeros(3), np.array(g.lambda0), np.array(g.mu0)])
    prev = None
    outs = []
    for meas, ref in steps:
        e = np.array(ref[0]) - meas[0]
        ed = np.array(ref[1]) - meas[1]
        if prev is not None:
            d1 = F(s, *prev)
            sp = s + H * d1
            s = s + H / 2 * (d1 + F(sp, e, ed))
        z, sig, lam, mu = s
        sd = kp * e + ki * z + kd * ed - kap * sig
        w = kp / kd * ed + ki / kd * e + np.array(ref[2]) - kap / kd * sd + lam * sig + mu * _sat(sd / dl)
        outs.append((_u_model(robot, meas[0], meas[1], meas[2], w, psi, lev), sig, lam, mu, sd))
        prev = (e, ed)
    return outs


def test_arssmc_first_and_second_step(spec):
    g = _gains(lambda0=(0.1, 0.2, 0.3), mu0=(0.5, 1.0, 1.5))
    c = make_controller("arssmc", g, spec.robot, spec.supply, "none", H, np.float64, 0.3, 0.02)
    steps = [(MEAS0, REF0), (MEAS1, REF1), (MEAS1, REF0)]
    for out, (u, sig, lam, mu, sd) in zip((c.step(m, r) for m, r in steps),
                                          _arssmc_expected(g, spec.robot, steps, 0.3, 0.02)):
        np.testing.assert_allclose(out.u_v, u, rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(out.sigma, sig, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(out.lam, lam, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(out.mu, mu, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(out.sigmadot, sd, rtol=1e-12, atol=1e-15)
    first_u = _arssmc_expected(g, spec.robot, steps, 0.3, 0.02)[0][0]
    c.reset()  # reset restores the initial states
    np.testing.assert_allclose(c.step(MEAS0, REF0).u_v, first_u, rtol=1e-11, atol=1e-11)


@pytest.mark.parametrize("ed, want", [(0.2, 0.8), (0.25, 1.0), (0.3, 1.0), (-0.25, -1.0),
                                      (-0.3, -1.0), (0.0, 0.0)])
def test_sat_boundary_layer(spec, ed, want):
    """sat(sigmadot/delta) = clip(., -1, 1): mu's contribution, read back through g."""
    g0 = _gains(kp=(1.0,) * 3, ki=(0.0,) * 3, kd=(2.0,) * 3, kappa=(0.0,) * 3, delta=(0.5,) * 3)
    g1 = dataclasses.replace(g0, mu0=(1.0, 1.0, 1.0))
    meas = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    ref = ((0.0, 0.0, 0.0), (ed, ed, ed), (0.0, 0.0, 0.0))
    u0 = make_controller("arssmc", g0, spec.robot, spec.supply, "none", H).step(meas, ref).u_v
    u1 = make_controller("arssmc", g1, spec.robot, spec.supply, "none", H).step(meas, ref).u_v
    dw = K.g_matrix(0.0, spec.robot) @ (np.array(u1) - u0)
    np.testing.assert_allclose(dw, [want] * 3, atol=1e-12)


def test_anti_windup_freeze(spec):
    g = _gains(ki=(0.0,) * 3, kappa=(0.0,) * 3)
    sup = dataclasses.replace(spec.supply, voltage_v=1.0, saturate=True)
    big = (((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0), ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (0, 0, 0)))
    small = (((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0), ((0.0, 0.0, 0.0), (1e-3,) * 3, (0, 0, 0)))
    fr = make_controller("arssmc", g, spec.robot, sup, "freeze", H)
    no = make_controller("arssmc", g, spec.robot, sup, "none", H)
    o = fr.step(*big)
    assert max(abs(u) for u in o.u_v) > 1.0
    for _ in range(5):
        o = fr.step(*big)
        assert o.mu == (0.0, 0.0, 0.0) and o.lam == (0.0, 0.0, 0.0)  # frozen
        assert o.sigma[0] > 0  # sigma still integrates
    o = fr.step(*small)  # previous output saturated: still frozen; this one is not saturated
    assert o.mu == (0.0, 0.0, 0.0) and max(abs(u) for u in o.u_v) < 1.0
    o = fr.step(*small)
    assert all(m > 0 for m in o.mu) and all(v != 0 for v in o.lam)  # adaptation resumes
    no.step(*big)
    assert all(m > 0 for m in no.step(*big).mu)  # "none" adapts while saturated


def test_caps(spec):
    g = _gains(mu_max=(0.01, 0.02, 0.03), lambda_max=(1e-9, 1e-9, 1e-9))
    c = make_controller("arssmc", g, spec.robot, spec.supply, "none", H)
    for _ in range(200):
        o = c.step(MEAS0, REF0)
    assert o.mu == (0.01, 0.02, 0.03)
    assert all(v <= 1e-9 for v in o.lam)


def test_arsmc_by_hand(spec):
    g = ArsmcGains(kp=(3.0, 4.0, 5.0), ki=(1.0, 0.5, 0.25), kd=(2.0, 2.0, 4.0), lam=(0.5, 0.7, 0.9),
                   gamma=(5.0, 6.0, 7.0), delta=(0.5, 0.5, 0.25), mu0=(0.1, 0.2, 0.3))
    c = make_controller("arsmc", g, spec.robot, spec.supply, "none", H)
    kp, ki, kd, lam = (np.array(v) for v in (g.kp, g.ki, g.kd, g.lam))
    z, mu, prev = np.zeros(3), np.array(g.mu0), None
    for meas, ref in [(MEAS0, REF0), (MEAS1, REF1), (MEAS1, REF0)]:
        e, ed = np.array(ref[0]) - meas[0], np.array(ref[1]) - meas[1]
        if prev is not None:
            e1, ed1 = prev
            s1 = kp * e1 + ki * z + kd * ed1
            s2 = kp * e + ki * (z + H * e1) + kd * ed
            z = z + H / 2 * (e1 + e)
            mu = mu + H / 2 * np.array(g.gamma) * (abs(s1) + abs(s2))
        s = kp * e + ki * z + kd * ed
        w = kp / kd * ed + ki / kd * e + np.array(ref[2]) + lam * s + mu * _sat(s / np.array(g.delta))
        o = c.step(meas, ref)
        np.testing.assert_allclose(o.u_v, _u_model(spec.robot, *meas, w), rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(o.sigma, s, rtol=1e-12)
        np.testing.assert_allclose(o.mu, mu, rtol=1e-12)
        assert o.lam == g.lam and o.sigmadot == (0.0, 0.0, 0.0)
        prev = (e, ed)


def test_pid_by_hand(spec):
    g = PidGains(kp=(3.0, 4.0, 5.0), ki=(1.0, 0.5, 0.25), kd=(2.0, 2.0, 4.0))
    c = make_controller("pid", g, spec.robot, spec.supply, "freeze", H)
    z, prev = np.zeros(3), None
    for meas, ref in [(MEAS0, REF0), (MEAS1, REF1)]:
        e, ed = np.array(ref[0]) - meas[0], np.array(ref[1]) - meas[1]
        if prev is not None:
            z = z + H / 2 * (prev + e)
        w = np.array(g.kp) * e + np.array(g.ki) * z + np.array(g.kd) * ed
        o = c.step(meas, ref)
        np.testing.assert_allclose(o.u_v, np.linalg.pinv(K.g_matrix(meas[0][2], spec.robot)) @ w,
                                   rtol=1e-11, atol=1e-11)
        assert o.sigma == o.lam == o.mu == o.sigmadot == (0.0, 0.0, 0.0)
        prev = e


@pytest.mark.parametrize("kind", ["arssmc", "arsmc", "pid"])
def test_float32_mode(spec, kind):
    g = spec.controller.gains_for(kind, "I")
    c32 = make_controller(kind, g, spec.robot, spec.supply, "none", H, np.float32)
    c64 = make_controller(kind, g, spec.robot, spec.supply, "none", H, np.float64)
    for m, r in [(MEAS0, REF0), (MEAS1, REF1), (MEAS1, REF0)]:
        a, b = c32.step(m, r), c64.step(m, r)
        assert all(type(v) is np.float32 for v in (*a.u_v, *a.sigma, *a.mu))
        assert all(type(v) is float for v in b.u_v)
        np.testing.assert_allclose(np.array(a.u_v, dtype=float), b.u_v, rtol=2e-5, atol=1e-4)


def test_make_controller_rejects(spec):
    g = spec.controller.gains_for("pid", "I")
    with pytest.raises(ValueError, match="kind"):
        make_controller("lqr", g, spec.robot, spec.supply, "none", H)
    with pytest.raises(TypeError, match="ArssmcGains"):
        make_controller("arssmc", g, spec.robot, spec.supply, "none", H)
    with pytest.raises(ValueError, match="anti_windup"):
        make_controller("pid", g, spec.robot, spec.supply, "leak", H)
    with pytest.raises(ValueError, match="dtype"):
        make_controller("pid", g, spec.robot, spec.supply, "none", H, np.float16)


@pytest.mark.parametrize("dtype, tol", [(np.float64, 1e-9), (np.float32, 2e-3)])
def test_velocity_estimator(dtype, tol):
    est = VelocityEstimator(20.0, H, dtype)
    a = math.exp(-2 * math.pi * 20.0 * H)
    assert est.constants["a"] == pytest.approx(a) and est.constants["b"] == pytest.approx((1 - a) / H)
    assert tuple(float(v) for v in est.update((1.0, 2.0, 3.0))) == (0.0, 0.0, 0.0)  # v_0 = 0
    v1 = est.update((1.0 + 0.5 * H, 2.0 - H, 3.0))
    np.testing.assert_allclose(np.array(v1, dtype=float), (1 - a) * np.array([0.5, -1.0, 0.0]), rtol=1e-4)
    for k in range(2, 2000):  # a ramp: the estimate converges to its slope
        v = est.update((1.0 + 0.5 * H * k, 2.0 - H * k, 3.0))
    np.testing.assert_allclose(np.array(v, dtype=float), (0.5, -1.0, 0.0), atol=tol)
    est.reset()
    assert tuple(float(x) for x in est.update((5.0, 5.0, 5.0))) == (0.0, 0.0, 0.0)


def test_float32_zero_reference_rules():
    """sub_ref32 and is_pos_zero (the float32 path's zero-reference rules, mirrored by the
    firmware core): a +0 reference gives -x (so -0 for x = +0), any other reference r - x."""
    from arssmc.core.controllers import is_pos_zero, sub_ref32

    f = np.float32
    assert is_pos_zero(f(0.0)) and not is_pos_zero(f(-0.0)) and not is_pos_zero(f(1e-45))
    r = sub_ref32(f(0.0), f(0.0))
    assert r == 0.0 and np.signbit(r)  # -x, not 0 - x = +0
    r = sub_ref32(f(-0.0), f(0.0))
    assert r == 0.0 and np.signbit(r)  # -0 - +0 = -0: the subtraction
    assert sub_ref32(f(0.0), f(0.25)) == f(-0.25) and sub_ref32(f(1.0), f(0.25)) == f(0.75)
    assert type(sub_ref32(f(0.0), f(0.5))) is np.float32


def _ulps(got, exact: float) -> float:
    """|got - exact| in units of float32's ulp at the exact value (2^(e - 24), exact = m 2^e)."""
    return abs(float(got) - exact) / 2.0 ** (math.frexp(exact)[1] - 24)


@pytest.mark.parametrize("lo, hi, sin_ulps, cos_ulps", [
    (0.0, 2.0 ** -6, 0.51, 0.55),  # the tiny pair: the bounds derived in law32.py
    (2.0 ** -6, math.pi / 8, 0.9, 0.9),  # the short minimax pair
    (math.pi / 8, math.pi / 4, 1.1, 1.1),  # Cephes' pair without reduction
])
def test_sincos32_accuracy_per_path(lo, hi, sin_ulps, cos_ulps):
    """sincos32 against float64 sin/cos over each path's interval (both signs; for the tiny pair
    also every binade down to 2^-40 and the bound itself): within the ulps the module derives."""
    from arssmc.core.controllers import sincos32

    rng = np.random.default_rng(5)
    f = np.float32
    xs = rng.uniform(lo, hi, 8000).astype(np.float32)
    if lo == 0.0:
        xs = np.concatenate([xs, (f(hi) * 2.0 ** -rng.uniform(0, 34, 4000)).astype(np.float32),
                             2.0 ** -np.arange(6, 41, dtype=np.float32), [f(hi), np.nextafter(f(hi), f(0))]])
    xs = xs[(xs > f(lo)) & (xs <= f(hi))]
    worst_s = worst_c = 0.0
    for x in np.concatenate([xs, -xs]):
        s, c = sincos32(x)
        assert type(s) is np.float32 and type(c) is np.float32
        worst_s = max(worst_s, _ulps(s, math.sin(float(x))))
        worst_c = max(worst_c, _ulps(c, math.cos(float(x))))
    assert worst_s <= sin_ulps and worst_c <= cos_ulps, (worst_s, worst_c)
    s, c = sincos32(f(-0.0))
    assert s == 0 and np.signbit(s) and c == 1  # sin(-0) = -0


def _bit_cases() -> np.ndarray:
    """float32 values of every class: random bit patterns (NaNs with payloads of both signs,
    subnormals, infinities among them) and the special values."""
    rng = np.random.default_rng(7)
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, -np.nan, 1e-45, -1e-45, 1.0, -1.0, 0.5,
                        -0.5, 3.0e38, -3.0e38], dtype=np.float32)
    return np.concatenate([special, rng.integers(0, 2 ** 32, 3000, dtype=np.uint64).astype(np.uint32)
                           .view(np.float32)])


def test_clip_and_floor_equal_the_firmware_bit_compares():
    """law32.clip_mag32 and floor32 compare floats; the firmware compares bit patterns (the
    magnitudes as unsigned integers, resp. the patterns as int32): the same results, bit for
    bit, for every x and every bound t >= +0."""
    from arssmc.core.law32 import clip_mag32, floor32

    def bits(v):
        return int(np.array(v, dtype=np.float32).view(np.uint32))

    for t in np.array([0.0, 1e-45, 0.5, 1.0, 3.0e38, np.inf], dtype=np.float32):
        bt = bits(t)
        for x in _bit_cases():
            bx = bits(x)
            want = np.copysign(t, x) if (bx & 0x7FFFFFFF) > bt else x
            assert bits(clip_mag32(x, t)) == bits(want), (x, t)
            want = t if (bx - 2 ** 32 if bx & 0x80000000 else bx) < bt else x
            assert bits(floor32(x, t)) == bits(want), (x, t)
