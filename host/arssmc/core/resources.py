"""Where the package's files are, found with :mod:`importlib.resources`, and where it writes.

Resources (read-only, shipped in the wheel; in a source checkout they are the checkout's own
folders, mapped by ``pyproject.toml``):

- :func:`runtime_dir` -- the firmware runtime library (``firmware/``: include/, src/,
  library.json) and :func:`protocol_toml`, the serial protocol's description;
- :func:`standin_dir` -- the offline PlatformIO stand-in platforms and tool-scons;
- :func:`harness_source_dir` -- the simavr harness source (``*.c``, ``board.h``, ``Makefile``).

Writable places (:func:`state_dir`): in a source checkout its own folders (``build/``,
``.pio-core``, ``host/simavr_board/build``), as before; installed from a wheel,
``$ARSSMC_HOME`` or else ``~/.cache/arssmc``.
"""

from __future__ import annotations

import os
from functools import cache
from importlib import resources
from pathlib import Path


def _package_dir(package: str) -> Path:
    path = Path(str(resources.files(package)))
    if not path.is_dir():
        raise FileNotFoundError(f"arssmc resource package {package} is not a folder ({path}); "
                                f"expected an installed arssmc wheel or a source checkout")
    return path


def runtime_dir() -> Path:
    """The firmware runtime library (``include/``, ``src/``, ``library.json``)."""
    return _package_dir("arssmc_codegen.runtime")


def protocol_toml() -> Path:
    """The serial protocol's description, ``protocol.toml``."""
    return runtime_dir() / "protocol.toml"


def standin_dir() -> Path:
    """The offline PlatformIO stand-ins (``atmelavr``, ``native``, ``tool-scons``)."""
    return _package_dir("arssmc_codegen.pio_standin")


def harness_source_dir() -> Path:
    """The simavr harness source (``*.c``, ``board.h``, ``Makefile``)."""
    return _package_dir("arssmc.simavr_board")


@cache
def checkout_root() -> Path | None:
    """The source checkout this package runs from (an editable install), else ``None``."""
    root = Path(__file__).resolve().parents[3]
    if (root / "pyproject.toml").is_file() and (root / "host" / "arssmc" / "core" / "resources.py").is_file():
        return root
    return None


def state_dir() -> Path:
    """Root of what arssmc writes when it runs from an installed wheel: ``$ARSSMC_HOME``, or
    ``~/.cache/arssmc`` (``$XDG_CACHE_HOME/arssmc``)."""
    env = os.environ.get("ARSSMC_HOME")
    if env:
        return Path(env)
    cache_home = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(cache_home) / "arssmc"


def work_dir() -> Path:
    """Generated projects, run logs, timing builds: ``<checkout>/build`` or ``state_dir()/build``."""
    root = checkout_root()
    return (root / "build") if root is not None else state_dir() / "build"


def pio_core_dir() -> Path:
    """The project-local PlatformIO core: ``<checkout>/.pio-core`` or ``state_dir()/pio-core``."""
    root = checkout_root()
    return (root / ".pio-core") if root is not None else state_dir() / "pio-core"


def harness_build_dir() -> Path:
    """Where the simavr harness is built: beside its source in a checkout, else
    ``state_dir()/simavr_board``."""
    root = checkout_root()
    return harness_source_dir() / "build" if root is not None else state_dir() / "simavr_board"
