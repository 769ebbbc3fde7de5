"""Piecewise polynomials of time: the one form every reference trajectory compiles to.

A :class:`PiecewisePolynomial` describes x_m, y_m and phi_rad over ``n`` pieces:

- ``breaks_s``: ``n + 1`` strictly increasing times, ``breaks_s[0] = 0``;
- ``origins_s``: per piece the expansion point ``o_i`` (``breaks_s[i] <= o_i <= breaks_s[i+1]``);
- ``coeffs``: per piece, per axis (x, y, phi), the coefficients ``c_0 .. c_d`` (``d <= 5``) of
  ascending powers of ``tau = t - o_i``: ``pos(t) = sum_m c_m tau^m``; velocity and
  acceleration are the polynomial's first and second derivatives;
- ``period_s``: when set, the pattern repeats: ``t`` is taken modulo ``period_s``
  (``breaks_s[-1] == period_s``); otherwise the last piece's end pose is held after
  ``breaks_s[-1]`` with zero velocity and acceleration.

Piece selection (the paper's windows ``t0 < t <= t1``): piece ``i`` holds
``breaks_s[i] < t <= breaks_s[i+1]``; the first piece also holds ``t = 0``.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

from .errors import SpecError

Vec3 = tuple[float, float, float]
MAX_DEGREE = 5


@dataclass(frozen=True)
class PiecewisePolynomial:
    breaks_s: tuple[float, ...]
    origins_s: tuple[float, ...]
    coeffs: tuple[tuple[tuple[float, ...], ...], ...]  # [piece][axis][power]
    period_s: float | None = None

    def __post_init__(self) -> None:
        n = len(self.breaks_s) - 1
        if n < 1:
            raise SpecError("trajectory", "a piecewise polynomial needs at least one piece")
        if self.breaks_s[0] != 0.0:
            raise SpecError("trajectory", f"the first break must be t = 0, got {self.breaks_s[0]:g}")
        for i in range(n):
            if not self.breaks_s[i + 1] > self.breaks_s[i]:
                raise SpecError("trajectory", f"break {i + 1}: expected t > {self.breaks_s[i]:g}, "
                                              f"got {self.breaks_s[i + 1]:g}")
        if len(self.origins_s) != n or len(self.coeffs) != n:
            raise SpecError("trajectory", f"expected {n} origins and coefficient rows, got "
                                          f"{len(self.origins_s)} and {len(self.coeffs)}")
        for i, rows in enumerate(self.coeffs):
            if len(rows) != 3 or any(len(c) < 1 or len(c) > MAX_DEGREE + 1 for c in rows):
                raise SpecError("trajectory", f"piece {i}: expected 3 axes of 1..{MAX_DEGREE + 1} "
                                              f"coefficients")
            if not all(math.isfinite(v) for c in rows for v in c):
                raise SpecError("trajectory", f"piece {i}: non-finite coefficient")
        if self.period_s is not None and self.period_s != self.breaks_s[-1]:
            raise SpecError("trajectory", f"period {self.period_s:g} s must equal the last break "
                                          f"{self.breaks_s[-1]:g} s")

    @property
    def n_pieces(self) -> int:
        return len(self.breaks_s) - 1

    def piece_index(self, t_s: float) -> int | None:
        """The piece holding ``t_s`` (after the period reduction), or None past the end."""
        if self.period_s is not None:
            t_s = math.fmod(t_s, self.period_s)
            if t_s < 0.0:
                t_s += self.period_s
        if t_s > self.breaks_s[-1]:
            return None
        return max(0, bisect.bisect_left(self.breaks_s, t_s, lo=1) - 1)

    def evaluate(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        """Position, velocity and acceleration at ``t_s`` in float64."""
        if self.period_s is not None:
            t_s = math.fmod(t_s, self.period_s)
            if t_s < 0.0:
                t_s += self.period_s
        i = self.piece_index(t_s)
        if i is None:
            tau = self.breaks_s[-1] - self.origins_s[-1]
            pos = tuple(_poly(c, tau, 0) for c in self.coeffs[-1])
            return (pos[0], pos[1], pos[2]), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        tau = t_s - self.origins_s[i]
        rows = self.coeffs[i]
        p = tuple(_poly(c, tau, 0) for c in rows)
        v = tuple(_poly(c, tau, 1) for c in rows)
        a = tuple(_poly(c, tau, 2) for c in rows)
        return (p[0], p[1], p[2]), (v[0], v[1], v[2]), (a[0], a[1], a[2])


def _poly(c: tuple[float, ...], tau: float, deriv: int) -> float:
    """The ``deriv``-th derivative of ``sum_m c_m tau^m`` by Horner's rule."""
    acc = 0.0
    for m in range(len(c) - 1, deriv - 1, -1):
        k = 1.0
        for j in range(deriv):
            k *= m - j
        acc = acc * tau + k * c[m]
    return acc


def reexpand(c: tuple[float, ...], shift_s: float) -> tuple[float, ...]:
    """The coefficients of the same polynomial in powers of ``tau - shift_s``:
    ``c'_m = sum_{n >= m} binom(n, m) c_n shift^(n - m)`` (float64)."""
    return tuple(sum(math.comb(n, m) * c[n] * shift_s ** (n - m) for n in range(m, len(c)))
                 for m in range(len(c)))


def reduce_heading(pp: PiecewisePolynomial, max_move_rad: float = math.pi) -> PiecewisePolynomial:
    """The same reference with the heading of every piece reduced modulo 2 pi.

    A piece whose heading moves more than ``max_move_rad`` from its origin is first split into
    equal sub-pieces (each re-expanded about its own start, :func:`reexpand`); then each piece's
    constant term loses the multiple of 2 pi that brings its heading at the origin into
    [-pi, pi]. The heading stays within ``pi + max_move_rad`` of zero on every piece whatever
    the number of turns, so float32 keeps its resolution; the laws take the heading error modulo
    2 pi (:mod:`arssmc.core.heading`), so control is the same. Positions x, y are re-expanded
    only where a piece is split."""
    breaks: list[float] = [0.0]
    origins: list[float] = []
    coeffs: list[tuple[tuple[float, ...], ...]] = []
    for i in range(pp.n_pieces):
        t0, t1, o = pp.breaks_s[i], pp.breaks_s[i + 1], pp.origins_s[i]
        rows = pp.coeffs[i]
        move = _heading_move(rows[2], t0 - o, t1 - o)
        n_sub = max(1, math.ceil(move / max_move_rad)) if move > max_move_rad else 1
        for k in range(n_sub):
            a = t0 + (t1 - t0) * k / n_sub
            b = t1 if k == n_sub - 1 else t0 + (t1 - t0) * (k + 1) / n_sub
            origin = o if n_sub == 1 else a
            sub = rows if n_sub == 1 else tuple(reexpand(c, a - o) for c in rows)
            phi = sub[2]
            turns = math.floor(phi[0] / (2.0 * math.pi) + 0.5)  # the heading at the origin
            if turns:
                phi = (phi[0] - 2.0 * math.pi * turns,) + tuple(phi[1:])
            breaks.append(b)
            origins.append(origin)
            coeffs.append((sub[0], sub[1], phi))
    return PiecewisePolynomial(tuple(breaks), tuple(origins), tuple(coeffs),
                               breaks[-1] if pp.period_s is not None else None)


def _heading_move(c: tuple[float, ...], tau0: float, tau1: float, samples: int = 64) -> float:
    """The largest distance of the heading from its value at the origin over [tau0, tau1]
    (sampled; the end points included)."""
    base = _poly(c, 0.0, 0)
    return max(abs(_poly(c, tau0 + (tau1 - tau0) * s / samples, 0) - base) for s in range(samples + 1))
