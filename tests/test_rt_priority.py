"""Real-time runs take SCHED_RR where the system permits it, and give it back afterwards."""

from __future__ import annotations

import os

from arssmc.boards.rt_priority import HOST_RT_PRIORITY, host_realtime_priority, set_realtime_priority
from arssmc.hil_cli import scheduling_line


def test_the_host_priority_holds_for_the_block_and_the_old_policy_returns():
    before = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    with host_realtime_priority() as granted:
        inside = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
        if granted:
            assert inside == (os.SCHED_RR, HOST_RT_PRIORITY)
        else:  # not permitted here: nothing changed
            assert inside == before
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before


def test_a_refused_priority_changes_nothing_and_says_so():
    before = os.sched_getscheduler(0)
    assert set_realtime_priority(0, 1000) is False  # outside 1..99: refused by the system
    assert os.sched_getscheduler(0) == before


def test_the_run_says_what_it_ran_at():
    assert scheduling_line(True, True) == "scheduling: host SCHED_RR 1, board SCHED_RR 2"
    assert scheduling_line(True, None) == "scheduling: host SCHED_RR 1"
    assert scheduling_line(False, False) == (
        "scheduling: host normal priority (real-time scheduling not permitted), "
        "board normal priority (real-time scheduling not permitted)")
