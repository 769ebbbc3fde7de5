"""The generator's templates hold only what depends on the spec.

Static C++ lives in the firmware runtime (``firmware/``, copied into every project as
``lib/arssmc_rt``); a template keeps the model's fields and what loops over them. The measure:
no stretch of more than ``MAX_STATIC_LINES`` lines of a template without a jinja expression or
statement.
"""

from __future__ import annotations

from pathlib import Path

import pytest

TEMPLATES = sorted((Path(__file__).resolve().parents[1] / "codegen" / "arssmc_codegen" / "templates").glob("*.j2"))
MAX_STATIC_LINES = 40


def longest_static_run(text: str) -> tuple[int, int]:
    """(length, first line number) of the longest run of lines without ``{{`` or ``{%``."""
    best, best_start, run, start = 0, 1, 0, 1
    for number, line in enumerate(text.splitlines(), start=1):
        if "{{" in line or "{%" in line:
            run, start = 0, number + 1
            continue
        run += 1
        if run > best:
            best, best_start = run, start
    return best, best_start


def test_the_measure_finds_a_static_stretch():
    text = "{{ a }}\n" + "static line\n" * 5 + "{% if b %}\nx\n{% endif %}\n"
    assert longest_static_run(text) == (5, 2)


def test_there_are_templates():
    assert len(TEMPLATES) >= 8


@pytest.mark.parametrize("template", TEMPLATES, ids=lambda p: p.name)
def test_no_template_holds_more_than_40_static_lines(template):
    length, start = longest_static_run(template.read_text())
    assert length <= MAX_STATIC_LINES, (
        f"{template.name}: {length} lines from line {start} use no model field; "
        "move static code into firmware/ and configure it from a generated header")
