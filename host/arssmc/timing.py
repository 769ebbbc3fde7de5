"""``arssmc timing``: does this controller, at this rate, fit the ATmega2560? A verdict with figures.

``timing_report(spec, kind)`` measures and checks:

1. **Step time.** The generated firmware runs each trajectory (``--trajectory T[,T...]``; by
   default the spec's when it names a file, else I and II; the firmware embeds its trajectory,
   so there is one build per trajectory) on the emulated board in lockstep (:func:`arssmc.rig.run_hil`); every control step and its phases are timed
   exactly through the firmware's GPIOR0 markers (ids from the generated ``src/config.h``:
   1 = the step, all the work of a period once its start is due, the scheduler's
   bookkeeping around the control period included ("other" below); 2 decode, 3 estimator,
   4 reference, 5 law, 6 heun, 7 pwm, 8 telemetry):
   worst case, mean, percentiles, a histogram, per-phase worst/mean. Each figure is given
   gross (the interrupts that landed inside included) and net of interrupts: the region's
   duration minus the ISR runs inside it and simavr's 5-cycle response + RETI charge for
   each (exact: the harness attributes every ISR run to the regions it ran in). The core
   target (``--core-target-cycles``, default 16,000 = 1 ms: estimator + reference + law + Heun + PWM write <= 16,000 cycles) is judged on the
   core's own code, net of interrupts; the interrupt load counts in the CPU budget (3.).
2. **On-board counters.** The firmware's own ``step_cycles`` (``micros()`` based: 64-cycle
   resolution, from just after the step's begin marker to just before the telemetry phase),
   ``overruns`` and ``slips`` from every TELEMETRY frame, checked against the emulator's exact
   figure for the same interval and against overruns/slips recomputed from the emulator's
   step start times (a slip: a period that starts a whole period or more late, skipping the
   lost periods, which count as overruns). The slips check wants the firmware's count at its
   last frame to equal the emulator's over the same steps (mod 2^16, the counter wraps), so
   the same report read from a real board (``--board serial``) carries the figures the
   emulator vouches for here.
3. **CPU budget.** Busy cycles per period = worst step (interrupts inside it included) + the
   main loop's link decoding outside the step (``poll_serial`` is profiled: its calls outside
   marked regions, minus the cost of an empty poll) + the ISRs that ran outside both, with
   the ATmega2560's interrupt overhead that simavr does not charge (5 cycles of response,
   5 of RETI; simavr charges 5 for both). Interrupt cycles are measured per vector on the emulator
   (USART0 RX per received byte, UDRE per sent byte, timer-0 overflow every 1024 us).
   Against ``controller.cpu_budget_fraction`` of the period (default 0.7).
4. **Serial budget.** Wire bytes per period per direction (firmware/protocol.toml) against
   the line rate: 10 bits a byte on a real 8N1 UART, 11 as simavr counts; the highest
   control rate the link allows.
5. **Memory.** Flash and static RAM from the ELF's sections; the stack: its high-water mark
   measured by stack painting on the emulated board (both runs) and a static bound from the
   call graph of the final code (frames from the prologues, the deepest ISR on top), the
   larger of the two counting; the compiler's ``-fstack-usage`` frames (``.su``, pre-LTO)
   listed as a cross-check; against the 8 KB SRAM.
6. **Sampled-data stability.** Inside the boundary layer ARSSMC behaves like
   ``sigma_ddot = -(kd mu / delta) sigma_dot``: with a zero-order hold at period h it is
   stable only while ``mu < 2 delta / (kd h)`` (ARSMC: ``mu < delta (2/(kd h) - lam)``).
   The mu actually reached comes from the firmware's DIAG frames when the spec sends them
   (``board.telemetry_diag_every``), and from a float32 model run at the configured rate;
   margin and trend (still growing at the end of the run?). Plus an empirical chatter check:
   total variation per second of the applied voltages at the configured rate against a
   model run 10 times faster, averaged over each period (what a hold at the configured rate
   could follow); both runs without sensor noise, which would otherwise dominate the TV.
7. **Verdict.** FEASIBLE or INFEASIBLE with every margin and the failing reasons.

``--sweep`` extrapolates the measured cycles to other rates (CPU- and link-limited) and runs
the model at each candidate rate for the sampled-data condition with the spec's gains, on
every trajectory measured: the highest feasible rate holds for all of them.

Conventions in the figures: cycles are ATmega2560 cycles at 16 MHz; "sim" cycles are simavr's
timeline (the step regions), "hw" adds the interrupt overhead simavr leaves out.
"""

from __future__ import annotations

import hashlib
import logging
import math
import re
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from .boards.emulated import ISR_HW_OVERHEAD_CYCLES, SIMAVR_ISR_SHORTFALL_CYCLES, SLEEP_WAKE_CYCLES, VECTOR_NAMES
from .core import elf
from .core.resources import work_dir
from .rig import POSE_MESSAGES
from .core.spec import Spec

_log = logging.getLogger(__name__)

SCHEMA = "arssmc.timing/1"
F_CPU = 16_000_000
SRAM_BYTES = 8192
FLASH_BYTES = 253_952
TRAJECTORIES = ("I", "II")
STEP_REGION = 1
PHASES = (("decode", 2), ("estimator", 3), ("reference", 4), ("law", 5), ("heun", 6),
          ("pwm", 7), ("telemetry", 8))
CORE_PHASES = ("estimator", "reference", "law", "heun", "pwm")  # what the core target covers
CORE_TARGET_CYCLES = 16_000  # default of --core-target-cycles: 1 ms at 16 MHz
UART_BITS_REAL = 10  # 8N1 on a real UART: start + 8 data + stop
UART_BITS_SIMAVR = 11  # simavr's USART counts 11 bit times per 8N1 frame
MICROS_RESOLUTION_CYCLES = 64  # micros() advances every 4 us = 64 cycles (timer 0, prescaler 64)
TIMER0_OVF_HZ = F_CPU / (64 * 256)  # Arduino's timer 0: one overflow ISR every 1.024 ms
CHATTER_RATE_FACTOR = 10  # the reference run of the chatter check is this much faster
CHATTER_TV_RATIO = 2.0  # chatter: TV per second above this multiple of the fast run's
TREND_TAIL_FRACTION = 0.1  # "still growing": mu's rise over the last 10 % of the run
CROSS_CHECK_SHARE = 0.5  # share of steps whose firmware figure must be within 64 cycles (the
# rest had an ISR between a marker and a timer sample: at 500 kbaud a received byte every 352 cycles)
CROSS_CHECK_SLACK_CYCLES = 16  # the offset is estimated (median), and micros() has a 2-cycle branch
LINK_BUDGET = 1.0  # a direction must carry its bytes within one period
SWEEP_RATES_HZ = (50, 80, 100, 125, 160, 200, 250, 400, 500, 625, 800, 1000, 1250, 2000)
DEFAULT_WORK_DIR = work_dir() / "timing"


# ============================================================================ pure figures
def period_cycles(rate_hz: float) -> float:
    """CPU cycles in one control period at ``rate_hz``."""
    return F_CPU / float(rate_hz)


def wire_sizes() -> dict[str, int]:
    """Bytes on the wire of every message (COBS + delimiter), from firmware/protocol.toml."""
    from .core.protocol import default_protocol_path, load_protocol

    proto = load_protocol(default_protocol_path())
    return {m.name: m.wire_size for m in proto.messages}


def link_direction(rate_hz: float, baud: int, bytes_per_period: float) -> dict[str, Any]:
    """Load of one direction of the serial line: bytes/period against the real and simavr rates."""
    out: dict[str, Any] = {"bytes_per_period": bytes_per_period,
                           "bytes_per_s": bytes_per_period * rate_hz}
    for label, bits in (("real", UART_BITS_REAL), ("simavr", UART_BITS_SIMAVR)):
        line_bps = baud / bits
        util = bytes_per_period * rate_hz / line_bps
        out[label] = {"bits_per_byte": bits, "line_bytes_per_s": line_bps, "utilisation": util,
                      "transfer_ms": 1e3 * bytes_per_period / line_bps,
                      "max_rate_hz": line_bps / bytes_per_period if bytes_per_period else math.inf,
                      "ok": util <= LINK_BUDGET}
    return out


def serial_budget(rate_hz: float, baud: int, diag_every: int = 0,
                  sizes: Mapping[str, int] | None = None, pose_message: str = "POSE") -> dict[str, Any]:
    """Bytes per period each way (``pose_message`` up, POSE or POSE_ONLY as the rig sends for
    the spec's feedback; TELEMETRY + DIAG/N down) against the line rate.

    COMMAND frames (START/STOP) are sent once per run and left out.
    """
    sizes = dict(sizes or wire_sizes())
    up = float(sizes[pose_message])
    down = float(sizes["TELEMETRY"]) + (sizes["DIAG"] / diag_every if diag_every else 0.0)
    doc = {"baud": baud, "rate_hz": rate_hz,
           "frames": {"host_to_board": {pose_message: sizes[pose_message]},
                      "board_to_host": {"TELEMETRY": sizes["TELEMETRY"],
                                        **({"DIAG": sizes["DIAG"], "diag_every": diag_every}
                                           if diag_every else {})}},
           "host_to_board": link_direction(rate_hz, baud, up),
           "board_to_host": link_direction(rate_hz, baud, down)}
    for label in ("real", "simavr"):
        doc[f"max_rate_hz_{label}"] = min(doc["host_to_board"][label]["max_rate_hz"],
                                          doc["board_to_host"][label]["max_rate_hz"])
    return doc


def sampled_data_limit(kind: str, gains: Any, axis: int, period_s: float) -> float:
    """Largest mu for which the boundary layer is stable at period h (inf: no condition).

    ARSSMC: ``2 delta / (kd h)`` (docs/paper.md); ARSMC: ``delta (2 / (kd h) - lam)``
    (``s_dot = -kd (lam + mu/delta) s`` held over h); PID has no switching term.
    """
    if kind == "arssmc":
        return 2.0 * gains.delta[axis] / (gains.kd[axis] * period_s)
    if kind == "arsmc":
        return gains.delta[axis] * (2.0 / (gains.kd[axis] * period_s) - gains.lam[axis])
    return math.inf


def mu_trend(t: np.ndarray, mu: np.ndarray, cap: float = math.inf,
             tail_fraction: float = TREND_TAIL_FRACTION) -> dict[str, Any]:
    """max, final value and the rise over the last ``tail_fraction`` of the run of one mu trace."""
    t = np.asarray(t, dtype=float)
    mu = np.asarray(mu, dtype=float)
    if mu.size == 0:
        return {"max": 0.0, "final": 0.0, "slope_per_s": 0.0, "growing": False, "at_cap": False}
    t_end = float(t[-1])
    i0 = int(np.searchsorted(t, t_end - tail_fraction * (t_end - float(t[0]))))
    i0 = min(i0, mu.size - 1)
    span = t_end - float(t[i0])
    rise = float(mu[-1] - mu[i0])
    slope = rise / span if span > 0 else 0.0
    final = float(mu[-1])
    at_cap = math.isfinite(cap) and final >= cap * (1 - 1e-6)
    growing = (not at_cap) and rise > 1e-6 * max(1.0, abs(final))
    return {"max": float(np.max(mu)), "final": final, "slope_per_s": slope, "growing": growing,
            "at_cap": at_cap}


def sampled_data_axis(mu_max: float, trend: Mapping[str, Any], limit: float,
                      cap: float = math.inf) -> dict[str, Any]:
    """The sampled-data condition on one axis: margin ``limit / mu_max``, and its outlook."""
    ok = mu_max < limit
    margin = limit / mu_max if mu_max > 0 else math.inf
    bounded = math.isfinite(cap) and cap < limit  # the cap keeps mu below the limit for ever
    out = {"mu_max": mu_max, "limit": limit, "margin": margin, "ok": ok, "cap": cap,
           "cap_below_limit": bounded, "growing": bool(trend.get("growing")),
           "slope_per_s": trend.get("slope_per_s", 0.0)}
    if trend.get("growing") and ok and not bounded and trend.get("slope_per_s", 0) > 0:
        out["time_to_limit_s"] = (limit - trend["final"]) / trend["slope_per_s"]
    return out


def chatter_metrics(u: np.ndarray, rate_hz: float) -> dict[str, float]:
    """Total variation per second of the wheel voltages, and the share of their power above
    ``rate/4`` (the upper half of the band a ``rate`` Hz loop can produce)."""
    u = np.asarray(u, dtype=float)
    if u.ndim == 1:
        u = u[:, None]
    n = u.shape[0]
    if n < 4:
        return {"tv_per_s": 0.0, "hf_share": 0.0}
    duration = (n - 1) / rate_hz
    tv = float(np.abs(np.diff(u, axis=0)).sum()) / duration
    x = u - u.mean(axis=0)
    p = np.abs(np.fft.rfft(x, axis=0)) ** 2
    f = np.fft.rfftfreq(n, 1.0 / rate_hz)
    total = float(p[1:].sum())
    hf = float(p[f >= rate_hz / 4].sum())
    return {"tv_per_s": tv, "hf_share": hf / total if total > 0 else 0.0}


def block_means(u: np.ndarray, factor: int) -> np.ndarray:
    """Means over consecutive blocks of ``factor`` samples (a fast run seen at the slow rate)."""
    u = np.asarray(u, dtype=float)
    if u.ndim == 1:
        u = u[:, None]
    n = (u.shape[0] // factor) * factor
    return u[:n].reshape(-1, factor, u.shape[1]).mean(axis=1)


def chatter_check(u_slow: np.ndarray, rate_hz: float, u_fast: np.ndarray, fast_rate_hz: float,
                  slow_ok: bool = True, fast_ok: bool = True) -> dict[str, Any]:
    """Does the run at ``rate_hz`` chatter compared with the faster reference run?

    The reference's voltages are averaged over each slow period (:func:`block_means`), so
    both are compared at the slow rate. Chatter = TV per second above
    :data:`CHATTER_TV_RATIO` times the reference's, or a divergence that the reference run
    does not have. The high-frequency share (power above rate/4) of both is reported.
    """
    factor = max(1, int(round(fast_rate_hz / rate_hz)))
    slow = chatter_metrics(u_slow, rate_hz)
    fast = chatter_metrics(block_means(u_fast, factor), rate_hz)
    ratio = slow["tv_per_s"] / fast["tv_per_s"] if fast["tv_per_s"] > 0 else (
        math.inf if slow["tv_per_s"] > 0 else 1.0)
    chatter = ratio > CHATTER_TV_RATIO or (fast_ok and not slow_ok)
    return {"rate_hz": rate_hz, "reference_rate_hz": fast_rate_hz, "tv_per_s": slow["tv_per_s"],
            "reference_tv_per_s": fast["tv_per_s"], "tv_ratio": ratio, "ratio_limit": CHATTER_TV_RATIO,
            "hf_share": slow["hf_share"], "reference_hf_share": fast["hf_share"],
            "diverged": not slow_ok, "reference_diverged": not fast_ok, "ok": not chatter}


# ---------------------------------------------------------------------------- .su files
@dataclass(frozen=True)
class StackUsage:
    """One line of a GCC ``-fstack-usage`` file: ``file:line:col:function<TAB>bytes<TAB>kind``."""

    file: str
    line: int
    function: str
    bytes: int
    qualifier: str  # "static", "dynamic", "dynamic,bounded"

    @property
    def bounded(self) -> bool:
        return self.qualifier == "static" or "bounded" in self.qualifier


_SU_LINE = re.compile(r"^(?P<file>.*?):(?P<line>\d+):(?P<col>\d+):(?P<func>.*)\t(?P<bytes>\d+)\t(?P<q>[\w,]+)\s*$")


def parse_su(text: str) -> list[StackUsage]:
    """Parse one ``.su`` file; lines that do not match are skipped."""
    out = []
    for raw in text.splitlines():
        m = _SU_LINE.match(raw)
        if m:
            out.append(StackUsage(m["file"], int(m["line"]), m["func"], int(m["bytes"]), m["q"]))
    return out


def load_su(build_dir: str | Path) -> list[StackUsage]:
    """Every ``.su`` entry under a PlatformIO build folder, largest frame first."""
    entries: list[StackUsage] = []
    for p in sorted(Path(build_dir).rglob("*.su")):
        entries.extend(parse_su(p.read_text(encoding="utf-8", errors="replace")))
    return sorted(entries, key=lambda e: (-e.bytes, e.file, e.line, e.function))


def su_summary(entries: Sequence[StackUsage], top: int = 8) -> dict[str, Any]:
    """Largest frames and the unbounded (dynamic) ones, from ``.su`` entries."""
    return {"functions": len(entries),
            "largest": [{"function": e.function, "file": e.file, "line": e.line, "bytes": e.bytes,
                         "qualifier": e.qualifier} for e in list(entries)[:top]],
            "unbounded": [f"{e.file}:{e.line}:{e.function}" for e in entries if not e.bounded],
            "note": ("frames of the pre-LTO compile (-fstack-usage -ffat-lto-objects); avr-gcc 5.4 "
                     "writes no call graph, so the worst-case depth is the measured high-water mark")}


# ---------------------------------------------------------------------------- static stack
_FUNC = re.compile(r"^([0-9a-f]+) <(.+)>:$")
_INSN = re.compile(r"^\s*([0-9a-f]+):\s+(?:[0-9a-f]{2} )+\s*(\S+)\s*([^;]*)(?:;(.*))?$")
_TARGET = re.compile(r"0x([0-9a-f]+)\s*<([^>]*)>")


def parse_disassembly(text: str) -> dict[int, dict[str, Any]]:
    """Functions of ``avr-objdump -d -C`` output: ``{entry: {name, insns: [(addr, op, args, target)]}}``."""
    funcs: dict[int, dict[str, Any]] = {}
    cur = None
    for line in text.splitlines():
        m = _FUNC.match(line)
        if m:
            cur = {"name": m[2], "insns": []}
            funcs[int(m[1], 16)] = cur
            continue
        m = _INSN.match(line)
        if m and cur is not None:
            t = _TARGET.search(m[4] or "")
            cur["insns"].append((int(m[1], 16), m[2], m[3].strip(), int(t[1], 16) if t else None))
    return funcs


def frame_bytes(insns: Sequence[tuple]) -> int:
    """Bytes a function puts on the stack itself: pushes, ``rcall .+0`` (3-byte PC) and the frame
    allocated after ``in r28, 0x3d`` (``sbiw r28, N`` or ``subi r28, lo`` / ``sbc(i) r29, hi``)."""
    total = 0
    for i, (_a, op, args, _t) in enumerate(insns):
        if op == "push":
            total += 1
        elif op == "rcall" and args.replace(" ", "") == ".+0":
            total += 3
        elif op == "in" and args.replace(" ", "") == "r28,0x3d":
            for _a2, op2, args2, _t2 in insns[i + 1:i + 5]:
                a2 = args2.replace(" ", "")
                if op2 == "sbiw" and a2.startswith("r28,"):
                    total += int(a2.split(",")[1], 0)
                    break
                if op2 == "subi" and a2.startswith("r28,"):
                    lo = int(a2.split(",")[1], 0)
                    hi = 0
                    j = insns.index((_a2, op2, args2, _t2))
                    if j + 1 < len(insns) and insns[j + 1][1] == "sbci" and insns[j + 1][2].replace(" ", "").startswith("r29,"):
                        hi = int(insns[j + 1][2].replace(" ", "").split(",")[1], 0)
                    n = lo + 256 * hi
                    if n < 0x8000:
                        total += n
                    break
    return total


def static_stack(funcs: Mapping[int, Mapping[str, Any]], data_words: Iterable[int] = (),
                 pc_bytes: int = 3) -> dict[str, Any]:
    """Worst-case stack depth from the call graph of the final (post-LTO) code.

    depth(f) = frame(f) + max over its calls of (return address + depth(callee)), tail jumps
    to another function counted like calls without a return address; an indirect call
    (``icall``/``eicall``) may reach any function whose word address is stored in .data (the
    vtables; ``data_words``). ``ijmp``/``eijmp`` (``__tablejump2__``: switch tables and the
    constructor table) continue in the caller's code and add nothing. The bound is ``main``'s
    depth plus its return address plus the deepest ISR (``__vector_N``, plus the PC the
    interrupt pushes); Arduino's ISRs do not nest.
    """
    funcs = {a: f for a, f in funcs.items() if f["name"] != "__vectors"}
    by_name = {f["name"]: a for a, f in funcs.items()}
    indirect = sorted({2 * w for w in data_words if 2 * w in funcs and funcs[2 * w]["name"] != "__vectors"})
    edges: dict[int, list[tuple[int, int]]] = {}
    indirect_sites: list[str] = []
    for a, f in funcs.items():
        out = []
        for _ia, op, args, target in f["insns"]:
            if op in ("call", "rcall") and target in funcs and target != a:
                out.append((target, pc_bytes))
            elif op in ("jmp", "rjmp") and target in funcs and target != a:
                out.append((target, 0))
            elif op in ("icall", "eicall"):
                out.extend((t, pc_bytes) for t in indirect if t != a)
                indirect_sites.append(f["name"])
        edges[a] = out
    memo: dict[int, tuple[int, tuple[str, ...]]] = {}
    recursive: set[str] = set()
    active: set[int] = set()

    def depth(a: int) -> tuple[int, tuple[str, ...]]:
        if a in memo:
            return memo[a]
        if a in active:
            recursive.add(funcs[a]["name"])
            return 0, ()
        active.add(a)
        own = frame_bytes(funcs[a]["insns"])
        best, chain = 0, ()
        for t, ret in edges.get(a, ()):
            d, c = depth(t)
            if ret + d > best:
                best, chain = ret + d, c
        active.discard(a)
        memo[a] = (own + best, (funcs[a]["name"],) + chain)
        return memo[a]

    if "main" not in by_name:
        return {"available": False, "reason": "no main in the disassembly"}
    main_d, main_chain = depth(by_name["main"])
    isrs = {n: depth(a) for n, a in by_name.items() if re.fullmatch(r"__vector_\d+", n) and n != "__vector_0"}
    worst_isr = max(isrs.items(), key=lambda kv: kv[1][0], default=(None, (0, ())))
    return {"available": True, "bound_bytes": main_d + pc_bytes + worst_isr[1][0] + pc_bytes,
            "main_bytes": main_d + pc_bytes, "isr_bytes": worst_isr[1][0] + pc_bytes,
            "worst_isr": worst_isr[0], "main_chain": list(main_chain), "isr_chain": list(worst_isr[1][1]),
            "indirect_call_sites": sorted(set(indirect_sites)),
            "indirect_targets": [funcs[t]["name"] for t in indirect], "recursive": sorted(recursive),
            "note": "frames from the final code's prologues (pushes, frame allocation), call graph from "
                    "its disassembly; indirect calls may reach any function stored in .data (vtables)"}


def static_stack_of_elf(elf_path: str | Path) -> dict[str, Any]:
    """:func:`static_stack` of a firmware ELF, through avr-objdump (unavailable without it)."""
    import shutil
    import subprocess

    objdump = shutil.which("avr-objdump")
    if objdump is None:
        return {"available": False, "reason": "avr-objdump not found"}
    proc = subprocess.run([objdump, "-d", "-C", str(elf_path)], capture_output=True, text=True)
    if proc.returncode != 0:
        return {"available": False, "reason": proc.stderr.strip()[-200:]}
    data = elf.section_bytes(elf_path, ".data")
    words = [int.from_bytes(data[i:i + 2], "little") for i in range(0, len(data) - 1, 2)]
    return static_stack(parse_disassembly(proc.stdout), words)


# ---------------------------------------------------------------------------- steps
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
      upper bound: :data:`~arssmc.boards.emulated.SLEEP_WAKE_CYCLES`);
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


@dataclass(frozen=True)
class Check:
    """One line of the verdict."""

    name: str
    ok: bool
    value: str
    limit: str
    margin: str
    reason: str = ""

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "ok": self.ok, "value": self.value, "limit": self.limit,
                "margin": self.margin, "reason": self.reason}


def verdict(checks: Sequence[Check]) -> dict[str, Any]:
    """FEASIBLE when every check passes; the failing ones are the reasons."""
    failing = [c for c in checks if not c.ok]
    return {"feasible": not failing, "verdict": "FEASIBLE" if not failing else "INFEASIBLE",
            "reasons": [c.reason or f"{c.name}: {c.value} vs {c.limit}" for c in failing],
            "checks": [c.to_json() for c in checks]}


# ============================================================================ emulator runs
@dataclass
class EmulatorRun:
    """Raw measurements of one lockstep run of the firmware on the emulated board."""

    trajectory: str
    kind: str
    rate_hz: float
    status: dict[str, Any]
    periods: int
    board_s: float
    wall_s: float
    step_begin: np.ndarray
    step_cycles: np.ndarray
    phases: dict[str, np.ndarray]  # per step, summed over the phase's occurrences in it
    step_net_cycles: np.ndarray  # step_cycles net of interrupts (RegionPair.net_cycles)
    phases_net: dict[str, np.ndarray]  # phases net of interrupts
    fw_step_cycles: np.ndarray
    fw_status: np.ndarray
    fw_overruns_last: int
    emu_fw_interval: np.ndarray  # begin of telemetry phase - begin of step, per step
    # per board period k = [begin of step k, begin of step k+1), from the harness's snapshots
    # (NaN where a snapshot is missing, and for the last step): hw cycles beyond the step
    decode_after: np.ndarray  # poll_serial work outside the step (minus empty polls, + ISR hw)
    isr_after: np.ndarray  # ISRs outside the step and poll_serial (measured + 15 each)
    step_isr_hw: np.ndarray  # 5 cycles per ISR inside the step (simavr's shortfall)
    snaps_dropped: int
    isr: dict[int, dict[str, int]]
    calls: dict[str, int] | None
    stack: dict[str, int] | None
    build: dict[str, Any]
    link: dict[str, Any]
    pairs_dropped: int
    fw_slips_last: int = 0  # TELEMETRY slips of the last frame
    mu_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    mu: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    diag_frames: int = 0

    @property
    def running(self) -> np.ndarray:
        """Steps that ran the controller (the estimator phase is marked only then)."""
        return self.phases["estimator"] > 0


def project_dir(spec: Spec, kind: str, trajectory: str, work_dir: Path | None = None) -> Path:
    tag = trajectory
    if trajectory not in TRAJECTORIES:  # a file: its stem and where it is (two circle.toml apart)
        where = hashlib.sha256(str(Path(trajectory).resolve()).encode()).hexdigest()[:8]
        tag = f"{Path(trajectory).stem}-{where}"
    rate = f"{spec.controller.rate_hz:g}".replace(".", "p")
    return (work_dir or DEFAULT_WORK_DIR) / f"{spec.name}-{spec.sha256[:8]}-{kind}-{tag}-{rate}hz"


def build_firmware(spec: Spec, kind: str, trajectory: str, project: Path) -> dict[str, Any]:
    """Generate and build the ATmega2560 firmware; flash/RAM of its ELF and the .su frames."""
    from arssmc_codegen import pio
    from arssmc_codegen.generate import generate

    generate(spec, project, kind, trajectory)
    res = pio.build(project, "megaADK")
    return {"elf": str(res.elf_path), "flash_bytes": res.flash_bytes, "ram_bytes": res.ram_bytes,
            "flash_max": res.flash_max or FLASH_BYTES, "ram_max": res.ram_max or SRAM_BYTES,
            "build_dir": str(res.elf_path.parent)}


def phase_ids(project: Path) -> tuple[int, dict[str, int]]:
    """The step's region id and ``{phase: id}`` from the generated ``src/config.h``
    (``#define CTL_PHASE_<NAME> <id>u``); the defaults of :data:`PHASES` when absent."""
    found: dict[str, int] = {}
    cfg = Path(project) / "src" / "config.h"
    if cfg.is_file():
        for m in re.finditer(r"^#define CTL_PHASE_(\w+) (\d+)u?\b", cfg.read_text(), re.M):
            found[m[1].lower()] = int(m[2])
    step = found.pop("step", STEP_REGION)
    ids = {name: found.get(name, rid) for name, rid in PHASES}
    return step, ids


def _poll_serial_pc(elf_path: Path) -> int | None:
    """Entry of the firmware's ``poll_serial`` (the link decoder the main loop calls)."""
    found = [v for k, v in elf.symbols(elf_path).items() if "poll_serial" in k and v < 0x40000]
    return found[0] if len(found) == 1 else None


def _measuring_board_class():
    """The rig's emulated board, plus stack painting, ISR/call accounting and a telemetry tap."""
    from .boards.base import Transport
    from .boards.emulated import EmulatedBoard, stack_paint_address
    from .boards.emulated_rig import EmulatedRigBoard
    from .core.protocol import LinkReceiver

    class _Tap(Transport):
        def __init__(self, inner: Transport, frames: list):
            self.inner = inner
            self.rx = LinkReceiver("board_to_host")
            self.frames = frames

        def write(self, data: bytes) -> None:
            self.inner.write(data)

        def read_available(self) -> bytes:
            data = self.inner.read_available()
            for f in self.rx.feed(data):
                if f.name in ("TELEMETRY", "DIAG"):
                    self.frames.append((f.name, f.fields))
            return data

    class MeasuringBoard(EmulatedRigBoard):
        def __init__(self, elf_path: Path, spec: Spec, step_region: int = STEP_REGION):
            super().__init__(elf_path, spec)
            wheels = spec.board.wheels
            self.poll_pc = _poll_serial_pc(Path(elf_path))
            self.emu = EmulatedBoard(Path(elf_path).resolve(), pwm_pins=[w.pwm for w in wheels],
                                     dir_pins=[w.dir[0] for w in wheels], baud=spec.board.baud,
                                     mode="lockstep", record_pairs=8192,
                                     stack_paint_from=stack_paint_address(elf_path),
                                     profile_pcs=(self.poll_pc,) if self.poll_pc is not None else (),
                                     snap_region=step_region)
            self.frames: list = []
            self.snaps: list = []
            self.final: tuple | None = None

        def open(self) -> Transport:
            return _Tap(super().open(), self.frames)

        def _collect(self) -> None:
            super()._collect()
            self.snaps.extend(self.emu.snapshots())

        def close(self) -> None:
            try:
                if self.emu._proc is not None:  # noqa: SLF001 - still running: read the totals
                    self.final = (self.emu.stack(), self.emu.interrupts(),
                                  self.emu.calls() if self.poll_pc is not None else {})
            except Exception:  # the harness may be gone; close must not fail
                pass
            super().close()

    return MeasuringBoard


def measure_emulated(spec: Spec, kind: str, trajectory: str, duration_s: float | None = None,
                     work_dir: Path | None = None) -> EmulatorRun:
    """Build the firmware and run one trajectory on the emulated board in lockstep, measuring."""
    from .rig import run_hil

    spec = spec.with_controller(kind)
    project = project_dir(spec, kind, trajectory, work_dir)
    build = build_firmware(spec, kind, trajectory, project)
    step_id, ids = phase_ids(project)
    board = _measuring_board_class()(Path(build["elf"]), spec, step_id)
    from .progress import Progress
    from .core.trajectory import load_trajectory

    h = spec.controller.period_s
    total_s = duration_s or spec.experiment.duration_s or load_trajectory(trajectory).duration_s
    bar = Progress(f"timing: trajectory {trajectory}", total_s, bar=False)
    t0 = time.monotonic()
    res = run_hil(spec, trajectory, board, kind, log_path=None, duration_s=duration_s,
                  progress=lambda k, n: bar.update(k * h))
    wall = time.monotonic() - t0
    if res.error is not None:  # the board died or the rig failed: no measurement to report
        raise res.error

    rc, rb, rn = board.region_cycles(), board.region_begin_cycles(), board.region_net_cycles()
    b1 = np.asarray(rb.get(step_id, []), dtype=np.int64)
    d1 = np.asarray(rc.get(step_id, []), dtype=np.int64)
    e1 = b1 + d1

    def per_step(cycles: Mapping[int, list[int]], rid: int) -> np.ndarray:
        return assign_to_steps(b1, e1, np.asarray(rb.get(rid, []), dtype=np.int64),
                               np.asarray(cycles.get(rid, []), dtype=np.int64))

    phases = {name: per_step(rc, rid) for name, rid in ids.items()}
    phases_net = {name: per_step(rn, rid) for name, rid in ids.items()}
    # the firmware's interval: step begin marker .. the telemetry phase's begin marker
    b8 = np.asarray(rb.get(ids["telemetry"], []), dtype=np.int64)
    first8 = np.full(b1.size, -1, dtype=np.int64)
    if b8.size and b1.size:
        idx = np.searchsorted(b1, b8, side="right") - 1
        ok = (idx >= 0) & (b8 <= e1[np.clip(idx, 0, None)])
        first8[idx[ok]] = b8[ok]
    emu_interval = np.where(first8 >= 0, first8 - b1, d1)

    tel = [f for n, f in board.frames if n == "TELEMETRY"]
    diag = [f for n, f in board.frames if n == "DIAG"]
    fw_steps = np.asarray([int(f["step_cycles"]) for f in tel], dtype=np.int64)
    fw_status = np.asarray([int(f["status"]) for f in tel], dtype=np.int64)
    stack = isr = calls = None
    if board.final is not None:
        st, isr_stats, call_stats = board.final
        stack = {"from": st.from_addr, "lowest": st.lowest_addr, "ramend": st.ramend,
                 "used_bytes": st.used_bytes}
        isr = {v: {"count": s.count, "sum": s.sum_cycles, "max": s.max_cycles,
                   "in_region_count": s.in_region_count, "in_region_cycles": s.in_region_cycles,
                   "in_call_count": s.in_call_count, "in_call_cycles": s.in_call_cycles,
                   "idle_count": s.idle_count, "idle_cycles": s.idle_cycles}
               for v, s in isr_stats.items()}
        c = call_stats.get(board.poll_pc) if board.poll_pc is not None else None
        if c is not None:
            calls = {"pc": c.pc, "count": c.count, "sum": c.sum_cycles, "min": c.min_cycles,
                     "max": c.max_cycles, "outside_count": c.outside_count,
                     "outside_sum": c.outside_sum_cycles, "outside_min": c.outside_min_cycles,
                     "outside_max": c.outside_max_cycles}
    decode_after, isr_after, step_isr_hw = per_period_extra(
        b1, [(s.cycle, s.call_count, s.call_cycles, s.isr_in_region_count, s.isr_in_region_cycles,
              s.isr_in_call_count, s.isr_in_call_cycles, s.isr_idle_count, s.isr_idle_cycles)
             for s in board.snaps], calls["outside_min"] if calls and calls["outside_count"] else 0)
    run = res.run
    mu_t = np.zeros(0)
    mu = np.zeros((0, 3))
    if diag:
        mu_t = np.asarray([int(f["tick"]) * spec.controller.period_s for f in diag])
        mu = np.asarray([tuple(f["mu"]) for f in diag], dtype=float)
    return EmulatorRun(
        trajectory=trajectory, kind=kind, rate_hz=spec.controller.rate_hz,
        status={"state": run.status.state, "time_s": run.status.time_s, "reason": run.status.reason},
        periods=len(run.t), board_s=float(run.t[-1]) if len(run.t) else 0.0, wall_s=wall,
        step_begin=b1, step_cycles=d1, phases=phases,
        step_net_cycles=np.asarray(rn.get(step_id, []), dtype=np.int64), phases_net=phases_net,
        fw_step_cycles=fw_steps, fw_status=fw_status,
        fw_overruns_last=int(tel[-1]["overruns"]) if tel else 0,
        fw_slips_last=int(tel[-1]["slips"]) if tel else 0, emu_fw_interval=emu_interval,
        decode_after=decode_after, isr_after=isr_after, step_isr_hw=step_isr_hw,
        snaps_dropped=int(board.emu.snaps_dropped),
        isr=isr or {}, calls=calls, stack=stack, build=build, link=res.link,
        pairs_dropped=int(getattr(board.emu, "pairs_dropped", 0)), mu_t=mu_t, mu=mu,
        diag_frames=len(diag))


# ============================================================================ model runs
@dataclass
class ModelRun:
    trajectory: str
    rate_hz: float
    ok: bool
    status: str
    t: np.ndarray
    mu: np.ndarray
    u: np.ndarray


def spec_ref(spec: Spec) -> tuple[str, str]:
    """What a worker process needs to load ``spec`` again: its file and the --disturbance
    choice (``"none"`` when this spec runs without one)."""
    return (str(Path(spec.source).resolve()),
            "none" if spec.experiment.disturbance.kind == "none" else "spec")


def _load_ref(ref: str | tuple[str, str]) -> Spec:
    from .core.spec import load_spec

    path, choice = (ref, "spec") if isinstance(ref, str) else ref
    return load_spec(path).with_disturbance(choice)


def model_run(spec_path: str | tuple[str, str], kind: str, trajectory: str, rate_hz: float,
              duration_s: float | None, noise_free: bool = False) -> ModelRun:
    """One float32 model run (the firmware's arithmetic) at ``rate_hz``; ``noise_free``
    turns the sensor's noise and quantisation off."""
    from dataclasses import replace

    from .core.sim import simulate

    spec = _load_ref(spec_path)
    if noise_free:
        spec = replace(spec, sensor=replace(spec.sensor, position_noise_m=0.0, angle_noise_rad=0.0,
                                            position_quantum_m=0.0, angle_quantum_rad=0.0))
    run = simulate(spec, trajectory, kind, rate_hz=rate_hz, dtype=np.float32,
                   duration_s=_clip_duration(duration_s, trajectory))
    status = run.status.state if run.status.time_s is None else f"{run.status.state} at {run.status.time_s:.4g} s"
    return ModelRun(trajectory, rate_hz, run.status.state == "ok", status, run.t, run.mu, run.u)


def _clip_duration(duration_s: float | None, trajectory: str) -> float | None:
    from .core.trajectory import load_trajectory

    if duration_s is None:
        return None
    return min(float(duration_s), load_trajectory(trajectory).duration_s)


def _model_task(args: tuple) -> ModelRun:
    return model_run(*args)


def _emulator_task(args: tuple) -> EmulatorRun:
    spec_path, rate, kind, traj, duration, work_dir = args
    spec = _load_ref(spec_path)
    if rate is not None:
        spec = spec.with_rate(rate)
    return measure_emulated(spec, kind, traj, duration, work_dir)


# ============================================================================ the report
def _gains(spec: Spec, kind: str, trajectory: str):
    """The gain set the firmware compiles in: the override of the trajectory's name, if any."""
    from .core.trajectory import load_trajectory

    name = trajectory if trajectory in TRAJECTORIES else load_trajectory(trajectory).name
    return spec.controller.gains_for(kind, name)


def timing_trajectories(spec: Spec, arg: str | None) -> list[str]:
    """The trajectories ``timing`` measures: ``--trajectory T[,T...]``; by default the spec's
    ``experiment.trajectory`` when it names a file (relative to the spec file), else I and II.
    Each is loaded once here, so that a bad one is refused (SpecError) before any build."""
    from .core.errors import SpecError
    from .core.trajectory import load_trajectory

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
        g = _gains(spec, kind, traj)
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
    from .core.protocol import decode_flags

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


def frames_in_flight(frames: Mapping[str, int]) -> int:
    """TELEMETRY frames a run may end with still on the board's UART, its steps already
    counted: the last step's own, plus, with DIAG frames on, the ones queued behind a DIAG
    (a DIAG delays the TELEMETRY after it by its length; ``frames`` as in serial_budget)."""
    diag = frames.get("DIAG", 0) if frames.get("diag_every") else 0
    return 1 + math.ceil(diag / frames["TELEMETRY"])


def build_checks(doc: Mapping[str, Any]) -> list[Check]:
    """Every margin of the report as a :class:`Check` (the verdict's lines)."""
    checks: list[Check] = []
    cpu = doc["cpu"]["budget"]
    checks.append(Check(
        "cpu", cpu["ok"], f"{100 * cpu['utilisation']:.1f} % worst case ({cpu['busy_cycles']:,.0f} cycles)",
        f"<= {100 * cpu['budget']:.0f} % of {cpu['period_cycles']:,.0f}", f"{100 * cpu['margin']:+.1f} %",
        f"CPU: worst case {100 * cpu['utilisation']:.1f} % of the period exceeds the "
        f"{100 * cpu['budget']:.0f} % budget (controller.cpu_budget_fraction)"))
    for t, fw in doc["firmware"]["trajectories"].items():
        over = fw["fw_overruns"] + fw["emulator_schedule"]["overruns"]
        checks.append(Check(
            f"overruns {t}", over == 0,
            f"firmware {fw['fw_overruns']}, emulator {fw['emulator_schedule']['overruns']} "
            f"(slips {fw['emulator_schedule']['slips']})", "0", "-",
            f"overruns on trajectory {t}: the firmware counted {fw['fw_overruns']}, the emulator's "
            f"step times give {fw['emulator_schedule']['overruns']}"))
        sl = fw["slips_check"]
        checks.append(Check(
            f"slips {t}", bool(sl["ok"]), f"firmware {sl['firmware']}, emulator {sl['emulator']}",
            "equal", "-",
            f"slips on trajectory {t}: the firmware reported {sl['firmware']}, the emulator's step "
            f"start times give {sl['emulator']} over the {sl['steps']} steps with telemetry"))
        xc = fw["cross_check"]
        checks.append(Check(
            f"cross-check {t}", bool(xc.get("ok")),
            f"{100 * xc.get('within_64', 0):.1f} % within 64 cycles (offset {xc.get('offset_cycles', 0):.0f})",
            f">= {100 * CROSS_CHECK_SHARE:.0f} %", "-",
            f"firmware step time disagrees with the emulator on trajectory {t} "
            f"({xc.get('reason') or 'see firmware.cross_check'})"))
        in_flight = frames_in_flight(doc["serial"]["frames"]["board_to_host"])
        if fw["unmatched_steps"] > in_flight or fw["pairs_dropped"]:
            checks.append(Check(f"measurement {t}", False, f"{fw['unmatched_steps']} steps without telemetry, "
                                f"{fw['pairs_dropped']} region pairs dropped", f"<= {in_flight}, 0", "-",
                                f"incomplete measurement on trajectory {t}"))
    for direction in ("host_to_board", "board_to_host"):
        d = doc["serial"][direction]["real"]
        checks.append(Check(
            f"link {direction.replace('_', ' ')}", d["ok"], f"{100 * d['utilisation']:.1f} % (10 bit/B)",
            f"<= {100 * LINK_BUDGET:.0f} %", f"{100 * (LINK_BUDGET - d['utilisation']):+.1f} %",
            f"serial link {direction.replace('_', ' ')}: {100 * d['utilisation']:.0f} % of "
            f"{doc['serial']['baud']} baud"))
    mem = doc.get("memory") or {}
    if mem:
        checks.append(Check("flash", mem["flash_bytes"] <= mem["flash_max"], f"{mem['flash_bytes']:,} B",
                            f"<= {mem['flash_max']:,} B", f"{mem['flash_max'] - mem['flash_bytes']:,} B",
                            "flash: the firmware does not fit"))
        ok = mem["stack_worst_bytes"] is not None and mem["ram_total_bytes"] <= mem["sram_bytes"]
        checks.append(Check("ram", ok, f"{mem['static_ram_bytes']:,} B static + "
                            f"{mem['stack_worst_bytes'] or 0:,} B stack",
                            f"<= {mem['sram_bytes']:,} B", f"{mem['ram_free_bytes']:,} B",
                            "RAM: static data + worst-case stack exceed the SRAM" if mem[
                                "stack_worst_bytes"] is not None else "RAM: no stack figure"))
    sd = doc["sampled_data"]
    if sd.get("applicable"):
        for t, tr in sd["trajectories"].items():
            for ax, a in tr["axes"].items():
                checks.append(Check(
                    f"sampled-data {t} {ax}", a["ok"], f"mu_max {a['mu_max']:.4g}",
                    f"< {a['limit']:.4g}", f"x{a['margin']:.3g}",
                    f"sampled-data condition {sd['condition']} on trajectory {t}, axis {ax}: mu reached "
                    f"{a['mu_max']:.4g} >= {a['limit']:.4g} at {sd['rate_hz']:g} Hz"))
    for t, c in doc["chatter"].items():
        checks.append(Check(
            f"chatter {t}", c["ok"], f"TV {c['tv_per_s']:.4g} V/s = x{c['tv_ratio']:.3g} of "
            f"{c['reference_rate_hz']:g} Hz", f"<= x{c['ratio_limit']:g}", "-",
            f"chatter on trajectory {t}: the {c['rate_hz']:g} Hz run's voltage TV is "
            f"x{c['tv_ratio']:.3g} that of the {c['reference_rate_hz']:g} Hz reference"
            + (" and it diverges" if c["diverged"] else "")))
    for t, r in doc["runs"].items():
        state = r["emulator"]["state"]
        checks.append(Check(f"emulated run {t}", state == "ok", state, "ok", "-",
                            f"the emulated run of trajectory {t} ended {state}: {r['emulator']['reason']}"))
    return checks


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
        emu_f = [pool.submit(_emulator_task, a) for a in emu_tasks]
        mod_f = [pool.submit(_model_task, a) for a in model_tasks]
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


# ============================================================================ sweep
def sweep_section(spec: Spec, kind: str, doc: Mapping[str, Any], duration_s: float | None,
                  jobs: int = 2, rates: Iterable[float] = SWEEP_RATES_HZ) -> dict[str, Any]:
    """Highest feasible rate: CPU and link from the measured cycles, sampled-data from model runs."""
    budget = doc["cpu"]["budget"]
    per_period = budget["per_period_cycles_excl_timer0"]
    f_cpu = cpu_limited_rate(per_period, budget["timer0_fraction"], budget["budget"])
    ser = doc["serial"]
    f_link = ser["max_rate_hz_real"] * LINK_BUDGET
    f_link_sim = ser["max_rate_hz_simavr"] * LINK_BUDGET
    rates = sorted({float(r) for r in rates} | {float(spec.controller.rate_hz)})
    rates = [r for r in rates if _valid_rate(r)]
    spec_path = spec_ref(spec)
    tasks = [(spec_path, kind, t, r, duration_s) for r in rates for t in doc["trajectories"]]
    with ProcessPoolExecutor(max_workers=max(1, jobs)) as pool:
        results = list(pool.map(_model_task, tasks))
    spec = _load_ref(spec_path).with_controller(kind)
    rows = []
    k = 0
    for r in rates:
        util = r * per_period / F_CPU + budget["timer0_fraction"]
        s_at = serial_budget(r, spec.board.baud, spec.board.telemetry_diag_every,
                             pose_message=POSE_MESSAGES[spec.controller.feedback])
        link_util = max(s_at["host_to_board"]["real"]["utilisation"], s_at["board_to_host"]["real"]["utilisation"])
        worst_ratio = 0.0
        model_ok = True
        for t in doc["trajectories"]:
            mr = results[k]
            k += 1
            model_ok &= mr.ok
            if kind != "pid":
                g = _gains(spec, kind, t)
                for j in range(3):
                    lim = sampled_data_limit(kind, g, j, 1.0 / r)
                    mu = float(np.max(mr.mu[:, j])) if mr.mu.size else 0.0
                    worst_ratio = max(worst_ratio, mu / lim if lim > 0 else math.inf)
        sd_ok = model_ok and worst_ratio < 1.0
        rows.append({"rate_hz": r, "cpu_utilisation": util, "cpu_ok": util <= budget["budget"],
                     "link_utilisation": link_util, "link_ok": link_util <= LINK_BUDGET,
                     "mu_over_limit": worst_ratio, "model_ok": model_ok, "sampled_data_ok": sd_ok,
                     "feasible": util <= budget["budget"] and link_util <= LINK_BUDGET and sd_ok})
    feasible = [row["rate_hz"] for row in rows if row["feasible"]]
    sd_rates = [row["rate_hz"] for row in rows if row["sampled_data_ok"]]
    return {"rates": rows, "cpu_limited_max_hz": f_cpu, "link_limited_max_hz": f_link,
            "link_limited_max_hz_simavr": f_link_sim,
            "sampled_data_min_hz": min(sd_rates) if sd_rates else None,
            "highest_feasible_hz": max(feasible) if feasible else None,
            "model": ("CPU: per-period work measured at the configured rate (step + decode + serial "
                      "ISRs) times the rate, plus timer 0's time-proportional load; link: bytes per "
                      "period on a 10-bit UART at the spec's baud; sampled-data: float32 model runs "
                      "at each rate with the spec's gains")}


def _valid_rate(rate: float) -> bool:
    """A rate the generator accepts: whole Hz with a whole-microsecond period dividing F_CPU."""
    if rate != int(rate) or rate <= 0:
        return False
    return 1_000_000 % int(rate) == 0 and F_CPU % int(rate) == 0


# ============================================================================ text
def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def format_report(doc: Mapping[str, Any]) -> str:
    """The compact human report."""
    L: list[str] = []
    cpu = doc["cpu"]
    b = cpu["budget"]
    period = cpu["period_cycles"]
    L.append(f"arssmc timing: spec {doc['spec']['name']!r} ({doc['spec']['sha256'][:8]}), {doc['controller']}, "
             f"{doc['rate_hz']:g} Hz (period {period:,.0f} cycles = {1e3 * doc['period_s']:g} ms), "
             f"{doc['baud']} baud; {doc['board']}")
    runs = ", ".join(f"{t}: {r['emulator_periods']} periods ({r['emulator_board_s']:.1f} s, "
                     f"{r['emulator']['state']})" for t, r in doc["runs"].items())
    L.append(f"runs: {runs}")
    L.append("")
    st = cpu["step"]
    L.append(f"1. control step (region 1, every step, emulator-exact): worst {st['max']:,.0f} cycles "
             f"({st['max'] / 16e3:.3f} ms, {_pct(st['max'] / period)}), mean of running steps "
             f"{st['running_steps']['mean']:,.0f}, p99 {st['running_steps']['p99']:,.0f}, "
             f"{st['count']:,} steps")
    hist = st["histogram"]
    if hist["counts"]:
        top = max(hist["counts"])
        for lo, hi, c in zip(hist["edges"], hist["edges"][1:], hist["counts"]):
            bar = "#" * max(1 if c else 0, round(30 * c / top))
            L.append(f"     {lo:>8,.0f}-{hi:<8,.0f} {c:>7,} {bar}")
    net = st["net_running_steps"]
    if net["count"]:
        L.append(f"   net of interrupts (the ISR runs inside and their response + RETI taken out): worst "
                 f"running step {net['max']:,.0f} cycles, mean {net['mean']:,.0f}")
    L.append(f"   {'phase':10} {'worst':>9} {'mean':>9} {'net worst':>10} {'net mean':>9}")
    for name, s in cpu["phases"].items():
        if s["count"]:
            L.append(f"   {name:10} {s['max']:>9,.0f} {s['mean']:>9,.0f} {s['net']['max']:>10,.0f} "
                     f"{s['net']['mean']:>9,.0f}")
    core = cpu["core"]
    if core["count"]:
        L.append(f"   core (estimator+reference+law+heun+pwm), interrupts included: worst {core['max']:,.0f} "
                 f"cycles, mean {core['mean']:,.0f}")
        L.append(f"   core net of interrupts: worst {core['net']['max']:,.0f} cycles, mean {core['net']['mean']:,.0f}; "
                 f"core target {core['target_cycles']:,}: {'met' if core['meets_target'] else 'MISSED'} "
                 f"(the interrupt load counts in the CPU budget, 3.)")
    L.append("")
    L.append("2. on-board counters vs the emulator")
    for t, fw in doc["firmware"]["trajectories"].items():
        xc, sc = fw["cross_check"], fw["emulator_schedule"]
        L.append(f"   {t}: firmware step_cycles worst {fw['fw_step_cycles']['max'] or 0:,.0f} mean "
                 f"{fw['fw_step_cycles']['mean'] or 0:,.0f} over {fw['telemetry_frames']:,} frames; "
                 f"{100 * xc.get('within_64', 0):.1f} % within 64 cycles of the emulator after an offset of "
                 f"{xc.get('offset_cycles', 0):.0f} (residual {xc.get('residual_min', 0):+.0f}..{xc.get('residual_max', 0):+.0f}) "
                 f"{'ok' if xc.get('ok') else 'FAIL'}")
        sl = fw["slips_check"]
        L.append(f"      overruns: firmware {fw['fw_overruns']} (OVERRUN flags {fw['fw_overrun_flags']}), emulator "
                 f"{sc['overruns']}; slips: firmware {sl['firmware']}, emulator {sl['emulator']} "
                 f"{'ok' if sl['ok'] else 'FAIL'}; start jitter max {sc['late_max_cycles'] / 16:.0f} us")
    L.append("")
    L.append(f"3. CPU budget per period (worst case): {b['worst_step_cycles']:,.0f} step + "
             f"{b['step_isr_hw_cycles']:,.0f} ISR overhead + {b['outside_step_cycles']:,.0f} outside the step "
             f"(link decode {b['decode_outside_cycles']['max']:,.0f}, ISRs {b['isr_outside_cycles']['max']:,.0f}) "
             f"= {b['busy_cycles']:,.0f} cycles = {_pct(b['utilisation'])} (mean {_pct(b['mean_utilisation'])}) "
             f"vs budget {_pct(b['budget'])}: {'ok' if b['ok'] else 'OVER'}")
    for name, v in cpu["interrupts"]["vectors"].items():
        L.append(f"   {name:12} {v['per_period']:6.1f}/period, {v['mean_cycles_hw']:5.0f} mean "
                 f"{v['max_cycles_hw']:4.0f} max cycles each = {v['load_cycles_per_period_hw']:,.0f} cycles/period")
    if not b["decode_measured"]:
        L.append("   (poll_serial not found in the ELF: the main loop's decoding is not counted)")
    L.append("")
    s = doc["serial"]
    L.append(f"4. serial link at {s['baud']} baud (real UART 10 bit/B = {s['baud'] / 10:,.0f} B/s; "
             f"simavr 11 bit/B = {s['baud'] / 11:,.0f} B/s)")
    for direction, label in (("host_to_board", "host->board"), ("board_to_host", "board->host")):
        d = s[direction]
        L.append(f"   {label}: {d['bytes_per_period']:.1f} B/period = {d['bytes_per_s']:,.0f} B/s: real "
                 f"{_pct(d['real']['utilisation'])} ({d['real']['transfer_ms']:.2f} ms/period), simavr "
                 f"{_pct(d['simavr']['utilisation'])}")
    L.append(f"   highest rate the link allows: {s['max_rate_hz_real']:.0f} Hz (real), "
             f"{s['max_rate_hz_simavr']:.0f} Hz (simavr)")
    L.append("")
    m = doc["memory"]
    if m:
        L.append(f"5. memory: flash {m['flash_bytes']:,} / {m['flash_max']:,} B ({_pct(m['flash_fraction'])}); "
                 f"RAM {m['static_ram_bytes']:,} B static (.data+.bss) + {m['stack_worst_bytes'] or 0:,} B stack "
                 f"= {m['ram_total_bytes']:,} / {m['sram_bytes']:,} B ({_pct(m['ram_fraction'])}), "
                 f"{m['ram_free_bytes']:,} B free")
        L.append(f"   stack: measured high-water mark {m['stack_high_water_bytes'] or 0:,} B (painting, both runs); "
                 f"static bound {m['stack_static_bound_bytes'] if m['stack_static_bound_bytes'] is not None else '-'} B "
                 f"(call graph of the final code, deepest ISR on top)")
        if m.get("su", {}).get("largest"):
            big = ", ".join(f"{e['function']} {e['bytes']}" for e in m["su"]["largest"][:4])
            unb = m["su"]["unbounded"]
            L.append(f"   .su frames (largest): {big}; unbounded frames: {len(unb)}")
    L.append("")
    sd = doc["sampled_data"]
    if sd.get("applicable"):
        L.append(f"6. sampled-data condition {sd['condition']} at {sd['rate_hz']:g} Hz")
        for t, tr in sd["trajectories"].items():
            cells = []
            for ax, a in tr["axes"].items():
                trend = (f"growing {a['slope_per_s']:.3g}/s" if a["growing"] else "flat")
                if a["cap_below_limit"]:
                    trend += f", capped at {a['cap']:g}"
                elif a.get("time_to_limit_s") is not None:
                    trend += f", limit in {a['time_to_limit_s']:.3g} s"
                cells.append(f"{ax} {a['mu_max']:.4g} < {a['limit']:.4g} (x{a['margin']:.3g}, {trend})"
                             if a["ok"] else f"{ax} {a['mu_max']:.4g} >= {a['limit']:.4g} FAIL")
            L.append(f"   {t} [{tr['source']}, model run {tr['model_status']}]: " + "; ".join(cells))
    else:
        L.append(f"6. sampled-data condition: {sd.get('note')}")
    for t, c in doc["chatter"].items():
        L.append(f"   chatter {t} (noise-free): TV {c['tv_per_s']:.4g} V/s vs {c['reference_tv_per_s']:.4g} of the "
                 f"{c['reference_rate_hz']:g} Hz run averaged per period (x{c['tv_ratio']:.3g}, limit x{c['ratio_limit']:g}); "
                 f"HF share {c['hf_share']:.3g} vs {c['reference_hf_share']:.3g}: "
                 f"{'ok' if c['ok'] else 'CHATTERS'}")
    L.append("")
    v = doc["verdict"]
    L.append(f"7. verdict: {v['verdict']}")
    for c in v["checks"]:
        L.append(f"   [{'ok' if c['ok'] else 'FAIL'}] {c['name']:24} {c['value']}  (limit {c['limit']}, margin {c['margin']})")
    for r in v["reasons"]:
        L.append(f"   reason: {r}")
    sw = doc.get("sweep")
    if sw:
        L.append("")
        rows = sw["rates"]
        sd_ok = [r["rate_hz"] for r in rows if r["sampled_data_ok"]]
        if not sd_ok:
            sd_text = "sampled-data condition fails at every rate tried"
        elif len(sd_ok) == len(rows):
            sd_text = f"sampled-data condition holds at every rate tried ({rows[0]['rate_hz']:g}-{rows[-1]['rate_hz']:g} Hz)"
        else:
            sd_text = f"sampled-data condition holds from {sw['sampled_data_min_hz']:g} Hz"
        best = sw["highest_feasible_hz"]
        L.append(f"sweep: CPU-limited max {sw['cpu_limited_max_hz']:.0f} Hz, link-limited max "
                 f"{sw['link_limited_max_hz']:.0f} Hz at {doc['baud']} baud (simavr "
                 f"{sw['link_limited_max_hz_simavr']:.0f}), {sd_text} -> highest feasible rate: "
                 + (f"{best:g} Hz" if best else "none"))
        L.append(f"   {'rate':>6} {'CPU':>7} {'link':>7} {'mu/limit':>9}  feasible")
        for row in sw["rates"]:
            L.append(f"   {row['rate_hz']:>6g} {_pct(row['cpu_utilisation']):>7} {_pct(row['link_utilisation']):>7} "
                     f"{row['mu_over_limit']:>9.3g}  {'yes' if row['feasible'] else 'no'}"
                     + ("" if row["model_ok"] else " (model run diverged)"))
    return "\n".join(L)


# ============================================================================ command
def cmd_timing(args) -> int:
    """``arssmc timing``: 0 when FEASIBLE, 3 when INFEASIBLE (1 on errors, 2 on a bad spec)."""
    from .core.errors import BoardError
    from .report import write_json
    from .core.spec import load_spec

    from .core.trajcheck import warn_infeasible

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
