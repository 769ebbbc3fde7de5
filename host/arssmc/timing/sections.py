"""The measured sections of the ``arssmc timing`` report, from the runs.

Each function turns emulator runs (:class:`~arssmc.timing.emulator.EmulatorRun`) and model
runs (:class:`~arssmc.timing.model.ModelRun`) into one section of the report document:
:func:`cpu_section` (step statistics, phases gross and net of interrupts, the core target,
interrupt load, the CPU budget), :func:`firmware_section` (the on-board counters checked
against the emulator), :func:`memory_section` (flash, static RAM, stack),
:func:`sampled_data_section` and :func:`chatter_section`.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from ..boards.emulated_mcu import ISR_HW_OVERHEAD_CYCLES, SLEEP_WAKE_CYCLES, VECTOR_NAMES
from ..core.spec import Spec
from .chatter import chatter_check
from .cycles import F_CPU, TIMER0_OVF_HZ, cpu_budget, cross_check, histogram, period_cycles, schedule_check, stats
from .emulator import CORE_PHASES, PHASES, EmulatorRun
from .model import ModelRun, trajectory_gains
from .sampled_data import mu_trend, sampled_data_axis, sampled_data_limit
from .stack_usage import load_su, static_stack_of_elf, su_summary

CORE_TARGET_CYCLES = 16_000  # default of --core-target-cycles: 1 ms at 16 MHz


def sampled_data_section(spec: Spec, kind: str, runs: Mapping[str, ModelRun],
                         emu: Mapping[str, EmulatorRun]) -> dict[str, Any]:
    """Per trajectory and axis: mu reached (model, and firmware DIAG if sent) vs the limit."""
    h = spec.controller.period_s
    out: dict[str, Any] = {"kind": kind, "rate_hz": spec.controller.rate_hz, "trajectories": {}}
    if kind == "pid":
        out["applicable"] = False
        out["note"] = "PID has no switching term: no boundary-layer condition"
        return out
    out["applicable"] = True
    out["condition"] = ("mu < 2 delta / (kd h)" if kind == "arssmc" else "mu < delta (2 / (kd h) - lam)")
    for traj, mr in runs.items():
        g = trajectory_gains(spec, kind, traj)
        axes = {}
        for j, name in enumerate(("x", "y", "phi")):
            cap = g.mu_max[j]
            limit = sampled_data_limit(kind, g, j, h)
            src = {"model": mu_trend(mr.t, mr.mu[:, j], cap) if mr.mu.size else mu_trend([], [])}
            er = emu.get(traj)
            if er is not None and er.diag_frames:
                src["firmware"] = mu_trend(er.mu_t, er.mu[:, j], cap)
            worst = max(src.values(), key=lambda s: s["max"])
            ax = sampled_data_axis(worst["max"], worst, limit, cap)
            ax["delta"] = g.delta[j]
            ax["kd"] = g.kd[j]
            ax["sources"] = src
            axes[name] = ax
        out["trajectories"][traj] = {"axes": axes, "model_status": mr.status,
                                     "model_run_s": float(mr.t[-1]) if mr.t.size else 0.0,
                                     "source": "firmware DIAG + model" if emu.get(traj) is not None
                                     and emu[traj].diag_frames else "model (float32)"}
    return out


def cpu_section(spec: Spec, emu: Mapping[str, EmulatorRun],
                core_target_cycles: int = CORE_TARGET_CYCLES) -> dict[str, Any]:
    """Step statistics, phase breakdown, interrupt load and the CPU budget."""
    rate = spec.controller.rate_hz
    h = spec.controller.period_s
    period = period_cycles(rate)
    steps_all = np.concatenate([r.step_cycles for r in emu.values()]) if emu else np.zeros(0)
    run_mask = np.concatenate([r.running for r in emu.values()]) if emu else np.zeros(0, bool)
    steps_run = steps_all[run_mask]

    def over_running_steps(per_step) -> np.ndarray:  # per_step(run) on the steps that ran the law, all runs
        return np.concatenate([per_step(r)[r.running] for r in emu.values()])

    steps_net_run = over_running_steps(lambda r: r.step_net_cycles)

    # gross (interrupts inside included) and net of interrupts, over the running steps
    phases = {name: {**stats(over_running_steps(lambda r: r.phases[name])),
                     "net": stats(over_running_steps(lambda r: r.phases_net[name]))} for name, _ in PHASES}
    phases["other"] = {
        **stats(over_running_steps(lambda r: r.step_cycles - sum(r.phases[p] for p, _ in PHASES))),
        "net": stats(over_running_steps(lambda r: r.step_net_cycles - sum(r.phases_net[p] for p, _ in PHASES)))}
    core_all = over_running_steps(lambda r: sum(r.phases[p] for p in CORE_PHASES))
    core_net = over_running_steps(lambda r: sum(r.phases_net[p] for p in CORE_PHASES))

    # interrupt load, per vector (hw cost = measured + 10), and per period
    isr: dict[int, dict[str, float]] = {}
    board_s = sum(r.board_s for r in emu.values()) or 1.0
    for r in emu.values():
        for v, s in r.isr.items():
            acc = isr.setdefault(v, {"count": 0, "sum": 0, "max": 0})
            acc["count"] += s["count"]
            acc["sum"] += s["sum"]
            acc["max"] = max(acc["max"], s["max"])
    periods = board_s / h
    isr_doc = {}
    for v, s in sorted(isr.items()):
        mean = s["sum"] / s["count"] if s["count"] else 0.0
        isr_doc[VECTOR_NAMES.get(v, f"vector_{v}")] = {
            "vector": v, "count": s["count"], "per_period": s["count"] / periods,
            "mean_cycles_hw": mean + ISR_HW_OVERHEAD_CYCLES,
            "max_cycles_hw": s["max"] + ISR_HW_OVERHEAD_CYCLES,
            "load_cycles_per_period_hw": (s["sum"] + ISR_HW_OVERHEAD_CYCLES * s["count"]) / periods}
    max_isr = max((s["max"] for s in isr.values()), default=0) + ISR_HW_OVERHEAD_CYCLES

    # busy cycles of every board period: its step + what the period needs outside the step
    busy_all, decode_all, idle_isr_all, hw_all, step_of = [], [], [], [], []
    for r in emu.values():
        ok = np.isfinite(r.decode_after) & np.isfinite(r.isr_after)
        busy = r.step_cycles + r.step_isr_hw + r.decode_after + r.isr_after
        busy_all.append(busy[ok])
        step_of.append(r.step_cycles[ok])
        hw_all.append(r.step_isr_hw[ok])
        decode_all.append(r.decode_after[ok])
        idle_isr_all.append(r.isr_after[ok])
    cat = (lambda xs: np.concatenate(xs) if xs else np.zeros(0))
    busy_all, step_of, hw_all = cat(busy_all), cat(step_of), cat(hw_all)
    decode_all, idle_isr_all = cat(decode_all), cat(idle_isr_all)
    empty_poll = min((r.calls["outside_min"] for r in emu.values() if r.calls and r.calls["outside_count"]),
                     default=None)
    worst_step = float(steps_all.max()) if steps_all.size else 0.0
    if busy_all.size:
        k = int(np.argmax(busy_all))
        budget = cpu_budget(float(step_of[k]), float(hw_all[k]), float(decode_all[k] + idle_isr_all[k]),
                            period, spec.controller.cpu_budget_fraction)
    else:
        budget = cpu_budget(worst_step, 0.0, 0.0, period, spec.controller.cpu_budget_fraction)
    budget["worst_step_overall_cycles"] = worst_step
    budget["mean_utilisation"] = float(busy_all.mean()) / period if busy_all.size else None
    budget["periods"] = int(busy_all.size)
    budget["decode_outside_cycles"] = {"max": float(decode_all.max()) if decode_all.size else 0.0,
                                       "mean": float(decode_all.mean()) if decode_all.size else 0.0}
    budget["isr_outside_cycles"] = {"max": float(idle_isr_all.max()) if idle_isr_all.size else 0.0,
                                    "mean": float(idle_isr_all.mean()) if idle_isr_all.size else 0.0}
    budget["empty_poll_cycles"] = empty_poll
    budget["decode_measured"] = empty_poll is not None
    budget["note"] = ("busy cycles of each board period (step start to next step start), the worst "
                      "one: its step (simavr cycles, ISRs inside included) + 5 cycles per ISR in the "
                      "step (ATmega2560 interrupt overhead simavr does not charge) + the main loop's "
                      "poll_serial work outside the step (calls minus an empty poll) + the ISRs "
                      "outside both (measured + 10, + 5 for a wake from IDLE sleep)")
    # extrapolation for the sweep: per-period work, and the timer-0 load that scales with time
    t0 = isr.get(23)
    t0_cost = (t0["sum"] / t0["count"] + ISR_HW_OVERHEAD_CYCLES + SLEEP_WAKE_CYCLES) if t0 and t0["count"] else 0.0
    t0_per_period = TIMER0_OVF_HZ * h * t0_cost
    budget["timer0_fraction"] = TIMER0_OVF_HZ * t0_cost / F_CPU
    budget["per_period_cycles_excl_timer0"] = max(0.0, budget["busy_cycles"] - t0_per_period)
    return {
        "period_cycles": period,
        "step": {**stats(steps_all), "histogram": histogram(steps_run if steps_run.size else steps_all),
                 "running_steps": stats(steps_run), "net_running_steps": stats(steps_net_run),
                 "per_trajectory": {t: {**stats(r.step_cycles), "running": stats(r.step_cycles[r.running])}
                                    for t, r in emu.items()}},
        "core": {**stats(core_all), "net": stats(core_net), "phases": list(CORE_PHASES),
                 "target_cycles": core_target_cycles,
                 "meets_target": bool(core_net.size and core_net.max() <= core_target_cycles),
                 "note": "gross figures include the interrupts that landed in the core's phases; "
                         "the core target is judged on the net figures (the core's own code), "
                         "the interrupt load counts in the CPU budget"},
        "phases": phases,
        "interrupts": {"vectors": isr_doc, "max_isr_cycles_hw": max_isr,
                       "note": "cycles from the vector entry to RETI as simavr times them, + 10 for "
                               "the ATmega2560's interrupt response (5) and RETI (5)"},
        "budget": budget,
    }


def firmware_section(spec: Spec, emu: Mapping[str, EmulatorRun], max_isr: float) -> dict[str, Any]:
    """The firmware's own step time, overrun and slip counters, checked against the emulator."""
    from ..core.protocol import decode_flags

    period = period_cycles(spec.controller.rate_hz)
    out: dict[str, Any] = {"scope": "firmware step_cycles: from just after the step's begin marker "
                                    "to the telemetry phase (micros() x 16, 64-cycle resolution)",
                           "trajectories": {}}
    for t, r in emu.items():
        overrun_flags = int(sum("OVERRUN" in decode_flags("status", int(s)) for s in r.fw_status))
        sched = schedule_check(r.step_begin, r.step_begin + r.step_cycles, period)
        # the slips the emulator sees up to the step of the firmware's last frame (one
        # TELEMETRY per step since boot)
        n_tel = min(int(r.fw_step_cycles.size), int(r.step_begin.size))
        emu_slips = schedule_check(r.step_begin[:n_tel], r.step_begin[:n_tel] + r.step_cycles[:n_tel],
                                   period)["slips"]
        slips = {"firmware": r.fw_slips_last, "emulator": emu_slips, "steps": n_tel,
                 "ok": n_tel > 0 and r.fw_slips_last == emu_slips % 65536}
        xc = cross_check(r.fw_step_cycles, r.emu_fw_interval, max_isr)
        tel_vs_steps = int(r.step_cycles.size) - int(r.fw_step_cycles.size)
        out["trajectories"][t] = {
            "telemetry_frames": int(r.fw_step_cycles.size), "steps": int(r.step_cycles.size),
            "unmatched_steps": tel_vs_steps,
            "fw_step_cycles": stats(r.fw_step_cycles), "fw_overruns": r.fw_overruns_last,
            "fw_overrun_flags": overrun_flags, "fw_slips": r.fw_slips_last, "slips_check": slips,
            "emulator_schedule": sched, "cross_check": xc,
            "pairs_dropped": r.pairs_dropped}
    return out


def memory_section(emu: Mapping[str, EmulatorRun]) -> dict[str, Any]:
    """Flash, static RAM, measured stack, .su frames: the largest over the trajectories' builds."""
    if not emu:
        return {}
    flash = max(r.build["flash_bytes"] for r in emu.values())
    ram = max(r.build["ram_bytes"] for r in emu.values())
    flash_max = min(r.build["flash_max"] for r in emu.values())
    ram_max = min(r.build["ram_max"] for r in emu.values())
    stacks = [r.stack["used_bytes"] for r in emu.values() if r.stack]
    stack = max(stacks) if stacks else None
    first = next(iter(emu.values()))
    su = su_summary(load_su(first.build["build_dir"])) if first.build.get("build_dir") else {}
    statics = {t: (static_stack_of_elf(r.build["elf"]) if r.build.get("elf") else {"available": False})
               for t, r in emu.items()}
    bounds = [d["bound_bytes"] for d in statics.values() if d.get("available")]
    static_bound = max(bounds) if bounds else None
    worst = max([v for v in (stack, static_bound) if v is not None], default=None)
    total = ram + (worst or 0)
    return {"flash_bytes": flash, "flash_max": flash_max, "flash_fraction": flash / flash_max,
            "static_ram_bytes": ram, "stack_high_water_bytes": stack, "stack_static_bound_bytes": static_bound,
            "stack_worst_bytes": worst, "sram_bytes": ram_max,
            "ram_total_bytes": total, "ram_free_bytes": ram_max - total, "ram_fraction": total / ram_max,
            "stack_source": ("worst of the measured high-water mark (stack painting, 0xA5, on the emulated "
                             "board over both runs) and the static bound (call graph of the final code)"),
            "per_trajectory": {t: {"flash_bytes": r.build["flash_bytes"], "ram_bytes": r.build["ram_bytes"],
                                   "stack": r.stack, "static_stack": statics[t]} for t, r in emu.items()},
            "su": su}


def chatter_section(spec: Spec, slow: Mapping[str, ModelRun], fast: Mapping[str, ModelRun]) -> dict[str, Any]:
    out = {}
    for t in slow:
        s, f = slow[t], fast[t]
        out[t] = chatter_check(s.u, s.rate_hz, f.u, f.rate_hz, s.ok, f.ok)
    return out
