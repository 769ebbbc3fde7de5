"""Build and flash generated PlatformIO projects, offline, with the standard ``platformio.ini``.

The generated ``platformio.ini`` is the one online users want and stays untouched::

    [env:megaADK]
    platform = atmelavr
    board = megaADK
    framework = arduino

    [env:host]
    platform = native

Without registry access PlatformIO cannot fetch ``atmelavr``, ``native``, their
toolchain/framework packages, nor its own SCons package ``tool-scons``. This
module seeds a *project-local* PlatformIO core directory (default
``<checkout>/.pio-core``, or ``~/.cache/arssmc/pio-core`` installed from a wheel:
:func:`arssmc.core.resources.pio_core_dir`) with

* the stand-in dev-platforms ``atmelavr`` and ``native`` of ``codegen/pio_standin/``
  (system avr-gcc + Debian's Arduino AVR core; host gcc/g++), and
* ``tool-scons``, made from the SCons release installed from PyPI,

each with the ``.piopm`` metadata PlatformIO's package manager looks for, and
runs ``pio`` with ``PLATFORMIO_CORE_DIR`` pointing there (see
:func:`pio_environment`).

Our environment is set **only** for the ``pio`` processes started here (and by
whoever exports :func:`pio_environment` after :func:`seed_core`). Nothing is
written into the project or into ``~/.platformio``: a user with normal registry
access runs plain ``pio run`` in the same project and gets PlatformIO's real
``atmelavr``/``native`` platforms from the registry. Do not pin a platform
version in the ini (``platform = atmelavr@~5.0``): a pin the stand-in does not
satisfy sends PlatformIO back to the registry.

Usage::

    from arssmc_codegen import pio
    result = pio.build(project_dir)                 # env "megaADK"
    print(result.flash_bytes, result.ram_bytes)
    pio.build(project_dir, env_name="host")         # .pio/build/host/program
    pio.flash(project_dir, port="/dev/ttyACM0")

    python -m arssmc_codegen.pio seed [--core-dir DIR]
    python -m arssmc_codegen.pio build PROJECT_DIR [-e ENV]
    python -m arssmc_codegen.pio flash PROJECT_DIR --port /dev/ttyACM0
    eval "$(python -m arssmc_codegen.pio env)"      # then plain `pio run` uses .pio-core
"""

from __future__ import annotations

import argparse
import configparser
import contextlib
import dataclasses
import fcntl
import hashlib
import importlib.util
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from typing import Iterator, Mapping, Sequence

from arssmc.core import elf, resources
from arssmc.core.elf import ElfError

_PACKAGE_DIR = Path(__file__).resolve().parent
STANDIN_DIR = resources.standin_dir()
DEFAULT_CORE_DIR = resources.pio_core_dir()
STANDIN_PLATFORMS = ("atmelavr", "native")
DEFAULT_ENV = "megaADK"

_STAMP_NAME = ".arssmc-seed.json"
_LOCK_NAME = ".arssmc-seed.lock"
_LOG_TAIL_LINES = 40


class PioError(RuntimeError):
    """Base class of the errors raised by this module."""


class SeedError(PioError):
    """The project-local PlatformIO core could not be prepared."""


class BuildError(PioError):
    """``pio run`` failed; ``log`` holds its whole output, the message its tail."""

    def __init__(self, message: str, log: str = "") -> None:
        super().__init__(message)
        self.log = log


class FlashError(PioError):
    """Uploading failed, or no usable serial port was given (``--port``)."""

    def __init__(self, message: str, log: str = "") -> None:
        super().__init__(message)
        self.log = log


@dataclasses.dataclass(frozen=True)
class BuildResult:
    """Outcome of :func:`build`.

    ``flash_bytes`` is .text + .data (what is programmed), ``ram_bytes`` is
    .data + .bss (+ .noinit) (static RAM), both read from the ELF's section
    headers. ``flash_max``/``ram_max`` come from the board manifest
    (``upload.maximum_size``/``upload.maximum_ram_size``), ``None`` for the host.
    """

    elf_path: Path
    flash_bytes: int
    ram_bytes: int
    flash_max: int | None
    ram_max: int | None
    log: str


# --------------------------------------------------------------------------- environment


def pio_environment(core_dir: Path | str | None = None) -> dict[str, str]:
    """Environment variables that make ``pio`` use the seeded core and stay offline.

    Only these variables are returned (merge them into ``os.environ`` yourself).
    """
    core = Path(core_dir) if core_dir is not None else DEFAULT_CORE_DIR
    return {
        "PLATFORMIO_CORE_DIR": str(Path(core).resolve()),
        "PLATFORMIO_DISABLE_UPGRADE_CHECK": "true",
        "PLATFORMIO_SETTING_ENABLE_TELEMETRY": "No",
        "PLATFORMIO_SETTING_CHECK_PLATFORMIO_INTERVAL": "36500",
        "PLATFORMIO_SETTING_CHECK_PRUNE_SYSTEM_THRESHOLD": "1048576",
        "PLATFORMIO_SETTING_ENABLE_CACHE": "No",
        "PLATFORMIO_SETTING_DISABLE_UDEV_RULES_CHECK": "Yes",
        "PLATFORMIO_DISABLE_PROGRESSBAR": "true",
        "PLATFORMIO_NO_ANSI": "true",
    }


def pio_executable() -> list[str]:
    """The ``pio`` of this Python (the venv's), as an argv prefix."""
    exe = Path(sys.executable).parent / "pio"
    if exe.is_file():
        return [str(exe)]
    return [sys.executable, "-m", "platformio"]


# --------------------------------------------------------------------------- seeding


def _scons_source() -> tuple[Path, str]:
    spec = importlib.util.find_spec("SCons")
    if spec is None or not spec.origin:
        raise SeedError(
            "SCons is not installed in %s; install it from PyPI "
            "(pip install 'scons==%s'), it becomes PlatformIO's tool-scons package"
            % (sys.executable, _wanted_scons_hint())
        )
    pkg_dir = Path(spec.origin).parent
    text = (pkg_dir / "__init__.py").read_text(encoding="utf8")
    match = re.search(r"^__version__\s*=\s*['\"]([^'\"]+)['\"]", text, re.M)
    if not match:
        raise SeedError("cannot read the SCons version from %s" % (pkg_dir / "__init__.py"))
    return pkg_dir, match.group(1)


def _tool_scons_version(scons_version: str) -> str:
    """PlatformIO's label for an SCons release: 4.11.1 -> 4.41101.0."""
    parts = [int(p) for p in re.findall(r"\d+", scons_version)[:3]]
    while len(parts) < 3:
        parts.append(0)
    major, minor, patch = parts
    return "%d.%d.0" % (major, major * 10000 + minor * 100 + patch)


def _core_requirement() -> str | None:
    try:
        from platformio.dependencies import get_core_dependencies  # noqa: PLC0415
    except ImportError:  # very old/new core layout: do not block on it
        return None
    return get_core_dependencies().get("tool-scons")


def _wanted_scons_hint() -> str:
    req = _core_requirement() or "~4.41101.0"
    match = re.search(r"(\d+)\.(\d+)", req)
    if not match:
        return "4.11.1"
    major, packed = int(match.group(1)), int(match.group(2))
    rest = packed - major * 10000
    return "%d.%d.*" % (major, rest // 100)


def _check_scons_version(tool_version: str, scons_version: str) -> None:
    requirement = _core_requirement()
    if not requirement:
        return
    import semantic_version  # noqa: PLC0415  (a PlatformIO dependency)

    if semantic_version.Version(tool_version) not in semantic_version.SimpleSpec(requirement):
        raise SeedError(
            "PlatformIO wants tool-scons %s but the installed SCons %s would be tool-scons %s; "
            "install the matching release: pip install 'scons==%s'"
            % (requirement, scons_version, tool_version, _wanted_scons_hint())
        )


def _iter_files(root: Path) -> Iterator[Path]:
    for path in sorted(root.rglob("*")):
        if path.is_file() and "__pycache__" not in path.parts and path.suffix != ".pyc":
            yield path


def _fingerprint(scons_dir: Path, scons_version: str) -> str:
    digest = hashlib.sha256()
    for path in _iter_files(STANDIN_DIR):
        digest.update(str(path.relative_to(STANDIN_DIR)).encode())
        digest.update(b"\0")
        digest.update(path.read_bytes())
        digest.update(b"\0")
    digest.update(("scons=%s@%s\0" % (scons_version, scons_dir)).encode())
    digest.update(("platformio=%s\0" % _platformio_version()).encode())
    return digest.hexdigest()


def _platformio_version() -> str:
    try:
        from platformio import __version__  # noqa: PLC0415
    except ImportError:
        return "unknown"
    return str(__version__)


def _piopm(pkg_type: str, name: str, version: str) -> str:
    return json.dumps(
        {
            "type": pkg_type,
            "name": name,
            "version": version,
            "spec": {
                "owner": "platformio",
                "id": None,
                "name": name,
                "requirements": None,
                "uri": None,
            },
        },
        sort_keys=True,
    )


def _replace_dir(staging: Path, dest: Path) -> None:
    if dest.is_symlink() or dest.is_file():
        dest.unlink()
    elif dest.exists():
        shutil.rmtree(dest)
    staging.rename(dest)


def _install_platform(core: Path, name: str) -> None:
    src = STANDIN_DIR / name
    manifest = json.loads((src / "platform.json").read_text(encoding="utf8"))
    platforms = core / "platforms"
    platforms.mkdir(parents=True, exist_ok=True)
    staging = platforms / (".staging-" + name)
    if staging.exists():
        shutil.rmtree(staging)
    shutil.copytree(src, staging, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    (staging / ".piopm").write_text(
        _piopm("platform", manifest["name"], manifest["version"]), encoding="utf8"
    )
    _replace_dir(staging, platforms / name)


def _install_tool_scons(core: Path, scons_dir: Path, scons_version: str) -> None:
    tool_version = _tool_scons_version(scons_version)
    _check_scons_version(tool_version, scons_version)
    packages = core / "packages"
    packages.mkdir(parents=True, exist_ok=True)
    staging = packages / ".staging-tool-scons"
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir()
    shutil.copytree(
        scons_dir,
        staging / "scons-local" / "SCons",
        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"),
    )
    shutil.copy2(STANDIN_DIR / "tool-scons" / "scons.py", staging / "scons.py")
    package_json = {
        "name": "tool-scons",
        "version": tool_version,
        "description": "SCons %s (from PyPI), packaged for PlatformIO by arssmc" % scons_version,
        "keywords": ["build tools", "scons"],
        "homepage": "https://scons.org",
        "license": "MIT",
    }
    (staging / "package.json").write_text(
        json.dumps(package_json, indent=2, sort_keys=True) + "\n", encoding="utf8"
    )
    (staging / ".piopm").write_text(_piopm("tool", "tool-scons", tool_version), encoding="utf8")
    _replace_dir(staging, packages / "tool-scons")


def _write_appstate(core: Path) -> None:
    """Record the core version, so PlatformIO neither greets nor 'upgrades' (online)."""
    path = core / "appstate.json"
    state: dict = {}
    if path.is_file():
        with contextlib.suppress(ValueError, OSError):
            loaded = json.loads(path.read_text(encoding="utf8"))
            if isinstance(loaded, dict):
                state = loaded
    state["last_version"] = _platformio_version()
    path.write_text(json.dumps(state, sort_keys=True), encoding="utf8")


@contextlib.contextmanager
def _locked(core: Path) -> Iterator[None]:
    core.mkdir(parents=True, exist_ok=True)
    with open(core / _LOCK_NAME, "w", encoding="utf8") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def seed_core(core_dir: Path | str | None = None) -> None:
    """Install the stand-in platforms and ``tool-scons`` into ``core_dir``; idempotent.

    A stamp file records a fingerprint of ``codegen/pio_standin``, the SCons
    release and the PlatformIO version; when it matches, nothing is touched.
    Safe to call from parallel processes (file lock).
    """
    core = Path(core_dir) if core_dir is not None else DEFAULT_CORE_DIR
    core = core.resolve()
    for name in STANDIN_PLATFORMS + ("tool-scons",):
        if not (STANDIN_DIR / name).is_dir():
            raise SeedError("stand-in folder %s is missing" % (STANDIN_DIR / name))
    scons_dir, scons_version = _scons_source()
    fingerprint = _fingerprint(scons_dir, scons_version)
    stamp = core / _STAMP_NAME
    expected = [core / "platforms" / n / ".piopm" for n in STANDIN_PLATFORMS]
    expected.append(core / "packages" / "tool-scons" / ".piopm")

    def _up_to_date() -> bool:
        if not stamp.is_file() or not all(p.is_file() for p in expected):
            return False
        with contextlib.suppress(ValueError, OSError):
            return json.loads(stamp.read_text(encoding="utf8")).get("fingerprint") == fingerprint
        return False

    if _up_to_date():
        return
    with _locked(core):
        if _up_to_date():
            return
        stamp.unlink(missing_ok=True)
        for name in STANDIN_PLATFORMS:
            _install_platform(core, name)
        _install_tool_scons(core, scons_dir, scons_version)
        _write_appstate(core)
        stamp.write_text(
            json.dumps({"fingerprint": fingerprint, "scons": scons_version}, sort_keys=True),
            encoding="utf8",
        )


# --------------------------------------------------------------------------- project facts


def _read_env_options(project_dir: Path, env_name: str) -> dict[str, str]:
    """The options of ``[env:NAME]`` (with ``[env]`` defaults); no interpolation."""
    parser = configparser.ConfigParser(interpolation=None, strict=False)
    ini = project_dir / "platformio.ini"
    try:
        parser.read(ini, encoding="utf8")
    except configparser.Error:
        return {}
    options: dict[str, str] = {}
    for section in ("env", "env:" + env_name):
        if parser.has_section(section):
            options.update({k: v.strip() for k, v in parser.items(section)})
    return options


def _board_limits(
    project_dir: Path, core: Path, platform: str, board: str, options: Mapping[str, str]
) -> tuple[int | None, int | None]:
    if not board:
        return None, None
    manifest = None
    for candidate in (
        project_dir / "boards" / (board + ".json"),
        core / "boards" / (board + ".json"),
        core / "platforms" / platform / "boards" / (board + ".json"),
        STANDIN_DIR / platform / "boards" / (board + ".json"),
    ):
        if candidate.is_file():
            manifest = json.loads(candidate.read_text(encoding="utf8"))
            break
    upload = (manifest or {}).get("upload", {})

    def _limit(key: str) -> int | None:
        override = options.get("board_upload." + key)
        value = override if override else upload.get(key)
        try:
            return int(value) if value is not None else None
        except (TypeError, ValueError):
            return None

    return _limit("maximum_size"), _limit("maximum_ram_size")


def elf_memory_usage(elf_path: Path | str) -> tuple[int, int]:
    """(flash_bytes, ram_bytes) of an ELF file (:func:`arssmc.core.elf.memory_usage`)."""
    try:
        return elf.memory_usage(elf_path)
    except ElfError as exc:
        raise PioError(str(exc)) from None


# --------------------------------------------------------------------------- build / flash


def _tail(log: str, lines: int = _LOG_TAIL_LINES) -> str:
    return "\n".join(log.rstrip().splitlines()[-lines:])


def _run_pio(
    args: Sequence[str], core: Path, timeout_s: float | None
) -> subprocess.CompletedProcess[str]:
    """Run ``pio`` in its own process group; on timeout the whole group is killed
    (SCons, the compilers, avrdude), then ``TimeoutExpired`` carries the output so far."""
    env = dict(os.environ)
    env.update(pio_environment(core))
    proc = subprocess.Popen(
        list(args),
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        errors="replace",
        start_new_session=True,
    )
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired as exc:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        raise subprocess.TimeoutExpired(args, exc.timeout, output=out) from None
    except BaseException:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        raise
    return subprocess.CompletedProcess(list(args), proc.returncode, out, None)


def build_command(project_dir: Path | str, env_name: str = DEFAULT_ENV) -> list[str]:
    """``pio run -d DIR -e ENV`` with this Python's ``pio``."""
    return pio_executable() + ["run", "-d", str(project_dir), "-e", env_name]


def build(
    project_dir: Path | str,
    env_name: str = DEFAULT_ENV,
    *,
    core_dir: Path | str | None = None,
    timeout_s: float | None = 600.0,
) -> BuildResult:
    """Seed the core if needed, run ``pio run -d DIR -e ENV`` offline, report the sizes.

    Raises :class:`BuildError` (message = tail of the log) when ``pio`` fails or
    produces no program.
    """
    project = Path(project_dir).resolve()
    core = (Path(core_dir) if core_dir is not None else DEFAULT_CORE_DIR).resolve()
    if not (project / "platformio.ini").is_file():
        raise BuildError("%s has no platformio.ini" % project)
    seed_core(core)
    cmd = build_command(project, env_name)
    try:
        proc = _run_pio(cmd, core, timeout_s)
    except subprocess.TimeoutExpired as exc:
        log = exc.output or ""
        if isinstance(log, bytes):
            log = log.decode("utf8", "replace")
        raise BuildError(
            "pio run -e %s timed out after %s s:\n%s" % (env_name, timeout_s, _tail(log)), log
        ) from exc
    log = proc.stdout
    if proc.returncode != 0:
        raise BuildError(
            "pio run -e %s failed (exit %d) in %s:\n%s"
            % (env_name, proc.returncode, project, _tail(log)),
            log,
        )
    options = _read_env_options(project, env_name)
    build_dir = project / ".pio" / "build" / env_name
    candidates = [build_dir / "firmware.elf", build_dir / "program"]
    elf = next((p for p in candidates if p.is_file()), None)
    if elf is None:
        raise BuildError(
            "pio run -e %s succeeded but left no firmware.elf/program in %s:\n%s"
            % (env_name, build_dir, _tail(log)),
            log,
        )
    flash_bytes, ram_bytes = elf_memory_usage(elf)
    flash_max, ram_max = _board_limits(
        project, core, options.get("platform", ""), options.get("board", ""), options
    )
    return BuildResult(
        elf_path=elf,
        flash_bytes=flash_bytes,
        ram_bytes=ram_bytes,
        flash_max=flash_max,
        ram_max=ram_max,
        log=log,
    )


def _require_port_name(port: str | os.PathLike | None) -> str:
    if port is None or not str(port).strip():
        raise FlashError(
            "no serial port given: pass --port with the board's device, e.g. "
            "--port /dev/ttyACM0"
        )
    return str(port).strip()


def flash_command(
    project_dir: Path | str, port: str | os.PathLike, env_name: str = DEFAULT_ENV
) -> list[str]:
    """``pio run -d DIR -e ENV -t upload --upload-port PORT`` (argv list)."""
    port_name = _require_port_name(port)
    return pio_executable() + [
        "run",
        "-d",
        str(project_dir),
        "-e",
        env_name,
        "-t",
        "upload",
        "--upload-port",
        port_name,
    ]


def flash(
    project_dir: Path | str,
    port: str | os.PathLike | None,
    env_name: str = DEFAULT_ENV,
    *,
    core_dir: Path | str | None = None,
    timeout_s: float | None = 300.0,
) -> str:
    """Build (if needed) and upload with avrdude through the bootloader; returns the log.

    Raises :class:`FlashError` if ``port`` is missing/empty or does not exist,
    or when the upload fails.
    """
    port_name = _require_port_name(port)
    if not os.path.exists(port_name):
        raise FlashError(
            "serial port %s does not exist: pass --port with the board's device "
            "(see `pio device list`)" % port_name
        )
    project = Path(project_dir).resolve()
    core = (Path(core_dir) if core_dir is not None else DEFAULT_CORE_DIR).resolve()
    seed_core(core)
    try:
        proc = _run_pio(flash_command(project, port_name, env_name), core, timeout_s)
    except subprocess.TimeoutExpired as exc:
        log = exc.output or ""
        raise FlashError(
            "upload to %s timed out after %s s:\n%s" % (port_name, timeout_s, _tail(log)), log
        ) from exc
    if proc.returncode != 0:
        raise FlashError(
            "upload to %s failed (exit %d):\n%s" % (port_name, proc.returncode, _tail(proc.stdout)),
            proc.stdout,
        )
    return proc.stdout


# --------------------------------------------------------------------------- CLI


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m arssmc_codegen.pio",
        description="Offline PlatformIO helper: seed the project-local core, build, flash.",
    )
    parser.add_argument(
        "--core-dir", type=Path, default=None, help="PlatformIO core dir (default: <repo>/.pio-core)"
    )
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("seed", help="install the stand-in platforms and tool-scons (idempotent)")
    sub.add_parser("env", help="print `export` lines for a shell (after seeding)")
    p_build = sub.add_parser("build", help="pio run for one environment, print the sizes")
    p_build.add_argument("project_dir", type=Path)
    p_build.add_argument("-e", "--env", default=DEFAULT_ENV)
    p_flash = sub.add_parser("flash", help="build and upload through the bootloader")
    p_flash.add_argument("project_dir", type=Path)
    p_flash.add_argument("--port", default=None, help="serial device, e.g. /dev/ttyACM0")
    p_flash.add_argument("-e", "--env", default=DEFAULT_ENV)
    args = parser.parse_args(argv)

    try:
        if args.command == "seed":
            seed_core(args.core_dir)
            print("PlatformIO core ready: %s" % (args.core_dir or DEFAULT_CORE_DIR).resolve())
        elif args.command == "env":
            seed_core(args.core_dir)
            for key, value in sorted(pio_environment(args.core_dir).items()):
                print("export %s=%s" % (key, shlex.quote(value)))
        elif args.command == "build":
            result = build(args.project_dir, args.env, core_dir=args.core_dir)
            limits = ""
            if result.flash_max and result.ram_max:
                limits = " (of %d / %d B)" % (result.flash_max, result.ram_max)
            print(
                "%s: flash %d B, RAM %d B%s"
                % (result.elf_path, result.flash_bytes, result.ram_bytes, limits)
            )
        elif args.command == "flash":
            print(flash(args.project_dir, args.port, args.env, core_dir=args.core_dir), end="")
    except PioError as exc:
        print("arssmc: error: %s" % exc, file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
