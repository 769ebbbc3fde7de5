"""``arssmc trajectory show``, and bad trajectory input: exit 2 naming the row and the column."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from arssmc import cli

ROOT = Path(__file__).resolve().parents[1]
CIRCLE = ROOT / "examples" / "trajectories"
HEADER = "t_s,x_m,y_m,phi_rad\n"


def _show(capsys, path) -> tuple[int, str, str]:
    rc = cli.main(["trajectory", "show", str(path)])
    out, err = capsys.readouterr()
    return rc, out, err


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _samples(n: int, jump_at: int | None = None) -> str:
    rows = []
    for k in range(n):
        x = 0.001 * k + (10.0 if jump_at is not None and k >= jump_at else 0.0)
        rows.append(f"{k / 100:.2f},{x:.4f},0,0\n")
    return '# kind = "samples"\n' + HEADER + "".join(rows)


def test_show_prints_duration_fit_and_peaks_of_the_sampled_circle(tmp_path, capsys):
    rc = cli.main(["trajectory", "show", str(CIRCLE / "circle_samples.toml"), "--plot", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0
    assert "trajectory circle-samples: quintic fit of 2501 samples, 25 s" in out
    fit = re.search(r"fits 2501 samples in (\d+) pieces within 0.1 mm / 1 mrad \(max \|error\| x ([\d.e-]+) mm, "
                    r"y ([\d.e-]+) mm, phi ([\d.e-]+) mrad\)", out)
    assert fit and 1 <= int(fit[1]) < 100 and 0 < float(fit[2]) <= 0.1 and 0 < float(fit[3]) <= 0.1
    w = 2 * math.pi / 25
    peaks = {m[1]: (float(m[2]), float(m[3])) for m in
             re.finditer(r"^(x|y|phi) .*?([\d.e-]+) (?:m|rad)/s at t = .*?([\d.e-]+) (?:m|rad)/s\^2 at", out, re.M)}
    assert peaks["x"][0] == pytest.approx(0.8 * w, rel=2e-3) and peaks["x"][1] == pytest.approx(0.8 * w * w, rel=0.01)
    assert peaks["phi"][0] == pytest.approx(0.15, rel=1e-3)
    assert "(0.597 turns swept)" in out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["path_circle-samples.png", "trajectory_circle-samples.png"]
    assert (tmp_path / "trajectory_circle-samples.png").stat().st_size > 20_000


def test_show_of_a_linear_path_reports_its_corner_steps(capsys):
    rc, out, _ = _show(capsys, "II")
    assert rc == 0 and "trajectory II: linear through 7 waypoints, 120 s" in out
    assert "the x/y velocity steps by up to 0.1 m/s (at t = 20 s)" in out


def test_check_still_reports_feasibility_with_a_positional_trajectory(capsys):
    assert cli.main(["trajectory", "check", str(CIRCLE / "circle_cubic.csv"), "--spec", "mega-adk"]) == 0
    assert "feasible: the supply covers the reference" in capsys.readouterr().out
    assert cli.main(["trajectory", "check", "I"]) == 2
    assert "--spec" in capsys.readouterr().err


@pytest.mark.parametrize("name, text, where", [
    ("empty.csv", "", r"empty\.csv: empty: expected a header line naming the columns t_s,x_m,y_m,phi_rad"),
    ("header.csv", HEADER, r"header\.csv: empty: a header but no rows"),
    ("empty.toml", "[trajectory]\nwaypoints = []\n", r"trajectory\.waypoints: empty: expected at least 2 rows"),
])
def test_an_empty_table_exits_2(tmp_path, capsys, name, text, where):
    rc, _, err = _show(capsys, _write(tmp_path, name, text))
    assert rc == 2 and re.search("^arssmc: error: " + where, err), err


def test_time_going_back_exits_2_naming_the_row_and_column(tmp_path, capsys):
    rc, _, err = _show(capsys, _write(tmp_path, "back.csv", HEADER + "0,0,0,0\n1,0.1,0,0\n0.5,0.2,0,0\n"))
    assert rc == 2
    assert err.startswith("arssmc: error: back.csv: row 3 (line 4): column t_s: expected t > 1 (strictly increasing)")


def test_a_step_reference_loads_only_with_steps_true(tmp_path, capsys):
    """A 1 m step in x in 5 ms is refused as implausible unless the file says steps = true;
    the flag is a boolean of linear waypoints only."""
    rows = "waypoints = [[0, 0, 0, 0], [1, 0, 0, 0], [1.005, 1, 0, 0], [5, 1, 0, 0]]\n"
    rc, _, err = _show(capsys, _write(tmp_path, "step.toml", "[trajectory]\n" + rows))
    assert rc == 2 and "trajectory.waypoints[2]: column x_m: a jump of 1 m in 0.005 s" in err
    rc, out, _ = _show(capsys, _write(tmp_path, "step_ok.toml", "[trajectory]\nsteps = true\n" + rows))
    assert rc == 0, out
    rc, _, err = _show(capsys, _write(tmp_path, "step_bad.toml", "[trajectory]\nsteps = 1\n" + rows))
    assert rc == 2 and "trajectory.steps: expected true or false, got 1" in err
    rc, _, err = _show(capsys, _write(tmp_path, "step_cubic.toml",
                                      "[trajectory]\ninterpolation = \"cubic\"\nsteps = true\n" + rows))
    assert rc == 2 and "trajectory.steps: not a field of cubic waypoints" in err


def test_nan_exits_2_naming_the_row_and_column(tmp_path, capsys):
    rc, _, err = _show(capsys, _write(tmp_path, "nan.csv", HEADER + "0,0,0,0\n1,nan,0,0\n"))
    assert rc == 2 and err.startswith("arssmc: error: nan.csv: row 2 (line 3): column x_m: expected a finite number, got 'nan'")
    rc, _, err = _show(capsys, _write(tmp_path, "nan.toml", "[trajectory]\nwaypoints = [[0, 0, 0, 0], [1, 0, nan, 0]]\n"))
    assert rc == 2 and err.startswith("arssmc: error: trajectory.waypoints[1]: column y_m: expected finite numbers")


def test_a_10_m_jump_in_one_sample_exits_2_naming_the_row_and_column(tmp_path, capsys):
    rc, _, err = _show(capsys, _write(tmp_path, "jump.csv", _samples(300, jump_at=150)))
    assert rc == 2
    assert err.startswith("arssmc: error: jump.csv: row 151 (line 153): column x_m: a jump of 10 m in 0.01 s "
                          "from the row before (1e+03 m/s); expected at most 5 m/s"), err
    rc, _, _ = _show(capsys, _write(tmp_path, "smooth.csv", _samples(300)))
    assert rc == 0  # the same samples without the jump


def test_a_heading_that_is_not_a_wrap_exits_2(tmp_path, capsys):
    rows = "".join(f"{k / 100:.2f},0,0,{(0.0 if k < 50 else 1.0):g}\n" for k in range(100))
    rc, _, err = _show(capsys, _write(tmp_path, "turn.csv", '# kind = "samples"\n' + HEADER + rows))
    assert rc == 2 and err.startswith("arssmc: error: turn.csv: row 51 (line 53): column phi_rad: a jump of 1 rad")


def test_a_csv_with_a_missing_column_exits_2(tmp_path, capsys):
    rc, _, err = _show(capsys, _write(tmp_path, "cols.csv", "t_s,x_m,y_m\n0,0,0\n1,1,0\n"))
    assert rc == 2 and err.startswith("arssmc: error: cols.csv: line 1 (header): missing column phi_rad")
    rc, _, err = _show(capsys, _write(tmp_path, "vel.csv", "t_s,x_m,y_m,phi_rad,vx_m_s,vy_m_s\n0,0,0,0,0,0\n"))
    assert rc == 2 and err.startswith("arssmc: error: vel.csv: line 1 (header): missing column vphi_rad_s")
    rc, _, err = _show(capsys, _write(tmp_path, "short.csv", HEADER + "0,0,0,0\n1,0.1,0\n"))
    assert rc == 2 and err.startswith("arssmc: error: short.csv: row 2 (line 3): column phi_rad: missing value")


def test_unknown_fields_and_columns_exit_2(tmp_path, capsys):
    rc, _, err = _show(capsys, _write(tmp_path, "f.toml", "[trajectory]\nspeed = 2\nwaypoints = [[0, 0, 0, 0], [1, 0, 0, 0]]\n"))
    assert rc == 2 and err.startswith("arssmc: error: trajectory.speed: unknown field; expected one of name, interpolation")
    rc, _, err = _show(capsys, _write(tmp_path, "c.csv", "t_s,x_m,y_m,phi_rad,z_m\n0,0,0,0,0\n1,0,0,0,0\n"))
    assert rc == 2 and err.startswith("arssmc: error: c.csv: line 1 (header): unknown column 'z_m'")
    rc, _, err = _show(capsys, _write(tmp_path, "d.csv", "# smoothing = 3\n" + HEADER + "0,0,0,0\n1,0,0,0\n"))
    assert rc == 2 and err.startswith("arssmc: error: d.csv: smoothing: unknown field")
    rc, _, err = _show(capsys, _write(tmp_path, "k.csv", '# kind = "plan"\n' + HEADER + "0,0,0,0\n1,0,0,0\n"))
    assert rc == 2 and err.startswith("arssmc: error: k.csv: kind: expected 'waypoints' or 'samples', got 'plan'")
    rc, _, err = _show(capsys, _write(tmp_path, "i.toml", '[trajectory]\ninterpolation = "spline"\n'
                                                          "waypoints = [[0, 0, 0, 0], [1, 0, 0, 0]]\n"))
    assert rc == 2 and "trajectory.interpolation: expected one of linear, cubic, quintic, got 'spline'" in err
    rc, _, err = _show(capsys, _write(tmp_path, "t.toml", "[trajectory]\ntolerance_m = 0.001\n"
                                                          "waypoints = [[0, 0, 0, 0], [1, 0, 0, 0]]\n"))
    assert rc == 2 and "trajectory.tolerance_m: not a field of linear waypoints" in err


def test_derivative_columns_the_interpolation_cannot_take_exit_2(tmp_path, capsys):
    rows = "[[0, 0, 0, 0, 0.1, 0, 0], [1, 0.1, 0, 0, 0.1, 0, 0]]"
    rc, _, err = _show(capsys, _write(tmp_path, "l.toml", f"[trajectory]\nwaypoints = {rows}\n"))
    assert rc == 2 and "column vx_m_s: linear waypoints take positions only" in err
    rc, _, err = _show(capsys, _write(tmp_path, "q.toml", f'[trajectory]\ninterpolation = "quintic"\nwaypoints = {rows}\n'))
    assert rc == 2 and "column vx_m_s: quintic waypoints take velocities and accelerations together" in err


def test_simulate_refuses_bad_trajectory_input_the_same_way(tmp_path, capsys):
    p = _write(tmp_path, "nan.csv", HEADER + "0,0,0,0\n1,0.1,0,nan\n")
    assert cli.main(["simulate", "--spec", "mega-adk", "--trajectory", str(p)]) == 2
    assert capsys.readouterr().err.startswith("arssmc: error: nan.csv: row 2 (line 3): column phi_rad")


def test_the_trajectory_may_follow_the_options_and_stray_arguments_are_refused(capsys):
    """`trajectory check --spec S T` as `trajectory check T --spec S`; any other argument left
    over is a usage error (exit 2) naming it."""
    assert cli.main(["trajectory", "check", "--spec", "mega-adk", "I"]) == 0
    assert "feasible" in capsys.readouterr().out
    assert cli.main(["trajectory", "check", "--spec", "mega-adk", "I", "II"]) == 2
    assert "unrecognized arguments: I II" in capsys.readouterr().err
