"""Golden snapshot of the project generated for profiles/paper.toml.

``tests/golden/paper/`` holds every *generated* file (byte for byte) and ``RUNTIME.sha256``, the
sha256 of each runtime file the project gets in ``lib/arssmc_rt/`` (the runtime is copied, not
generated, so only its hashes are kept). Any change to the generator, the templates, the
protocol or the runtime shows up here as a reviewable diff.

After an intended change, update the snapshot and review it with git::

    ARSSMC_UPDATE_GOLDEN=1 .venv/bin/python -m pytest tests/test_golden.py
    git diff tests/golden/
"""

from __future__ import annotations

import difflib
import os
import shutil
from pathlib import Path

import pytest

from arssmc.core.spec import load_spec
from arssmc_codegen.generate import generated_files, runtime_digest
from arssmc_codegen.model import build_model

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "profiles" / "paper.toml"
GOLDEN = Path(__file__).resolve().parent / "golden" / "paper"
RUNTIME_LIST = "RUNTIME.sha256"
UPDATE = os.environ.get("ARSSMC_UPDATE_GOLDEN") == "1"
HOW = "if the change is intended: ARSSMC_UPDATE_GOLDEN=1 pytest tests/test_golden.py, then review `git diff tests/golden/`"


def _current() -> dict[str, str]:
    files = generated_files(build_model(load_spec(PAPER)))
    files[RUNTIME_LIST] = "".join(f"{sha}  {path}\n" for path, sha in sorted(runtime_digest().items()))
    return files


def _stored() -> dict[str, str]:
    if not GOLDEN.is_dir():
        return {}
    return {p.relative_to(GOLDEN).as_posix(): p.read_text(encoding="utf-8")
            for p in sorted(GOLDEN.rglob("*")) if p.is_file()}


def _write(files: dict[str, str]) -> None:
    if GOLDEN.exists():
        shutil.rmtree(GOLDEN)
    for rel, text in files.items():
        path = GOLDEN / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(text.encode("utf-8"))


def test_paper_project_matches_the_golden_snapshot():
    now = _current()
    if UPDATE:
        _write(now)
        return
    old = _stored()
    if not old:
        pytest.fail(f"no golden snapshot in {GOLDEN}; {HOW}")
    problems = []
    for rel in sorted(set(old) | set(now)):
        if rel not in now:
            problems.append(f"--- {rel}: in the snapshot but no longer generated")
        elif rel not in old:
            problems.append(f"+++ {rel}: generated but not in the snapshot")
        elif old[rel] != now[rel]:
            diff = list(difflib.unified_diff(old[rel].splitlines(), now[rel].splitlines(),
                                             f"golden/paper/{rel}", f"generated/{rel}", n=2, lineterm=""))
            shown = diff[:60] + ([f"... {len(diff) - 60} more diff lines"] if len(diff) > 60 else [])
            problems.append("\n".join(shown))
    if problems:
        pytest.fail(f"generated project for profiles/paper.toml differs from {GOLDEN} "
                    f"({len(problems)} file(s)); {HOW}\n\n" + "\n\n".join(problems), pytrace=False)


def test_snapshot_holds_no_runtime_copy():
    """The snapshot keeps hashes of lib/arssmc_rt/, never the files."""
    stored = _stored()
    assert stored, f"no golden snapshot in {GOLDEN}; {HOW}"
    assert not any(rel.startswith("lib/") for rel in stored)
    assert RUNTIME_LIST in stored and "lib/arssmc_rt/include/arssmc_rt.h" in stored[RUNTIME_LIST]
