"""Stage four of the generator: write a complete PlatformIO project.

``generate(spec, out_dir, controller_kind=None, trajectory=None)`` runs the whole pipeline
``load_spec -> build_model -> render -> write`` and returns what it wrote. The project gets

- the rendered files (:func:`arssmc_codegen.render.render`),
- ``src/protocol_messages.h``, generated from ``firmware/protocol.toml`` by
  :func:`arssmc_codegen.protocol_codegen.render_protocol_header`,
- the runtime library copied from ``firmware/`` into ``lib/arssmc_rt/`` (``library.json``,
  ``include/``, ``src/``), replaced as a whole so no stale runtime file survives.

Files are written as UTF-8 with ``\\n`` line ends, in sorted order; a file whose bytes are
unchanged is not rewritten (its mtime stays, so PlatformIO does not rebuild it). Other files
in ``out_dir`` (``.pio/`` build output, a user's notes) are left alone.
"""

from __future__ import annotations

import hashlib
import shutil
from dataclasses import dataclass
from pathlib import Path

from arssmc.spec import Spec, load_spec

from .model import PROTOCOL_TOML, RUNTIME_DIR, FirmwareModel, build_model, runtime_version
from .render import render

PROTOCOL_HEADER = "src/protocol_messages.h"
RUNTIME_DEST = "lib/arssmc_rt"
RUNTIME_PARTS = ("library.json", "include", "src")


@dataclass(frozen=True)
class GenerateResult:
    out_dir: Path
    model: FirmwareModel
    generated: tuple[str, ...]  # relative paths of the generated files
    runtime: tuple[str, ...]  # relative paths of the copied runtime files


def generated_files(model: FirmwareModel) -> dict[str, str]:
    """Every generated (not copied) file of the project: rendered files + protocol header."""
    from .protocol_codegen import RT_VERSION, render_protocol_header

    rt = runtime_version()
    if RT_VERSION != rt:
        raise RuntimeError(f"version lock: protocol_codegen writes for runtime {RT_VERSION}, "
                           f"firmware/ is runtime {rt}")
    files = render(model)
    files[PROTOCOL_HEADER] = render_protocol_header(PROTOCOL_TOML)
    return dict(sorted(files.items()))


def runtime_files(runtime_dir: Path = RUNTIME_DIR) -> dict[str, Path]:
    """``{path under lib/arssmc_rt/: source file}`` of the runtime library, sorted."""
    out: dict[str, Path] = {}
    for part in RUNTIME_PARTS:
        src = runtime_dir / part
        if src.is_file():
            out[part] = src
        elif src.is_dir():
            for f in sorted(src.rglob("*")):
                if f.is_file() and "__pycache__" not in f.parts:
                    out[f.relative_to(runtime_dir).as_posix()] = f
    if not any(k.startswith("include/") for k in out) or not any(k.startswith("src/") for k in out):
        raise RuntimeError(f"runtime in {runtime_dir} is incomplete: expected include/ and src/")
    return dict(sorted(out.items()))


def runtime_digest(runtime_dir: Path = RUNTIME_DIR) -> dict[str, str]:
    """``{lib/arssmc_rt/...: sha256}`` of the runtime files a project gets."""
    return {f"{RUNTIME_DEST}/{rel}": hashlib.sha256(src.read_bytes()).hexdigest()
            for rel, src in runtime_files(runtime_dir).items()}


def _write_if_changed(path: Path, data: bytes) -> None:
    if path.is_file() and path.read_bytes() == data:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)


def write(files: dict[str, str], out_dir: str | Path, runtime_dir: Path = RUNTIME_DIR) -> tuple[str, ...]:
    """Write ``files`` (relative path -> text) and the runtime copy under ``out_dir``.

    Returns the runtime paths written (relative to ``out_dir``)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for rel in sorted(files):
        if rel.startswith("/") or ".." in Path(rel).parts:
            raise ValueError(f"refusing to write outside the project: {rel!r}")
        _write_if_changed(out / rel, files[rel].encode("utf-8"))
    dest = out / RUNTIME_DEST
    sources = runtime_files(runtime_dir)
    wanted = {dest / rel for rel in sources}
    if dest.exists():  # drop runtime files that are gone from firmware/
        for f in sorted(dest.rglob("*"), reverse=True):
            if f.is_file() and f not in wanted:
                f.unlink()
            elif f.is_dir() and not any(f.iterdir()):
                f.rmdir()
    for rel, src in sources.items():
        _write_if_changed(dest / rel, src.read_bytes())
        shutil.copymode(src, dest / rel)
    return tuple(f"{RUNTIME_DEST}/{rel}" for rel in sources)


def generate(spec: Spec | str | Path, out_dir: str | Path, controller_kind: str | None = None,
             trajectory=None) -> GenerateResult:
    """The whole pipeline: spec (a :class:`Spec` or a TOML path) -> project in ``out_dir``."""
    if not isinstance(spec, Spec):
        spec = load_spec(spec)
    model = build_model(spec, controller_kind, trajectory)
    files = generated_files(model)
    runtime = write(files, out_dir)
    return GenerateResult(out_dir=Path(out_dir), model=model, generated=tuple(files), runtime=runtime)
