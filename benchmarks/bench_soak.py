"""Twenty minutes of trajectory I on the model or the emulated board: bounds and drift of the
adaptive estimates.

Prints, for ARSSMC and ARSMC on the spec (default: the default profile), the largest |lambda
hat| and mu hat per axis and their least-squares slopes per minute after the first 5 minutes
(arssmc.soak); with ``--board emulated`` the generated firmware runs on the emulated
ATmega2560 in lockstep, the estimates come from its DIAG frames, and the board's overruns and
largest step time are printed too. Nothing is asserted here (tests/test_stress.py has a slow
soak test).

    .venv/bin/python benchmarks/bench_soak.py [--spec profiles/mega-adk.toml] [--minutes 20] [--float32]
        [--board model|emulated] [--controllers arssmc,arsmc]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "host"))

import numpy as np  # noqa: E402

from arssmc.soak import board_soak, soak  # noqa: E402
from arssmc.core.spec import load_spec  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default=str(REPO / "profiles" / "mega-adk.toml"))
    ap.add_argument("--minutes", type=float, default=20.0)
    ap.add_argument("--float32", action="store_true")
    ap.add_argument("--board", choices=("model", "emulated"), default="model")
    ap.add_argument("--controllers", default="arssmc,arsmc")
    args = ap.parse_args()
    spec = load_spec(args.spec)
    for kind in args.controllers.split(","):
        t0 = time.perf_counter()
        if args.board == "emulated":
            r = board_soak(spec, kind, args.minutes * 60.0)
        else:
            r = soak(spec, kind, args.minutes * 60.0, dtype=np.float32 if args.float32 else np.float64)
        f = lambda v: "(" + ", ".join(f"{x:.3g}" for x in v) + ")"  # noqa: E731
        print(f"{kind}: {r['status']}, {r['duration_s']:.0f} s; max |lambda| {f(r['lam_abs_max'])}, "
              f"max mu {f(r['mu_max'])}; slopes after 5 min, per minute: lambda {f(r['lam_slope_per_min'])}, "
              f"mu {f(r['mu_slope_per_min'])}; IAE of the last 5 min {f(r['iae_last_window'])}"
              + (f"; {r['diag_frames']} DIAG frames, overruns {r['overruns']}, max step {r['step_cycles_max']} cycles"
                 if args.board == "emulated" else "")
              + f" [{time.perf_counter() - t0:.0f} s wall]", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
