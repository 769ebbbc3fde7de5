"""``arssmc timing`` on the command line: the report, its text and its exit status.

:func:`cmd_timing` loads the spec (``--disturbance``), chooses and checks the trajectories,
warns of a reference the robot cannot follow (and refuses it with ``--strict``), runs
:func:`~arssmc.timing.report.timing_report`, prints :func:`~arssmc.timing.text.format_report`
and writes the JSON (``--json``).
"""

from __future__ import annotations

import sys

from .report import timing_report, timing_trajectories
from .text import format_report


def cmd_timing(args) -> int:
    """``arssmc timing``: 0 when FEASIBLE, 3 when INFEASIBLE (1 on errors, 2 on a bad spec)."""
    from ..core.errors import BoardError
    from ..report import write_json
    from ..core.spec import load_spec

    from ..core.trajcheck import warn_infeasible

    spec = load_spec(args.spec).with_disturbance(getattr(args, "disturbance", "spec"))
    kind = args.controller or spec.controller.kind
    trajectories = timing_trajectories(spec, getattr(args, "trajectory", None))
    if warn_infeasible(spec, trajectories, getattr(args, "strict", False)):
        return 2
    try:
        doc = timing_report(spec, kind, duration_s=args.duration, sweep=args.sweep,
                            jobs=args.jobs or 2, rate_hz=args.rate, trajectories=trajectories,
                            core_target_cycles=args.core_target_cycles)
    except BoardError as exc:
        print(f"arssmc: error: {exc}", file=sys.stderr)
        return 1
    print(format_report(doc))
    if args.json:
        print(f"json: {write_json(args.json, doc)}")
    return 0 if doc["verdict"]["feasible"] else 3
