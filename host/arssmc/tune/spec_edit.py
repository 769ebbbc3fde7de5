"""The tuned spec file: the input spec's text with the tuned values edited in (tomlkit).

:func:`edit_toml_tables` sets keys of tables in the text of a TOML file, keeping everything
else (comments, layout, key order). :func:`tuned_spec_text` writes a tuning result with it:
the tuned gain values (and the target rate) replaced in place, comments kept, and a header
comment (lines starting with :data:`HEADER_PREFIX`) recording the command, the objective and
the final cost (no dates); the text is checked by loading it back.
"""

from __future__ import annotations

import tomllib
from typing import Any, Sequence

import tomlkit

from ..core.spec import parse_spec
from .problem import TuneProblem
from .search import TuneError

HEADER_PREFIX = "# tuned:"


def toml_value(v) -> Any:
    """A gain value as TOML writes it: floats (``inf`` for an open bound), lists for vectors."""
    if isinstance(v, (tuple, list)):
        return [toml_value(x) for x in v]
    return float(v)


def _toml_table(doc: tomlkit.TOMLDocument, name: str):
    """The table ``name`` (dotted) of ``doc``; :class:`TuneError` when the file has none."""
    t: Any = doc
    for part in name.split("."):
        t = t.get(part) if hasattr(t, "get") else None
        if t is None or not hasattr(t, "item"):
            raise TuneError("--spec", f"table [{name}] is not in the spec file; cannot put the "
                                      "tuned values there")
    return t


def edit_toml_tables(text: str, values: dict[str, dict[str, Any]],
                     comment_out: dict[str, tuple[set[str], str]] | None = None) -> str:
    """Set ``values[table][key]`` in the text of a TOML file, keeping everything else
    (comments, layout, key order; tomlkit).

    An existing key keeps its place, indentation and trailing comment; a missing key is added
    at the end of its table. ``comment_out[table] = (keys, reason)`` replaces those keys by a
    comment ``# key = value  # reason`` at the end of the table. A table the file does not
    have is a :class:`TuneError`.
    """
    doc = tomlkit.parse(text)
    for name, kv in values.items():
        t = _toml_table(doc, name)
        for key, v in kv.items():
            new = tomlkit.item(toml_value(v))
            if key in t:
                old = t.item(key).trivia
                new.trivia.indent, new.trivia.comment_ws, new.trivia.comment = old.indent, old.comment_ws, old.comment
            t[key] = new
    for name, (keys, reason) in (comment_out or {}).items():
        t = _toml_table(doc, name)
        for key in [k for k in t if k in keys]:
            old = " ".join(t.item(key).as_string().split())
            t.remove(key)
            t.add(tomlkit.comment(f"{key} = {old}  # {reason}"))
    return tomlkit.dumps(doc)


def tuned_spec_text(problem: TuneProblem, source_text: str, x: Sequence[float],
                    header: Sequence[str] = ()) -> str:
    """The input spec's text with the gains of ``x`` and the tuning rate, and ``header`` on top.

    Where the gains go: one trajectory with an override table -> that table; otherwise the
    base table ``[controller.<kind>]``, and the tuned keys of the chosen trajectories'
    override tables are commented out so that those trajectories run the tuned set. The text
    is checked by loading it: every chosen trajectory must get exactly the evaluated gains.
    """
    p = problem
    c = p.spec.controller
    kind = p.kind
    ov = c.overrides.get(kind, {})
    names = tuple(dict.fromkeys(f for f, _ in p.fields))
    tnames = [p.name(t) for t in p.trajectories]
    if len(tnames) == 1 and tnames[0] in ov:
        target = f"controller.{kind}.overrides.{tnames[0]}"
        comment = {}
    else:
        target = f"controller.{kind}"
        comment = {f"controller.{kind}.overrides.{t}": (set(names), f"tuned: superseded by [{target}]")
                   for t in tnames if t in ov}
    g = p.gains(x, p.trajectories[0])
    values = {target: {f: getattr(g, f) for f in names},
              "controller": {"rate_hz": c.rate_hz, "plant_rate_hz": c.plant_rate_hz}}
    body = [ln for ln in source_text.split("\n")]
    while body and body[0].startswith(HEADER_PREFIX):  # an earlier tune's header
        body.pop(0)
    text = edit_toml_tables("\n".join(body), values, comment)
    text = "".join(f"{HEADER_PREFIX} {h}\n" for h in header) + text
    check = parse_spec(tomllib.loads(text), source="<tuned>")
    for t in p.trajectories:
        got = check.controller.gains_for(kind, p.name(t))
        want = p.gains(x, t)
        if got != want:
            raise RuntimeError(f"tuned spec text does not reproduce the gains of trajectory {t}: "
                               f"{got} != {want}")
    if (check.controller.rate_hz, check.controller.plant_rate_hz) != (c.rate_hz, c.plant_rate_hz):
        raise RuntimeError("tuned spec text does not reproduce the tuning rate")
    return text
