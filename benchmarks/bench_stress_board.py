"""The stress cases (arssmc.stress) on the emulated board: the generated firmware in the loop.

For each controller and case: the case's reference written as a trajectory file (steps, the
over-speed path) or trajectory I (glitches), the firmware generated and built for it, run in
lockstep on the emulated ATmega2560 with the divergence limits opened and the board's
pose gate off (the law alone); a glitch is injected
host-side into the one pose reading sent at t = 5 s (the plant is untouched; the link carries
x within +-100 m, so the 100 m glitch reaches the board as x = 99.9 m, a 99.6 m jump). Prints the
figures of arssmc.stress.summarize per run; lambda, mu and sigma come from the board's DIAG
frames, one every 50 periods (so their maxima are sampled); the largest integral state is the
largest the board's DIAG frames carried (ARSSMC sigma, ARSMC and PID z). Nothing is asserted.

    .venv/bin/python benchmarks/bench_stress_board.py [--controllers arssmc,arsmc,pid] [--cases ...]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "host"))

import numpy as np  # noqa: E402

from arssmc import rig, stress  # noqa: E402
from arssmc.boards import open_board  # noqa: E402
from arssmc.hil_cli import prepare_firmware  # noqa: E402
from arssmc.core.sensor import PoseSensor  # noqa: E402
from arssmc.core.sim import _GlitchedSensor  # noqa: E402
from arssmc.core.spec import load_spec  # noqa: E402


DIAG_EVERY = 50  # a DIAG frame (sigma, lambda, mu, integral state) every 50 periods (the link has room for it)


def _trajectory_file(case, folder: Path) -> str:
    if case.glitch is not None:
        return "I"
    wp = case.trajectory.waypoints if hasattr(case.trajectory, "waypoints") else None
    rows = ", ".join("[" + ", ".join(repr(float(v)) for v in p) + "]" for p in wp)
    path = folder / f"{case.name.replace('.', '_')}.toml"
    path.write_text(f'[trajectory]\nname = "{case.name.replace(".", "_")}"\nsteps = true\nwaypoints = [{rows}]\n')
    return str(path)


POSE_LIMIT_M = 99.9  # POSE_ONLY carries x and y within +-100 m: a 100 m glitch is sent as 99.9 m


class _Limited:
    """A sensor whose x and y are clamped to what the link can carry (+-POSE_LIMIT_M)."""

    def __init__(self, sensor):
        self._s = sensor

    def measure(self, t, st):
        pose, vel = self._s.measure(t, st)
        c = lambda v: max(-POSE_LIMIT_M, min(POSE_LIMIT_M, v))  # noqa: E731
        return (c(pose[0]), c(pose[1]), pose[2]), vel


def run_case(spec, kind: str, name: str, folder: Path) -> dict:
    case = stress.make_case(spec, name)
    s = stress.wide_limits(spec).with_controller(kind)
    s = replace(s, board=replace(s.board, telemetry_diag_every=DIAG_EVERY),
                controller=replace(s.controller, pose_gate=False))  # the law alone, not the link's gate
    if case.glitch is None:
        s = replace(s, experiment=replace(s.experiment, disturbance=replace(s.experiment.disturbance, kind="none")))
    traj = _trajectory_file(case, folder)
    project = prepare_firmware(s, kind, traj, "emulated")
    board = open_board("emulated", s, project, None, "lockstep")
    if case.glitch is not None:
        t_g, off = case.glitch
        rig.PoseSensor = lambda sensor, feedback: _Limited(_GlitchedSensor(PoseSensor(sensor, feedback), t_g, off))
    try:
        res = rig.run_hil(s, traj, board, kind, folder / f"{kind}-{name}.jsonl", duration_s=case.duration_s)
    finally:
        rig.PoseSensor = PoseSensor
    run = res.run
    z = np.abs(np.asarray(run.integral, dtype=float))
    zmax = float(np.nanmax(z)) if np.isfinite(z).any() else math.nan  # periods without DIAG: NaN
    m = stress.summarize(run, case, zmax, stress.own_band(run, case))
    m["overruns"] = res.link.get("overruns")
    return m


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default=str(REPO / "profiles" / "mega-adk.toml"))
    ap.add_argument("--controllers", default="arssmc,arsmc,pid")
    ap.add_argument("--cases", default=",".join(stress.CASES))
    args = ap.parse_args()
    spec = load_spec(args.spec)
    folder = Path(tempfile.mkdtemp(prefix="stress-board-"))
    for kind in args.controllers.split(","):
        for name in args.cases.split(","):
            m = run_case(spec, kind, name, folder)
            print(f"board {kind:7s} {name:16s} diverged={'yes' if m['diverged'] else 'no'} "
                  f"peak={m['peak_error']:.4g} back={m['t_back_s']:.3g} s max|lam|={m['lam_abs_max']:.4g} "
                  f"max mu={m['mu_max']:.4g} max integral={m['integral_max']:.4g} overruns={m['overruns']} "
                  f"{m['reason']}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
