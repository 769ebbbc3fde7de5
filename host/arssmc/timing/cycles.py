"""Cycle figures of the measured control steps: statistics, the schedule, the CPU budget.

Pure functions of ATmega2560 cycles (16 MHz), no I/O: summary statistics and histograms,
sub-regions assigned to the step they began in, overruns and slips recomputed from the steps'
start and end cycles as the firmware counts them, the firmware's ``micros()``-based step figure
cross-checked against the emulator's exact one, the hardware cycles a board period needs
outside its step, the worst-case CPU utilisation and the highest rate a per-period load allows.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from ..boards.emulated_mcu import ISR_HW_OVERHEAD_CYCLES, SIMAVR_ISR_SHORTFALL_CYCLES, SLEEP_WAKE_CYCLES

F_CPU = 16_000_000
MICROS_RESOLUTION_CYCLES = 64  # micros() advances every 4 us = 64 cycles (timer 0, prescaler 64)
TIMER0_OVF_HZ = F_CPU / (64 * 256)  # Arduino's timer 0: one overflow ISR every 1.024 ms
CROSS_CHECK_SHARE = 0.5  # share of steps whose firmware figure must be within 64 cycles (the
# rest had an ISR between a marker and a timer sample: at 500 kbaud a received byte every 352 cycles)
CROSS_CHECK_SLACK_CYCLES = 16  # the offset is estimated (median), and micros() has a 2-cycle branch


def period_cycles(rate_hz: float) -> float:
    """CPU cycles in one control period at ``rate_hz``."""
    return F_CPU / float(rate_hz)


def histogram(values: Sequence[float], bins: int = 12) -> dict[str, list]:
    """Counts in ``bins`` equal bins from min to max (edges has bins + 1 entries)."""
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return {"edges": [], "counts": []}
    lo, hi = float(v.min()), float(v.max())
    if hi <= lo:
        hi = lo + 1.0
    counts, edges = np.histogram(v, bins=bins, range=(lo, hi))
    return {"edges": [float(e) for e in edges], "counts": [int(c) for c in counts]}


def stats(values: Sequence[float]) -> dict[str, Any]:
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return {"count": 0, "max": None, "mean": None, "min": None, "p50": None, "p99": None}
    return {"count": int(v.size), "max": float(v.max()), "mean": float(v.mean()), "min": float(v.min()),
            "p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99))}


def assign_to_steps(step_begin: np.ndarray, step_end: np.ndarray, begins: np.ndarray,
                    durations: np.ndarray) -> np.ndarray:
    """Per step, the summed durations of the sub-regions that began inside it (0 if none)."""
    out = np.zeros(step_begin.size, dtype=np.int64)
    if begins.size == 0 or step_begin.size == 0:
        return out
    idx = np.searchsorted(step_begin, begins, side="right") - 1
    inside = (idx >= 0) & (begins <= step_end[np.clip(idx, 0, None)])
    np.add.at(out, idx[inside], durations[inside])
    return out


def schedule_check(step_begin: Sequence[int], step_end: Sequence[int], period: float) -> dict[str, Any]:
    """Overruns and slips recomputed from the steps' start/end cycles, as the firmware counts them.

    The schedule is a grid of ``period`` anchored at the least late of the first starts; a
    start later than a whole period skips the lost periods (each an overrun, the skip a slip)
    and re-anchors; a step that ends after its period's end is an overrun.
    """
    b = np.asarray(step_begin, dtype=np.int64)
    e = np.asarray(step_end, dtype=np.int64)
    out = {"steps": int(b.size), "overruns": 0, "slips": 0, "late_max_cycles": 0.0,
           "late_mean_cycles": 0.0, "busy_to_end_max_cycles": 0.0}
    if b.size == 0:
        return out
    k = np.arange(min(b.size, 50))
    grid = float(np.min(b[:k.size] - k * period))
    late_all = []
    overruns = slips = 0
    busy_max = 0.0
    for i in range(b.size):
        if i:
            grid += period
        late = b[i] - grid
        if late >= period:
            lost = int(late // period)
            overruns += lost
            slips += 1
            grid += lost * period
            late -= lost * period
        late_all.append(late)
        busy = e[i] - grid
        busy_max = max(busy_max, busy)
        if busy > period:
            overruns += 1
    out.update(overruns=overruns, slips=slips, late_max_cycles=float(max(late_all)),
               late_mean_cycles=float(np.mean(late_all)), busy_to_end_max_cycles=busy_max)
    return out


def cross_check(fw_cycles: Sequence[int], emu_cycles: Sequence[int], max_isr_cycles: float) -> dict[str, Any]:
    """The firmware's micros()-based step figure against the emulator's exact one, step by step.

    The firmware samples timer 0 a few instructions after the step's begin marker and before
    the telemetry marker, so ``fw = emu - offset + q`` with ``|q| < 64`` (two readings of a
    64-cycle clock) and ``offset`` the code outside the two samples: constant, plus any ISR
    that lands in those few instructions (then the firmware reads less, by that ISR). The
    offset is estimated as ``-median`` of the ISR-free cluster of ``fw - emu`` (the densest
    128-cycle window of its values); the check wants no step outside
    ``(-64 - 2 max_isr, +64)`` widened by :data:`CROSS_CHECK_SLACK_CYCLES`, at least
    :data:`CROSS_CHECK_SHARE` of them within 64 cycles, and an offset of 0..400 cycles.
    """
    fw = np.asarray(fw_cycles, dtype=np.int64)
    emu = np.asarray(emu_cycles, dtype=np.int64)
    n = min(fw.size, emu.size)
    if n == 0:
        return {"steps": 0, "ok": False, "reason": "no telemetry frames to compare"}
    d = fw[:n] - emu[:n]
    # the ISR-free steps: the densest window of 128 cycles (the width of the quantisation error)
    ds = np.sort(d)
    hi_idx = np.searchsorted(ds, ds + 2 * MICROS_RESOLUTION_CYCLES, side="left")
    i = int(np.argmax(hi_idx - np.arange(ds.size)))
    offset = float(-np.median(ds[i:hi_idx[i]]))
    r = d + offset
    within = float(np.mean(np.abs(r) < MICROS_RESOLUTION_CYCLES))
    lo = -MICROS_RESOLUTION_CYCLES - 2 * max_isr_cycles - CROSS_CHECK_SLACK_CYCLES
    hi = MICROS_RESOLUTION_CYCLES + CROSS_CHECK_SLACK_CYCLES
    outside = int(np.sum((r <= lo) | (r >= hi)))
    ok = within >= CROSS_CHECK_SHARE and outside == 0 and 0 <= offset <= 400
    return {"steps": int(n), "offset_cycles": offset, "within_64": within,
            "residual_min": float(r.min()), "residual_max": float(r.max()),
            "beyond_allowance": outside, "isr_allowance_cycles": 2 * max_isr_cycles,
            "fw_max": int(fw[:n].max()), "emu_max": int(emu[:n].max()),
            "fw_multiple_of_64": bool(np.all(fw[:n] % MICROS_RESOLUTION_CYCLES == 0)), "ok": ok}


def per_period_extra(step_begin: np.ndarray, snaps: Sequence[Sequence[int]], empty_poll_cycles: int
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hardware cycles each board period needs beyond its step's simavr cycles.

    ``snaps``: rows ``(cycle, calls, call_cycles, c0, s0, c1, s1, c2, s2)`` taken by the
    harness at step begins (running totals of poll_serial calls outside regions, and of ISR
    runs in a region / in such a call / idle). For the period from step k to step k+1:

    - decode = call cycles - calls x ``empty_poll_cycles`` (the work beyond polling an empty
      UART) + 5 per ISR inside those calls (simavr's shortfall);
    - isr = idle ISR cycles + 15 per idle ISR (response + RETI + the wake from IDLE sleep, an
      upper bound: :data:`~arssmc.boards.emulated_mcu.SLEEP_WAKE_CYCLES`);
    - step_hw = 5 per ISR inside the step.

    Returns three arrays aligned with ``step_begin`` (NaN where no snapshot pair exists).
    """
    n = len(step_begin)
    out = [np.full(n, np.nan) for _ in range(3)]
    if not len(snaps) or n == 0:
        return out[0], out[1], out[2]
    sn = np.asarray(snaps, dtype=np.float64)
    idx = np.searchsorted(step_begin, sn[:, 0])
    hit = (idx < n) & (step_begin[np.clip(idx, 0, n - 1)] == sn[:, 0])
    rows = np.full((n, sn.shape[1]), np.nan)
    rows[idx[hit]] = sn[hit]
    d = rows[1:] - rows[:-1]
    out[0][:-1] = (d[:, 2] - d[:, 1] * empty_poll_cycles) + SIMAVR_ISR_SHORTFALL_CYCLES * d[:, 5]
    out[1][:-1] = d[:, 8] + (ISR_HW_OVERHEAD_CYCLES + SLEEP_WAKE_CYCLES) * d[:, 7]
    out[2][:-1] = SIMAVR_ISR_SHORTFALL_CYCLES * d[:, 3]
    return out[0], out[1], out[2]


def cpu_budget(worst_step: float, step_hw: float, outside: float, period: float,
               budget: float) -> dict[str, Any]:
    """Worst-case utilisation: the step plus what the period needs outside it."""
    busy = worst_step + step_hw + outside
    util = busy / period
    return {"period_cycles": period, "worst_step_cycles": worst_step, "step_isr_hw_cycles": step_hw,
            "outside_step_cycles": outside, "busy_cycles": busy, "utilisation": util,
            "budget": budget, "margin": budget - util, "ok": util <= budget}


def cpu_limited_rate(per_period_cycles: float, time_load_fraction: float, budget: float) -> float:
    """Highest rate with ``f * per_period / F_CPU + time_load <= budget`` (0 if none)."""
    room = budget - time_load_fraction
    if room <= 0 or per_period_cycles <= 0:
        return 0.0
    return room * F_CPU / per_period_cycles
