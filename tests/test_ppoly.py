"""The piecewise-polynomial form agrees with the trajectories it describes."""

import math

import pytest

from arssmc.core.errors import SpecError
from arssmc.core.ppoly import PiecewisePolynomial
from arssmc.core.trajectory import trajectory_ii


def test_piecewise_linear_polynomials_equal_the_segments_everywhere():
    traj = trajectory_ii()
    pp = traj.polynomials()
    assert pp.n_pieces == 6
    for k in range(0, 26001):
        t = k * 0.005
        p, v, a = traj.reference(t)
        q, w, b = pp.evaluate(t)
        assert max(abs(p[j] - q[j]) for j in range(3)) < 1e-12, t
        assert v == w and b == (0.0, 0.0, 0.0), t


def test_periodic_polynomial_repeats_and_derivatives_follow():
    pp = PiecewisePolynomial((0.0, 1.0, 2.0), (0.5, 1.0),
                             (((0.0, 1.0, 0.5), (0.0,), (1.0,)), ((1.0, 0.5, 0.0, 2.0), (0.0,), (1.0,))),
                             period_s=2.0)
    p, v, a = pp.evaluate(0.75)
    assert p[0] == pytest.approx(0.25 + 0.5 * 0.0625) and v[0] == pytest.approx(1.25)
    assert a[0] == pytest.approx(1.0)
    flat = [v for row in pp.evaluate(4.75) for v in row]
    assert flat == pytest.approx([v for row in pp.evaluate(0.75) for v in row])
    p, v, a = pp.evaluate(1.5)
    assert p[0] == pytest.approx(1.0 + 0.25 + 2.0 * 0.125)
    assert v[0] == pytest.approx(0.5 + 6.0 * 0.25) and a[0] == pytest.approx(12.0 * 0.5)
    assert pp.piece_index(1.0) == 0 and pp.piece_index(0.0) == 0 and pp.piece_index(1.0 + 1e-9) == 1


def test_bad_polynomials_are_refused_naming_the_piece():
    with pytest.raises(SpecError, match="break 1"):
        PiecewisePolynomial((0.0, 0.0), (0.0,), (((0.0,), (0.0,), (0.0,)),))
    with pytest.raises(SpecError, match="piece 0: non-finite"):
        PiecewisePolynomial((0.0, 1.0), (0.0,), (((math.nan,), (0.0,), (0.0,)),))


def test_reduced_heading_stays_small_over_a_thousand_turns_and_equals_the_original_modulo_2pi():
    from arssmc.core.ppoly import reduce_heading
    from arssmc.core.trajectory import PiecewiseLinear

    turns = 1000
    traj = PiecewiseLinear("spin", [(0.0, 0.0, 0.0, 0.0), (2.0, 0.1, 0.0, 0.0),
                                    (1258.6, 0.1, 0.2, 2.0 * math.pi * turns)])
    pp = traj.polynomials()
    red = reduce_heading(pp)
    assert red.n_pieces > 2 * turns  # the long ramp was split
    for k in range(0, 125860, 37):
        t = k * 0.01
        p, v, a = pp.evaluate(t)
        q, w, b = red.evaluate(t)
        assert abs(q[2]) <= 2.0 * math.pi + 1e-9, t
        d = math.remainder(p[2] - q[2], 2.0 * math.pi)
        assert abs(d) < 1e-9 and abs(p[0] - q[0]) < 1e-12 and abs(p[1] - q[1]) < 1e-12, t
        assert max(abs(v[j] - w[j]) for j in range(3)) < 1e-12 and b == a, t


def test_reexpansion_is_the_same_polynomial():
    from arssmc.core.ppoly import _poly, reexpand

    c = (0.3, -1.0, 0.25, 2.0, -0.5, 0.125)
    c2 = reexpand(c, 0.7)
    for tau in (-0.4, 0.0, 0.3, 1.1):
        for d in (0, 1, 2):
            assert _poly(c2, tau - 0.7, d) == pytest.approx(_poly(c, tau, d), rel=1e-12, abs=1e-12)
