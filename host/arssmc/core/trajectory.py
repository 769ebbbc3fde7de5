"""Reference trajectories: pose, velocity and acceleration at time t (world frame, x, y, phi).

Every trajectory has ``name``, ``duration_s``, ``initial_pose`` (the robot's initial posture,
at rest) and ``reference(t) -> (pos3, vel3, acc3)`` (tuples of floats).

- ``"I"`` (:class:`EightTrajectory`, paper eq. 38): the figure eight
  ``x = 0.3 cos t / (1 + sin^2 t)``, ``y = 0.4 sin t cos t / (1 + sin^2 t)``, ``phi = 0``,
  with exact analytic first and second derivatives; 63 s; initial pose ``(0.3, 0, 0)``.
- ``"II"`` (:class:`PiecewiseLinear`, eq. 39 in its continuous reading, docs/paper.md): the
  rectangle through the waypoints t = 0, 20, 40, 60, 80, 100, 120 s ->
  (0,0,0), (2,0,0), (2,0,1.57), (2,1.5,1.57), (0,1.5,1.57), (0,0,1.57), (0,0,0); 120 s;
  initial pose (0, 0, 0).
- user trajectories from a TOML file (:func:`load_trajectory` with a path)::

      [trajectory]
      name = "square"                       # optional, default: the file's stem
      waypoints = [[0, 0, 0, 0], [10, 1, 0, 0], [20, 1, 1, 1.57]]   # [t_s, x_m, y_m, phi_rad]

  ``t`` strictly increasing, first ``t = 0``, at least 2 points; errors raise
  :class:`arssmc.core.errors.SpecError` naming the field (``trajectory.waypoints[2]: ...``).

Piecewise-linear trajectories are linear between waypoints: on segment ``i``,
``t0_i < t <= t1_i`` (the first segment also holds ``t = t0 = 0``), ``pos = p0_i + slope_i (t - t0_i)``,
``vel = slope_i``, ``acc = 0``. At a corner the velocity steps; its Dirac acceleration is
*dropped* (acc = 0 everywhere), so a corner is seen by the controllers as a velocity-error
step. At a corner time ``t = t1_i`` the left segment ``i`` applies (as the paper writes its
windows, ``t0 < t <= t1``). After the last waypoint the pose is held (vel = acc = 0).
``segments()`` lists ``(t0, t1, p0 (3), slope (3))`` for the code generator.
"""

from __future__ import annotations

import bisect
import math
import tomllib
from pathlib import Path

from .errors import SpecError
from .ppoly import PiecewisePolynomial

Vec3 = tuple[float, float, float]
ZERO3: Vec3 = (0.0, 0.0, 0.0)
EIGHT_PIECES = 256  # pieces per period of trajectory I's piecewise-polynomial form


class Trajectory:
    """Base class: ``name``, ``duration_s``, ``initial_pose`` and ``reference(t)``."""

    name: str
    duration_s: float
    initial_pose: Vec3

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


def load_trajectory(name_or_path: "str | Path | Trajectory") -> Trajectory:
    """``"I"``, ``"II"`` or the path of a trajectory TOML file (see the module docstring)."""
    if isinstance(name_or_path, Trajectory):
        return name_or_path
    key = str(name_or_path)
    if key == "I":
        return trajectory_i()
    if key == "II":
        return trajectory_ii()
    path = Path(key)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SpecError("trajectory", f"expected 'I', 'II' or a readable TOML file, cannot read "
                                      f"{key!r}: {exc.strerror}") from exc
    try:
        doc = tomllib.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise SpecError("trajectory", f"{path} is not valid TOML: {exc}") from exc
    return parse_trajectory(doc, default_name=path.stem)


def parse_trajectory(doc: dict, default_name: str = "user") -> PiecewiseLinear:
    """Validate a parsed trajectory TOML document (``[trajectory]`` table)."""
    for key in sorted(doc):
        if key != "trajectory":
            raise SpecError(key, "unknown table; expected [trajectory]")
    t = doc.get("trajectory")
    if not isinstance(t, dict):
        raise SpecError("trajectory", "required table [trajectory] is missing")
    for key in sorted(t):
        if key not in ("name", "waypoints"):
            raise SpecError(f"trajectory.{key}", "unknown field; expected one of name, waypoints")
    name = t.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise SpecError("trajectory.name", f"expected a non-empty string, got {name!r}")
    wps = t.get("waypoints")
    if wps is None:
        raise SpecError("trajectory.waypoints", "required field is missing")
    if not isinstance(wps, list):
        raise SpecError("trajectory.waypoints",
                        f"expected an array of [t, x, y, phi] points, got {type(wps).__name__}")
    pts = []
    for i, w in enumerate(wps):
        field = f"trajectory.waypoints[{i}]"
        if not isinstance(w, list) or len(w) != 4:
            raise SpecError(field, f"expected [t_s, x_m, y_m, phi_rad], got {w!r}")
        for v in w:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise SpecError(field, f"expected 4 finite numbers, got {w!r}")
        pts.append(tuple(float(v) for v in w))
    _check_waypoints(pts, "trajectory.waypoints")
    return PiecewiseLinear(name, pts)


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
