"""Safety on the link: the generated firmware of profiles/mega-adk.toml on the emulated board in
lockstep, driven frame by frame (:class:`arssmc.boards.probe.LinkProbe`) or closed with the
plant (:func:`arssmc.rig.run_hil`). Times are board time.

What the firmware promises (rt_app.h's header, docs/design.md): no input keeps the control
period from running (HELLO replies queued, receive work bounded); the fail-safe counts board
time and zeroes the duties CTL_FAILSAFE_PERIODS periods after the last pose; a frame that spans
a receive loss is dropped whole; a stale period holds the outputs; an implausible pose is
refused; START re-arms from a clean state with a soft start.
"""

from __future__ import annotations

import numpy as np
import pytest

from arssmc.boards import open_board
from arssmc.boards.probe import LinkProbe
from arssmc.core.protocol import decode_flags, decode_frame
from arssmc.rig import Faults, run_hil

pytestmark = pytest.mark.emulator

START, STOP, HELLO_REQUEST = 1, 2, 4
FAR_POSE = {"x_m": 0.0, "y_m": 0.0, "phi_rad": 0.0, "f_ex_n": 0.0}  # the robot held at the origin
SIMAVR_BITS = 11  # the emulator feeds one byte every 11 bit times


def _driving_probe(spec, project, periods=40) -> LinkProbe:
    """A board after START and ``periods`` poses at the origin while the reference moves on:
    every wheel driven (the error the surface sees is clipped, so not every duty reaches 255)."""
    p = LinkProbe(spec, project)
    p.send("COMMAND", {"op": START, "tick": 0})
    for _ in range(periods):
        p.send("POSE_ONLY", FAR_POSE)
        p.period()
    return p


def _zero_after(p: LinkProbe, t_s: float) -> float:
    """Board time from t_s to the first slice with every duty zero."""
    return next(s.t_s for s in p.slices if s.t_s > t_s and all(d == 0 for d in s.duties)) - t_s


def _line_bytes_per_period(spec) -> float:
    return spec.board.baud / SIMAVR_BITS * spec.controller.period_s


def test_hello_request_flood_without_poses_zeroes_duties_within_the_failsafe_time(mega_spec, firmware):
    h = mega_spec.controller.period_s
    n_fs = mega_spec.controller.failsafe_periods
    with _driving_probe(mega_spec, firmware["I"]) as p:
        assert all(d > 0 for d in p.last_telemetry()["duty"])  # every wheel driven
        cut = p.t_s
        req = len(p.frame("COMMAND", {"op": HELLO_REQUEST}))
        per_period = int(_line_bytes_per_period(mega_spec) // req) + 2  # more than the line carries
        for _ in range(100):
            for _ in range(per_period):
                p.send("COMMAND", {"op": HELLO_REQUEST})
            p.period(slice_s=h / 20)
        # the last pose was written at cut - h onto an idle line: it was in by `arrived`; the
        # period start after that used it (<= one period later), and the fail-safe trips
        # n_fs periods of board time after that start
        arrived = cut - h + len(p.frame("POSE_ONLY", FAR_POSE)) * SIMAVR_BITS / mega_spec.board.baud
        latency = _zero_after(p, arrived)
        assert (n_fs - 1) * h <= latency <= (n_fs + 1) * h, latency
        tel = p.of("TELEMETRY", cut)
        assert len(tel) >= 99  # the period kept running: one TELEMETRY a period
        last = tel[-1]
        assert last["overruns"] == 0 and last["slips"] == 0
        assert last["crc_errors"] == 0 and last["framing_errors"] == 0  # only valid frames were sent
        assert all("FAILSAFE" in decode_flags("status", t["status"]) for t in tel[n_fs + 1:])
        assert len(p.of("HELLO", cut)) >= 5  # answered, as the line allows


@pytest.mark.parametrize("every, per", [(4, 1), (1, 1), (1, 2)])
def test_hello_requests_beside_poses_cause_no_overruns_at_any_rate_the_line_carries(
        mega_spec, firmware, every, per):
    """A HELLO_REQUEST every 4 periods, one every period, two every period (with the pose:
    47 of the 52 bytes the line carries a period)."""
    with LinkProbe(mega_spec, firmware["I"]) as p:
        p.send("COMMAND", {"op": START, "tick": 0})
        pose = len(p.frame("POSE_ONLY", FAR_POSE))
        req = len(p.frame("COMMAND", {"op": HELLO_REQUEST}))
        assert pose + per * req <= _line_bytes_per_period(mega_spec)
        for k in range(400):
            p.send("POSE_ONLY", FAR_POSE)
            if k % every == 0:
                for _ in range(per):
                    p.send("COMMAND", {"op": HELLO_REQUEST})
            p.period()
        tel = p.of("TELEMETRY")
        last = tel[-1]
        assert last["overruns"] == 0 and last["slips"] == 0
        assert last["crc_errors"] == 0 and last["framing_errors"] == 0 and last["rejected"] == 0
        assert not any("FAILSAFE" in decode_flags("status", t["status"]) for t in tel)
        assert len(p.of("HELLO")) >= 2


def test_a_frame_spanning_a_receive_loss_is_dropped_whole_at_every_byte_position(mega_spec, firmware):
    """A byte of a POSE_ONLY frame lost (frame error) at each position in turn, the delimiter
    included (the frame then runs into the next one: a splice): the frame, and with a lost
    delimiter the next one too, is dropped as a framing error, never reaches the CRC check and
    is never used; the frame after is."""
    with LinkProbe(mega_spec, firmware["I"]) as p:
        p.period(2)
        emu = p.board.emu
        n = len(p.frame("POSE_ONLY", FAR_POSE))
        for pos in range(n):
            before = p.last_telemetry()
            fed = int(emu.stats()["rx_fed"])
            emu.frame_error_at(fed + pos)
            a = p.send("POSE_ONLY", FAR_POSE)
            b = p.send("POSE_ONLY", FAR_POSE)
            p.period(2)
            c = p.send("POSE_ONLY", FAR_POSE)
            p.period(4)  # the TELEMETRY of the period that takes c is in by then (after a DIAG too)
            seq = [decode_frame(f).seq for f in (a, b, c)]
            tel = p.of("TELEMETRY", p.t_s - 6 * p.period_s)
            used = {t["pose_seq"] for t in tel}
            after = p.last_telemetry()
            assert after["framing_errors"] - before["framing_errors"] == 1, pos
            assert after["crc_errors"] == before["crc_errors"], pos
            assert seq[0] not in used, pos
            assert seq[2] in used, pos
            if pos == n - 1:  # the delimiter: the splice of a and b is dropped as one frame
                assert seq[1] not in used, pos


def test_stale_periods_hold_the_duty_and_never_raise_it(mega_spec, firmware):
    """Poses at the origin while the reference runs away, after a re-arm (its soft start): with
    poses the duty climbs; in the stale periods before the trip it stays exactly where it was."""
    with LinkProbe(mega_spec, firmware["I"]) as p:
        p.send("COMMAND", {"op": START, "tick": 0})
        p.send("COMMAND", {"op": START, "tick": 0})  # a re-arm: soft start
        for _ in range(6):
            p.send("POSE_ONLY", FAR_POSE)
            p.period()
        p.period(mega_spec.controller.failsafe_periods + 2)
        flags = [decode_flags("status", t["status"]) for t in p.of("TELEMETRY")]
        tel = p.of("TELEMETRY")
        stale = [i for i, f in enumerate(flags) if "STALE_INPUT" in f and "RUNNING" in f and i > 2]
        assert len(stale) >= 2
        last_fresh = tel[stale[0] - 1]
        assert "STALE_INPUT" not in flags[stale[0] - 1]
        duty_before = last_fresh["duty"]
        for i in stale:
            assert tel[i]["duty"] == duty_before and tel[i]["u_volts"] == last_fresh["u_volts"], i
        fresh = [t for t, f in zip(tel, flags) if "RUNNING" in f and "STALE_INPUT" not in f]
        assert max(fresh[-1]["duty"]) > max(fresh[0]["duty"]) > 0  # it was climbing


@pytest.fixture(scope="module")
def glitch_run(mega_spec, firmware, tmp_path_factory):
    board = open_board("emulated", mega_spec, firmware["I"], mode="lockstep")
    res = run_hil(mega_spec, "I", board, faults=Faults(pose_glitch=((6.0, 5.0), (9.0, 100.0))),
                  duration_s=12.0, log_path=tmp_path_factory.mktemp("glitch") / "glitch.jsonl")
    return res


def _max_err(run, t0, t1):
    m = (run.t >= t0) & (run.t < t1)
    return float(np.abs(run.ref[m, :2] - run.pose[m, :2]).max())


def test_a_5_m_and_a_100_m_pose_glitch_are_refused_and_tracking_is_unaffected(glitch_run):
    run = glitch_run.run
    assert run.status.state == "ok"
    assert glitch_run.link["board"]["rejected"] == 2  # both refused by the pose gate
    assert glitch_run.link["failsafe_periods"] == 0
    band = _max_err(run, 3.0, 6.0)  # the nominal band before the glitches
    for t in (6.0, 9.0):
        assert _max_err(run, t, t + 0.5) <= 2 * band, (t, band)


@pytest.fixture(scope="module")
def restart_run(mega_spec, firmware, tmp_path_factory):
    board = open_board("emulated", mega_spec, firmware["I"], mode="lockstep")
    return run_hil(mega_spec, "I", board, faults=Faults(stop_sending_at_s=6.0, resume_at_s=6.1),
                   duration_s=9.0, log_path=tmp_path_factory.mktemp("restart") / "restart.jsonl")


def test_start_after_a_trip_soft_starts_and_tracks_again_within_1_s(restart_run, mega_spec):
    """A 0.1 s link loss trips the fail-safe; START at the host's tick re-arms from a clean state.
    The wheel voltages after START never step: in the n-th period after it |u| <= V n / N + 1 duty
    count (soft start, N = controller.soft_start_s periods), and within 1 s the error is back in
    twice the band of the 3 s before the cut."""
    res = restart_run
    run = res.run
    assert run.status.state == "ok"
    assert res.link["failsafe_periods"] >= 10
    v = mega_spec.supply.voltage_v
    n_soft = mega_spec.controller.soft_start_periods
    h = mega_spec.controller.period_s
    resume = 6.1
    # the register readbacks (4 a period): from the START's period on, the ramp bounds them
    rb = [(t, np.abs(u).max()) for t, u in res.readbacks if t > resume]
    first = next(i for i, (_, u) in enumerate(rb) if u > 0)
    t_first = rb[first][0]
    for t, u in rb[first:]:
        n = int((t - t_first + 1e-9) // h) + 1
        if n > n_soft:
            break
        assert u <= v * n / n_soft + v / 255 + 1e-6, (t, u, n)
    assert rb[first][1] <= v / n_soft + v / 255 + 1e-6
    band = _max_err(run, 3.0, 6.0)
    assert _max_err(run, resume + 1.0, resume + 2.0) <= 2 * band, band


def test_fuzz_smoke_on_the_emulated_board_matches_the_receiver_model_and_stays_safe(mega_spec, firmware):
    """A bounded subset of fuzz/fuzz_board.py (the benchmark runs 1,000,000 items): every
    checkpoint's counters equal the receiver model's, no duty without an armed board and a
    recent pose, no unrequested HELLO, no overrun."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "fuzz"))
    import fuzz_board

    res = fuzz_board.run_fuzz(mega_spec, firmware["I"], 600, seed=7)
    assert res.failures == []
    assert res.items == 600 and res.checkpoints >= 5
    assert len(res.kinds) >= 15  # most categories drawn
    assert res.model["crc_errors"] > 0 and res.model["framing_errors"] > 0 and res.model["accepted"] > 100


def test_two_losses_pending_at_once_drop_every_frame_they_touch(mega_spec, firmware):
    """Two bytes lost (frame errors) while the loop runs a control step, so both losses are
    recorded before the reader reaches the first: the end of one POSE_ONLY frame and the start
    of the next. Both frames are dropped as one framing error; none reaches the CRC check (with
    only the first loss recorded the second frame's bytes did, as a CRC error); the next frame
    is taken."""
    byte_cycles = SIMAVR_BITS * 16_000_000 / mega_spec.board.baud
    with LinkProbe(mega_spec, firmware["I"], record_regions=True) as p:
        p.send("COMMAND", {"op": START, "tick": 0})
        for _ in range(6):
            p.send("POSE_ONLY", FAR_POSE)
            p.period()
        emu = p.board.emu
        steps = [r for r in emu.region_pairs() if r.region == 1]
        period = 16_000_000 * p.period_s
        now = round(p.t_s * 16_000_000)
        p0, a, b, c = (p.frame("POSE_ONLY", FAR_POSE) for _ in range(4))
        # p0 is in before the step (which then runs the law: over 15,000 cycles); the stream's
        # bytes `lost` get a frame error: the end of a and the start of b, the first 2,000
        # cycles into the step (its decode phase is over then), the second 4 bytes later
        lost = (len(p0) + len(a) - 3, len(p0) + len(a) + 1)
        begin = steps[-1].begin
        while begin + 2000 - (lost[0] + 1) * byte_cycles < now + 1000:
            begin += period
        p.run((begin + 2000 - (lost[0] + 1) * byte_cycles - now) / 16_000_000)
        before = p.last_telemetry()
        fed = int(emu.stats()["rx_fed"])
        emu.frame_error_at(fed + lost[0])
        p.write(p0 + a + b + c)
        while int(emu.stats()["rx_fed"]) <= fed + lost[0]:
            p.run(byte_cycles / 16_000_000)
        emu.frame_error_at(fed + lost[1])
        p.period(4)
        after = p.last_telemetry()
        used = {t["pose_seq"] for t in p.of("TELEMETRY", p.t_s - 4 * p.period_s)}
        steps = [r for r in emu.region_pairs() if r.region == 1]
        # both losses fell inside one step: recorded before the reader came back
        assert any(r.begin <= begin + 2000 and r.end >= begin + 2000 + 5 * byte_cycles for r in steps)
        assert after["crc_errors"] == before["crc_errors"]
        assert after["framing_errors"] - before["framing_errors"] == 1
        assert decode_frame(c).seq in used
        assert decode_frame(a).seq not in used and decode_frame(b).seq not in used
