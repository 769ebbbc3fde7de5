"""The generator's commands for the ``arssmc`` CLI: ``generate``, ``build``, ``flash``.

``add_commands(subparsers)`` registers them on an :mod:`argparse` sub-parser set; each sets
``func(args) -> int`` (exit status). ``python -m arssmc_codegen`` runs them stand-alone.

    arssmc generate --spec S --out DIR [--controller K] [--trajectory I|II|FILE]
    arssmc build DIR [--env megaADK|host]
    arssmc flash DIR --port P

Errors the user can fix (a bad spec field, a failed build, no port) print one clear message
to stderr and return a non-zero status instead of a traceback.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from arssmc.errors import SpecError
from arssmc.spec import CONTROLLER_KINDS

FLASH_LIMIT_BYTES = 253_952  # Mega ADK: 256 KiB minus the 8 KiB bootloader
RAM_LIMIT_BYTES = 8_192
ENVS = ("megaADK", "host")


def _err(msg: str) -> int:
    print(f"arssmc: error: {msg}", file=sys.stderr)
    return 2


def usage_line(flash_bytes: int, ram_bytes: int, flash_max: int | None = FLASH_LIMIT_BYTES,
               ram_max: int | None = RAM_LIMIT_BYTES) -> str:
    """``flash 12345 / 253952 B (4.9 %), RAM 1234 / 8192 B (15.1 %)``."""
    fm = flash_max or FLASH_LIMIT_BYTES
    rm = ram_max or RAM_LIMIT_BYTES
    return (f"flash {flash_bytes} / {fm} B ({100.0 * flash_bytes / fm:.1f} %), "
            f"RAM {ram_bytes} / {rm} B ({100.0 * ram_bytes / rm:.1f} %)")


def cmd_generate(args: argparse.Namespace) -> int:
    from .generate import generate

    from arssmc.spec import load_spec
    from arssmc.trajcheck import warn_infeasible

    from .model import resolve_trajectory

    try:
        spec = load_spec(args.spec)
        if warn_infeasible(spec, [resolve_trajectory(spec, args.trajectory)], args.strict):
            return 2
        res = generate(spec, args.out, args.controller, args.trajectory)
    except SpecError as exc:
        return _err(str(exc))
    m = res.model
    print(f"generated {m.controller_macro} firmware for spec {m.spec_name!r} (sha256 "
          f"{m.spec_sha256[:16]}...), trajectory {m.trajectory_name}, {m.rate_hz} Hz, "
          f"{m.baud} baud")
    print(f"  {len(res.generated)} generated files + runtime ({len(res.runtime)} files) in {res.out_dir}")
    print(f"  next: arssmc build {res.out_dir}")
    return 0


def _no_project(project: Path) -> int:
    return _err(f"{project} has no platformio.ini: run `arssmc generate --out {project}` first")


def cmd_build(args: argparse.Namespace) -> int:
    from . import pio

    project = Path(args.dir)
    if not (project / "platformio.ini").is_file():
        return _no_project(project)
    try:
        res = pio.build(project, args.env)
    except pio.PioError as exc:
        return _err(str(exc))
    print(f"built {res.elf_path}")
    if args.env == "megaADK":
        print(usage_line(res.flash_bytes, res.ram_bytes, res.flash_max, res.ram_max))
    else:
        print(f"host program: {res.flash_bytes} B code, {res.ram_bytes} B static data "
              f"(run it with --port PTY)")
    return 0


def cmd_flash(args: argparse.Namespace) -> int:
    from . import pio

    if not args.port:
        return _err("flash needs --port PORT (the board's serial device, e.g. /dev/ttyACM0; "
                    "list them with `pio device list`)")
    project = Path(args.dir)
    if not (project / "platformio.ini").is_file():
        return _no_project(project)
    try:
        log = pio.flash(project, args.port)
    except pio.PioError as exc:
        return _err(str(exc))
    print(log.rstrip().splitlines()[-1] if log.strip() else f"uploaded to {args.port}")
    return 0


def add_commands(subparsers) -> None:
    """Register ``generate``, ``build`` and ``flash`` on ``subparsers``."""
    p = subparsers.add_parser("generate", help="write the PlatformIO project of a spec",
                              description="spec -> model -> render -> write: a complete "
                                          "PlatformIO project for the Arduino Mega ADK")
    p.add_argument("--spec", required=True, help="the spec TOML (e.g. profiles/paper.toml)")
    p.add_argument("--out", required=True, help="project directory to write")
    p.add_argument("--controller", choices=CONTROLLER_KINDS, default=None,
                   help="controller kind (default: the spec's controller.kind)")
    p.add_argument("--trajectory", default=None,
                   help="I, II or a trajectory TOML file (default: the spec's experiment.trajectory)")
    p.add_argument("--strict", action="store_true",
                   help="an infeasible reference (arssmc trajectory check) is an error (exit 2), not a warning")
    p.set_defaults(func=cmd_generate)

    p = subparsers.add_parser("build", help="build a generated project with PlatformIO",
                              description="pio run (offline through the project-local core); "
                                          "prints flash and RAM use")
    p.add_argument("dir", help="the generated project directory")
    p.add_argument("--env", choices=ENVS, default="megaADK",
                   help="megaADK (the board, default) or host (the native build)")
    p.set_defaults(func=cmd_build)

    p = subparsers.add_parser("flash", help="upload a generated project to a board",
                              description="build and upload through PlatformIO (avrdude, wiring)")
    p.add_argument("dir", help="the generated project directory")
    p.add_argument("--port", default=None, help="the board's serial port, e.g. /dev/ttyACM0")
    p.set_defaults(func=cmd_flash)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m arssmc_codegen",
                                     description="arssmc firmware generator")
    sub = parser.add_subparsers(dest="command", required=True)
    add_commands(sub)
    args = parser.parse_args(argv)
    return args.func(args)
