"""Progress of a long run on stderr, the same for simulate, compare, hil and timing.

``Progress(label, total_s)`` then ``update(done_s)`` as the run advances (simulated or board
seconds) and ``close()``. On a terminal it draws a bar (tqdm); elsewhere (a pipe, a CI log) it
prints nothing for a run that ends within ``after_s`` (default :data:`AFTER_S`) of wall time,
then one line every ``every_s`` (:data:`EVERY_S`)::

    simulate arssmc: 41 % (26 of 63 s simulated, 12 s elapsed)
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


AFTER_S = 3.0  # a run shorter than this prints no progress line
EVERY_S = 15.0  # then one line this often


class Progress:
    def __init__(self, label: str, total_s: float, after_s: float | None = None,
                 every_s: float | None = None, stream: TextIO | None = None, bar: bool | None = None):
        self.label = label
        self.total_s = float(total_s)
        self.after_s = AFTER_S if after_s is None else after_s
        self.every_s = EVERY_S if every_s is None else every_s
        self.stream = stream or sys.stderr
        self._t0 = time.monotonic()
        self._next = self._t0 + self.after_s
        self._done_s = 0.0
        use_bar = self.stream.isatty() if bar is None else bar
        self._bar = None
        if use_bar:
            from tqdm import tqdm

            self._bar = tqdm(total=round(self.total_s, 3), desc=label, unit="s", file=self.stream,
                             bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s "
                                        "[{elapsed}<{remaining}]")

    def update(self, done_s: float) -> None:
        """``done_s`` seconds of the run are done (monotonic; cheap when nothing is printed)."""
        if self._bar is not None:
            self._bar.update(round(done_s - self._done_s, 3))
            self._done_s = done_s
            return
        self._done_s = done_s
        now = time.monotonic()
        if now >= self._next:
            self._next = now + self.every_s
            self.stream.write(self.line(now) + "\n")
            self.stream.flush()

    def line(self, now: float | None = None) -> str:
        elapsed = (now or time.monotonic()) - self._t0
        pct = 100.0 * self._done_s / self.total_s if self.total_s > 0 else 100.0
        return (f"{self.label}: {pct:.0f} % ({self._done_s:.0f} of {self.total_s:.0f} s simulated, "
                f"{elapsed:.0f} s elapsed)")

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
