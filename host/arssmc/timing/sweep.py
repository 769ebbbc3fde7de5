"""The rate sweep of ``arssmc timing --sweep``: the highest control rate that stays feasible.

The cycles measured at the configured rate are extrapolated to other rates (the per-period
work times the rate, plus timer 0's time-proportional load) against the CPU budget; the link
load follows from the frame sizes; the sampled-data condition comes from float32 model runs
at each candidate rate with the spec's gains, on every trajectory measured. A rate is feasible
when all three hold on all trajectories.
"""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Iterable, Mapping

import numpy as np

from ..core.spec import Spec
from ..rig import POSE_MESSAGES
from .cycles import F_CPU, cpu_limited_rate
from .link import LINK_BUDGET, serial_budget
from .model import load_ref, model_task, spec_ref, trajectory_gains
from .sampled_data import sampled_data_limit

SWEEP_RATES_HZ = (50, 80, 100, 125, 160, 200, 250, 400, 500, 625, 800, 1000, 1250, 2000)


def sweep_section(spec: Spec, kind: str, doc: Mapping[str, Any], duration_s: float | None,
                  jobs: int = 2, rates: Iterable[float] = SWEEP_RATES_HZ) -> dict[str, Any]:
    """Highest feasible rate: CPU and link from the measured cycles, sampled-data from model runs."""
    budget = doc["cpu"]["budget"]
    per_period = budget["per_period_cycles_excl_timer0"]
    f_cpu = cpu_limited_rate(per_period, budget["timer0_fraction"], budget["budget"])
    ser = doc["serial"]
    f_link = ser["max_rate_hz_real"] * LINK_BUDGET
    f_link_sim = ser["max_rate_hz_simavr"] * LINK_BUDGET
    rates = sorted({float(r) for r in rates} | {float(spec.controller.rate_hz)})
    rates = [r for r in rates if _valid_rate(r)]
    spec_path = spec_ref(spec)
    tasks = [(spec_path, kind, t, r, duration_s) for r in rates for t in doc["trajectories"]]
    with ProcessPoolExecutor(max_workers=max(1, jobs)) as pool:
        results = list(pool.map(model_task, tasks))
    spec = load_ref(spec_path).with_controller(kind)
    rows = []
    k = 0
    for r in rates:
        util = r * per_period / F_CPU + budget["timer0_fraction"]
        s_at = serial_budget(r, spec.board.baud, spec.board.telemetry_diag_every,
                             pose_message=POSE_MESSAGES[spec.controller.feedback])
        link_util = max(s_at["host_to_board"]["real"]["utilisation"], s_at["board_to_host"]["real"]["utilisation"])
        worst_ratio = 0.0
        model_ok = True
        for t in doc["trajectories"]:
            mr = results[k]
            k += 1
            model_ok &= mr.ok
            if kind != "pid":
                g = trajectory_gains(spec, kind, t)
                for j in range(3):
                    lim = sampled_data_limit(kind, g, j, 1.0 / r)
                    mu = float(np.max(mr.mu[:, j])) if mr.mu.size else 0.0
                    worst_ratio = max(worst_ratio, mu / lim if lim > 0 else math.inf)
        sd_ok = model_ok and worst_ratio < 1.0
        rows.append({"rate_hz": r, "cpu_utilisation": util, "cpu_ok": util <= budget["budget"],
                     "link_utilisation": link_util, "link_ok": link_util <= LINK_BUDGET,
                     "mu_over_limit": worst_ratio, "model_ok": model_ok, "sampled_data_ok": sd_ok,
                     "feasible": util <= budget["budget"] and link_util <= LINK_BUDGET and sd_ok})
    feasible = [row["rate_hz"] for row in rows if row["feasible"]]
    sd_rates = [row["rate_hz"] for row in rows if row["sampled_data_ok"]]
    return {"rates": rows, "cpu_limited_max_hz": f_cpu, "link_limited_max_hz": f_link,
            "link_limited_max_hz_simavr": f_link_sim,
            "sampled_data_min_hz": min(sd_rates) if sd_rates else None,
            "highest_feasible_hz": max(feasible) if feasible else None,
            "model": ("CPU: per-period work measured at the configured rate (step + decode + serial "
                      "ISRs) times the rate, plus timer 0's time-proportional load; link: bytes per "
                      "period on a 10-bit UART at the spec's baud; sampled-data: float32 model runs "
                      "at each rate with the spec's gains")}


def _valid_rate(rate: float) -> bool:
    """A rate the generator accepts: whole Hz with a whole-microsecond period dividing F_CPU."""
    if rate != int(rate) or rate <= 0:
        return False
    return 1_000_000 % int(rate) == 0 and F_CPU % int(rate) == 0
