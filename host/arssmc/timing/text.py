"""The compact human-readable text of an ``arssmc timing`` report document.

:func:`format_report` prints the sections in order (1. control step, 2. on-board counters,
3. CPU budget, 4. serial link, 5. memory, 6. sampled-data condition and chatter, 7. verdict,
then the sweep when the document has one). Figures only, no measurement.
"""

from __future__ import annotations

from typing import Any, Mapping


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def format_report(doc: Mapping[str, Any]) -> str:
    """The compact human report."""
    L: list[str] = []
    cpu = doc["cpu"]
    b = cpu["budget"]
    period = cpu["period_cycles"]
    L.append(f"arssmc timing: spec {doc['spec']['name']!r} ({doc['spec']['sha256'][:8]}), {doc['controller']}, "
             f"{doc['rate_hz']:g} Hz (period {period:,.0f} cycles = {1e3 * doc['period_s']:g} ms), "
             f"{doc['baud']} baud; {doc['board']}")
    runs = ", ".join(f"{t}: {r['emulator_periods']} periods ({r['emulator_board_s']:.1f} s, "
                     f"{r['emulator']['state']})" for t, r in doc["runs"].items())
    L.append(f"runs: {runs}")
    L.append("")
    st = cpu["step"]
    L.append(f"1. control step (region 1, every step, emulator-exact): worst {st['max']:,.0f} cycles "
             f"({st['max'] / 16e3:.3f} ms, {_pct(st['max'] / period)}), mean of running steps "
             f"{st['running_steps']['mean']:,.0f}, p99 {st['running_steps']['p99']:,.0f}, "
             f"{st['count']:,} steps")
    hist = st["histogram"]
    if hist["counts"]:
        top = max(hist["counts"])
        for lo, hi, c in zip(hist["edges"], hist["edges"][1:], hist["counts"]):
            bar = "#" * max(1 if c else 0, round(30 * c / top))
            L.append(f"     {lo:>8,.0f}-{hi:<8,.0f} {c:>7,} {bar}")
    net = st["net_running_steps"]
    if net["count"]:
        L.append(f"   net of interrupts (the ISR runs inside and their response + RETI taken out): worst "
                 f"running step {net['max']:,.0f} cycles, mean {net['mean']:,.0f}")
    L.append(f"   {'phase':10} {'worst':>9} {'mean':>9} {'net worst':>10} {'net mean':>9}")
    for name, s in cpu["phases"].items():
        if s["count"]:
            L.append(f"   {name:10} {s['max']:>9,.0f} {s['mean']:>9,.0f} {s['net']['max']:>10,.0f} "
                     f"{s['net']['mean']:>9,.0f}")
    core = cpu["core"]
    if core["count"]:
        L.append(f"   core (estimator+reference+law+heun+pwm), interrupts included: worst {core['max']:,.0f} "
                 f"cycles, mean {core['mean']:,.0f}")
        L.append(f"   core net of interrupts: worst {core['net']['max']:,.0f} cycles, mean {core['net']['mean']:,.0f}; "
                 f"core target {core['target_cycles']:,}: {'met' if core['meets_target'] else 'MISSED'} "
                 f"(the interrupt load counts in the CPU budget, 3.)")
    L.append("")
    L.append("2. on-board counters vs the emulator")
    for t, fw in doc["firmware"]["trajectories"].items():
        xc, sc = fw["cross_check"], fw["emulator_schedule"]
        L.append(f"   {t}: firmware step_cycles worst {fw['fw_step_cycles']['max'] or 0:,.0f} mean "
                 f"{fw['fw_step_cycles']['mean'] or 0:,.0f} over {fw['telemetry_frames']:,} frames; "
                 f"{100 * xc.get('within_64', 0):.1f} % within 64 cycles of the emulator after an offset of "
                 f"{xc.get('offset_cycles', 0):.0f} (residual {xc.get('residual_min', 0):+.0f}..{xc.get('residual_max', 0):+.0f}) "
                 f"{'ok' if xc.get('ok') else 'FAIL'}")
        sl = fw["slips_check"]
        L.append(f"      overruns: firmware {fw['fw_overruns']} (OVERRUN flags {fw['fw_overrun_flags']}), emulator "
                 f"{sc['overruns']}; slips: firmware {sl['firmware']}, emulator {sl['emulator']} "
                 f"{'ok' if sl['ok'] else 'FAIL'}; start jitter max {sc['late_max_cycles'] / 16:.0f} us")
    L.append("")
    L.append(f"3. CPU budget per period (worst case): {b['worst_step_cycles']:,.0f} step + "
             f"{b['step_isr_hw_cycles']:,.0f} ISR overhead + {b['outside_step_cycles']:,.0f} outside the step "
             f"(link decode {b['decode_outside_cycles']['max']:,.0f}, ISRs {b['isr_outside_cycles']['max']:,.0f}) "
             f"= {b['busy_cycles']:,.0f} cycles = {_pct(b['utilisation'])} (mean {_pct(b['mean_utilisation'])}) "
             f"vs budget {_pct(b['budget'])}: {'ok' if b['ok'] else 'OVER'}")
    for name, v in cpu["interrupts"]["vectors"].items():
        L.append(f"   {name:12} {v['per_period']:6.1f}/period, {v['mean_cycles_hw']:5.0f} mean "
                 f"{v['max_cycles_hw']:4.0f} max cycles each = {v['load_cycles_per_period_hw']:,.0f} cycles/period")
    if not b["decode_measured"]:
        L.append("   (poll_serial not found in the ELF: the main loop's decoding is not counted)")
    L.append("")
    s = doc["serial"]
    L.append(f"4. serial link at {s['baud']} baud (real UART 10 bit/B = {s['baud'] / 10:,.0f} B/s; "
             f"simavr 11 bit/B = {s['baud'] / 11:,.0f} B/s)")
    for direction, label in (("host_to_board", "host->board"), ("board_to_host", "board->host")):
        d = s[direction]
        L.append(f"   {label}: {d['bytes_per_period']:.1f} B/period = {d['bytes_per_s']:,.0f} B/s: real "
                 f"{_pct(d['real']['utilisation'])} ({d['real']['transfer_ms']:.2f} ms/period), simavr "
                 f"{_pct(d['simavr']['utilisation'])}")
    L.append(f"   highest rate the link allows: {s['max_rate_hz_real']:.0f} Hz (real), "
             f"{s['max_rate_hz_simavr']:.0f} Hz (simavr)")
    L.append("")
    m = doc["memory"]
    if m:
        L.append(f"5. memory: flash {m['flash_bytes']:,} / {m['flash_max']:,} B ({_pct(m['flash_fraction'])}); "
                 f"RAM {m['static_ram_bytes']:,} B static (.data+.bss) + {m['stack_worst_bytes'] or 0:,} B stack "
                 f"= {m['ram_total_bytes']:,} / {m['sram_bytes']:,} B ({_pct(m['ram_fraction'])}), "
                 f"{m['ram_free_bytes']:,} B free")
        L.append(f"   stack: measured high-water mark {m['stack_high_water_bytes'] or 0:,} B (painting, both runs); "
                 f"static bound {m['stack_static_bound_bytes'] if m['stack_static_bound_bytes'] is not None else '-'} B "
                 f"(call graph of the final code, deepest ISR on top)")
        if m.get("su", {}).get("largest"):
            big = ", ".join(f"{e['function']} {e['bytes']}" for e in m["su"]["largest"][:4])
            unb = m["su"]["unbounded"]
            L.append(f"   .su frames (largest): {big}; unbounded frames: {len(unb)}")
    L.append("")
    sd = doc["sampled_data"]
    if sd.get("applicable"):
        L.append(f"6. sampled-data condition {sd['condition']} at {sd['rate_hz']:g} Hz")
        for t, tr in sd["trajectories"].items():
            cells = []
            for ax, a in tr["axes"].items():
                trend = (f"growing {a['slope_per_s']:.3g}/s" if a["growing"] else "flat")
                if a["cap_below_limit"]:
                    trend += f", capped at {a['cap']:g}"
                elif a.get("time_to_limit_s") is not None:
                    trend += f", limit in {a['time_to_limit_s']:.3g} s"
                cells.append(f"{ax} {a['mu_max']:.4g} < {a['limit']:.4g} (x{a['margin']:.3g}, {trend})"
                             if a["ok"] else f"{ax} {a['mu_max']:.4g} >= {a['limit']:.4g} FAIL")
            L.append(f"   {t} [{tr['source']}, model run {tr['model_status']}]: " + "; ".join(cells))
    else:
        L.append(f"6. sampled-data condition: {sd.get('note')}")
    for t, c in doc["chatter"].items():
        L.append(f"   chatter {t} (noise-free): TV {c['tv_per_s']:.4g} V/s vs {c['reference_tv_per_s']:.4g} of the "
                 f"{c['reference_rate_hz']:g} Hz run averaged per period (x{c['tv_ratio']:.3g}, limit x{c['ratio_limit']:g}); "
                 f"HF share {c['hf_share']:.3g} vs {c['reference_hf_share']:.3g}: "
                 f"{'ok' if c['ok'] else 'CHATTERS'}")
    L.append("")
    v = doc["verdict"]
    L.append(f"7. verdict: {v['verdict']}")
    for c in v["checks"]:
        L.append(f"   [{'ok' if c['ok'] else 'FAIL'}] {c['name']:24} {c['value']}  (limit {c['limit']}, margin {c['margin']})")
    for r in v["reasons"]:
        L.append(f"   reason: {r}")
    sw = doc.get("sweep")
    if sw:
        L.append("")
        rows = sw["rates"]
        sd_ok = [r["rate_hz"] for r in rows if r["sampled_data_ok"]]
        if not sd_ok:
            sd_text = "sampled-data condition fails at every rate tried"
        elif len(sd_ok) == len(rows):
            sd_text = f"sampled-data condition holds at every rate tried ({rows[0]['rate_hz']:g}-{rows[-1]['rate_hz']:g} Hz)"
        else:
            sd_text = f"sampled-data condition holds from {sw['sampled_data_min_hz']:g} Hz"
        best = sw["highest_feasible_hz"]
        L.append(f"sweep: CPU-limited max {sw['cpu_limited_max_hz']:.0f} Hz, link-limited max "
                 f"{sw['link_limited_max_hz']:.0f} Hz at {doc['baud']} baud (simavr "
                 f"{sw['link_limited_max_hz_simavr']:.0f}), {sd_text} -> highest feasible rate: "
                 + (f"{best:g} Hz" if best else "none"))
        L.append(f"   {'rate':>6} {'CPU':>7} {'link':>7} {'mu/limit':>9}  feasible")
        for row in sw["rates"]:
            L.append(f"   {row['rate_hz']:>6g} {_pct(row['cpu_utilisation']):>7} {_pct(row['link_utilisation']):>7} "
                     f"{row['mu_over_limit']:>9.3g}  {'yes' if row['feasible'] else 'no'}"
                     + ("" if row["model_ok"] else " (model run diverged)"))
    return "\n".join(L)
