"""The measuring run of ``arssmc timing``: the firmware built and run on the emulated board.

:func:`measure_emulated` generates and builds the ATmega2560 firmware of one trajectory
(:func:`build_firmware`, into :func:`project_dir`), runs it on the emulated board in lockstep
(:func:`arssmc.rig.run_hil`) and returns an :class:`EmulatorRun`: every control step and its
phases timed exactly through the firmware's GPIOR0 markers (ids from the generated
``src/config.h``, :func:`phase_ids`), gross and net of interrupts; the firmware's own
TELEMETRY counters and DIAG mu; the harness's per-period snapshots of poll_serial and ISR
work outside the step; per-vector interrupt totals; the stack's high-water mark (painting);
the build's flash and RAM.
"""

from __future__ import annotations

import hashlib
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..core import elf
from ..core.resources import work_dir
from ..core.spec import Spec
from .cycles import assign_to_steps, per_period_extra
from .model import TRAJECTORIES, load_ref

SRAM_BYTES = 8192
FLASH_BYTES = 253_952
STEP_REGION = 1
PHASES = (("decode", 2), ("estimator", 3), ("reference", 4), ("law", 5), ("heun", 6),
          ("pwm", 7), ("telemetry", 8))
CORE_PHASES = ("estimator", "reference", "law", "heun", "pwm")  # what the core target covers
DEFAULT_WORK_DIR = work_dir() / "timing"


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
    from ..boards.base import Transport
    from ..boards.emulated import EmulatedBoard
    from ..boards.emulated_elf import stack_paint_address
    from ..boards.emulated_rig import EmulatedRigBoard
    from ..core.protocol import LinkReceiver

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
    from ..rig import run_hil

    spec = spec.with_controller(kind)
    project = project_dir(spec, kind, trajectory, work_dir)
    build = build_firmware(spec, kind, trajectory, project)
    step_id, ids = phase_ids(project)
    board = _measuring_board_class()(Path(build["elf"]), spec, step_id)
    from ..progress import Progress
    from ..core.trajectory import load_trajectory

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


def emulator_task(args: tuple) -> EmulatorRun:
    spec_path, rate, kind, traj, duration, work_dir = args
    spec = load_ref(spec_path)
    if rate is not None:
        spec = spec.with_rate(rate)
    return measure_emulated(spec, kind, traj, duration, work_dir)
