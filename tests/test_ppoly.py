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
