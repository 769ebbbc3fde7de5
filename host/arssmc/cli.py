"""Command-line front end: ``arssmc <command> ...`` (console script -> :func:`main`).

Exit codes: 0 when the command completed (a diverged run is a reported result, not a
failure), 2 on unusable input: an invalid spec, trajectory, port, output path or command
line (``arssmc: error: <message>`` on stderr, no traceback), 1 on any other failure
(``--traceback`` shows it); ``timing`` exits 3 when its verdict is INFEASIBLE.

Adding a command = one function ``cmd_name(args) -> int`` plus one line in :data:`COMMANDS`
naming it, its help and its arguments (shared argument declarations below, or new ``arg()``
ones). Heavy modules are imported inside the command functions, so ``arssmc --help`` and spec
errors stay fast.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from . import __version__
from .core.errors import SpecError
from .core.profiles import PROFILE_DIR, resolve_spec_path  # noqa: F401
from .core.spec import CONTROLLER_KINDS, Spec, load_spec
from .report import disturbance_note

_log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------- registry
@dataclass(frozen=True)
class Command:
    name: str
    help: str
    run: Callable[[argparse.Namespace], int]
    args: tuple[tuple[tuple[str, ...], dict[str, Any]], ...] = ()


def arg(*flags: str, **kwargs: Any) -> tuple[tuple[str, ...], dict[str, Any]]:
    """One argument declaration, passed as is to ``ArgumentParser.add_argument``."""
    return flags, kwargs


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v > 0 or v != v or v == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return v


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {v}")
    return v


SPEC = arg("--spec", required=True, metavar="S",
           help="spec TOML file, or the name of a shipped profile (e.g. paper)")
TRAJECTORY = arg("--trajectory", required=True, metavar="I|II|FILE",
                 help="built-in trajectory I (figure eight) or II (rectangle), or a trajectory file "
                      "(TOML or CSV: waypoints or samples, docs/trajectories.md)")
CONTROLLER = arg("--controller", choices=CONTROLLER_KINDS, default=None,
                 help="controller to run (default: the spec's controller.kind)")
RATE = arg("--rate", type=_positive_float, default=None, metavar="HZ",
           help="control rate in Hz (default: the spec's controller.rate_hz)")
FLOAT32 = arg("--float32", action="store_true", help="round every controller operation to float32 (as on the AVR)")
DURATION = arg("--duration", type=_positive_float, default=None, metavar="S",
               help="simulated time in s (default: the spec's, else the trajectory's)")
JSON = arg("--json", type=Path, default=None, metavar="FILE", help="write the run document(s) as JSON")
PLOT = arg("--plot", type=Path, default=None, metavar="DIR", help="write PNG figures into DIR")
BOARD = arg("--board", choices=("emulated", "native", "serial"), default="emulated",
             help="emulated (simavr ATmega2560), native (host build on a pty) or serial (a real board)")
PORT = arg("--port", default=None, metavar="P", help="serial port or pyserial URL (--board serial)")
MODE = arg("--mode", choices=("lockstep", "realtime"), default=None,
           help="lockstep (emulated and native boards: board time advances only as the rig asks, "
                "deterministic) or realtime (default: lockstep for the emulated and native boards, "
                "realtime for a serial board)")
LOG = arg("--log", type=Path, default=None, metavar="FILE",
          help="per-period log (JSON lines; refused if the file exists)")
OUT = arg("--out", type=Path, default=None, metavar="DIR", help="output folder (default ./arssmc-demo)")
HIL_OUT = arg("--out", type=Path, default=None, metavar="DIR",
              help="folder of the log, run JSON and figures (default: the log alone, in the working "
                   "directory); a name already taken gets -2, -3, ...")
DISTURBANCE = arg("--disturbance", choices=("spec", "none"), default="spec",
                  help="the spec's disturbance (default; 'paper' acts on trajectories I and II only) "
                       "or none")
STRICT = arg("--strict", action="store_true",
             help="an infeasible reference (arssmc trajectory check) is an error (exit 2), not a warning")
JOBS = arg("--jobs", type=_positive_int, default=None, metavar="N",
           help="parallel processes (default: min(3, CPU count))")


# ---------------------------------------------------------------------------- commands
def cmd_simulate(args: argparse.Namespace) -> int:
    """One closed-loop model run; prints its tables."""
    spec, traj_arg, traj = _load_inputs(args)
    kind = args.controller or spec.controller.kind
    _check_job(spec, kind, args.rate)
    disturbance_note(spec, args.disturbance, traj)
    job = _Job(str(Path(spec.source)), traj_arg, kind, args.rate, args.float32, args.duration,
               args.disturbance)
    run, metrics = _run_job(job)
    results = {kind: (run, metrics)}
    _print_results(results, traj, comparison=False)
    _write_outputs(args, results, traj, compare=False)
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    """ARSSMC, ARSMC and PID on the same spec and trajectory, in parallel processes."""
    spec, traj_arg, traj = _load_inputs(args)
    for kind in CONTROLLER_KINDS:
        _check_job(spec, kind, args.rate)
    disturbance_note(spec, args.disturbance, traj)
    jobs = [_Job(str(Path(spec.source)), traj_arg, kind, args.rate, args.float32, args.duration,
                 args.disturbance) for kind in CONTROLLER_KINDS]
    n_proc = args.jobs or min(3, os.cpu_count() or 1)
    results = dict(zip(CONTROLLER_KINDS, _run_jobs(jobs, n_proc)))
    _print_results(results, traj, comparison=True)
    _write_outputs(args, results, traj, compare=True)
    return 0


def cmd_tune(args: argparse.Namespace) -> int:
    """Tune the gains by pattern search at the target rate (arssmc.tune); writes a tuned spec."""
    from .tune.cli import run_cli

    return run_cli(args)


def cmd_robustness(args: argparse.Namespace) -> int:
    """Monte-Carlo robustness study on Dask (arssmc.robust_cli); writes its report into --out."""
    from .robust_cli import run_cli

    return run_cli(args)


def cmd_hil(args: argparse.Namespace) -> int:
    """The generated firmware on a board, closed over serial with the plant."""
    from .hil_cli import cmd_hil as run
    from .hil_cli import default_mode

    if args.mode is None:
        args.mode = default_mode(args.board)
    return run(args)


def cmd_timing(args: argparse.Namespace) -> int:
    """Real-time feasibility report of the spec's firmware (arssmc.timing); exit 3 when INFEASIBLE."""
    from .timing.cli import cmd_timing as run

    return run(args)


def cmd_trajectory(args: argparse.Namespace) -> int:
    """``arssmc trajectory check``: the reference's needs by inverse dynamics
    (:mod:`arssmc.core.trajcheck`); 0, or 2 with ``--strict`` when infeasible.
    ``arssmc trajectory show``: duration, fit error, peak speeds and accelerations per axis
    (:mod:`arssmc.trajshow`), and with ``--plot`` their figures."""
    from .core.trajectory import load_trajectory

    if args.name is not None and args.trajectory is not None:
        return error(f"trajectory {args.action}: give the trajectory once, got {args.name!r} and "
                     f"--trajectory {args.trajectory!r}")
    name = args.name if args.name is not None else args.trajectory
    if name is None:
        return error(f"trajectory {args.action}: expected a trajectory (I, II or a file)")
    traj = load_trajectory(name)
    if args.action == "show":
        from .trajshow import sample, summary, write_plot

        samples = sample(traj)
        print("\n".join(summary(traj, samples)))
        if args.plot is not None:
            paths = write_plot(traj, args.plot, samples)
            print(f"wrote {len(paths)} figures to {args.plot}")
        return 0
    from .core.trajcheck import check

    if args.spec is None:
        return error("trajectory check: the following argument is required: --spec")
    spec = load_spec(resolve_spec_path(args.spec))
    f = check(spec, traj, args.duration)
    print(f"spec {spec.name!r}, {spec.controller.rate_hz:g} Hz samples")
    if traj.fit is not None and traj.fit.tolerance is not None:
        print(f"trajectory {traj.name}: {traj.fit.text()}")
    print(f.report())
    return 2 if args.strict and not f.feasible else 0


def cmd_demo(args: argparse.Namespace) -> int:
    """The README's main job: default MCU profile, trajectory I, emulated board, lockstep."""
    from .hil_cli import cmd_demo as run

    return run(args)


COMMANDS: list[Command] = [
    Command("simulate", "run one controller on the model", cmd_simulate,
            (SPEC, TRAJECTORY, CONTROLLER, RATE, FLOAT32, DURATION, DISTURBANCE, JSON, PLOT)),
    Command("compare", "run ARSSMC, ARSMC and PID on the model and tabulate them", cmd_compare,
            (SPEC, TRAJECTORY, RATE, FLOAT32, DURATION, DISTURBANCE, JSON, PLOT, JOBS)),
    Command("hil", "run the generated firmware on a board in the loop with the plant", cmd_hil,
            (SPEC, TRAJECTORY, CONTROLLER, BOARD, PORT, MODE, DURATION, DISTURBANCE, JSON, PLOT, LOG,
             HIL_OUT, STRICT,
             arg("--jitter", action="store_true",
                 help="inject pose-timing faults, seeded: each pose sent up to +-1.5 ms off its period "
                      "start, 1 %% dropped, 1 %% sent in pairs (arssmc.rig.JITTER_STANDARD)"))),
    Command("trajectory", "check a reference against the robot's supply by inverse dynamics (the wheel "
            "voltages and speeds it needs, and where it fails), or show its duration, fit error, peak "
            "speeds and accelerations", cmd_trajectory,
            (arg("action", choices=("check", "show"),
                 help="check: the feasibility report (needs --spec); show: the trajectory's figures"),
             arg("name", nargs="?", default=None, metavar="T",
                 help="I, II or a trajectory file (TOML or CSV; or --trajectory)"),
             arg("--spec", default=None, metavar="S",
                 help="spec TOML file, or the name of a shipped profile (check)"),
             arg("--trajectory", default=None, metavar="I|II|FILE", help="the trajectory (or T)"),
             arg("--duration", type=_positive_float, default=None, metavar="S",
                 help="seconds checked (default: the spec's, else the trajectory's)"), STRICT,
             arg("--plot", type=Path, default=None, metavar="DIR",
                 help="show: write position, velocity and acceleration figures into DIR"))),
    Command("demo", "generate, build and run the default MCU profile on the emulated board", cmd_demo,
            (DURATION, OUT)),
    Command("timing", "real-time feasibility on the emulated ATmega2560: cycles, CPU/serial/RAM budgets, "
            "sampled-data stability, verdict (exit 3 when INFEASIBLE)", cmd_timing,
            (SPEC, CONTROLLER, RATE, DISTURBANCE,
             arg("--trajectory", default=None, metavar="T[,T...]",
                 help="trajectories measured, one firmware build each: I, II or files (default: the "
                      "spec's experiment.trajectory when it is a file, else I and II)"),
             arg("--duration", type=_positive_float, default=None, metavar="S",
                 help="seconds of each trajectory (default: the spec's, else the whole trajectory)"),
             arg("--json", type=Path, default=None, metavar="FILE",
                 help="write the report (schema arssmc.timing/1) as JSON"),
             arg("--jobs", type=_positive_int, default=None, metavar="N",
                 help="parallel processes (default 2: one per trajectory)"),
             arg("--sweep", action="store_true",
                 help="also report the highest control rate feasible on every trajectory measured"),
             arg("--core-target-cycles", type=_positive_int, default=16_000, metavar="N",
                 help="worst-case cycles allowed to the control core net of interrupts, reported "
                      "as met or missed (default 16000 = 1 ms at 16 MHz)"),
             STRICT)),
    Command("tune", "tune the gains by pattern search at the target rate, write a tuned spec", cmd_tune, (
        SPEC, arg("--trajectory", required=True, metavar="I|II|all|FILE[,...]",
                  help="trajectories the gains are tuned over (all = I and II)"),
        RATE, arg("--plant-rate", type=_positive_float, default=None, metavar="HZ",
                  help="plant integration rate (default: the spec's, rounded to a multiple of --rate)"),
        CONTROLLER, DURATION, JOBS,
        arg("--iterations", type=_positive_int, default=1000, metavar="N", help="poll steps (default 1000)"),
        arg("--checkpoint", type=Path, default=None, metavar="FILE",
            help="JSON-lines file of finished evaluations: an interrupted tune resumes from it"),
        arg("--monte-carlo", type=int, default=0, metavar="N", help="extra plants with parameter errors"),
        arg("--mc-spread", type=_positive_float, default=0.1, metavar="F",
            help="Monte-Carlo errors: factors uniform in 1 +- F (default 0.1)"),
        arg("--seed", type=int, default=1, help="Monte-Carlo seed (default 1)"),
        arg("--scheduler", default=None, metavar="ADDRESS",
            help="evaluate on a running Dask scheduler (tcp://HOST:8786), as arssmc robustness; "
                 "Monte-Carlo tunes default to a local Dask cluster"),
        arg("--workers", type=int, default=None, metavar="N",
            help="Monte-Carlo tunes: local Dask cluster size (default: --jobs, else one process "
                 "per core; 0 = in this process)"),
        arg("--disturbance", choices=("spec", "none", "both"), default="spec",
            help="disturbance scenarios: the spec's, none, or both (default spec)"),
        arg("--weights", default=None, metavar="K=V,...",
            help="cost weights: iae=X or iae=X:Y:PHI (default 1), energy, tv, saturation (default 0)"),
        arg("--margin", type=_positive_float, default=2.0, metavar="F",
            help="sampled-data condition: max mu <= 2 delta/(kd h)/F (default 2)"),
        arg("--mu-headroom", type=_positive_float, default=None, metavar="F",
            help="a point is infeasible if mu hat reaches F mu_max on some axis (F < 1 keeps the "
                 "adaptive gain inside its projection; default: off)"),
        arg("--delay-iae-ratio", type=_positive_float, default=None, metavar="R",
            help="with several --output-delay values: a point is infeasible if an axis's IAE at the "
                 "largest delay exceeds R times its IAE at the smallest (default: off)"),
        arg("--params", default=None, metavar="G,...", help="gains to tune (default: the law's; also lambda0, mu0, leakage)"),
        arg("--bounds", default=None, metavar="G[.AXIS]=LO:HI,...",
            help="bounds per gain (default: start/100 .. start*100)"),
        arg("--linear", default=None, metavar="G,...",
            help="gains searched on a linear scale (default: log)"),
        arg("--step", type=_positive_float, default=1.0 / 16, metavar="F",
            help="initial mesh size, fraction of each (log) range (default 1/16)"),
        arg("--min-step", type=_positive_float, default=1.0 / 4096, metavar="F",
            help="stop when the mesh size falls below this (default 1/4096)"),
        arg("--backend", choices=("numba", "python"), default="numba",
            help="evaluator: compiled closed loop (ARSSMC) or the Python reference model"),
        arg("--reference", choices=("firmware", "model"), default="firmware",
            help="reference given to the controller: the firmware core's own (recorded once from "
                 "its host build; default) or the reference model's"),
        arg("--output-delay", default=None, metavar="P[,P...]",
            help="board-like: the new voltages act P periods after each sample (several: one "
                 "scenario each; default 0)"),
        arg("--pwm", action="store_true",
            help="board-like: 8-bit PWM of the supply (and its clip) on the applied voltages"),
        arg("--stress", default=None, metavar="all|CASE[,...]",
            help="ARSSMC: a point is infeasible if it diverges on these stress cases (arssmc.stress: "
                 "steps, a path at twice the top speed, 5 m and 100 m pose glitches)"),
        arg("--confirm", choices=("model", "sil", "none"), default="model",
            help="rerun the written spec on the reference model (default) or the SIL core"),
        arg("--no-progress", action="store_true", help="no progress bar"),
        arg("--out", type=Path, required=True, metavar="TUNED.toml",
            help="where to write the tuned spec"))),
    Command("robustness", "Monte-Carlo study of the controllers over sampled robots and conditions "
            "(Dask), with tables, Parquet results and figures", cmd_robustness, (
        SPEC, arg("--trajectory", required=True, metavar="I|II|all|FILE[,...]",
                  help="trajectories every sample runs"),
        arg("--controllers", default="arssmc,arsmc,pid", metavar="K[,K...]",
            help="controllers every sample runs (default arssmc,arsmc,pid)"),
        arg("--samples", type=_positive_int, required=True, metavar="N", help="number of samples"),
        arg("--seed", type=int, default=1, metavar="K",
            help="study seed; sample i draws from SeedSequence(K, spawn_key=(i,)) (default 1)"),
        arg("--spread", default=None, metavar="S|FIELD=VALUE,...",
            help="change the spec's [robustness] distributions: S = every robot parameter uniform "
                 "on 1 +- S; FIELD=S, FIELD=LOW:HIGH or FIELD=A|B (e.g. output_delay_periods=1.5:2, "
                 "disturbances=spec|none)"),
        DURATION,
        arg("--scheduler", default=None, metavar="ADDRESS",
            help="a running Dask scheduler (tcp://HOST:8786); default: a local cluster"),
        arg("--workers", type=int, default=None, metavar="N",
            help="local cluster size (default: one process per core; 0 = in this process)"),
        arg("--chunk", type=_positive_int, default=50, metavar="N",
            help="samples per task and per result file (default 50)"),
        arg("--worst", type=int, default=1, metavar="K",
            help="worst samples per controller replayed on the model for worst_paths.png (default 1)"),
        arg("--replay", type=int, default=1, metavar="K",
            help="worst samples per controller replayed on the emulated board beside the model, "
                 "in board_vs_model.md (default 1; 0: none)"),
        arg("--no-progress", action="store_true", help="no progress bar"),
        arg("--out", type=Path, required=True, metavar="DIR",
            help="output directory (an interrupted study resumes from it)"))),
]


# ---------------------------------------------------------------------------- parser, main
ERROR_PREFIX = "arssmc: error: "


def error(message: str) -> int:
    """Print ``arssmc: error: <message>`` on stderr; returns 2 (unusable input)."""
    print(f"{ERROR_PREFIX}{message}", file=sys.stderr)
    return 2


class _Parser(argparse.ArgumentParser):
    """argparse with the CLI's one error prefix (usage errors exit 2, as every bad input)."""

    def error(self, message: str):  # type: ignore[override]
        self.print_usage(sys.stderr)
        self.exit(2, f"{ERROR_PREFIX}{message}\n")


def build_parser(commands: list[Command] | None = None) -> argparse.ArgumentParser:
    parser = _Parser(
        prog="arssmc", description="ARSSMC Mecanum-robot controller: spec -> model runs, firmware, HIL proof")
    parser.add_argument("--version", action="version", version=f"arssmc {__version__}")
    parser.add_argument("--traceback", action="store_true", help="show the traceback of unexpected errors")
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="also print debugging diagnostics on stderr (commands run, files used)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for c in commands if commands is not None else COMMANDS:
        p = sub.add_parser(c.name, help=c.help, description=c.help)
        for flags, kwargs in c.args:
            p.add_argument(*flags, **kwargs)
        p.set_defaults(run=c.run)
    from arssmc_codegen.commands import add_commands  # generate, build, flash

    add_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command. Exit status: 0 done, 2 unusable input (``arssmc: error: ...``), 1 any
    other failure, 3 an INFEASIBLE timing verdict, 130 interrupted. A reader that closes the
    pipe early (``arssmc simulate ... | head``) ends the output quietly."""
    parser = build_parser()
    try:
        args, extra = parser.parse_known_args(argv)
        if extra and getattr(args, "name", "") is None and len(extra) == 1 and not extra[0].startswith("-"):
            args.name = extra[0]  # `trajectory check --spec S T`: the trajectory after the options
        elif extra:
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
    except SystemExit as exc:  # --help, --version, usage errors (argparse prints them)
        return exc.code if isinstance(exc.code, int) else 2
    configure_logging(getattr(args, "verbose", False))
    _log.debug("arssmc %s, Python %s: %s", __version__, sys.version.split()[0], " ".join(sys.argv[1:] if argv is None else argv))
    run = getattr(args, "run", None) or getattr(args, "func", None)
    if run is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        rc = int(run(args))
        sys.stdout.flush()  # a closed pipe shows here, not at interpreter exit
        return rc
    except BrokenPipeError:
        _silence_stdout()
        return 0
    except SpecError as exc:
        return error(str(exc))
    except KeyboardInterrupt:
        print(f"{ERROR_PREFIX}interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the CLI's last line of defence
        if args.traceback:
            raise
        print(f"{ERROR_PREFIX}{type(exc).__name__}: {exc} (rerun with --traceback for details)",
              file=sys.stderr)
        return 1


class _StderrHandler(logging.Handler):
    """Each record's message on the current ``sys.stderr`` (looked up at every record, so a
    replaced stderr gets it too)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            sys.stderr.write(self.format(record) + "\n")
            sys.stderr.flush()
        except Exception:  # noqa: BLE001 - logging's own policy for a failing handler
            self.handleError(record)


def configure_logging(verbose: bool = False) -> None:
    """The tools' diagnostics (loggers ``arssmc`` and ``arssmc_codegen``) on stderr as plain
    lines: progress and notes (INFO) always, debugging (DEBUG) with ``--verbose``."""
    handler = _StderrHandler()
    handler.setFormatter(logging.Formatter("%(message)s"))
    for name in ("arssmc", "arssmc_codegen"):
        logger = logging.getLogger(name)
        logger.handlers[:] = [handler]
        logger.setLevel(logging.DEBUG if verbose else logging.INFO)
        logger.propagate = False


def _silence_stdout() -> None:
    """Point stdout at /dev/null: the reader has gone, and Python's final flush must not fail."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout is not a file descriptor (tests)
        pass
    finally:
        os.close(devnull)


# ---------------------------------------------------------------------------- helpers
@dataclass(frozen=True)
class _Job:
    """One model run, described by plain values so that it can go to another process."""

    spec_path: str
    trajectory: str
    kind: str
    rate_hz: float | None
    float32: bool
    duration_s: float | None
    disturbance: str = "spec"  # "spec" or "none" (--disturbance)


class _WorkerSpecError(Exception):
    """A SpecError raised in a worker process (SpecError's signature does not unpickle)."""

    def __init__(self, field: str, text: str):
        super().__init__(field, text)


def _load_inputs(args: argparse.Namespace) -> tuple[Spec, str, Any]:
    """The spec, the ``--trajectory`` argument and the trajectory it names (SpecError if bad)."""
    spec = load_spec(resolve_spec_path(args.spec))
    return spec, args.trajectory, _load_trajectory(args.trajectory)


def _check_job(spec: Spec, kind: str, rate_hz: float | None) -> None:
    """Raise the SpecError a worker would raise, before any process is started."""
    spec = spec.with_controller(kind)
    if rate_hz is not None:
        spec.with_rate(rate_hz)


def _load_trajectory(traj_arg: str) -> Any:
    from .core.trajectory import load_trajectory

    return load_trajectory(traj_arg)


def _run_job(job: _Job, bar: bool | None = None) -> tuple[Any, Any]:
    """One model run, with progress on stderr (a bar on a terminal when ``bar`` is not False;
    lines after a few seconds elsewhere)."""
    spec = load_spec(job.spec_path).with_disturbance(job.disturbance)
    traj = _load_trajectory(job.trajectory)
    import numpy as np

    from .core.metrics import compute_metrics
    from .progress import Progress
    from .core.sim import simulate

    total_s = job.duration_s or spec.experiment.duration_s or traj.duration_s
    progress = Progress(f"simulate {job.kind}", total_s, bar=bar)
    try:
        run = simulate(spec, traj, kind=job.kind, rate_hz=job.rate_hz,
                       dtype=np.float32 if job.float32 else np.float64, duration_s=job.duration_s,
                       progress=progress.update)
    finally:
        progress.close()
    return run, compute_metrics(run, supply_voltage_v=spec.supply.voltage_v)


def _run_job_in_worker(job: _Job) -> tuple[Any, Any]:
    try:
        return _run_job(job, bar=False)  # lines, not bars: several workers share the terminal
    except SpecError as exc:
        raise _WorkerSpecError(exc.field, str(exc)) from None


def _run_jobs(jobs: list[_Job], n_proc: int) -> list[tuple[Any, Any]]:
    t0 = time.monotonic()
    if n_proc <= 1 or len(jobs) <= 1:
        out = []
        for job in jobs:
            out.append(_run_job(job))
            _progress(job, out[-1][0], t0)
        return out
    try:
        with ProcessPoolExecutor(max_workers=min(n_proc, len(jobs))) as pool:
            futures = [pool.submit(_run_job_in_worker, job) for job in jobs]
            out = []
            for job, fut in zip(jobs, futures):
                out.append(fut.result())
                _progress(job, out[-1][0], t0)
            return out
    except _WorkerSpecError as exc:
        field, text = exc.args
        raise SpecError(field, text.removeprefix(f"{field}: ")) from None


def _progress(job: _Job, run: Any, t0: float) -> None:
    from .report import status_text

    _log.info("%s: %s (%.1f s)", job.kind, status_text(run), time.monotonic() - t0)


def _print_results(results: dict[str, tuple[Any, Any]], traj: Any, comparison: bool) -> None:
    from .report import paper_comparison, paper_table

    print(paper_table(results, traj.name))
    if not comparison:
        return
    text = paper_comparison(results, traj.name)
    if text:
        run = next(iter(results.values()))[0]
        full = getattr(traj, "duration_s", None)
        if full is not None and run.duration_s < full - 1e-9:
            print(f"note: {run.duration_s:g} s of the {full:g} s trajectory were run; "
                  "the paper's numbers cover the whole run")
        print(text)


def _write_outputs(args: argparse.Namespace, results: dict[str, tuple[Any, Any]], traj: Any,
                   compare: bool) -> None:
    from .report import compare_to_json, run_to_json, write_json

    if args.json is not None:
        if compare:
            doc = compare_to_json(results)
        else:
            (run, metrics), = results.values()
            doc = run_to_json(run, metrics)
        print(f"wrote {write_json(args.json, doc)}")
    if args.plot is not None:
        from .plots import write_figures

        paths = write_figures(results, args.plot, traj.name)
        print(f"wrote {len(paths)} figures to {args.plot}")
