"""The arssmc command line: exit codes, error messages, JSON output of simulate/compare."""

from __future__ import annotations

import json
import pickle
import subprocess
import sys
from pathlib import Path

import pytest

from arssmc import cli
from arssmc.core.errors import SpecError

PAPER = Path(__file__).resolve().parents[1] / "profiles" / "paper.toml"


def broken_spec(tmp_path: Path, old: str, new: str) -> Path:
    text = PAPER.read_text()
    assert old in text
    path = tmp_path / "broken.toml"
    path.write_text(text.replace(old, new, 1))
    return path


def test_spec_error_exits_2_and_names_the_field(tmp_path, capsys):
    spec = broken_spec(tmp_path, "mass_kg = 6.0", "mass_kg = -6.0")
    for command in ("simulate", "compare"):
        rc = cli.main([command, "--spec", str(spec), "--trajectory", "I", "--duration", "1"])
        err = capsys.readouterr().err
        assert rc == 2
        assert err.startswith("arssmc: error: robot.mass_kg: expected a number > 0")
        assert "Traceback" not in err


def test_gain_error_exits_2(tmp_path, capsys):
    spec = broken_spec(tmp_path, "delta = 0.1\nlambda0", "delta = -0.1\nlambda0")
    assert cli.main(["simulate", "--spec", str(spec), "--trajectory", "I"]) == 2
    assert "controller.arssmc.delta[0]" in capsys.readouterr().err


def test_unknown_trajectory_exits_2(capsys):
    rc = cli.main(["simulate", "--spec", str(PAPER), "--trajectory", "III"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("arssmc: error: trajectory:") and "'III'" in err and "'I', 'II'" in err


def test_usage_errors_exit_2(capsys):
    assert cli.main(["simulate", "--spec", str(PAPER), "--trajectory", "I", "--controller", "lqr"]) == 2
    assert cli.main(["compare", "--spec", str(PAPER), "--trajectory", "I", "--jobs", "0"]) == 2
    assert cli.main(["simulate", "--spec", str(PAPER), "--trajectory", "I", "--rate", "-5"]) == 2
    assert cli.main([]) == 2
    assert cli.main(["--help"]) == 0
    assert "compare" in capsys.readouterr().out


def test_profile_name_resolves():
    assert cli.resolve_spec_path("paper") == cli.PROFILE_DIR / "paper.toml"
    assert cli.resolve_spec_path("some/where.toml") == Path("some/where.toml")


def test_adding_a_command_is_one_function_and_one_line(capsys):
    def cmd_hello(args):
        print(f"hello {args.spec}")
        return 0

    commands = [*cli.COMMANDS, cli.Command("hello", "say hello", cmd_hello, (cli.SPEC,))]
    parser = cli.build_parser(commands)
    args = parser.parse_args(["hello", "--spec", "x.toml"])
    assert args.run(args) == 0
    assert capsys.readouterr().out == "hello x.toml\n"
    assert [c.name for c in cli.COMMANDS][:2] == ["simulate", "compare"]


def test_worker_spec_error_comes_back_as_spec_error(tmp_path):
    spec = broken_spec(tmp_path, "kind = \"arssmc\"", "kind = \"mpc\"")
    err = cli._WorkerSpecError("controller.kind", "controller.kind: expected one of ...")
    assert pickle.loads(pickle.dumps(err)).args == err.args
    jobs = [cli._Job(str(spec), "I", k, None, False, 0.1) for k in ("arssmc", "pid")]
    with pytest.raises(SpecError) as info:
        cli._run_jobs(jobs, 2)
    assert info.value.field == "controller.kind"
    assert str(info.value).startswith("controller.kind: expected one of")


def test_module_entry_point():
    out = subprocess.run([sys.executable, "-m", "arssmc", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.startswith("arssmc ")


# ---------------------------------------------------------------------------- model runs
def test_simulate_writes_run_json(tmp_path, capsys):
    out = tmp_path / "run.json"
    rc = cli.main(["simulate", "--spec", str(PAPER), "--trajectory", "I", "--duration", "2",
                   "--json", str(out)])
    text = capsys.readouterr().out
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc["schema"] == "arssmc.run/1"
    assert list(doc) == ["schema", "spec", "board", "controller", "trajectory", "rate_hz", "duration_s",
                         "status", "metrics", "adaptive"]
    assert doc["controller"] == "arssmc" and doc["trajectory"] == "I" and doc["board"] == "model"
    assert doc["duration_s"] == pytest.approx(2.0)
    assert doc["status"]["state"] in ("ok", "diverged")
    assert len(doc["metrics"]["energy_v2s"]) == 4
    assert "ARSSMC" in text and "paper Table 2" in text


def test_compare_in_parallel_writes_compare_json_and_figures(tmp_path, capsys):
    out = tmp_path / "cmp.json"
    figs = tmp_path / "figs"
    rc = cli.main(["compare", "--spec", str(PAPER), "--trajectory", "II", "--duration", "0.5",
                   "--rate", "1000", "--jobs", "2", "--json", str(out), "--plot", str(figs)])
    text = capsys.readouterr().out
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc["schema"] == "arssmc.compare/1"
    assert [r["controller"] for r in doc["runs"]] == ["arssmc", "arsmc", "pid"]
    assert all(r["schema"] == "arssmc.run/1" and r["rate_hz"] == 1000.0 for r in doc["runs"])
    for row in ("ARSSMC", "ARSMC", "PID"):
        assert row in text
    assert "Ours vs paper Table 5" in text and "note: 0.5 s of the 120 s" in text
    assert (figs / "xy_II.png").is_file() and (figs / "mu_arssmc_II.png").is_file()


def test_hil_link_summary_shows_every_board_counter():
    from arssmc.hil_cli import link_summary

    link = {"poses_sent": 100, "telemetry_frames": 99, "register_mismatches": 0, "failsafe_periods": 3,
            "board": {"crc_errors": 1, "framing_errors": 2, "rejected": 4, "overruns": 5, "slips": 6},
            "host_rx": {"crc_errors": 7, "framing_errors": 8}}
    line = link_summary(link)
    for part in ("100 poses sent", "99 telemetry frames", "crc=1 framing=2 other=4", "host rx crc=7 framing=8",
                 "register mismatches 0", "fail-safe periods 3", "overruns 5, slips 6"):
        assert part in line, (part, line)
    # a board that sent no counters (no TELEMETRY yet) says so instead of inventing zeros
    assert "overruns ?, slips ?" in link_summary({**link, "board": {}})
