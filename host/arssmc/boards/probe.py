"""A lockstep probe of the generated firmware on the emulated board: frames in, registers and
frames out, on board time.

``LinkProbe(spec, project)`` starts the firmware of ``project`` on the emulated ATmega2560 in
lockstep, waits for its boot HELLO, and then lets a caller write any bytes (valid frames from
:meth:`send`, or raw bytes from :meth:`write`) and run board time in slices of its choice
(:meth:`run`): after each slice the PWM duties and direction pins (:class:`Slice`) and every
frame the board sent are recorded with the board time they were seen at. The safety tests and
the on-board fuzz suite drive the board with it; the plant is left out (the poses are the
caller's).
"""

from __future__ import annotations

import bisect

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..core.errors import BoardError
from ..core.protocol import FrameEncoder, LinkReceiver
from ..core.spec import Spec
from . import open_board
from .emulated_mcu import F_CPU


@dataclass(frozen=True)
class Slice:
    """The board's outputs at the end of a slice: board time, duties 0..255 (-1 off PWM mode)."""

    t_s: float
    duties: tuple[int, ...]
    dir_levels: tuple[int, ...]


@dataclass
class LinkProbe:
    spec: Spec
    project: Path
    boot_timeout_s: float = 2.0
    record_regions: bool = False  # keep the marked regions for board.emu.region_pairs()
    slices: list[Slice] = field(default_factory=list)
    frames: list[tuple[float, Any]] = field(default_factory=list)  # (board time s, Frame)
    # the same frames by name, (board time s, fields): what of() and last_telemetry() read, so
    # that a long run's per-period checks do not rescan every frame seen
    by_name: dict[str, list[tuple[float, dict[str, Any]]]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.board = open_board("emulated", self.spec, self.project, mode="lockstep")
        if not self.record_regions:
            self.board.emu.record_pairs = 0
        self.transport = self.board.open()
        self.rx = LinkReceiver("board_to_host")
        self.enc = FrameEncoder()
        self.period_s = self.spec.controller.period_s
        self.t_s = 0.0
        self._cycles = 0
        while not self.of("HELLO"):
            if self.t_s >= self.boot_timeout_s:
                self.close()
                raise BoardError(f"emulated board: no HELLO within {self.boot_timeout_s:g} s")
            self.run(0.01)

    # -- input ------------------------------------------------------------------------
    def write(self, data: bytes) -> None:
        """Queue raw bytes for the board (the emulator feeds them at the line rate)."""
        self.transport.write(bytes(data))

    def frame(self, name: str, fields: dict[str, Any]) -> bytes:
        """A valid frame with the probe's own seq counter."""
        return self.enc.encode(name, fields)

    def send(self, name: str, fields: dict[str, Any]) -> bytes:
        data = self.frame(name, fields)
        self.write(data)
        return data

    # -- board time -------------------------------------------------------------------
    def run(self, seconds: float, slice_s: float | None = None) -> list[Slice]:
        """Run ``seconds`` of board time in slices of ``slice_s`` (default: one slice); returns
        the new slices. Frames the board sent are decoded after each slice."""
        step = seconds if slice_s is None else slice_s
        out: list[Slice] = []
        end = self.t_s + seconds
        while self.t_s < end - 1e-12:
            self.t_s = min(end, self.t_s + step)
            target = round(self.t_s * F_CPU)
            res = self.board.emu.run_cycles(target - self._cycles)
            self._cycles = target
            duties = tuple(-1 if d != d else int(round(d * 255)) for d in res.pwm_duties)
            s = Slice(self.t_s, duties, tuple(res.dir_levels))
            out.append(s)
            for f in self.rx.feed(self.transport.read_available()):
                self.frames.append((self.t_s, f))
                self.by_name.setdefault(f.name, []).append((self.t_s, f.fields))
        self.slices.extend(out)
        return out

    def period(self, n: int = 1, slice_s: float | None = None) -> list[Slice]:
        return self.run(n * self.period_s, slice_s)

    # -- output -----------------------------------------------------------------------
    def of(self, name: str, since_s: float = -1.0) -> list[dict[str, Any]]:
        """Fields of every frame named ``name`` seen after board time ``since_s``."""
        seen = self.by_name.get(name, [])
        i = bisect.bisect_right(seen, since_s, key=lambda e: e[0])
        return [fields for _t, fields in seen[i:]]

    def last_telemetry(self) -> dict[str, Any]:
        tel = self.by_name.get("TELEMETRY")
        if not tel:
            raise BoardError("emulated board: no TELEMETRY frame yet")
        return tel[-1][1]

    def close(self) -> None:
        self.board.close()

    def __enter__(self) -> "LinkProbe":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
