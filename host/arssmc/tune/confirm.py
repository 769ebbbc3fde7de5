"""Confirmation of a tuned spec: the written file rerun apart from the tuner's evaluator.

:func:`confirm` loads the written spec and runs each tuned trajectory (nominal robot, the
spec's disturbance) on the reference model (float32) or on the generated control core built
for the host (SIL), and prints the IAE per axis beside the tuner's figures.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.spec import load_spec
from .problem import TuneProblem


def confirm(path: str | Path, problem: TuneProblem, how: str = "model",
            tuned: list[dict] | None = None) -> list[dict]:
    """Run the written spec on each tuned trajectory (nominal robot, the spec's disturbance)
    independently of the tuner's evaluator and print the IAE per axis beside the tuner's.

    ``how``: ``"model"`` (:func:`arssmc.core.sim.simulate`, float32) or ``"sil"`` (the generated
    control core built for the host, :func:`arssmc.sil.closed_loop`). Returns one dict per run.
    """
    import tempfile

    from ..core.metrics import compute_metrics
    from ..core.sim import simulate

    spec = load_spec(path)
    rows = []
    for t in problem.trajectories:
        dur = next(s.duration_s for s in problem.scenarios if s.trajectory == t)
        if how == "sil":
            from ..sil import SilBuildError, SilController, closed_loop

            try:
                from arssmc_codegen.generate import generate

                with tempfile.TemporaryDirectory(prefix="arssmc-tune-") as tmp:
                    generate(spec, Path(tmp) / "project", trajectory=t)
                    ctl = SilController(Path(tmp) / "project", build_dir=Path(tmp) / "build")
                    run = closed_loop(spec, t, ctl, duration_s=dur)
            except (ImportError, SilBuildError) as exc:
                print(f"confirm on SIL skipped: {str(exc).splitlines()[0]}")
                return rows
        else:
            run = simulate(spec, t, dtype=np.float32, duration_s=dur)
        m = compute_metrics(run, supply_voltage_v=spec.supply.voltage_v)
        rows.append({"trajectory": t, "status": run.status.state, "iae": m.iae,
                     "max_abs_u_v": max(m.max_abs_u_v), "energy_v2s": sum(m.energy_v2s)})
    label = "SIL core (host build)" if how == "sil" else "reference model (float32)"
    print(f"confirmed on the {label}, {spec.controller.rate_hz:g} Hz, the spec's disturbance:")
    mine = {d["label"]: d for d in (tuned or [])}
    for r in rows:
        d = next((v for k, v in mine.items() if k.startswith(f"{r['trajectory']}/spec/nominal")), None)
        tun = ""
        if d and d["status_name"] != "ok":
            tun = f"  (tuner: {d['status_name']} at t = {d['t_bad']:.4g} s)"
        elif d:
            tun = f"  (tuner: {d['iae_x']:.4g}, {d['iae_y']:.4g}, {d['iae_phi']:.4g})"
        print(f"  {r['trajectory']}: {r['status']}, IAE (x, y, phi) = ({r['iae'][0]:.4g}, "
              f"{r['iae'][1]:.4g}, {r['iae'][2]:.4g}){tun}, max |u| {r['max_abs_u_v']:.4g} V, "
              f"energy {r['energy_v2s']:.4g} V^2 s")
    return rows
