"""Pose timing against the board's own period: poses early, late, dropped or two in one period
(:class:`arssmc.rig.Jitter`, seeded, exact in lockstep), and stale samples the same in the
model and the firmware.

The board's sample clock follows the pose stream (a pose's seq is its host tick; a pose that
skips samples holds them first: rt_app.h's header, docs/design.md), so the reference the
law uses is always that of the pose's time, wherever the pose lands in the board's period.
"""

from __future__ import annotations

import dataclasses
import random

import numpy as np
import pytest

from arssmc.boards import open_board
from arssmc.core.controllers import make_controller
from arssmc.core.estimator import VelocityEstimator
from arssmc.core.metrics import compute_metrics
from arssmc.core.protocol import LinkReceiver, decode_flags, encode_frame
from arssmc.core.scenario import Disturbances
from arssmc.core.sim import simulate, stale_output
from arssmc.rig import JITTER_STANDARD, Jitter, run_hil

pytestmark = pytest.mark.emulator

IAE_RATIO_MAX = 1.3  # jitter-injected run against the jitter-free run at the same phase, per axis
DURATION_S = 10.0


def _iae(spec, board_kind, project, jitter, duration_s=DURATION_S):
    board = open_board(board_kind, spec, project, mode="lockstep")
    res = run_hil(spec, "I", board, jitter=jitter, duration_s=duration_s)
    assert res.run.status.state == "ok", res.run.status
    assert res.link["failsafe_periods"] == 0
    b = res.link["board"]
    assert (b["crc_errors"], b["framing_errors"], b["rejected"], b["overruns"], b["slips"]) == (0,) * 5
    return compute_metrics(res.run, spec.supply.voltage_v).iae, res.link


@pytest.mark.parametrize("phase", (0.0, 0.5))
def test_jitter_keeps_the_native_boards_iae_within_1_3x(mega_spec, firmware, phase):
    """Native board, lockstep, 10 s of trajectory I, the board's periods at 0 and half a period
    against the host's: offsets up to +-1.5 ms, 1 % dropped, 1 % in pairs give IAE within 1.3x
    of the same phase without them, on every axis (benchmarks/bench_jitter.py sweeps 8
    phases on both boards)."""
    ph = phase * mega_spec.controller.period_s
    clean, _ = _iae(mega_spec, "native", firmware["I"], Jitter(phase_s=ph))
    jit, link = _iae(mega_spec, "native", firmware["I"], dataclasses.replace(JITTER_STANDARD, phase_s=ph))
    assert link["poses_dropped"] > 0 and link["poses_paired"] > 0 and link["stale_periods"] > 0
    ratio = [a / b for a, b in zip(jit, clean)]
    print(f"phase {ph * 1e3:.2f} ms: IAE {jit} vs {clean} without jitter: {ratio}")
    assert max(ratio) <= IAE_RATIO_MAX, (jit, clean)


def test_jitter_keeps_the_emulated_boards_iae_within_1_3x(mega_spec, firmware):
    """The emulated ATmega2560, its periods half a period on against the host's: as the
    native board."""
    ph = 0.5 * mega_spec.controller.period_s
    clean, _ = _iae(mega_spec, "emulated", firmware["I"], Jitter(phase_s=ph))
    jit, link = _iae(mega_spec, "emulated", firmware["I"], dataclasses.replace(JITTER_STANDARD, phase_s=ph))
    assert link["poses_dropped"] > 0 and link["poses_paired"] > 0
    assert max(a / b for a, b in zip(jit, clean)) <= IAE_RATIO_MAX, (jit, clean)


# ------------------------------------------------------------------ stale samples, model = firmware
def _replay(board, spec, poses, dropped):
    """START at tick 0, then pose k (POSE_ONLY, seq k) at the start of period k unless k is in
    ``dropped``; the fields of every TELEMETRY frame of a running period, in order."""
    rx = LinkReceiver("board_to_host")
    h = spec.controller.period_s
    tel = []
    with board:
        link = board.open()
        for _ in range(200):
            board.advance(0.01)
            if any(f.name == "HELLO" for f in rx.feed(link.read_available())):
                break
        else:
            raise AssertionError(f"{board.kind} board: no HELLO within 2 s")
        link.write(encode_frame("COMMAND", 0, {"op": 1, "tick": 0}))
        for k, (pose, fex) in enumerate(poses):
            if k not in dropped:
                link.write(encode_frame("POSE_ONLY", k, {"x_m": pose[0], "y_m": pose[1],
                                                         "phi_rad": pose[2], "f_ex_n": fex}))
            for _ in range(4):
                board.advance(h / 4)
            tel += [f.fields for f in rx.feed(link.read_available()) if f.name == "TELEMETRY"]
    return [t for t in tel if "RUNNING" in decode_flags("status", int(t["status"]))]


def _model_outputs(spec, project, poses, dropped, tmp_path):
    """The Python float32 estimator and controller on the same poses, a dropped sample held
    (arssmc.core.sim.stale_output), the law fed the compiled reference of each tick."""
    from arssmc.sil import SilController

    c = spec.controller
    dist = Disturbances(spec.experiment.disturbance, "I")
    ctl = make_controller(c.kind, c.gains_for(c.kind, "I"), spec.robot, spec.supply, c.anti_windup,
                          c.period_s, np.float32, dist.psi_rad, dist.lever_m)
    est = VelocityEstimator(c.estimator_cutoff_hz, c.period_s, np.float32)
    refs = SilController(project, build_dir=tmp_path / "sil")  # its reference depends on the tick only
    out, last = [], None
    for k, (pose, fex) in enumerate(poses):
        refs.step((pose, None, fex))
        ref = tuple(tuple(float(v) for v in part) for part in refs.reference())
        if k in dropped:
            o = stale_output(est, last)
        else:
            o = last = ctl.step((pose, est.update(pose), fex), ref)
        out.append((k if k not in dropped else out[-1][0], tuple(float(u) for u in o.u_v)))
    return out


@pytest.mark.parametrize("board_kind", ("native", "emulated"))
def test_stale_samples_hold_the_same_in_the_model_and_on_the_board(mega_spec, firmware, board_kind,
                                                                     tmp_path):
    """3 s of trajectory I's model poses replayed open loop with 5 % of them dropped (seeded, two
    in a row among them): in every period the board's voltages equal the model's to the last
    bit, held in the stale ones (no law step), and the law steps on from the reference of the
    next pose's own tick."""
    spec = mega_spec
    run = simulate(mega_spec, "I", dtype=np.float32, duration_s=3.0)
    dist = Disturbances(mega_spec.experiment.disturbance, "I")
    poses = [(tuple(float(v) for v in run.pose[k]), dist.f_ex(float(run.t[k]))) for k in range(len(run.t))]
    rng = random.Random(12)
    dropped = {k for k in range(1, len(poses) - 3) if rng.random() < 0.05} | {200, 201}
    board = open_board(board_kind, mega_spec, firmware["I"], mode="lockstep")
    tel = _replay(board, spec, poses, dropped)
    model = _model_outputs(spec, firmware["I"], poses, dropped, tmp_path)
    n = len(tel)
    assert n >= len(poses) - 4, (n, len(poses))  # the last frames are still on the line (emulated UART)
    stale = [i for i, t in enumerate(tel) if "STALE_INPUT" in decode_flags("status", int(t["status"]))]
    assert stale == sorted(k for k in dropped if k < n)
    got = [(int(t["tick"]), tuple(float(u) for u in t["u_volts"])) for t in tel]
    diff = [i for i in range(n) if got[i] != model[i]]
    assert not diff, [(i, got[i], model[i]) for i in diff[:3]]
    assert any(abs(u) > 1.0 for _, us in got for u in us)  # it drives
