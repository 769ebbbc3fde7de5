"""Run documents (JSON schema ``arssmc.run/1``) and the paper's comparison tables.

- :func:`run_to_json` builds the run document of ``docs/design.md`` with a fixed key order;
  :func:`write_json` writes it (or any document) reproducibly: the same input gives the same
  bytes, non-finite floats become ``null``.
- :func:`paper_table` prints the layout of the paper's Tables 2/3 (trajectory I) and 5/6
  (trajectory II): tracking (ISE/IAE/ITAE per axis) and control (energy and total variation
  per wheel) per controller, plus the run's status. ``markdown=True`` gives the README form.
- :data:`PAPER` holds the published numbers; :func:`paper_comparison` puts ours beside them.

``results`` arguments map a controller kind (``"arssmc"``, ``"arsmc"``, ``"pid"``) to a pair
``(run, metrics)`` (a :class:`arssmc.core.sim.RunResult`-like object and its
:class:`arssmc.core.metrics.Metrics`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Mapping

from .core.metrics import AXES, Metrics
from .core.scenario import Disturbances
from .core.spec import Spec

RUN_SCHEMA = "arssmc.run/1"
COMPARE_SCHEMA = "arssmc.compare/1"
KIND_ORDER = ("arssmc", "arsmc", "pid")
LABELS = {"arssmc": "ARSSMC", "arsmc": "ARSMC", "pid": "PID"}
WHEELS = ("w1", "w2", "w3", "w4")

# ---------------------------------------------------------------------------- paper numbers
# Transcribed from the paper's Tables 2, 3 (trajectory I, 63 s) and 5, 6 (trajectory II).
# Energies are in V^2 s (the paper prints "(10^3) Nm"; the values here are multiplied out).
# The tables give no control energy or TV for PID. ARSMC wheel 4 TV of Table 3 is printed
# 16.9; every neighbouring entry is 150-170, so 169 is meant (docs/paper.md) and used here.
PAPER: dict[str, dict[str, dict[str, tuple[float, ...] | None]]] = {
    "I": {
        "arssmc": {"ise": (6.06e-6, 3.64e-6, 2.18e-6), "iae": (9.7e-3, 7.11e-3, 2.11e-3),
                   "itae": (0.28, 0.33, 0.13),
                   "energy_v2s": (2.97e3, 3.08e3, 2.94e3, 3.094e3),
                   "tv_v": (139.6, 141.95, 136.3, 146.2)},
        "arsmc": {"ise": (3.8e-4, 2.8e-4, 2.9e-4), "iae": (0.14, 0.123, 0.126),
                  "itae": (4.375, 4.1, 4.24),
                  "energy_v2s": (12.0e3, 12.96e3, 11.7e3, 12.4e3),
                  "tv_v": (157.5, 162.87, 154.7, 169.0)},  # wheel 4 printed as 16.9
        "pid": {"ise": (3.9e-2, 1.4e-2, 2.7e-2), "iae": (0.88, 0.71, 0.87),
                "itae": (27.8, 30.01, 37.96), "energy_v2s": None, "tv_v": None},
    },
    "II": {
        "arssmc": {"ise": (5.96e-6, 4.85e-6, 4.64e-6), "iae": (0.01, 0.013, 0.012),
                   "itae": (0.53, 1.05, 1.037),
                   "energy_v2s": (9.89e3, 9.7e3, 9.63e3, 9.9e3),
                   "tv_v": (816.19, 836.5, 772.1, 801.44)},
        "arsmc": {"ise": (6.0e-4, 5.9e-4, 5.9e-4), "iae": (0.45, 0.42, 0.41),
                  "itae": (15.26, 14.1, 14.79),
                  "energy_v2s": (18.3e3, 18.24e3, 17.2e3, 20.1e3),
                  "tv_v": (936.7, 972.8, 903.7, 921.8)},
        "pid": {"ise": (4.0e-2, 3.9e-2, 4.6e-2), "iae": (2.43, 2.7, 2.8),
                "itae": (87.45, 126.8, 128.4), "energy_v2s": None, "tv_v": None},
    },
}
PAPER_TABLE_NUMBERS = {"I": ("2", "3"), "II": ("5", "6")}
PAPER_NOTES = {
    "I": "paper: energies printed as (10^3) Nm are V^2 s; ARSMC wheel-4 TV of Table 3 printed 16.9, "
         "read as 169; no energy/TV given for PID",
    "II": "paper: energies printed as (10^3) Nm are V^2 s; no energy/TV given for PID",
}


# ---------------------------------------------------------------------------- JSON
def status_doc(run: Any) -> dict[str, Any]:
    s = run.status
    return {"state": s.state, "time_s": getattr(s, "time_s", None), "reason": getattr(s, "reason", None)}


def run_to_json(run: Any, metrics: Metrics, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The ``arssmc.run/1`` document of ``run`` (key order as in docs/design.md).

    ``extra`` adds top-level sections after ``adaptive`` (``link``, ``timing``, ...).
    """
    doc: dict[str, Any] = {
        "schema": RUN_SCHEMA,
        "spec": {"name": run.spec_name, "sha256": run.spec_sha256},
        "board": run.board,
        "controller": run.controller,
        "trajectory": run.trajectory,
        "rate_hz": run.rate_hz,
        "duration_s": run.duration_s,
        "status": status_doc(run),
        "metrics": {
            "ise": metrics.ise,
            "iae": metrics.iae,
            "itae": metrics.itae,
            "max_abs_error": metrics.max_abs_error,
            "energy_v2s": metrics.energy_v2s,
            "tv_v": metrics.tv_v,
            "max_abs_u_v": metrics.max_abs_u_v,
            "saturated_fraction": metrics.saturated_fraction,
        },
        "adaptive": {
            "lambda_final": metrics.lambda_final,
            "mu_final": metrics.mu_final,
            "mu_max": metrics.mu_max,
            "integral_final": metrics.integral_final,
            "integral_max_abs": metrics.integral_max_abs,
        },
    }
    for key, value in (extra or {}).items():
        doc[key] = value
    return clean_json(doc)


def compare_to_json(results: Mapping[str, tuple[Any, Metrics]]) -> dict[str, Any]:
    """``{"schema": "arssmc.compare/1", "runs": [run docs]}`` in controller order."""
    return {"schema": COMPARE_SCHEMA,
            "runs": [run_to_json(run, m) for run, m in _ordered(results).values()]}


def clean_json(obj: Any) -> Any:
    """Plain JSON values: tuples/arrays -> lists, numpy scalars -> Python, inf/nan -> None."""
    if isinstance(obj, Mapping):
        return {str(k): clean_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean_json(v) for v in obj]
    if hasattr(obj, "tolist") and not isinstance(obj, (str, bytes)):  # numpy array or scalar
        return clean_json(obj.tolist())
    if isinstance(obj, bool) or obj is None or isinstance(obj, (str, int)):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot write {type(obj).__name__} to JSON")


def dumps_json(doc: Any) -> str:
    """Deterministic text of ``doc``: two-space indent, lists of plain values on one line,
    ASCII, trailing newline. Parses back to :func:`clean_json` of ``doc``."""
    return _dump(clean_json(doc), 0) + "\n"


def _dump(obj: Any, level: int) -> str:
    pad, inner = "  " * level, "  " * (level + 1)
    if isinstance(obj, dict):
        if not obj:
            return "{}"
        items = [f"{inner}{json.dumps(k)}: {_dump(v, level + 1)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(obj, list) and any(isinstance(v, (dict, list)) for v in obj):
        return "[\n" + ",\n".join(inner + _dump(v, level + 1) for v in obj) + "\n" + pad + "]"
    return json.dumps(obj, ensure_ascii=True, allow_nan=False)


def write_json(path: str | Path, doc: Any) -> Path:
    """Write ``doc`` to ``path`` (parent folders created); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(dumps_json(doc).encode("ascii"))
    return path


# ---------------------------------------------------------------------------- tables
def status_text(run: Any) -> str:
    """``ok`` or e.g. ``diverged at 12.34 s: |e| > 2 m``."""
    s = run.status
    if s.state == "ok":
        return "ok"
    text = s.state
    time_s = getattr(s, "time_s", None)
    if time_s is not None:
        from .core.sim import format_time_s

        text += f" at {format_time_s(time_s)} s"
    reason = getattr(s, "reason", None)
    return f"{text}: {reason}" if reason else text


def paper_table(results: Mapping[str, tuple[Any, Metrics]], trajectory: Any, markdown: bool = False) -> str:
    """Tracking and control tables in the layout of the paper's Tables 2/3 or 5/6."""
    name = _traj_name(trajectory)
    res = _ordered(results)
    nums = PAPER_TABLE_NUMBERS.get(name)
    first_run = next(iter(res.values()))[0] if res else None
    where = f"trajectory {name}" + (
        f", {first_run.duration_s:g} s at {first_run.rate_hz:g} Hz" if first_run is not None else "")
    t1 = f"Tracking performance ({where})" + (f" - layout of paper Table {nums[0]}" if nums else "")
    t2 = f"Controller performance ({where})" + (
        (f" - layout of paper Table {nums[1]}" if markdown else f" - paper Table {nums[1]}'s quantities")
        if nums else "")

    status = status_text if markdown else status_brief
    head1 = ["controller", "axis", "ISE", "IAE", "ITAE", "max |e|", "status"]
    rows1 = []
    for kind, (run, m) in res.items():
        for i, ax in enumerate(AXES):
            rows1.append([LABELS.get(kind, kind) if i == 0 else "", ax, _num(m.ise[i]), _num(m.iae[i]),
                          _num(m.itae[i]), _num(m.max_abs_error[i]), status(run) if i == 0 else ""])
    if markdown:
        head2 = (["controller"] + [f"energy {w} (1e3 V^2 s)" for w in WHEELS]
                 + [f"TV {w} (V)" for w in WHEELS] + ["max |u| (V)", "sat", "status"])
        rows2 = [[LABELS.get(kind, kind)] + [_num(v / 1e3) for v in m.energy_v2s] + [_num(v) for v in m.tv_v]
                 + [_num(max(m.max_abs_u_v)), _pct(m.saturated_fraction), status_text(run)]
                 for kind, (run, m) in res.items()]
        return (f"**{t1}**\n\n{_md(head1, rows1)}\n**{t2}**\n\n{_md(head2, rows2)}")
    # text: one row per wheel, so that the table stays within TEXT_WIDTH columns
    head2 = ["controller", "wheel", "E (1e3 V^2 s)", "TV (V)", "max |u| (V)", "sat", "status"]
    rows2 = []
    for kind, (run, m) in res.items():
        for i, w in enumerate(WHEELS):
            first = i == 0
            rows2.append([LABELS.get(kind, kind) if first else "", w, _num(m.energy_v2s[i] / 1e3),
                          _num(m.tv_v[i]), _num(m.max_abs_u_v[i]),
                          _pct(m.saturated_fraction) if first else "", status_brief(run) if first else ""])
    units = ("E = control energy sum u^2 h (10^3 V^2 s), TV = total variation sum |du| (V), "
             "sat = share of samples with |u_cmd| > supply")
    return (f"{wrap_text(t1)}\n{_text(head1, rows1)}\n{wrap_text(t2)}\n{_text(head2, rows2)}"
            f"{wrap_text(units, '  ')}\n{_reasons(res)}")


TEXT_WIDTH = 100  # columns of every text table and note


def status_brief(run: Any) -> str:
    """:func:`status_text` without the reason (``diverged at 10.005 s``): the tables' form."""
    s = run.status
    if s.state == "ok":
        return "ok"
    time_s = getattr(s, "time_s", None)
    if time_s is None:
        return s.state
    from .core.sim import format_time_s

    return f"{s.state} at {format_time_s(time_s)} s"


def _reasons(res: Mapping[str, tuple[Any, Metrics]]) -> str:
    """One wrapped note per run that did not end ok: its full status text."""
    lines = [wrap_text(f"{LABELS.get(kind, kind)}: {status_text(run)}", "", "    ")
             for kind, (run, _m) in res.items() if run.status.state != "ok"]
    return "".join(f"{line}\n" for line in lines)


def wrap_text(text: str, indent: str = "", more: str | None = None) -> str:
    import textwrap

    return textwrap.fill(text, TEXT_WIDTH, initial_indent=indent,
                         subsequent_indent=indent if more is None else more,
                         break_long_words=False, break_on_hyphens=False)


def paper_markdown(results: Mapping[str, tuple[Any, Metrics]], trajectory: Any) -> str:
    """:func:`paper_table` as markdown (for the README)."""
    return paper_table(results, trajectory, markdown=True)


def paper_comparison(results: Mapping[str, tuple[Any, Metrics]], trajectory: Any,
                     markdown: bool = False) -> str:
    """Ours beside the paper's published numbers; empty when the paper has none for it."""
    name = _traj_name(trajectory)
    if name not in PAPER:
        return ""
    res = _ordered(results)
    nums = PAPER_TABLE_NUMBERS[name]
    head1 = ["controller", "axis", "ISE ours", "ISE paper", "IAE ours", "IAE paper", "ITAE ours", "ITAE paper"]
    rows1 = []
    for kind, (_run, m) in res.items():
        p = PAPER[name].get(kind, {})
        for i, ax in enumerate(AXES):
            row = [LABELS.get(kind, kind) if i == 0 else "", ax]
            for key in ("ise", "iae", "itae"):
                row += [_num(getattr(m, key)[i]), _paper(_pick(p.get(key), i))]
            rows1.append(row)
    head2 = ["controller", "wheel", "energy ours (1e3 V^2 s)", "energy paper", "TV ours (V)", "TV paper"]
    rows2 = []
    for kind, (_run, m) in res.items():
        p = PAPER[name].get(kind, {})
        for i, w in enumerate(WHEELS):
            pe = _pick(p.get("energy_v2s"), i)
            rows2.append([LABELS.get(kind, kind) if i == 0 else "", w, _num(m.energy_v2s[i] / 1e3),
                          _paper(None if pe is None else pe / 1e3), _num(m.tv_v[i]), _paper(_pick(p.get("tv_v"), i))])
    t1 = f"Ours vs paper Table {nums[0]} (trajectory {name})"
    t2 = f"Ours vs paper Table {nums[1]} (trajectory {name})"
    if markdown:
        return f"**{t1}**\n\n{_md(head1, rows1)}\n**{t2}**\n\n{_md(head2, rows2)}\n_{PAPER_NOTES[name]}_\n"
    return f"{t1}\n{_text(head1, rows1)}\n{t2}\n{_text(head2, rows2)}  {PAPER_NOTES[name]}\n"


# ---------------------------------------------------------------------------- formatting
def _ordered(results: Mapping[str, tuple[Any, Metrics]]) -> dict[str, tuple[Any, Metrics]]:
    keys = [k for k in KIND_ORDER if k in results] + sorted(k for k in results if k not in KIND_ORDER)
    return {k: results[k] for k in keys}


def _traj_name(trajectory: Any) -> str:
    return str(getattr(trajectory, "name", trajectory))


def _pick(values: tuple[float, ...] | None, i: int) -> float | None:
    return None if values is None else values[i]


def _num(v: float | None, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return f"{v:.{digits}g}"


def _paper(v: float | None) -> str:
    return _num(v, digits=6)


def _pct(v: float) -> str:
    return "-" if math.isnan(v) else f"{100 * v:.1f}%"


def _text(head: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(r[c]) for r in [head, *rows]) for c in range(len(head))]
    left = {c for c, h in enumerate(head) if h in _TEXT_COLUMNS}

    def line(r: list[str]) -> str:
        return "  ".join(r[c].ljust(widths[c]) if c in left else r[c].rjust(widths[c])
                         for c in range(len(r))).rstrip()

    return "\n".join([line(head), "  ".join("-" * w for w in widths), *map(line, rows)]) + "\n"


_TEXT_COLUMNS = ("controller", "axis", "wheel", "status")


def _md(head: list[str], rows: list[list[str]]) -> str:
    def cells(r: list[str]) -> str:
        return "| " + " | ".join(c.replace("|", "\\|") for c in r) + " |"

    out = [cells(head), "|" + "|".join("---" for _ in head) + "|", *map(cells, rows)]
    return "\n".join(out) + "\n"


def disturbance_note(spec: Spec, choice: str, traj: Any) -> None:
    """Print why the spec's disturbance does not apply to this trajectory, if it does not."""
    note = Disturbances(spec.with_disturbance(choice).experiment.disturbance, traj.name).note
    if note:
        print(wrap_text(f"note: {note}", "", "  "))
