"""The emulated board as a rig :class:`~arssmc.boards.base.Board` (adapter over EmulatedBoard).

Lockstep: ``advance(s)`` runs exactly the cycles up to the absolute target ``round(T F_CPU)``
(T = board time so far), so slices never drift. Every completed marked region (control
step = region 1, its phases 2..8) is collected with its exact begin/end cycles and the cycles
of its own code net of the interrupts inside it; the rig's timing report reads them from
:meth:`EmulatedRigBoard.region_cycles`, ``arssmc timing`` also from
:meth:`EmulatedRigBoard.region_net_cycles`.

``batch_cycles`` (simavr's ``run_cycle_limit``, 1 = stock) defaults to 1000: about 1.3x
faster, and on the generated firmware it gives byte-identical rig logs and identical region
cycles (``hil_tests/test_hil_rig.py::test_batched_emulation_is_identical_to_stock``).
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

from ..core.spec import Spec
from .base import Board, Readback, SerialTransport, Transport
from .emulated import EmulatedBoard
from .emulated_mcu import F_CPU
from .rt_priority import BOARD_RT_PRIORITY

_PAIRS_CAPACITY = 4096
_POLL_EVERY = 200  # slices between two PAIRS reads (well under the capacity)


class EmulatedRigBoard(Board):
    kind = "emulated"

    def __init__(self, elf_path: str | Path, spec: Spec, mode: str = "lockstep", batch_cycles: int = 1000):
        wheels = spec.board.wheels
        self.lockstep = mode == "lockstep"
        self.emu = EmulatedBoard(Path(elf_path).resolve(), pwm_pins=[w.pwm for w in wheels],
                                 dir_pins=[w.dir[0] for w in wheels], baud=spec.board.baud,
                                 mode=mode, record_pairs=_PAIRS_CAPACITY, batch_cycles=batch_cycles,
                                 rt_priority=None if self.lockstep else BOARD_RT_PRIORITY)
        self._time_s = 0.0
        self._cycle_target = 0
        self._slices = 0
        self._pairs: dict[int, list[int]] = defaultdict(list)
        self._pair_cycles: dict[int, list[int]] = defaultdict(list)
        self._pair_net: dict[int, list[int]] = defaultdict(list)

    @property
    def rt_priority_granted(self) -> bool | None:
        """In real time: whether the harness runs at real-time priority; None in lockstep."""
        return None if self.lockstep else self.emu.rt_priority_granted

    def open(self) -> Transport:
        self.emu.start()
        return SerialTransport(self.emu.open_serial())

    def advance(self, seconds: float) -> Readback:
        self._time_s += seconds
        if self.lockstep:
            target = round(self._time_s * F_CPU)
            res = self.emu.run_cycles(target - self._cycle_target)
            self._cycle_target = target
        else:
            res = self.emu.run_seconds(seconds)
        self._slices += 1
        if self._slices % _POLL_EVERY == 0:
            self._collect()
        return Readback(res.cycle, tuple(res.pwm_duties), tuple(res.dir_levels))

    def reset(self) -> None:
        self.emu.reset()

    def _collect(self) -> None:
        for p in self.emu.region_pairs():
            self._pairs[p.region].append(p.cycles)
            self._pair_cycles[p.region].append(p.begin)
            self._pair_net[p.region].append(p.net_cycles)

    def region_cycles(self) -> dict[int, list[int]]:
        """Exact cycles of every completed region, per region id, in order."""
        return {k: list(v) for k, v in sorted(self._pairs.items())}

    def region_begin_cycles(self) -> dict[int, list[int]]:
        return {k: list(v) for k, v in sorted(self._pair_cycles.items())}

    def region_net_cycles(self) -> dict[int, list[int]]:
        """Per region id, in order, the cycles of every completed region's own code: its
        duration minus the ISR runs inside it and simavr's response + RETI charge for each
        (:attr:`~arssmc.boards.harness_replies.RegionPair.net_cycles`)."""
        return {k: list(v) for k, v in sorted(self._pair_net.items())}

    def region_stats(self) -> dict[str, dict[str, float]]:
        out = {}
        for rid, vals in self.region_cycles().items():
            if vals:
                out[str(rid)] = {"count": len(vals), "max": max(vals), "min": min(vals),
                                 "mean": sum(vals) / len(vals)}
        out["pairs_dropped"] = {"count": getattr(self.emu, "pairs_dropped", 0)}
        return out

    def close(self) -> None:
        try:
            if self.emu._proc is not None:  # noqa: SLF001 - the last pairs before QUIT
                self._collect()
        except Exception:  # the harness may be gone already; close must not fail
            pass
        self.emu.close()
