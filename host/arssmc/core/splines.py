"""Splines through waypoints and fits of dense samples, as :class:`PiecewisePolynomial` (scipy).

Inputs are a time column ``t_s`` (``n``, strictly increasing, ``t_s[0] = 0``) and positions
``pos`` (``n x 3``: x_m, y_m, phi_rad); every function returns a :class:`PiecewisePolynomial`
whose pieces are expanded about their start (``origins_s = breaks_s[:-1]``).

- :func:`interpolate` passes through every waypoint:
  ``"cubic"``: a C2 cubic spline with clamped ends (the velocity at the first and the last
  waypoint given, by default 0: at rest; ``scipy.interpolate.CubicSpline``), or, given the
  velocities at every waypoint, the C1 cubic Hermite spline through them
  (``CubicHermiteSpline``);
  ``"quintic"``: a C4 quintic spline with clamped ends (velocity and acceleration given, by
  default 0; ``make_interp_spline``, k = 5), or, given velocities and accelerations at every
  waypoint, the C2 quintic Hermite spline through them (``BPoly.from_derivatives``).
- :func:`fit_samples` fits a C4 quintic least-squares spline (``make_lsq_spline``) to dense
  samples within ``tol_m`` on x and y and ``tol_rad`` on phi at every sample: it starts from one
  piece per :data:`FIT_START_PIECE_S` seconds and halves every piece whose samples are off by
  more than the tolerance, until none is (a piece keeps at least :data:`FIT_MIN_SAMPLES`
  samples); :class:`SpecError` names the worst sample when the tolerance cannot be met.
- :func:`fit_report` measures the largest error of a piecewise polynomial at a table's rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from scipy.interpolate import (BPoly, CubicHermiteSpline, CubicSpline, make_interp_spline,
                               make_lsq_spline)

from .errors import SpecError
from .ppoly import PiecewisePolynomial

AXES = ("x_m", "y_m", "phi_rad")
FIT_DEGREE = 5
FIT_START_PIECE_S = 10.0
FIT_MIN_SAMPLES = 2 * (FIT_DEGREE + 1)  # a piece is halved only while each half keeps FIT_DEGREE + 1


@dataclass(frozen=True)
class FitReport:
    """How closely a trajectory's polynomials pass through the rows it was made from."""

    rows: int
    pieces: int
    max_error: tuple[float, float, float]  # x_m, y_m, phi_rad
    worst_row: tuple[int, int, int]  # 0-based row of each maximum
    tolerance: tuple[float, float] | None = None  # (m, rad) of a fit; None for an interpolation

    def text(self) -> str:
        e = self.max_error
        pieces = f"{self.pieces} piece{'s' if self.pieces != 1 else ''}"
        err = f"max |error| x {e[0] * 1e3:.3g} mm, y {e[1] * 1e3:.3g} mm, phi {e[2] * 1e3:.3g} mrad"
        if self.tolerance is None:
            return f"interpolates {self.rows} waypoints in {pieces} ({err})"
        tm, tr = self.tolerance
        return (f"fits {self.rows} samples in {pieces} within {tm * 1e3:g} mm / "
                f"{tr * 1e3:g} mrad ({err})")


def interpolate(t_s: np.ndarray, pos: np.ndarray, interpolation: str,
                vel: np.ndarray | None = None, acc: np.ndarray | None = None,
                ends: tuple[Sequence[float], ...] = ()) -> PiecewisePolynomial:
    """The ``"cubic"`` or ``"quintic"`` spline through the waypoints (see the module docstring).
    ``ends``: the clamped ends' (start velocity, end velocity[, start acceleration, end
    acceleration]) as 3-vectors, default all 0 (at rest)."""
    t_s = np.asarray(t_s, dtype=float)
    pos = np.asarray(pos, dtype=float)
    e = [np.asarray(v, dtype=float) for v in ends] + [np.zeros(3)] * (4 - len(ends))
    splines: Sequence[Callable]
    if interpolation == "cubic" and vel is None:
        splines = [CubicSpline(t_s, pos[:, j], bc_type=((1, e[0][j]), (1, e[1][j]))) for j in range(3)]
        degree = 3
    elif interpolation == "cubic" and vel is not None:
        splines = [CubicHermiteSpline(t_s, pos[:, j], vel[:, j]) for j in range(3)]
        degree = 3
    elif interpolation == "quintic" and vel is None:
        spline = make_interp_spline(t_s, pos, k=5, bc_type=([(1, e[0]), (2, e[2])], [(1, e[1]), (2, e[3])]))
        splines = [lambda x, nu=0, j=j: spline(x, nu)[..., j] for j in range(3)]
        degree = 5
    elif interpolation == "quintic" and vel is not None and acc is not None:
        splines = [BPoly.from_derivatives(t_s, np.stack([pos[:, j], vel[:, j], acc[:, j]], axis=1))
                   for j in range(3)]
        degree = 5
    else:
        raise ValueError(f"no {interpolation} spline for velocities {vel is not None}, "
                         f"accelerations {acc is not None}")
    return _from_callables(splines, t_s, degree)


def fit_samples(t_s: np.ndarray, pos: np.ndarray, tol_m: float, tol_rad: float,
                where: Callable[[int], str] = lambda i: f"row {i}") -> PiecewisePolynomial:
    """The quintic least-squares spline within the tolerances at every sample (module docstring).
    ``where(i)`` names sample ``i`` in the error raised when the tolerance cannot be met."""
    t_s = np.asarray(t_s, dtype=float)
    pos = np.asarray(pos, dtype=float)
    n = len(t_s)
    k = FIT_DEGREE
    if n < k + 1:
        raise SpecError(where(n - 1), f"a fit needs at least {k + 1} samples, got {n}")
    scale = np.array([tol_m, tol_m, tol_rad])
    n_start = max(1, min(int(math.ceil(t_s[-1] / FIT_START_PIECE_S)), (n - 1) // (k + 1)))
    cuts = sorted({int(round(i)) for i in np.linspace(0, n - 1, n_start + 1)})
    while True:
        inner = t_s[cuts[1:-1]]
        knots = np.concatenate([np.full(k + 1, t_s[0]), inner, np.full(k + 1, t_s[-1])])
        spline = make_lsq_spline(t_s, pos, knots, k)
        err = np.abs(spline(t_s) - pos) / scale  # in tolerances
        worst = err.max(axis=1)
        new_cuts = []
        stuck: int | None = None
        for a, b in zip(cuts[:-1], cuts[1:]):
            if worst[a:b + 1].max() <= 1.0:
                continue
            if b - a >= FIT_MIN_SAMPLES:
                new_cuts.append((a + b) // 2)
            elif stuck is None:
                stuck = a + int(np.argmax(worst[a:b + 1]))
        if stuck is not None:
            j = int(np.argmax(err[stuck]))
            got = err[stuck, j] * scale[j]
            unit, tol = ("mm", tol_m) if j < 2 else ("mrad", tol_rad)
            raise SpecError(where(stuck), f"column {AXES[j]}: the fit misses this sample by "
                                          f"{got * 1e3:.3g} {unit}, above the tolerance "
                                          f"{tol * 1e3:g} {unit}, with pieces of fewer than "
                                          f"{FIT_MIN_SAMPLES} samples (noise or a corner in the "
                                          f"samples: raise tolerance_m / tolerance_rad)")
        if not new_cuts:
            return _from_callables([lambda x, nu=0, j=j: spline(x, nu)[..., j] for j in range(3)],
                                   t_s[cuts], k)
        cuts = sorted(set(cuts) | set(new_cuts))


def fit_report(pp: PiecewisePolynomial, t_s: np.ndarray, pos: np.ndarray,
               tolerance: tuple[float, float] | None = None) -> FitReport:
    """The largest |pp(t) - pos| per axis over the rows (``pp`` evaluated in float64)."""
    err = np.abs(evaluate(pp, np.asarray(t_s, dtype=float))[0] - np.asarray(pos, dtype=float))
    worst = np.argmax(err, axis=0)
    return FitReport(len(t_s), pp.n_pieces, (float(err[worst[0], 0]), float(err[worst[1], 1]),
                                             float(err[worst[2], 2])),
                     (int(worst[0]), int(worst[1]), int(worst[2])), tolerance)


def evaluate(pp: PiecewisePolynomial, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity and acceleration (each ``len(t_s) x 3``) of ``pp`` at many times, with
    :meth:`PiecewisePolynomial.evaluate`'s piece selection and hold; vectorised."""
    t = np.asarray(t_s, dtype=float)
    if pp.period_s is not None:
        t = np.mod(t, pp.period_s)
    breaks = np.asarray(pp.breaks_s)
    past = t > breaks[-1]
    idx = np.clip(np.searchsorted(breaks, t, side="left") - 1, 0, pp.n_pieces - 1)
    tau = np.where(past, breaks[-1], t) - np.asarray(pp.origins_s)[idx]
    deg = max(len(c) for rows in pp.coeffs for c in rows)
    c = np.zeros((pp.n_pieces, 3, deg))
    for i, rows in enumerate(pp.coeffs):
        for j, row in enumerate(rows):
            c[i, j, :len(row)] = row
    out = []
    for nu in range(3):
        acc = np.zeros((len(t), 3))
        for m in range(deg - 1, nu - 1, -1):
            factor = math.prod(range(m - nu + 1, m + 1))
            acc = acc * tau[:, None] + factor * c[idx, :, m]
        if nu:
            acc[past] = 0.0
        out.append(acc)
    return out[0], out[1], out[2]


def _from_callables(splines: Sequence[Callable], breaks: np.ndarray, degree: int) -> PiecewisePolynomial:
    """Per axis ``spline(x, nu)`` (right-continuous at its breaks) -> Taylor coefficients about
    each piece's start: ``c_m = spline^(m)(b_i) / m!``."""
    b = np.asarray(breaks, dtype=float)
    starts = b[:-1]
    coef = np.empty((len(starts), 3, degree + 1))
    for j, s in enumerate(splines):
        for m in range(degree + 1):
            coef[:, j, m] = np.asarray(s(starts, m), dtype=float) / math.factorial(m)
    rows = tuple(tuple(tuple(float(v) for v in coef[i, j]) for j in range(3)) for i in range(len(starts)))
    return PiecewisePolynomial(tuple(float(v) for v in b), tuple(float(v) for v in starts), rows)
