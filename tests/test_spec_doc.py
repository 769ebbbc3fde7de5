"""docs/spec.md is the current rendering of the validation code's schema."""

from pathlib import Path

import pytest

from arssmc.core import spec_doc
from arssmc.core.errors import SpecError
from arssmc.core.spec import parse_spec

DOC = Path(__file__).resolve().parents[1] / "docs" / "spec.md"


def test_docs_spec_md_is_the_current_rendering():
    assert DOC.read_text() == spec_doc.render(), (
        "docs/spec.md is stale: python -m arssmc.core.spec_doc > docs/spec.md")


def test_every_field_read_by_the_validation_is_described():
    fields = spec_doc.collect_fields()
    assert set(fields) == set(spec_doc.DESCRIPTIONS)
    assert len(fields) >= 60


def test_a_field_added_without_a_description_fails_the_rendering(monkeypatch):
    trimmed = dict(spec_doc.DESCRIPTIONS)
    del trimmed["controller.rate_hz"]
    monkeypatch.setattr(spec_doc, "DESCRIPTIONS", trimmed)
    with pytest.raises(ValueError, match=r"undescribed \['controller.rate_hz'\]"):
        spec_doc.render()


def test_the_recorded_schema_matches_what_validation_enforces():
    """The constraint and default the reference prints are the ones the parser applies."""
    fields = spec_doc.collect_fields()
    baud = fields["board.baud"][0]
    assert (baud.kind, baud.constraint, baud.default) == ("integer", ">= 300, <= 2000000", 115200)
    doc = spec_doc._example_documents()[0]
    doc.setdefault("board", {})["baud"] = 2_000_001
    with pytest.raises(SpecError, match=r"board\.baud: expected an integer <= 2000000"):
        parse_spec(doc)
