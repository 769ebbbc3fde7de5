"""The host's end of the emulated board's pty: a pyserial port that counts what it writes.

Contract: every byte written through a :class:`CountingSerial` is added to its board's
:class:`WriteCounter` (one per board, shared by its ports), so a lockstep slice can wait
until all of them have reached the harness (pty writes arrive with a small kernel delay).
"""

from __future__ import annotations

import threading

import serial  # pyserial


class WriteCounter:
    """Bytes the host wrote through the ports of one board (shared by its ports)."""

    def __init__(self):
        self.value = 0
        self._lock = threading.Lock()

    def add(self, n: int) -> None:
        with self._lock:
            self.value += n


class CountingSerial(serial.Serial):
    """A pyserial port that adds every byte written through it to its board's counter."""

    arssmc_counter: WriteCounter | None = None

    def write(self, data):
        n = super().write(data)
        if self.arssmc_counter is not None and n:
            self.arssmc_counter.add(n)
        return n
