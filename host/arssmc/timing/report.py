"""The ``arssmc timing`` report document: every measurement, its sections and the verdict.

:func:`timing_report` builds the firmware of each trajectory, runs it on the emulated board
and the float32 model at the configured rate (and, noise-free, at that rate and ten times
faster, for the chatter check) in parallel processes, and returns the document (schema
:data:`SCHEMA`): cpu, firmware, serial, memory, sampled_data, chatter, runs, verdict, and the
sweep when asked. :func:`timing_trajectories` chooses and checks the trajectories measured.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Mapping, Sequence

from ..core.spec import Spec
from ..rig import POSE_MESSAGES
from .chatter import CHATTER_RATE_FACTOR
from .checks import build_checks, verdict
from .emulator import build_firmware, emulator_task, project_dir
from .link import serial_budget
from .model import TRAJECTORIES, model_task, spec_ref
from .sections import (CORE_TARGET_CYCLES, chatter_section, cpu_section, firmware_section, memory_section,
                       sampled_data_section)
from .sweep import sweep_section

_log = logging.getLogger(__name__)

SCHEMA = "arssmc.timing/1"


def timing_trajectories(spec: Spec, arg: str | None) -> list[str]:
    """The trajectories ``timing`` measures: ``--trajectory T[,T...]``; by default the spec's
    ``experiment.trajectory`` when it names a file (relative to the spec file), else I and II.
    Each is loaded once here, so that a bad one is refused (SpecError) before any build."""
    from ..core.errors import SpecError
    from ..core.trajectory import load_trajectory

    if arg is None:
        name = spec.experiment.trajectory
        if name in TRAJECTORIES:
            return list(TRAJECTORIES)
        p = Path(name)
        if not p.is_absolute() and spec.source and Path(spec.source).exists():
            p = Path(spec.source).resolve().parent / p
        names = [str(p)]
    else:
        names = [t.strip() for t in arg.split(",")]
        if not all(names):
            raise SpecError("--trajectory", f"expected I, II or files separated by commas, got {arg!r}")
        if len(set(names)) != len(names):
            raise SpecError("--trajectory", f"a trajectory is named twice in {arg!r}")
    for t in names:
        load_trajectory(t)
    return names


def timing_report(spec: Spec, kind: str | None = None, duration_s: float | None = None,
                  sweep: bool = False, jobs: int = 2, work_dir: Path | None = None,
                  trajectories: Sequence[str] = TRAJECTORIES, rate_hz: float | None = None,
                  log=None, core_target_cycles: int = CORE_TARGET_CYCLES) -> dict[str, Any]:
    """Measure everything and return the report document (schema ``arssmc.timing/1``).

    ``core_target_cycles``: the worst-case cycles allowed to the control core net of
    interrupts (estimator + reference + law + Heun + PWM write), reported as met or missed;
    it is a figure of merit, not part of the verdict (the CPU budget is)."""
    log = log or _log.info
    if rate_hz is not None:
        spec = spec.with_rate(rate_hz)
    kind = kind or spec.controller.kind
    spec = spec.with_controller(kind)
    rate = spec.controller.rate_hz
    t0 = time.monotonic()
    # builds first, one at a time (PlatformIO), then the runs in parallel
    for traj in trajectories:
        build_firmware(spec, kind, traj, project_dir(spec, kind, traj, work_dir))
    log(f"timing: firmware built for {', '.join(trajectories)} ({time.monotonic() - t0:.1f} s); "
        f"running on the emulated ATmega2560 in lockstep...")
    spec_path = spec_ref(spec)
    fast_rate = CHATTER_RATE_FACTOR * rate
    emu_tasks = [(spec_path, rate if rate_hz is not None else None, kind, t, duration_s, work_dir)
                 for t in trajectories]
    model_tasks = [(spec_path, kind, t, rate, duration_s) for t in trajectories]
    model_tasks += [(spec_path, kind, t, rate, duration_s, True) for t in trajectories]
    model_tasks += [(spec_path, kind, t, fast_rate, duration_s, True) for t in trajectories]
    with ProcessPoolExecutor(max_workers=max(1, jobs)) as pool:
        emu_f = [pool.submit(emulator_task, a) for a in emu_tasks]
        mod_f = [pool.submit(model_task, a) for a in model_tasks]
        emu = {t: f.result() for t, f in zip(trajectories, emu_f)}
        for t, r in emu.items():
            log(f"timing: trajectory {t}: {r.periods} periods ({r.board_s:.1f} s) in {r.wall_s:.1f} s, "
                f"{r.status['state']}")
        mods = [f.result() for f in mod_f]
    n = len(trajectories)
    slow = dict(zip(trajectories, mods[:n]))
    clean = dict(zip(trajectories, mods[n:2 * n]))
    fast = dict(zip(trajectories, mods[2 * n:]))

    cpu = cpu_section(spec, emu, core_target_cycles)
    doc: dict[str, Any] = {
        "schema": SCHEMA,
        "spec": {"name": spec.name, "sha256": spec.sha256, "source": spec.source},
        "controller": kind, "rate_hz": rate, "period_s": spec.controller.period_s,
        "baud": spec.board.baud, "board": "emulated (simavr ATmega2560, lockstep)",
        "duration_s": duration_s, "trajectories": list(trajectories),
        "cpu": cpu,
        "firmware": firmware_section(spec, emu, cpu["interrupts"]["max_isr_cycles_hw"]),
        "serial": serial_budget(rate, spec.board.baud, spec.board.telemetry_diag_every,
                                pose_message=POSE_MESSAGES[spec.controller.feedback]),
        "memory": memory_section(emu),
        "sampled_data": sampled_data_section(spec, kind, slow, emu),
        "chatter": chatter_section(spec, clean, fast),
        "runs": {t: {"emulator": emu[t].status, "emulator_periods": emu[t].periods,
                     "emulator_board_s": emu[t].board_s, "emulator_wall_s": emu[t].wall_s,
                     "link": _plain_link(emu[t].link),
                     "model": {"status": slow[t].status, "rate_hz": slow[t].rate_hz},
                     "noise_free_model": {"status": clean[t].status, "rate_hz": clean[t].rate_hz},
                     "reference_model": {"status": fast[t].status, "rate_hz": fast[t].rate_hz}}
                 for t in trajectories},
    }
    doc["verdict"] = verdict(build_checks(doc))
    if sweep:
        log("timing: sweep: model runs at the candidate rates...")
        doc["sweep"] = sweep_section(spec, kind, doc, duration_s, jobs)
    doc["elapsed_s"] = time.monotonic() - t0
    return doc


def _plain_link(link: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in link.items() if not isinstance(v, (bytes, bytearray))}
