"""Real-time scheduling for the processes of a real-time run.

Contract. In a real-time run the board keeps its own clock and the host must deliver each pose
within the period; on a loaded computer the ordinary scheduler can hold either process off the
CPU for longer than that. Where the system permits it (root, or CAP_SYS_NICE), both run under
``SCHED_RR``: a board process (the native host build, the emulated Mega) at
:data:`BOARD_RT_PRIORITY` and the host program at :data:`HOST_RT_PRIORITY` below it, so the
host never delays the board's clock. Where it is not permitted nothing changes and the caller
is told (the functions return False); Linux's real-time throttling
(``/proc/sys/kernel/sched_rt_runtime_us``) keeps a share of the CPU for the rest of the system
either way.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

BOARD_RT_PRIORITY = 2
"""Real-time priority of a board process in real time: above :data:`HOST_RT_PRIORITY`."""
HOST_RT_PRIORITY = 1
"""Real-time priority of the host program driving a board in real time."""


def set_realtime_priority(pid: int, priority: int) -> bool:
    """Put process ``pid`` (0 = this one) under ``SCHED_RR`` at ``priority`` (1..99); False,
    and nothing changed, where that is not permitted (no CAP_SYS_NICE) or not available."""
    try:
        os.sched_setscheduler(pid, os.SCHED_RR, os.sched_param(int(priority)))
    except (AttributeError, OSError, ValueError):
        return False
    return True


@contextlib.contextmanager
def host_realtime_priority(priority: int = HOST_RT_PRIORITY) -> Iterator[bool]:
    """This process under ``SCHED_RR`` at ``priority`` for the ``with`` block, then back to its
    previous policy; yields whether the priority was granted."""
    try:
        policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    except (AttributeError, OSError):
        yield False
        return
    granted = set_realtime_priority(0, priority)
    try:
        yield granted
    finally:
        if granted:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, policy, param)
