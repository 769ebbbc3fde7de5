"""``arssmc hil`` and ``arssmc demo``: the generated firmware on a board, closed with the plant.

``hil`` generates the project for (spec, controller, trajectory) into a work folder keyed by
the spec hash (``build/projects/<name>-<sha8>-<kind>-<trajectory>`` of the installation;
regeneration is byte-identical and the PlatformIO build incremental), builds the env the
board needs, runs the rig, prints the metrics table, the link counters and a timing summary,
and writes the per-period log (JSON lines) into the working directory or ``--out DIR``
(``hil-<spec>-<kind>-<board>-<trajectory>.jsonl``, ``-2``, ``-3``... when that name is
taken: no run's log replaces another's), and the run JSON and figures if asked (``--out``
puts them beside the log).

``--mode``: ``lockstep`` (the default for the emulated and the native board: board time
advances only as the rig asks, so a run is deterministic and immune to host load) or
``realtime`` (the board keeps its own clock; the only mode of a serial board).

``demo`` is the README's main job: set up what is missing (PlatformIO core, simavr harness),
then ``hil`` with the default MCU profile on trajectory I, emulated board, lockstep; outputs
into ``--out`` (default ``./arssmc-demo``).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
import time
from pathlib import Path

from .boards.rt_priority import BOARD_RT_PRIORITY, HOST_RT_PRIORITY, host_realtime_priority
from .core.errors import BoardError, SpecError
from .core.resources import work_dir
from .core.spec import Spec

_log = logging.getLogger(__name__)

WORK_DIR = work_dir()


def default_mode(board: str) -> str:
    """``--mode`` when not given: lockstep where the rig can own the clock (emulated and
    native boards), realtime for a real board."""
    return "realtime" if board == "serial" else "lockstep"


def project_dir_for(spec: Spec, kind: str, trajectory: str) -> Path:
    tag = Path(trajectory).stem if trajectory not in ("I", "II") else trajectory
    return WORK_DIR / "projects" / f"{spec.name}-{spec.sha256[:8]}-{kind}-{tag}"


def prepare_firmware(spec: Spec, kind: str, trajectory: str, board: str,
                     project: Path | None = None) -> Path:
    """Generate and build the firmware a board kind needs; returns the project folder."""
    from arssmc_codegen import pio
    from arssmc_codegen.generate import generate

    project = project or project_dir_for(spec, kind, trajectory)
    generate(spec, project, kind, trajectory)
    _log.debug("generated %s for %s on trajectory %s; building PlatformIO env %s", project, kind, trajectory,
               {"emulated": "megaADK", "native": "host"}.get(board, "(none)"))
    env = {"emulated": "megaADK", "native": "host"}.get(board)
    if env is not None:
        res = pio.build(project, env)
        if env == "megaADK":
            from arssmc_codegen.commands import usage_line

            _log.info("firmware %s: %s", res.elf_path.relative_to(project),
                      usage_line(res.flash_bytes, res.ram_bytes, res.flash_max, res.ram_max))
    return project


def free_path(path: Path) -> Path:
    """``path`` if nothing is there yet, else the first free ``stem-2.suffix``, ``stem-3...``:
    a default output name never replaces an earlier run's file."""
    if not path.exists():
        return path
    n = 2
    while (candidate := path.with_name(f"{path.stem}-{n}{path.suffix}")).exists():
        n += 1
    return candidate


def check_port(board_kind: str, port: str | None) -> None:
    """A serial board needs a port that exists (a device path) or a pyserial URL (``x://``);
    raises SpecError (exit 2) otherwise, before anything is built or opened."""
    if board_kind != "serial":
        return
    if not port:
        raise SpecError("--port", "a serial board needs --port: a device such as /dev/ttyACM0 "
                                  "or a pyserial URL such as socket://host:port")
    if "://" not in port and not Path(port).exists():
        raise SpecError("--port", f"{port} does not exist: expected a serial device such as "
                                  f"/dev/ttyACM0 or a pyserial URL")


def run_name(spec: Spec, kind: str, board_kind: str, trajectory: str) -> str:
    return f"hil-{spec.name}-{kind}-{board_kind}-{Path(trajectory).stem}"


def run_hil_command(spec: Spec, trajectory: str, kind: str, board_kind: str, port: str | None,
                    mode: str, json_path: Path | None, plot_dir: Path | None,
                    log_path: Path | None, duration_s: float | None = None,
                    project: Path | None = None, out_dir: Path | None = None,
                    jitter: bool = False) -> int:
    """Build, run and report one rig run. Outputs: the log ``log_path``, else
    ``out_dir`` (default: the working directory) / ``hil-<spec>-<kind>-<board>-<traj>.jsonl``
    under the first free name; the run JSON and figures where asked, or into ``out_dir``
    when it is given. An explicit ``log_path`` that exists is refused (exit 2)."""
    from .boards import open_board
    from .core.metrics import compute_metrics
    from .report import paper_table, run_to_json, write_json
    from .rig import JITTER_STANDARD, run_hil

    check_port(board_kind, port)
    if mode != "realtime" and board_kind == "serial":
        raise SpecError("--mode", "a serial board runs only in realtime (it keeps its own clock)")
    if log_path is not None and log_path.exists():
        raise SpecError("--log", f"{log_path} exists (an earlier run's log): name another file or "
                                 f"remove it")
    spec = spec.with_controller(kind)
    name = run_name(spec, kind, board_kind, trajectory)
    if out_dir is not None:
        json_path = json_path or free_path(out_dir / f"{name}.json")
        plot_dir = plot_dir or out_dir / "figures"
    log_path = log_path or free_path((out_dir or Path.cwd()) / f"{name}.jsonl")
    project = prepare_firmware(spec, kind, trajectory, board_kind, project) if board_kind != "serial" else None
    board = open_board(board_kind, spec, project, port, mode)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    from .progress import Progress
    from .core.trajectory import load_trajectory

    h = spec.controller.period_s
    total_s = duration_s or spec.experiment.duration_s or load_trajectory(trajectory).duration_s
    bar = Progress(f"hil {board_kind} {mode}", total_s)
    t0 = time.monotonic()
    realtime = mode == "realtime"
    priority = host_realtime_priority() if realtime else contextlib.nullcontext(False)
    try:
        with priority as host_rt:
            res = run_hil(spec, trajectory, board, kind, log_path, duration_s=duration_s,
                          progress=lambda k, n: bar.update(k * h), jitter=JITTER_STANDARD if jitter else None)
    finally:
        bar.close()
    wall = time.monotonic() - t0
    metrics = compute_metrics(res.run, supply_voltage_v=spec.supply.voltage_v)
    print(paper_table({kind: (res.run, metrics)}, res.run.trajectory))
    print(wrap_line(link_summary(res.link)))
    print(wrap_line(timing_summary(spec, res.timing, res.run.t[-1] if len(res.run.t) else 0.0, wall)))
    if realtime:
        print(scheduling_line(host_rt, board.rt_priority_granted))
    print(f"log: {log_path}")
    if json_path:
        write_json(json_path, run_to_json(res.run, metrics, {"link": res.link, "timing": res.timing,
                                                             "hello": res.hello}))
        print(f"json: {json_path}")
    if plot_dir:
        from .plots import write_figures

        files = write_figures({kind: (res.run, metrics)}, plot_dir, res.run.trajectory)
        print(f"wrote {len(files)} figures to {plot_dir}")
    return end_status(res)


def scheduling_line(host_rt: bool, board_rt: bool | None) -> str:
    """What a real-time run ran at: the host program and, for a board process on this
    computer that the rig raises (``board_rt`` None: none), the board (:mod:`arssmc.boards.rt_priority`)."""
    def say(granted: bool, priority: int) -> str:
        return f"SCHED_RR {priority}" if granted else "normal priority (real-time scheduling not permitted)"
    text = f"scheduling: host {say(host_rt, HOST_RT_PRIORITY)}"
    if board_rt is not None:
        text += f", board {say(board_rt, BOARD_RT_PRIORITY)}"
    return text


def end_status(res) -> int:
    """Exit status of a finished rig run, after its log, run JSON and figures are written:
    0 for ok, diverged and reset (reported results), 1 when the board died, 2 when it runs
    another firmware than this spec's, 130 on Ctrl-C; a failure of the rig itself is raised
    again (the CLI reports it)."""
    state = res.run.status.state
    if state == "wrong_board":
        print(f"arssmc: error: {res.run.status.reason}", file=sys.stderr)
        return 2
    if state == "board_died":
        from .report import status_text

        print(f"arssmc: error: {status_text(res.run)}", file=sys.stderr)
        return 1
    if state in ("interrupted", "rig_failed") and res.error is not None:
        raise res.error
    return 0


def wrap_line(text: str) -> str:
    """``text`` wrapped to the tables' width, continuation lines indented."""
    from .report import wrap_text

    return wrap_text(text, "", "  ")


def link_summary(link: dict) -> str:
    b = link.get("board") or {}
    h = link.get("host_rx", {})
    return (f"link: {link['poses_sent']} poses sent, {link['telemetry_frames']} telemetry frames; "
            f"board rejected crc={b.get('crc_errors', '?')} framing={b.get('framing_errors', '?')} "
            f"other={b.get('rejected', '?')}; host rx crc={h.get('crc_errors', 0)} "
            f"framing={h.get('framing_errors', 0)}; register mismatches "
            f"{link['register_mismatches']}; fail-safe periods {link['failsafe_periods']}; "
            f"overruns {b.get('overruns', '?')}, slips {b.get('slips', '?')} (the board's counters)"
            + (f"; jitter injected: {link['poses_dropped']} poses dropped, {link['poses_paired']} "
               f"sent in pairs, stale periods {link['stale_periods']}" if "poses_dropped" in link else ""))


def timing_summary(spec: Spec, timing: dict, board_s: float, wall_s: float) -> str:
    period_cycles = 16e6 / spec.controller.rate_hz
    regions = timing.get("regions", {})
    step = regions.get("1")
    speed = f"{board_s / wall_s:.2f}x real time" if wall_s > 0 else ""
    if step:
        worst = step["max"]
        cpu = worst / period_cycles
        verdict = "within" if cpu <= spec.controller.cpu_budget_fraction else "OVER"
        return (f"timing: control step worst {worst:,.0f} cycles ({worst / 16e3:.3f} ms) of a "
                f"{period_cycles:,.0f}-cycle period = {100 * cpu:.1f} % CPU, {verdict} the "
                f"{100 * spec.controller.cpu_budget_fraction:.0f} % budget; mean {step['mean']:,.0f}; "
                f"{speed} (see `arssmc timing` for the full verdict)")
    fw = timing.get("firmware_step_cycles")
    if fw and fw["max"] == 0:
        return (f"timing: no step cycles (a lockstep native board's work takes no virtual time; "
                f"the emulated board or `arssmc timing` give the AVR's); {speed}")
    if fw:
        return (f"timing: firmware-measured step worst {fw['max']:,} cycles "
                f"({100 * fw['max'] / period_cycles:.1f} % of the period); {speed}")
    return f"timing: no step figures received; {speed}"


def cmd_hil(args: argparse.Namespace) -> int:
    from .core.trajectory import load_trajectory as _load_trajectory
    from .core.spec import load_spec

    from .core.trajcheck import warn_infeasible

    spec = load_spec(args.spec).with_disturbance(args.disturbance)
    traj = _load_trajectory(args.trajectory)
    kind = args.controller or spec.controller.kind
    from .report import disturbance_note

    disturbance_note(spec, "spec", traj)
    if warn_infeasible(spec, [args.trajectory], getattr(args, "strict", False)):
        return 2
    try:
        return run_hil_command(spec, args.trajectory, kind, args.board, args.port, args.mode,
                               args.json, args.plot, args.log, args.duration, out_dir=args.out,
                               jitter=getattr(args, "jitter", False))
    except BoardError as exc:
        print(f"arssmc: error: {exc}", file=sys.stderr)
        return 1


DEMO_OUT = Path("arssmc-demo")


def cmd_demo(args: argparse.Namespace) -> int:
    from arssmc_codegen import pio

    from .boards.simavr_harness import harness_path
    from .core.spec import load_spec

    pio.seed_core()
    harness_path(build=True)
    spec = load_spec("mega-adk")
    out = args.out or DEMO_OUT
    out.mkdir(parents=True, exist_ok=True)
    _log.info("demo: %s (%s); trajectory I on the emulated ATmega2560, lockstep", spec.name, spec.description)
    try:
        return run_hil_command(spec, "I", spec.controller.kind, "emulated", None, "lockstep",
                               out / "hil-I.json", out / "figures", free_path(out / "hil-I.jsonl"),
                               args.duration)
    except BoardError as exc:
        print(f"arssmc: error: {exc}", file=sys.stderr)
        return 1
