"""Trajectory files: waypoint splines, CSV tables and fitted samples, each as piecewise polynomials."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from arssmc import cli
from arssmc.core.errors import SpecError
from arssmc.core.splines import evaluate
from arssmc.core.trajectory import PiecewiseLinear, SplineTrajectory, load_trajectory

ROOT = Path(__file__).resolve().parents[1]
CIRCLE = ROOT / "examples" / "trajectories"
WAYPOINTS = [[0, 0, 0, 0], [2, 0.4, 0.1, 0.2], [4, 0.6, 0.5, 0.1], [6, 0.3, 0.8, -0.2], [8, 0.0, 0.6, 0.0]]


def _toml(tmp_path: Path, body: str, name: str = "t.toml") -> Path:
    p = tmp_path / name
    p.write_text("[trajectory]\n" + body)
    return p


def _sides(pp, i: int, deriv: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``deriv``-th derivative at break i + 1 from piece i (its end) and piece i + 1 (its start)."""
    b = pp.breaks_s[i + 1]
    out = []
    for piece, tau in ((i, b - pp.origins_s[i]), (i + 1, b - pp.origins_s[i + 1])):
        vals = []
        for c in pp.coeffs[piece]:
            vals.append(sum(math.perm(m, deriv) * c[m] * tau ** (m - deriv) for m in range(deriv, len(c))))
        out.append(np.array(vals))
    return out[0], out[1]


@pytest.mark.parametrize("interp, degree, smooth", [("cubic", 3, 2), ("quintic", 5, 4)])
def test_splines_pass_the_waypoints_are_smooth_and_start_and_end_at_rest(tmp_path, interp, degree, smooth):
    tr = load_trajectory(_toml(tmp_path, f'interpolation = "{interp}"\nwaypoints = {WAYPOINTS}\n'))
    assert isinstance(tr, SplineTrajectory) and tr.duration_s == 8.0
    pp = tr.polynomials()
    assert pp.n_pieces == 4 and max(len(c) for r in pp.coeffs for c in r) == degree + 1
    for w in WAYPOINTS:
        assert tr.reference(w[0])[0] == pytest.approx(w[1:], abs=1e-12)
    for t in (0.0, 8.0):  # clamped to rest
        assert tr.reference(t)[1] == pytest.approx((0, 0, 0), abs=1e-12)
        if interp == "quintic":
            assert tr.reference(t)[2] == pytest.approx((0, 0, 0), abs=1e-12)
    for i in range(3):  # C2 (cubic) and C4 (quintic) at the inner waypoints
        for d in range(smooth + 1):
            left, right = _sides(pp, i, d)
            assert left == pytest.approx(right, abs=1e-9), (i, d)
        left, right = _sides(pp, i, smooth + 1)
        assert np.max(np.abs(left - right)) > 1e-6  # and no smoother: the spline's own degree
    assert tr.fit is not None and max(tr.fit.max_error) < 1e-12 and tr.fit.tolerance is None


def test_clamped_ends_take_the_given_velocity_and_acceleration(tmp_path):
    tr = load_trajectory(_toml(tmp_path, f'interpolation = "quintic"\nwaypoints = {WAYPOINTS}\n'
                                         "start_velocity = [0.1, 0.0, 0.05]\nend_velocity = [0.0, -0.1, 0.0]\n"
                                         "start_acceleration = [0.0, 0.2, 0.0]\n"))
    assert tr.reference(0.0)[1] == pytest.approx((0.1, 0.0, 0.05), abs=1e-12)
    assert tr.reference(8.0)[1] == pytest.approx((0.0, -0.1, 0.0), abs=1e-12)
    assert tr.reference(0.0)[2] == pytest.approx((0.0, 0.2, 0.0), abs=1e-12)


def test_explicit_velocity_and_acceleration_columns_are_met_at_every_waypoint(tmp_path):
    rng = np.random.default_rng(3)
    rows = [w + [float(v) for v in rng.uniform(-0.2, 0.2, 3)] + [float(v) for v in rng.uniform(-0.5, 0.5, 3)]
            for w in WAYPOINTS]
    hermite3 = load_trajectory(_toml(tmp_path, f'interpolation = "cubic"\nwaypoints = {[r[:7] for r in rows]}\n'))
    hermite5 = load_trajectory(_toml(tmp_path, f'interpolation = "quintic"\nwaypoints = {rows}\n', "q.toml"))
    for r in rows:
        p, v, _ = hermite3.reference(r[0])
        assert p == pytest.approx(r[1:4], abs=1e-12) and v == pytest.approx(r[4:7], abs=1e-12)
        p, v, a = hermite5.reference(r[0])
        assert p == pytest.approx(r[1:4], abs=1e-12) and v == pytest.approx(r[4:7], abs=1e-12)
        assert a == pytest.approx(r[7:10], abs=1e-11)


def test_a_csv_table_gives_the_same_polynomials_as_the_toml_one(tmp_path):
    csv = tmp_path / "w.csv"
    # columns in any order; comments at the top are the trajectory's fields
    csv.write_text('# interpolation = "cubic"\n# name = "w"\ny_m,t_s,phi_rad,x_m\n'
                   + "".join(f"{w[2]},{w[0]},{w[3]},{w[1]}\n" for w in WAYPOINTS))
    from_csv = load_trajectory(csv)
    from_toml = load_trajectory(_toml(tmp_path, f'interpolation = "cubic"\nwaypoints = {WAYPOINTS}\n'))
    assert from_csv.name == "w" and from_csv.polynomials() == from_toml.polynomials()
    ref = _toml(tmp_path, 'interpolation = "cubic"\nwaypoints = "w.csv"\n', "ref.toml")  # relative to the TOML
    assert load_trajectory(ref).polynomials() == from_toml.polynomials()
    plain = tmp_path / "plain.csv"
    plain.write_text("t_s,x_m,y_m,phi_rad\n" + "".join(",".join(map(str, w)) + "\n" for w in WAYPOINTS))
    assert isinstance(load_trajectory(plain), PiecewiseLinear)  # a bare table: linear waypoints


def _samples_csv(tmp_path: Path, rate_hz: float, duration_s: float, pose, noise_m: float = 0.0,
                 wrap: bool = True, extra: str = "") -> Path:
    rng = np.random.default_rng(1)
    t = np.arange(int(round(duration_s * rate_hz)) + 1) / rate_hz
    x, y, phi = pose(t)
    x = x + rng.normal(0, noise_m, len(t)) if noise_m else x
    if wrap:
        phi = np.arctan2(np.sin(phi), np.cos(phi))
    p = tmp_path / "s.csv"
    p.write_text(f'# kind = "samples"\n{extra}t_s,x_m,y_m,phi_rad\n'
                 + "".join(f"{a:.6f},{b:.8f},{c:.8f},{d:.8f}\n" for a, b, c, d in zip(t, x, y, phi)))
    return p


def _spiral(t):
    return 0.5 * np.sin(0.4 * t) + 0.02 * t, 0.3 * np.cos(0.7 * t), 1.2 * t  # 1.2 rad/s: 11.5 turns in 60 s


def test_samples_are_fitted_within_the_tolerance_and_the_heading_unwrapped(tmp_path):
    tr = load_trajectory(_samples_csv(tmp_path, 50.0, 60.0, _spiral))
    fit = tr.fit
    assert fit.rows == 3001 and fit.tolerance == (1e-4, 1e-3)
    assert 0 < fit.max_error[0] <= 1e-4 and 0 < fit.max_error[1] <= 1e-4 and fit.max_error[2] <= 1e-3
    assert fit.pieces < fit.rows / 20  # a fit, not an interpolation of every sample
    t = np.linspace(0, 60, 1201)
    pos, vel, acc = evaluate(tr.polynomials(), t)
    x, y, phi = _spiral(t)
    assert np.max(np.abs(pos[:, 2] - phi)) < 2e-3  # continuous over the 11 turns
    assert np.max(np.abs(vel[:, 2] - 1.2)) < 0.01
    assert np.max(np.abs(acc[:, 1] + 0.3 * 0.49 * np.cos(0.7 * t))) < 0.01  # feed-forward acceleration
    tight = load_trajectory(_samples_csv(tmp_path, 50.0, 60.0, _spiral, extra="# tolerance_m = 1e-7\n"))
    assert tight.fit.pieces > fit.pieces and max(tight.fit.max_error[:2]) <= 1e-7


def test_samples_noisier_than_the_tolerance_are_refused_naming_the_row_and_column(tmp_path):
    p = _samples_csv(tmp_path, 100.0, 5.0, lambda t: (0.1 * t, 0 * t, 0 * t), noise_m=1e-3)
    with pytest.raises(SpecError, match=r"^s\.csv: row \d+ \(line \d+\): column x_m: the fit misses") as ei:
        load_trajectory(p)
    assert "tolerance_m" in str(ei.value)
    p = _samples_csv(tmp_path, 100.0, 5.0, lambda t: (0.1 * t, 0 * t, 0 * t), noise_m=1e-3,
                     extra="# tolerance_m = 0.005\n")
    assert load_trajectory(p).fit.max_error[0] <= 0.005


@pytest.mark.parametrize("path", ["circle_linear.toml", "circle_cubic.csv", "circle_samples.toml"])
def test_every_kind_evaluates_its_polynomials(path):
    tr = load_trajectory(CIRCLE / path)
    pp = tr.polynomials()
    t = np.linspace(0.0, 26.0, 521)  # past the end too: the pose is held
    pos, vel, acc = evaluate(pp, t)
    for k in range(len(t)):
        p, v, a = tr.reference(float(t[k]))
        assert (p, v, a) == pp.evaluate(float(t[k]))
        assert np.allclose([p, v, a], [pos[k], vel[k], acc[k]], atol=1e-12, rtol=0)
    assert tr.duration_s == 25.0 and tr.reference(26.0)[1] == (0.0, 0.0, 0.0)


def test_circle_forms_agree_with_the_circle():
    w = 2 * math.pi / 25
    for path, tol_m in (("circle_cubic.csv", 2e-4), ("circle_samples.toml", 1e-4)):
        tr = load_trajectory(CIRCLE / path)
        t = np.linspace(0, 25, 2501)
        pos, vel, _ = evaluate(tr.polynomials(), t)
        assert np.max(np.abs(pos[:, 0] - 0.8 * np.sin(w * t))) < tol_m, path
        assert np.max(np.abs(pos[:, 1] - 0.8 * (1 - np.cos(w * t)))) < tol_m, path
        assert np.max(np.abs(pos[:, 2] - 0.15 * t)) < 1e-3, path  # unwrapped past pi
        assert np.max(np.hypot(vel[:, 0], vel[:, 1])) == pytest.approx(0.8 * w, rel=0.01), path


def _iae(tmp_path: Path, path: str) -> list[float]:
    out = tmp_path / f"{Path(path).stem}.json"
    assert cli.main(["simulate", "--spec", "mega-adk", "--trajectory", str(CIRCLE / path), "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["status"]["state"] == "ok"
    return doc["metrics"]["iae"]


def test_circle_as_cubic_spline_and_as_samples_tracks_alike_on_the_model(tmp_path, capsys):
    cubic = _iae(tmp_path, "circle_cubic.csv")
    samples = _iae(tmp_path, "circle_samples.toml")
    for a, b in zip(cubic, samples):
        assert abs(a - b) <= 0.1 * min(a, b), (cubic, samples)
    assert "no disturbance on trajectory 'circle-cubic'" in capsys.readouterr().out.replace("\n  ", " ")


def test_ten_minutes_of_100_hz_samples_fit_in_a_few_hundred_pieces(tmp_path):
    def plan(t):
        return 0.5 * np.sin(0.3 * t) + 0.2 * np.sin(0.11 * t + 1), 0.4 * np.cos(0.23 * t) * np.sin(0.05 * t), 0.15 * t

    tr = load_trajectory(_samples_csv(tmp_path, 100.0, 600.0, plan))
    assert tr.fit.rows == 60001 and tr.fit.pieces <= 400
    assert max(tr.fit.max_error[:2]) <= 1e-4 and tr.fit.max_error[2] <= 1e-3
    assert tr.reference(600.0)[0][2] == pytest.approx(90.0, abs=1e-3)  # 14.3 turns, unwrapped
