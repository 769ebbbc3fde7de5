"""The verdict of ``arssmc timing``: every margin of the report as a check, FEASIBLE or not.

:func:`build_checks` turns a report document (the sections of :mod:`arssmc.timing.report`)
into :class:`Check` lines: CPU budget, overruns, slips, the firmware/emulator cross-check,
completeness of the measurement, both link directions, flash, RAM, the sampled-data condition
per trajectory and axis, chatter, and the state of each emulated run. :func:`verdict` is
FEASIBLE when every check passes, the failing ones being its reasons.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from .cycles import CROSS_CHECK_SHARE
from .link import LINK_BUDGET, frames_in_flight


@dataclass(frozen=True)
class Check:
    """One line of the verdict."""

    name: str
    ok: bool
    value: str
    limit: str
    margin: str
    reason: str = ""

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "ok": self.ok, "value": self.value, "limit": self.limit,
                "margin": self.margin, "reason": self.reason}


def verdict(checks: Sequence[Check]) -> dict[str, Any]:
    """FEASIBLE when every check passes; the failing ones are the reasons."""
    failing = [c for c in checks if not c.ok]
    return {"feasible": not failing, "verdict": "FEASIBLE" if not failing else "INFEASIBLE",
            "reasons": [c.reason or f"{c.name}: {c.value} vs {c.limit}" for c in failing],
            "checks": [c.to_json() for c in checks]}


def build_checks(doc: Mapping[str, Any]) -> list[Check]:
    """Every margin of the report as a :class:`Check` (the verdict's lines)."""
    checks: list[Check] = []
    cpu = doc["cpu"]["budget"]
    checks.append(Check(
        "cpu", cpu["ok"], f"{100 * cpu['utilisation']:.1f} % worst case ({cpu['busy_cycles']:,.0f} cycles)",
        f"<= {100 * cpu['budget']:.0f} % of {cpu['period_cycles']:,.0f}", f"{100 * cpu['margin']:+.1f} %",
        f"CPU: worst case {100 * cpu['utilisation']:.1f} % of the period exceeds the "
        f"{100 * cpu['budget']:.0f} % budget (controller.cpu_budget_fraction)"))
    for t, fw in doc["firmware"]["trajectories"].items():
        over = fw["fw_overruns"] + fw["emulator_schedule"]["overruns"]
        checks.append(Check(
            f"overruns {t}", over == 0,
            f"firmware {fw['fw_overruns']}, emulator {fw['emulator_schedule']['overruns']} "
            f"(slips {fw['emulator_schedule']['slips']})", "0", "-",
            f"overruns on trajectory {t}: the firmware counted {fw['fw_overruns']}, the emulator's "
            f"step times give {fw['emulator_schedule']['overruns']}"))
        sl = fw["slips_check"]
        checks.append(Check(
            f"slips {t}", bool(sl["ok"]), f"firmware {sl['firmware']}, emulator {sl['emulator']}",
            "equal", "-",
            f"slips on trajectory {t}: the firmware reported {sl['firmware']}, the emulator's step "
            f"start times give {sl['emulator']} over the {sl['steps']} steps with telemetry"))
        xc = fw["cross_check"]
        checks.append(Check(
            f"cross-check {t}", bool(xc.get("ok")),
            f"{100 * xc.get('within_64', 0):.1f} % within 64 cycles (offset {xc.get('offset_cycles', 0):.0f})",
            f">= {100 * CROSS_CHECK_SHARE:.0f} %", "-",
            f"firmware step time disagrees with the emulator on trajectory {t} "
            f"({xc.get('reason') or 'see firmware.cross_check'})"))
        in_flight = frames_in_flight(doc["serial"]["frames"]["board_to_host"])
        if fw["unmatched_steps"] > in_flight or fw["pairs_dropped"]:
            checks.append(Check(f"measurement {t}", False, f"{fw['unmatched_steps']} steps without telemetry, "
                                f"{fw['pairs_dropped']} region pairs dropped", f"<= {in_flight}, 0", "-",
                                f"incomplete measurement on trajectory {t}"))
    for direction in ("host_to_board", "board_to_host"):
        d = doc["serial"][direction]["real"]
        checks.append(Check(
            f"link {direction.replace('_', ' ')}", d["ok"], f"{100 * d['utilisation']:.1f} % (10 bit/B)",
            f"<= {100 * LINK_BUDGET:.0f} %", f"{100 * (LINK_BUDGET - d['utilisation']):+.1f} %",
            f"serial link {direction.replace('_', ' ')}: {100 * d['utilisation']:.0f} % of "
            f"{doc['serial']['baud']} baud"))
    mem = doc.get("memory") or {}
    if mem:
        checks.append(Check("flash", mem["flash_bytes"] <= mem["flash_max"], f"{mem['flash_bytes']:,} B",
                            f"<= {mem['flash_max']:,} B", f"{mem['flash_max'] - mem['flash_bytes']:,} B",
                            "flash: the firmware does not fit"))
        ok = mem["stack_worst_bytes"] is not None and mem["ram_total_bytes"] <= mem["sram_bytes"]
        checks.append(Check("ram", ok, f"{mem['static_ram_bytes']:,} B static + "
                            f"{mem['stack_worst_bytes'] or 0:,} B stack",
                            f"<= {mem['sram_bytes']:,} B", f"{mem['ram_free_bytes']:,} B",
                            "RAM: static data + worst-case stack exceed the SRAM" if mem[
                                "stack_worst_bytes"] is not None else "RAM: no stack figure"))
    sd = doc["sampled_data"]
    if sd.get("applicable"):
        for t, tr in sd["trajectories"].items():
            for ax, a in tr["axes"].items():
                checks.append(Check(
                    f"sampled-data {t} {ax}", a["ok"], f"mu_max {a['mu_max']:.4g}",
                    f"< {a['limit']:.4g}", f"x{a['margin']:.3g}",
                    f"sampled-data condition {sd['condition']} on trajectory {t}, axis {ax}: mu reached "
                    f"{a['mu_max']:.4g} >= {a['limit']:.4g} at {sd['rate_hz']:g} Hz"))
    for t, c in doc["chatter"].items():
        checks.append(Check(
            f"chatter {t}", c["ok"], f"TV {c['tv_per_s']:.4g} V/s = x{c['tv_ratio']:.3g} of "
            f"{c['reference_rate_hz']:g} Hz", f"<= x{c['ratio_limit']:g}", "-",
            f"chatter on trajectory {t}: the {c['rate_hz']:g} Hz run's voltage TV is "
            f"x{c['tv_ratio']:.3g} that of the {c['reference_rate_hz']:g} Hz reference"
            + (" and it diverges" if c["diverged"] else "")))
    for t, r in doc["runs"].items():
        state = r["emulator"]["state"]
        checks.append(Check(f"emulated run {t}", state == "ok", state, "ok", "-",
                            f"the emulated run of trajectory {t} ended {state}: {r['emulator']['reason']}"))
    return checks
