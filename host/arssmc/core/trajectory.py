"""Reference trajectories: pose, velocity and acceleration at time t (world frame, x, y, phi).

Every trajectory has ``name``, ``duration_s``, ``initial_pose`` (the robot's initial posture,
at rest), ``description``, ``reference(t) -> (pos3, vel3, acc3)`` (tuples of floats) and
``polynomials()``: its :class:`PiecewisePolynomial` (the form the board evaluates).

- ``"I"`` (:class:`EightTrajectory`, paper eq. 38): the figure eight
  ``x = 0.3 cos t / (1 + sin^2 t)``, ``y = 0.4 sin t cos t / (1 + sin^2 t)``, ``phi = 0``,
  with exact analytic first and second derivatives; 63 s; initial pose ``(0.3, 0, 0)``.
- ``"II"`` (:class:`PiecewiseLinear`, eq. 39 in its continuous reading, docs/paper.md): the
  rectangle through the waypoints t = 0, 20, 40, 60, 80, 100, 120 s ->
  (0,0,0), (2,0,0), (2,0,1.57), (2,1.5,1.57), (0,1.5,1.57), (0,0,1.57), (0,0,0); 120 s;
  initial pose (0, 0, 0).
- user trajectories from a TOML or CSV file (:func:`load_trajectory` with a path; the formats
  in full in docs/trajectories.md)::

      [trajectory]
      name = "square"                  # optional, default: the file's stem
      interpolation = "cubic"          # "linear" (default), "cubic" or "quintic"
      waypoints = [[0, 0, 0, 0], [10, 1, 0, 0], [20, 1, 1, 1.57]]   # [t_s, x_m, y_m, phi_rad]
      start_velocity = [0, 0, 0]       # cubic/quintic clamped ends (default 0: at rest);
      end_velocity = [0, 0, 0]         # quintic also start_acceleration, end_acceleration

  A waypoint row may carry the velocities (7 numbers: + vx_m_s, vy_m_s, vphi_rad_s; cubic:
  the C1 Hermite spline through them) and the accelerations (10: + ax_m_s2, ay_m_s2,
  aphi_rad_s2; quintic: the C2 quintic Hermite spline); without them cubic is the C2 and
  quintic the C4 spline with clamped ends (:mod:`arssmc.core.splines`). Dense samples from a
  planner instead: ``samples = [[t_s, x_m, y_m, phi_rad], ...]`` with ``tolerance_m``
  (default 1e-4) and ``tolerance_rad`` (default 1e-3): a quintic least-squares spline within
  them at every sample, headings unwrapped first (a step of more than pi between two samples
  is a wrap), the achieved error in :attr:`Trajectory.fit`. ``waypoints`` or ``samples`` may
  name a CSV file (relative to the TOML file) instead; a CSV file given directly has a header
  line naming its columns (``t_s,x_m,y_m,phi_rad[,vx_m_s,vy_m_s,vphi_rad_s[,ax_m_s2,ay_m_s2,
  aphi_rad_s2]]``, in any order) after optional ``#`` lines holding the same fields as TOML
  ``key = value`` lines, plus ``kind = "waypoints"`` (default) or ``"samples"``.

  Every table: at least 2 rows, ``t_s`` strictly increasing from 0, finite numbers, and no row
  further from the one before than :data:`PLAUSIBLE_SPEED_M_S` (5 m/s) on x or y or
  :data:`PLAUSIBLE_TURN_RAD_S` (20 rad/s) on phi (velocity columns alike: a robot of this
  class is far slower; ``arssmc trajectory check`` holds a path against the spec's supply).
  Errors raise :class:`arssmc.core.errors.SpecError` naming the row and the column
  (``trajectory.waypoints[2]: column t_s: ...``; ``plan.csv: row 5 (line 7): column x_m: ...``).

Piecewise-linear trajectories are linear between waypoints: on segment ``i``,
``t0_i < t <= t1_i`` (the first segment also holds ``t = t0 = 0``), ``pos = p0_i + slope_i (t - t0_i)``,
``vel = slope_i``, ``acc = 0``. At a corner the velocity steps; its Dirac acceleration is
*dropped* (acc = 0 everywhere), so a corner is seen by the controllers as a velocity-error
step. At a corner time ``t = t1_i`` the left segment ``i`` applies (as the paper writes its
windows, ``t0 < t <= t1``). After the last waypoint the pose is held (vel = acc = 0).
``segments()`` lists ``(t0, t1, p0 (3), slope (3))`` for the code generator.
:class:`SplineTrajectory` (splines and fits) evaluates its polynomials in float64 with the
same piece selection and hold; it has no ``segments()``.
"""

from __future__ import annotations

import bisect
import csv
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from .errors import SpecError
from .ppoly import PiecewisePolynomial
from .splines import FitReport, fit_report, fit_samples, interpolate

Vec3 = tuple[float, float, float]
ZERO3: Vec3 = (0.0, 0.0, 0.0)
EIGHT_PIECES = 256  # pieces per period of trajectory I's piecewise-polynomial form


class Trajectory:
    """Base class: ``name``, ``duration_s``, ``initial_pose`` and ``reference(t)``."""

    name: str
    duration_s: float
    initial_pose: Vec3
    description: str = "analytic"
    fit: FitReport | None = None  # how the polynomials meet the table a file gave

    def reference(self, t: float) -> tuple[Vec3, Vec3, Vec3]:  # pragma: no cover - abstract
        raise NotImplementedError

    def segments(self) -> list[tuple[float, float, Vec3, Vec3]] | None:
        """Piecewise-linear description, or None for an analytic trajectory."""
        return None

    def polynomials(self) -> PiecewisePolynomial:
        """The trajectory as piecewise polynomials of time (the form the board evaluates)."""
        raise NotImplementedError(f"{type(self).__name__} has no piecewise-polynomial form")

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, duration_s={self.duration_s:g})"


class EightTrajectory(Trajectory):
    """Trajectory I (eq. 38): ``x = ax cos t / D``, ``y = ay sin t cos t / D``, ``D = 1 + sin^2 t``."""

    def __init__(self, ax: float = 0.3, ay: float = 0.4, duration_s: float = 63.0,
                 name: str = "I"):
        self.name = name
        self.duration_s = float(duration_s)
        self.ax = float(ax)
        self.ay = float(ay)
        self.initial_pose = (self.ax, 0.0, 0.0)
        self.description = "figure eight (eq. 38), analytic"

    def reference(self, t: float) -> tuple[Vec3, Vec3, Vec3]:
        """Exact derivatives by the quotient rule: for ``r = Q / D``,
        ``r' = (Q' D - Q D') / D^2``, ``r'' = (Q'' D^2 - 2 Q' D' D - Q D'' D + 2 Q D'^2) / D^3``."""
        s = math.sin(t)
        c = math.cos(t)
        D = 1.0 + s * s
        D1 = 2.0 * s * c
        D2 = 2.0 * (c * c - s * s)
        iD = 1.0 / D
        iD2 = iD * iD
        iD3 = iD2 * iD
        # x: Q = ax c
        q0, q1, q2 = c, -s, -c
        x = self.ax * q0 * iD
        xd = self.ax * (q1 * D - q0 * D1) * iD2
        xdd = self.ax * (q2 * D * D - 2.0 * q1 * D1 * D - q0 * D2 * D + 2.0 * q0 * D1 * D1) * iD3
        # y: Q = ay s c
        p0, p1, p2 = s * c, c * c - s * s, -4.0 * s * c
        y = self.ay * p0 * iD
        yd = self.ay * (p1 * D - p0 * D1) * iD2
        ydd = self.ay * (p2 * D * D - 2.0 * p1 * D1 * D - p0 * D2 * D + 2.0 * p0 * D1 * D1) * iD3
        return (x, y, 0.0), (xd, yd, 0.0), (xdd, ydd, 0.0)

    def polynomials(self, pieces: int = EIGHT_PIECES) -> PiecewisePolynomial:
        """Periodic (period 2 pi) pieces of equal length, each the degree-5 Taylor polynomial
        of x and y about its centre (exact derivatives by power-series arithmetic,
        :func:`eight_taylor`); phi is 0. With 256 pieces the truncation (the terms from a6
        on, at most pi/256 from the centre) stays below 1e-11 m, 3e-9 m/s and 6e-7 m/s^2."""
        period = 2.0 * math.pi
        breaks = tuple(period * i / pieces for i in range(pieces)) + (period,)
        origins = tuple(0.5 * (a + b) for a, b in zip(breaks[:-1], breaks[1:]))
        coeffs = []
        for o in origins:
            x, y = eight_taylor(self.ax, self.ay, o)
            coeffs.append((tuple(x), tuple(y), (0.0,)))
        return PiecewisePolynomial(breaks, origins, tuple(coeffs), period_s=period)



def _series_mul(a: list[float], b: list[float]) -> list[float]:
    return [sum(a[i] * b[k - i] for i in range(k + 1)) for k in range(len(a))]


def _series_div(a: list[float], b: list[float]) -> list[float]:
    q: list[float] = []
    for k in range(len(a)):
        q.append((a[k] - sum(q[i] * b[k - i] for i in range(k))) / b[0])
    return q


def eight_taylor(ax: float, ay: float, theta: float, n: int = 6) -> tuple[list[float], list[float]]:
    """Taylor coefficients ``a_m = f^(m)(theta) / m!`` (m = 0 .. n-1) of the figure eight
    ``x = ax cos / (1 + sin^2)``, ``y = ay sin cos / (1 + sin^2)`` at ``theta``, by truncated
    power-series arithmetic in float64 (exact derivatives, no differencing)."""
    s0, c0 = math.sin(theta), math.cos(theta)
    d_sin = (s0, c0, -s0, -c0)  # m-th derivative of sin at theta
    s = [d_sin[m % 4] / math.factorial(m) for m in range(n)]
    c = [d_sin[(m + 1) % 4] / math.factorial(m) for m in range(n)]
    d = _series_mul(s, s)
    d[0] += 1.0
    x = [ax * v for v in _series_div(c, d)]
    y = [ay * v for v in _series_div(_series_mul(s, c), d)]
    return x, y


class PiecewiseLinear(Trajectory):
    """Linear interpolation of waypoints ``(t, x, y, phi)``; see the module docstring."""

    def __init__(self, name: str, waypoints, duration_s: float | None = None):
        pts = [tuple(float(v) for v in w) for w in waypoints]
        _check_waypoints(pts, "trajectory.waypoints")
        self.name = name
        self.waypoints = tuple(pts)
        self.duration_s = float(duration_s if duration_s is not None else pts[-1][0])
        self.initial_pose = (pts[0][1], pts[0][2], pts[0][3])
        self.description = f"linear through {len(pts)} waypoints"
        segs: list[tuple[float, float, Vec3, Vec3]] = []
        for a, b in zip(pts[:-1], pts[1:]):
            dt = b[0] - a[0]
            p0: Vec3 = (a[1], a[2], a[3])
            slope: Vec3 = ((b[1] - a[1]) / dt, (b[2] - a[2]) / dt, (b[3] - a[3]) / dt)
            segs.append((a[0], b[0], p0, slope))
        self._segs = segs
        self._t1 = [s[1] for s in segs]
        self._end = self.waypoints[-1]

    def segments(self) -> list[tuple[float, float, Vec3, Vec3]]:
        """``[(t0, t1, p0, slope), ...]``: ``pos = p0 + slope (t - t0)`` on ``t0 < t <= t1``."""
        return list(self._segs)

    def polynomials(self) -> PiecewisePolynomial:
        """One linear piece per segment, expanded about its start."""
        breaks = tuple([s[0] for s in self._segs] + [self._segs[-1][1]])
        coeffs = tuple(tuple((s[2][j], s[3][j]) for j in range(3)) for s in self._segs)
        return PiecewisePolynomial(breaks, tuple(s[0] for s in self._segs), coeffs)

    def reference(self, t: float) -> tuple[Vec3, Vec3, Vec3]:
        if t > self._t1[-1]:
            e = self._end
            return (e[1], e[2], e[3]), ZERO3, ZERO3
        i = bisect.bisect_left(self._t1, t)  # first segment with t <= t1 (left at corners)
        t0, _t1, p0, k = self._segs[i]
        dt = t - t0
        return ((p0[0] + k[0] * dt, p0[1] + k[1] * dt, p0[2] + k[2] * dt), k, ZERO3)


TRAJECTORY_II_WAYPOINTS = (
    (0.0, 0.0, 0.0, 0.0),
    (20.0, 2.0, 0.0, 0.0),
    (40.0, 2.0, 0.0, 1.57),
    (60.0, 2.0, 1.5, 1.57),
    (80.0, 0.0, 1.5, 1.57),
    (100.0, 0.0, 0.0, 1.57),
    (120.0, 0.0, 0.0, 0.0),
)


def trajectory_i() -> EightTrajectory:
    """Trajectory I of the paper (eq. 38), 63 s."""
    return EightTrajectory()


def trajectory_ii() -> PiecewiseLinear:
    """Trajectory II of the paper (eq. 39, continuous reading), 120 s."""
    return PiecewiseLinear("II", TRAJECTORY_II_WAYPOINTS)


class SplineTrajectory(Trajectory):
    """A trajectory given by its piecewise polynomials: a spline through waypoints or a fit of
    samples (see the module docstring). ``reference(t)`` evaluates :attr:`pp` in float64."""

    def __init__(self, name: str, pp: PiecewisePolynomial, description: str,
                 fit: FitReport | None = None):
        self.name = name
        self.pp = pp
        self.description = description
        self.fit = fit
        self.duration_s = float(pp.breaks_s[-1])
        p = pp.evaluate(0.0)[0]
        self.initial_pose = (p[0], p[1], p[2])

    def polynomials(self) -> PiecewisePolynomial:
        return self.pp

    def reference(self, t: float) -> tuple[Vec3, Vec3, Vec3]:
        return self.pp.evaluate(t)


# ----------------------------------------------------------------------------- files
COLUMNS = ("t_s", "x_m", "y_m", "phi_rad")
VEL_COLUMNS = ("vx_m_s", "vy_m_s", "vphi_rad_s")
ACC_COLUMNS = ("ax_m_s2", "ay_m_s2", "aphi_rad_s2")
ALL_COLUMNS = COLUMNS + VEL_COLUMNS + ACC_COLUMNS
INTERPOLATIONS = ("linear", "cubic", "quintic")
DEFAULT_TOLERANCE_M = 1e-4
DEFAULT_TOLERANCE_RAD = 1e-3
PLAUSIBLE_SPEED_M_S = 5.0
PLAUSIBLE_TURN_RAD_S = 20.0
END_FIELDS = ("start_velocity", "end_velocity", "start_acceleration", "end_acceleration")
FIELDS = ("name", "waypoints", "samples", "interpolation", *END_FIELDS, "tolerance_m", "tolerance_rad", "steps")
CSV_FIELDS = ("name", "kind", "interpolation", *END_FIELDS, "tolerance_m", "tolerance_rad", "steps")


@dataclass
class _Table:
    """Rows of a trajectory table in the column order of :data:`ALL_COLUMNS` (a prefix of it)."""

    columns: tuple[str, ...]
    data: np.ndarray  # (n, len(columns))
    where: Callable[[int], str]  # row index -> the field that names it in an error


def load_trajectory(name_or_path: "str | Path | Trajectory") -> Trajectory:
    """``"I"``, ``"II"``, or the path of a trajectory TOML or CSV file (see the module docstring)."""
    if isinstance(name_or_path, Trajectory):
        return name_or_path
    key = str(name_or_path)
    if key == "I":
        return trajectory_i()
    if key == "II":
        return trajectory_ii()
    path = Path(key)
    text = _read_text(path, "expected 'I', 'II' or a readable TOML or CSV file")
    if path.suffix.lower() == ".csv":
        fields, table = _parse_csv(text, path.name, directives=True)
        kind = fields.pop("kind", "waypoints")
        if kind not in ("waypoints", "samples"):
            raise SpecError(f"{path.name}: kind", f"expected 'waypoints' or 'samples', got {kind!r}")
        return _build(fields, kind, table, path.stem, prefix=f"{path.name}: ")
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError("trajectory", f"{path} is not valid TOML: {exc}") from exc
    return parse_trajectory(doc, default_name=path.stem, base_dir=path.parent)


def parse_trajectory(doc: dict, default_name: str = "user", base_dir: Path | None = None) -> Trajectory:
    """Validate a parsed trajectory TOML document (``[trajectory]`` table); a table given as a
    file name is read relative to ``base_dir`` (default: the working directory)."""
    for key in sorted(doc):
        if key != "trajectory":
            raise SpecError(key, "unknown table; expected [trajectory]")
    t = doc.get("trajectory")
    if not isinstance(t, dict):
        raise SpecError("trajectory", "required table [trajectory] is missing")
    fields = dict(t)
    if "waypoints" in fields and "samples" in fields:
        raise SpecError("trajectory.samples", "expected either waypoints or samples, got both")
    kind = "samples" if "samples" in fields else "waypoints"
    value = fields.pop(kind, None)
    field = f"trajectory.{kind}"
    if value is None:
        raise SpecError("trajectory.waypoints", "required field is missing (or samples)")
    if isinstance(value, str):
        csv_path = (base_dir or Path(".")) / value
        text = _read_text(csv_path, "expected a readable CSV file", field)
        _, table = _parse_csv(text, csv_path.name, directives=False)
    elif isinstance(value, list):
        table = _rows_table(value, field, kind)
    else:
        raise SpecError(field, f"expected an array of [t_s, x_m, y_m, phi_rad] rows or a CSV file "
                               f"name, got {type(value).__name__}")
    return _build(fields, kind, table, default_name, prefix="trajectory.")


def _build(fields: dict, kind: str, table: _Table, default_name: str, prefix: str) -> Trajectory:
    """The trajectory of a checked table and its fields (name, interpolation, tolerances)."""
    interp = fields.get("interpolation", "linear")
    if kind == "samples":
        allowed: tuple[str, ...] = ("name", "tolerance_m", "tolerance_rad")
    elif interp == "cubic" and len(table.columns) == 4:
        allowed = ("name", "interpolation", "start_velocity", "end_velocity")
    elif interp == "quintic" and len(table.columns) == 4:
        allowed = ("name", "interpolation", *END_FIELDS)
    elif interp == "linear" and len(table.columns) == 4:
        allowed = ("name", "interpolation", "steps")
    else:
        allowed = ("name", "interpolation")
    this = "samples" if kind == "samples" else f"{interp} waypoints"
    if len(table.columns) > 4:
        this += " with derivative columns"
    for key in sorted(fields):
        if key not in allowed:
            known = key in (FIELDS if prefix == "trajectory." else CSV_FIELDS)
            what = f"not a field of {this}" if known else "unknown field"
            raise SpecError(f"{prefix}{key}", f"{what}; expected one of {', '.join(allowed)}")
    name = fields.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise SpecError(f"{prefix}name", f"expected a non-empty string, got {name!r}")
    if kind == "samples":
        if table.columns != COLUMNS:
            raise SpecError(table.where(-1), f"column {table.columns[4]}: samples take the columns "
                                             f"{', '.join(COLUMNS)} only")
        data = table.data.copy()
        data[:, 3] = np.unwrap(data[:, 3])  # headings wrapped to (-pi, pi] by a planner
        _check_table(_Table(table.columns, data, table.where))
        tol = (_tolerance(fields, "tolerance_m", DEFAULT_TOLERANCE_M, prefix),
               _tolerance(fields, "tolerance_rad", DEFAULT_TOLERANCE_RAD, prefix))
        pp = fit_samples(data[:, 0], data[:, 1:4], tol[0], tol[1], table.where)
        fit = fit_report(pp, data[:, 0], data[:, 1:4], tol)
        return SplineTrajectory(name, pp, f"quintic fit of {len(data)} samples", fit)
    steps = fields.get("steps", False)
    if not isinstance(steps, bool):
        raise SpecError(f"{prefix}steps", f"expected true or false, got {steps!r}")
    _check_table(table, jumps=steps)
    if interp not in INTERPOLATIONS:
        raise SpecError(f"{prefix}interpolation", f"expected one of {', '.join(INTERPOLATIONS)}, got {interp!r}")
    ncol = len(table.columns)
    need = {"linear": (4,), "cubic": (4, 7), "quintic": (4, 10)}[interp]
    if ncol not in need:
        extra = table.columns[4] if ncol > 4 else "vx_m_s"
        hint = {"linear": "linear waypoints take positions only",
                "cubic": "cubic waypoints take velocities (vx_m_s, vy_m_s, vphi_rad_s), not accelerations",
                "quintic": "quintic waypoints take velocities and accelerations together"}[interp]
        raise SpecError(table.where(-1), f"column {extra}: {hint} (interpolation = {interp!r})")
    data = table.data
    if interp == "linear":
        traj: Trajectory = PiecewiseLinear(name, [tuple(r) for r in data])
        pp = traj.polynomials()
    else:
        vel = data[:, 4:7] if ncol >= 7 else None
        acc = data[:, 7:10] if ncol >= 10 else None
        ends = tuple(_vector(fields, key, prefix) for key in END_FIELDS)
        pp = interpolate(data[:, 0], data[:, 1:4], interp, vel, acc, ends)
        given = " with given velocities" + (" and accelerations" if acc is not None else "") if vel is not None else ""
        traj = SplineTrajectory(name, pp, f"{interp} spline through {len(data)} waypoints{given}")
    traj.fit = fit_report(pp, data[:, 0], data[:, 1:4])
    return traj


def _vector(fields: dict, key: str, prefix: str) -> tuple[float, float, float]:
    """A clamped end's [x, y, phi] velocity (m/s, rad/s) or acceleration (m/s^2, rad/s^2); default 0."""
    v = fields.get(key, [0.0, 0.0, 0.0])
    if (not isinstance(v, list) or len(v) != 3
            or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) for x in v)):
        raise SpecError(f"{prefix}{key}", f"expected [x, y, phi], 3 finite numbers, got {v!r}")
    if key.endswith("velocity"):
        for x, lim, axis in zip(v, (PLAUSIBLE_SPEED_M_S, PLAUSIBLE_SPEED_M_S, PLAUSIBLE_TURN_RAD_S), ("x", "y", "phi")):
            if abs(x) > lim:
                raise SpecError(f"{prefix}{key}", f"{x:g} along {axis}: expected at most {lim:g} in magnitude")
    return (float(v[0]), float(v[1]), float(v[2]))


def _tolerance(fields: dict, key: str, default: float, prefix: str) -> float:
    v = fields.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
        raise SpecError(f"{prefix}{key}", f"expected a finite number > 0, got {v!r}")
    return float(v)


def _read_text(path: Path, expected: str, field: str = "trajectory") -> str:
    try:
        return path.read_bytes().decode("utf-8-sig")  # a BOM, as spreadsheets write, is no column
    except OSError as exc:
        raise SpecError(field, f"{expected}, cannot read {str(path)!r}: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:
        raise SpecError(field, f"{path} is not UTF-8 text: {exc}") from exc


def _rows_table(rows: list, field: str, kind: str) -> _Table:
    """A TOML array of rows: 4 numbers each (t_s, x_m, y_m, phi_rad), for waypoints 7 (+ the
    velocities) or 10 (+ the accelerations), every row as wide as the first."""
    widths = (4, 7, 10) if kind == "waypoints" else (4,)
    where = lambda i: f"{field}[{i if i >= 0 else 0}]"
    if not rows:
        raise SpecError(field, "empty: expected at least 2 rows [t_s, x_m, y_m, phi_rad]")
    width = len(rows[0]) if isinstance(rows[0], list) else 0
    if width not in widths:
        width = 4
    cols = ALL_COLUMNS[:width]
    data = np.empty((len(rows), width))
    for i, w in enumerate(rows):
        if not isinstance(w, list) or len(w) != width:
            raise SpecError(where(i), f"expected [{', '.join(cols)}] ({width} numbers, as row 0), got {w!r}")
        for j, v in enumerate(w):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise SpecError(where(i), f"column {cols[j]}: expected finite numbers, got {v!r}")
            data[i, j] = float(v)
    return _Table(cols, data, where)


def _parse_csv(text: str, label: str, directives: bool) -> tuple[dict, _Table]:
    """A CSV table: optional leading ``#`` lines (with ``directives``: TOML ``key = value``
    fields of the trajectory), a header line naming the columns, then one row per line."""
    lines = text.splitlines()
    head: list[str] = []
    i = 0
    while i < len(lines) and (not lines[i].strip() or lines[i].lstrip().startswith("#")):
        head.append(lines[i].lstrip()[1:] if lines[i].strip() else "")
        i += 1
    fields: dict = {}
    if directives:
        try:
            fields = tomllib.loads("\n".join(head))
        except tomllib.TOMLDecodeError as exc:
            raise SpecError(f"{label}: header comments", f"expected TOML key = value lines: {exc}") from exc
        for key in fields:
            if key not in CSV_FIELDS:
                raise SpecError(f"{label}: {key}", f"unknown field; expected one of {', '.join(CSV_FIELDS)}")
    if i == len(lines):
        raise SpecError(label, f"empty: expected a header line naming the columns "
                               f"{','.join(COLUMNS)}[,{','.join(VEL_COLUMNS)}[,{','.join(ACC_COLUMNS)}]] "
                               f"and at least 2 rows")
    header_line = i + 1
    names = [c.strip() for c in next(csv.reader([lines[i]]))]
    hfield = f"{label}: line {header_line} (header)"
    for c in names:
        if c not in ALL_COLUMNS:
            raise SpecError(hfield, f"unknown column {c!r}; expected {', '.join(ALL_COLUMNS)}")
        if names.count(c) > 1:
            raise SpecError(hfield, f"column {c} appears twice")
    groups = [COLUMNS, VEL_COLUMNS, ACC_COLUMNS]
    width = 0
    for g, group in enumerate(groups):
        present = [c for c in group if c in names]
        if present and g > 0 and width < len(COLUMNS) + 3 * (g - 1):
            raise SpecError(hfield, f"column {present[0]}: accelerations need the velocity columns too")
        if g == 0 or present:
            missing = [c for c in group if c not in names]
            if missing:
                raise SpecError(hfield, f"missing column {missing[0]}; expected {', '.join(group)}")
            width += len(group)
    cols = ALL_COLUMNS[:width]
    order = [names.index(c) for c in cols]
    rows: list[list[float]] = []
    line_of: list[int] = []
    where = lambda r: (f"{label}: row {r + 1} (line {line_of[r]})" if 0 <= r < len(line_of)
                       else hfield)
    for n, line in enumerate(lines[i + 1:], start=header_line + 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        line_of.append(n)
        values = next(csv.reader([line]))
        r = len(line_of) - 1
        if len(values) != len(names):
            lost = names[len(values)] if len(values) < len(names) else None
            raise SpecError(where(r), (f"column {lost}: missing value" if lost else
                                       f"{len(values)} values for {len(names)} columns"))
        row = []
        for j, c in zip(order, cols):
            try:
                v = float(values[j])
            except ValueError:
                raise SpecError(where(r), f"column {c}: expected a number, got {values[j].strip()!r}") from None
            if not math.isfinite(v):
                raise SpecError(where(r), f"column {c}: expected a finite number, got {values[j].strip()!r}")
            row.append(v)
        rows.append(row)
    if not rows:
        raise SpecError(label, "empty: a header but no rows; expected at least 2 rows")
    return fields, _Table(cols, np.array(rows, dtype=float), where)


def _check_table(table: _Table, jumps: bool = False) -> None:
    """At least 2 rows, ``t_s`` from 0 strictly increasing, and (unless ``jumps``: linear
    waypoints with ``steps = true``, a step reference on purpose) no row further from the one
    before than a plausible robot goes (:data:`PLAUSIBLE_SPEED_M_S` on x and y,
    :data:`PLAUSIBLE_TURN_RAD_S` on phi, velocity columns alike)."""
    d = table.data
    if len(d) < 2:
        raise SpecError(table.where(0), f"expected at least 2 rows, got {len(d)}")
    if d[0, 0] != 0.0:
        raise SpecError(table.where(0), f"column t_s: expected the first time t = 0, got {d[0, 0]:g}")
    dt = np.diff(d[:, 0])
    bad = np.nonzero(~(dt > 0))[0]
    if len(bad):
        i = int(bad[0]) + 1
        raise SpecError(table.where(i), f"column t_s: expected t > {d[i - 1, 0]:g} (strictly increasing), "
                                        f"got {d[i, 0]:g}")
    limits = (PLAUSIBLE_SPEED_M_S, PLAUSIBLE_SPEED_M_S, PLAUSIBLE_TURN_RAD_S)
    units = ("m", "m", "rad")
    rate = np.abs(np.diff(d[:, 1:4], axis=0)) / dt[:, None]
    over = rate > np.array(limits)
    if over.any() and not jumps:
        i, j = (int(v) for v in np.argwhere(over)[0])
        step = d[i + 1, j + 1] - d[i, j + 1]
        raise SpecError(table.where(i + 1), f"column {COLUMNS[j + 1]}: a jump of {step:.4g} {units[j]} in "
                                            f"{dt[i]:g} s from the row before ({rate[i, j]:.3g} {units[j]}/s); "
                                            f"expected at most {limits[j]:g} {units[j]}/s")
    if len(table.columns) > 4:
        v = np.abs(d[:, 4:7])
        over = v > np.array(limits)
        if over.any():
            i, j = (int(x) for x in np.argwhere(over)[0])
            raise SpecError(table.where(i), f"column {VEL_COLUMNS[j]}: {d[i, 4 + j]:g} {units[j]}/s, "
                                            f"expected at most {limits[j]:g} {units[j]}/s in magnitude")


def _check_waypoints(pts, field: str) -> None:
    if len(pts) < 2:
        raise SpecError(field, f"expected at least 2 waypoints, got {len(pts)}")
    for i, p in enumerate(pts):
        if len(p) != 4:
            raise SpecError(f"{field}[{i}]", f"expected [t_s, x_m, y_m, phi_rad], got {list(p)!r}")
    if pts[0][0] != 0.0:
        raise SpecError(f"{field}[0]", f"expected the first time t = 0, got {pts[0][0]:g}")
    for i in range(1, len(pts)):
        if not pts[i][0] > pts[i - 1][0]:
            raise SpecError(f"{field}[{i}]",
                            f"expected t > {pts[i - 1][0]:g} (strictly increasing), got {pts[i][0]:g}")
