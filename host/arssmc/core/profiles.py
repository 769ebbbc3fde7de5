"""The shipped profiles and how a ``--spec`` argument names a spec file.

Every command takes a path or the name of a shipped profile (``mega-adk`` ->
``profiles/mega-adk.toml`` inside the package).
"""

from __future__ import annotations

from pathlib import Path

PROFILE_DIR = Path(__file__).resolve().parents[1] / "profiles"


def profile_names() -> list[str]:
    """The shipped profiles, by the names every command's ``--spec`` takes."""
    return sorted(p.stem for p in PROFILE_DIR.glob("*.toml"))


def resolve_spec_path(text: str | Path) -> Path:
    """``text`` as a path, or the shipped profile of that name (``paper`` -> profiles/paper.toml)."""
    path = Path(text)
    if not path.exists() and path.suffix == "" and (PROFILE_DIR / f"{path}.toml").is_file():
        return PROFILE_DIR / f"{path}.toml"
    return path
