"""The rig's report of a run, with a scripted real-time board (no firmware, milliseconds):
how a run ends (log and run document), non-finite TELEMETRY refused and counted, saturation
from the board's pre-clip command, adaptive values only where a DIAG frame measured them."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from arssmc.boards.base import Board, Transport
from arssmc.core.errors import BoardError
from arssmc.core.metrics import compute_metrics
from arssmc.core.protocol import PROTOCOL, FrameEncoder
from arssmc.report import run_to_json
from arssmc.rig import KIND_IDS, run_hil
from arssmc.core.spec import load_spec

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def spec():
    return load_spec(ROOT / "profiles" / "mega-adk.toml")


class _Pipe(Transport):
    def __init__(self):
        self.inbox = bytearray()

    def write(self, data: bytes) -> None:
        pass

    def read_available(self) -> bytes:
        out, self.inbox = bytes(self.inbox), bytearray()
        return out


class ScriptedBoard(Board):
    """A real-time board answering HELLO, then one TELEMETRY per period with
    ``volts(tick)`` (at the period's end, or ``arrive_s`` after its start); a DIAG every
    ``diag_every`` ticks (0: never); ``fail(t)`` may raise."""

    kind = "serial"
    lockstep = False

    def __init__(self, spec, volts, diag_every=0, fail=None, arrive_s=0.0):
        self.spec, self.volts, self.diag_every, self.fail = spec, volts, diag_every, fail
        self.arrive_s = arrive_s  # each frame arrives this long after its period's start
        self.enc = FrameEncoder()
        self.t = 0.0
        self.tick = 0
        self.periods = 0  # whole periods since the HELLO wait (the rig advances in slices)
        self.h = spec.controller.period_s
        self.pipe = _Pipe()

    def open(self):
        self.pipe.inbox += self.enc.encode("HELLO", {
            "protocol_version": PROTOCOL.version, "fw_version": 1,
            "spec_sha8": bytes.fromhex(self.spec.sha256[:16]),
            "controller_kind": KIND_IDS[self.spec.controller.kind],
            "rate_hz": round(self.spec.controller.rate_hz), "baud": self.spec.board.baud})
        return self.pipe

    def advance(self, seconds):
        self.t += seconds
        if self.fail is not None:
            self.fail(self.t)
        periods = math.floor((self.t - 0.01 - self.arrive_s) / self.h + 1e-6)
        period_end, self.periods = periods > self.periods, max(periods, self.periods)
        if period_end and self.t > 0.02 + 1e-9:  # past the HELLO wait: at a period's end
            u = self.volts(self.tick)
            self.pipe.inbox += self.enc.encode("TELEMETRY", {
                "pose_seq": self.tick, "tick": self.tick, "u_volts": u, "duty": (0, 0, 0, 0),
                "dir_bits": 0, "status": 1, "step_cycles": 0, "overruns": 0, "slips": 0,
                "crc_errors": 0, "framing_errors": 0, "rejected": 0})
            if self.diag_every and self.tick % self.diag_every == 0:
                self.pipe.inbox += self.enc.encode("DIAG", {
                    "tick": self.tick, "sigma": (0.1, 0.2, 0.3), "lam": (0.01 * self.tick, 0.0, 0.0),
                    "mu": (0.5, 0.25, 0.125), "integral": (0.002 * self.tick, -0.5, 0.0)})
            self.tick += 1
        return None


def _end(path):
    return json.loads(path.read_text().splitlines()[-1])


def test_nonfinite_telemetry_is_refused_counted_and_drives_nothing(spec, tmp_path):
    bad = {5, 6, 20}

    def volts(tick):
        return (math.nan, 1.0, 1.0, 1.0) if tick in bad else (
            (math.inf, 1.0, 1.0, 1.0) if tick == 30 else (2.0, 2.0, 2.0, 2.0))

    res = run_hil(spec, "I", ScriptedBoard(spec, volts), log_path=tmp_path / "l.jsonl", duration_s=0.3)
    assert res.link["nonfinite_telemetry"] == 4
    assert all(all(math.isfinite(v) for v in u) for u in res.run.u_cmd)
    # the period after a refused frame applies no voltage (realtime: the newest valid frame)
    u, u_cmd = res.run.u, res.run.u_cmd
    refused = [k for k in range(3, len(u) - 1) if tuple(u_cmd[k]) == (0.0, 0.0, 0.0, 0.0)]
    assert len(refused) == 4
    assert all(tuple(u[k + 1]) == (0.0, 0.0, 0.0, 0.0) for k in refused)
    assert all(tuple(u[k + 1]) == (2.0, 2.0, 2.0, 2.0) for k in range(3, len(u) - 1) if k not in refused)
    assert res.run.status.state == "ok"


@pytest.mark.parametrize("arrive_fraction, mixed_periods", [(0.3, 1), (0.8, 0)])
def test_a_command_drives_the_plant_from_the_slice_after_it_arrives(spec, tmp_path, arrive_fraction,
                                                                   mixed_periods):
    """Real time, 4 slices a period: a TELEMETRY arriving 0.3 of the way into a period drives the
    plant over that period's last two slices (its mean 4 V between 2 V and 6 V); one arriving at
    0.8 drives it from the next period on (no mixed period)."""
    h = spec.controller.period_s
    board = ScriptedBoard(spec, lambda tick: (2.0,) * 4 if tick < 20 else (6.0,) * 4,
                          arrive_s=arrive_fraction * h)
    res = run_hil(spec, "I", board, log_path=tmp_path / "l.jsonl", duration_s=0.3)
    means = [u[0] for u in res.run.u]
    assert 2.0 in means and 6.0 in means
    assert means.count(4.0) == mixed_periods
    # the first frame mixes with the 0 V before it the same way
    assert set(means) == ({0.0, 2.0, 6.0} | ({1.0, 4.0} if mixed_periods else set()))
    switch = means.index(6.0)
    assert means[switch - 1] == (4.0 if mixed_periods else 2.0)


def test_saturation_share_comes_from_the_pre_clip_command(spec, tmp_path):
    res = run_hil(spec, "I", ScriptedBoard(spec, lambda k: (15.0, -1.0, 1.0, 1.0) if k % 4 == 0
                                           else (11.0, -1.0, 1.0, 1.0)),
                  log_path=tmp_path / "s.jsonl", duration_s=1.0)
    m = compute_metrics(res.run, spec.supply.voltage_v)
    assert m.saturated_fraction == pytest.approx(0.25, abs=0.01)
    assert max(abs(v) for u in res.run.u for v in u) == 12.0  # the plant gets the clipped drive


def test_run_without_diag_reports_null_adaptive_values_and_says_so_on_the_plot(spec, tmp_path):
    from arssmc import plots

    res = run_hil(spec, "I", ScriptedBoard(spec, lambda k: (1.0, 1.0, 1.0, 1.0)),
                  log_path=tmp_path / "n.jsonl", duration_s=0.2)
    m = compute_metrics(res.run, spec.supply.voltage_v)
    doc = run_to_json(res.run, m)
    assert doc["adaptive"] == {"lambda_final": [None] * 3, "mu_final": [None] * 3, "mu_max": [None] * 3,
                               "integral_final": [None] * 3, "integral_max_abs": [None] * 3}
    fig = plots._states(res.run, "mu", "mu", "I")
    ax = fig.axes[0]
    assert not ax.lines  # nothing drawn that was not measured
    assert [t.get_text() for t in ax.texts] == ["mu-hat not measured: the serial board sent no DIAG frame"]
    ax = plots._states(res.run, "integral", "z", "I", "pid").axes[0]
    assert not ax.lines
    assert [t.get_text() for t in ax.texts] == ["z not measured: the serial board sent no DIAG frame"]


def test_diag_values_are_placed_at_their_tick_and_nowhere_else(spec, tmp_path):
    res = run_hil(spec, "I", ScriptedBoard(spec, lambda k: (1.0, 1.0, 1.0, 1.0), diag_every=10),
                  log_path=tmp_path / "d.jsonl", duration_s=0.5)
    lam = res.run.lam
    measured = [k for k in range(len(lam)) if math.isfinite(lam[k][0])]
    assert measured == [d[0] for d in res.diag] and measured[:3] == [0, 10, 20]
    assert all(lam[k][0] == pytest.approx(0.01 * k) for k in measured)
    m = compute_metrics(res.run, spec.supply.voltage_v)
    assert m.lambda_final[0] == pytest.approx(0.01 * measured[-1])
    assert m.mu_max == pytest.approx((0.5, 0.25, 0.125))
    z = res.run.integral
    assert [k for k in range(len(z)) if math.isfinite(z[k][0])] == measured
    assert m.integral_final == pytest.approx((0.002 * measured[-1], -0.5, 0.0))
    assert m.integral_max_abs == pytest.approx((0.002 * measured[-1], 0.5, 0.0))


@pytest.mark.parametrize("exc, state", [(BoardError("link lost"), "board_died"),
                                        (KeyboardInterrupt(), "interrupted"),
                                        (ValueError("bad maths"), "rig_failed")])
def test_every_early_end_is_in_the_log_and_the_run_document(spec, tmp_path, exc, state):
    def fail(t):
        if t > 0.1:
            raise exc

    res = run_hil(spec, "I", ScriptedBoard(spec, lambda k: (1.0, 1.0, 1.0, 1.0), fail=fail),
                  log_path=tmp_path / "e.jsonl", duration_s=1.0)
    assert res.run.status.state == state
    assert res.error is exc
    end = _end(tmp_path / "e.jsonl")
    assert end["end"] == state and end["time_s"] == pytest.approx(res.run.status.time_s)
    assert 0.05 < res.run.status.time_s < 0.1
    doc = run_to_json(res.run, compute_metrics(res.run, spec.supply.voltage_v))
    assert doc["status"]["state"] == state


def test_a_complete_run_ends_ok(spec, tmp_path):
    res = run_hil(spec, "I", ScriptedBoard(spec, lambda k: (1.0, 1.0, 1.0, 1.0)),
                  log_path=tmp_path / "ok.jsonl", duration_s=0.2)
    assert res.run.status.state == "ok" and res.error is None
    assert _end(tmp_path / "ok.jsonl") == {"end": "ok", "time_s": None, "reason": None}
