"""Run JSON (schema arssmc.run/1), the paper-layout tables and the figures."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from arssmc.core.metrics import compute_metrics
from arssmc.report import (PAPER, compare_to_json, dumps_json, paper_comparison, paper_markdown,
                           paper_table, run_to_json, status_text, write_json)

RUN_KEYS = ["schema", "spec", "board", "controller", "trajectory", "rate_hz", "duration_s",
            "status", "metrics", "adaptive"]
METRIC_KEYS = ["ise", "iae", "itae", "max_abs_error", "energy_v2s", "tv_v", "max_abs_u_v",
               "saturated_fraction"]


def fake_run(kind="arssmc", n=2000, rate_hz=200.0, scale=1e-3, state="ok", time_s=None, reason=None):
    t = np.arange(n) / rate_hz
    ref = np.column_stack([0.3 * np.cos(t), 0.2 * np.sin(2 * t), 0 * t])
    pose = ref - scale * np.column_stack([np.sin(3 * t), np.cos(t), 0.5 * np.sin(t)])
    u = np.column_stack([np.sin(t + i) * (5 + i) for i in range(4)])
    mu = np.tile((t / 10.0)[:, None], (1, 3)) if kind != "pid" else np.zeros((n, 3))
    return SimpleNamespace(
        spec_name="paper", spec_sha256="ab" * 32, board="model", controller=kind, trajectory="I",
        rate_hz=rate_hz, duration_s=n / rate_hz, t=t, pose=pose, vel=np.zeros((n, 3)), ref=ref,
        u_cmd=u * 1.5, u=u, sigma=scale * np.column_stack([np.sin(5 * t)] * 3), lam=mu * 2, mu=mu,
        integral=scale * np.column_stack([np.cos(5 * t)] * 3),
        status=SimpleNamespace(state=state, time_s=time_s, reason=reason))


def results_set():
    return {k: (r, compute_metrics(r, supply_voltage_v=12.0))
            for k, r in (("pid", fake_run("pid", scale=1e-1, state="diverged", time_s=8.5,
                                          reason="|e| > 2 m")),
                         ("arssmc", fake_run("arssmc")), ("arsmc", fake_run("arsmc", scale=1e-2)))}


def test_run_json_schema_and_key_order():
    run = fake_run()
    doc = run_to_json(run, compute_metrics(run, supply_voltage_v=12.0))
    assert list(doc) == RUN_KEYS
    assert doc["schema"] == "arssmc.run/1"
    assert doc["spec"] == {"name": "paper", "sha256": "ab" * 32}
    assert list(doc["status"]) == ["state", "time_s", "reason"]
    assert doc["status"] == {"state": "ok", "time_s": None, "reason": None}
    assert list(doc["metrics"]) == METRIC_KEYS
    assert list(doc["adaptive"]) == ["lambda_final", "mu_final", "mu_max", "integral_final", "integral_max_abs"]
    assert doc["adaptive"]["integral_final"] == pytest.approx(list(run.integral[-1]))
    assert doc["adaptive"]["integral_max_abs"] == pytest.approx([1e-3] * 3, rel=1e-4)
    for key, size in zip(METRIC_KEYS, (3, 3, 3, 3, 4, 4, 4)):
        assert len(doc["metrics"][key]) == size and all(isinstance(v, float) for v in doc["metrics"][key])
    assert isinstance(doc["metrics"]["saturated_fraction"], float)
    assert isinstance(doc["rate_hz"], float)


def test_extra_sections_follow_and_inf_is_null(tmp_path):
    run = fake_run()
    m = compute_metrics(run)  # no supply voltage: saturated_fraction nan -> null
    doc = run_to_json(run, m, extra={"timing": {"worst_us": math.inf, "counts": np.array([1, 2])}})
    assert list(doc)[-1] == "timing"
    text = dumps_json(doc)
    back = json.loads(text)
    assert back["timing"] == {"worst_us": None, "counts": [1, 2]}
    assert back["metrics"]["saturated_fraction"] is None
    assert "Infinity" not in text and "NaN" not in text
    p = write_json(tmp_path / "sub" / "run.json", {"x": -math.inf, "y": (1.5, float("nan"))})
    assert json.loads(p.read_text()) == {"x": None, "y": [1.5, None]}


def test_json_bytes_are_stable(tmp_path):
    run = fake_run()
    a = write_json(tmp_path / "a.json", run_to_json(run, compute_metrics(run, 12.0))).read_bytes()
    b = write_json(tmp_path / "b.json", run_to_json(fake_run(), compute_metrics(fake_run(), 12.0))).read_bytes()
    assert a == b and a.endswith(b"\n")
    # and across processes (no hash salting, no timestamps)
    code = ("import sys; sys.path.insert(0, %r); import test_report as t; from arssmc.core.metrics import "
            "compute_metrics; r = t.fake_run(); sys.stdout.write(t.dumps_json(t.run_to_json(r, "
            "compute_metrics(r, 12.0))))") % str(__import__("pathlib").Path(__file__).parent)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, check=True).stdout
    assert out == a


def test_compare_json():
    doc = compare_to_json(results_set())
    assert list(doc) == ["schema", "runs"] and doc["schema"] == "arssmc.compare/1"
    assert [r["controller"] for r in doc["runs"]] == ["arssmc", "arsmc", "pid"]
    pid = doc["runs"][2]
    assert pid["status"] == {"state": "diverged", "time_s": 8.5, "reason": "|e| > 2 m"}


def test_status_text():
    assert status_text(fake_run()) == "ok"
    assert status_text(fake_run(state="diverged", time_s=12.3449, reason="|u| > 1e4 V")) == \
        "diverged at 12.3449 s: |u| > 1e4 V"


def test_paper_table_layout():
    text = paper_table(results_set(), "I")
    lines = text.splitlines()
    assert "paper Table 2" in text and "paper Table 3" in text
    rows = [ln for ln in lines if ln.split() and ln.split()[0] in ("ARSSMC", "ARSMC", "PID")]
    assert [r.split()[0] for r in rows] == ["ARSSMC", "ARSMC", "PID"] * 2  # tracking, then control
    assert "diverged at 8.5 s" in text  # the tables' status column
    assert "PID: diverged at 8.5 s: |e| > 2 m" in text  # the reason, once, below the tables
    assert sum(1 for ln in lines if ln.split()[:1] in (["y"], ["phi"])) == 6
    for col in ("ISE", "IAE", "ITAE", "E (1e3 V^2 s)", "TV (V)", "w4", "status"):
        assert col in text
    assert "Table 5" in paper_table(results_set(), "II")
    assert "Table" not in paper_table(results_set(), "my_path")


def test_paper_markdown_and_comparison():
    md = paper_markdown(results_set(), "II")
    assert md.count("| ARSSMC |") == 2 and md.count("| PID |") == 2
    assert "|---|" in md
    cmp = paper_comparison(results_set(), "I")
    assert "Table 2" in cmp and "Table 3" in cmp and "169" in cmp
    assert "6.06e-06" in cmp  # ARSSMC ISE x of Table 2
    assert paper_comparison(results_set(), "custom") == ""


def test_paper_constants():
    for traj in ("I", "II"):
        for kind in ("arssmc", "arsmc", "pid"):
            p = PAPER[traj][kind]
            assert len(p["ise"]) == len(p["iae"]) == len(p["itae"]) == 3
        assert PAPER[traj]["pid"]["tv_v"] is None
        assert len(PAPER[traj]["arssmc"]["energy_v2s"]) == 4
    assert PAPER["I"]["arsmc"]["tv_v"][3] == 169.0  # printed 16.9
    assert PAPER["II"]["arssmc"]["energy_v2s"][0] == 9.89e3


def test_write_figures(tmp_path):
    from arssmc.plots import write_figures

    res = results_set()
    paths = write_figures(res, tmp_path / "figs", "I")
    names = sorted(p.name for p in paths)
    assert names == sorted(["xy_I.png", "error_norm_I.png", "phi_I.png", "voltages_arssmc_I.png",
                            "voltages_arsmc_I.png", "voltages_pid_I.png", "wheel12_I.png",
                            "sigma_arssmc_I.png", "lambda_arssmc_I.png", "mu_arssmc_I.png",
                            "z_arsmc_I.png", "z_pid_I.png"])
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    again = write_figures(res, tmp_path / "figs2", "I")
    assert [p.read_bytes() for p in paths] == [p.read_bytes() for p in again]
    one = write_figures({"pid": res["pid"]}, tmp_path / "one", "traj/loop.toml")
    assert sorted(p.name for p in one) == ["error_norm_loop.png", "phi_loop.png", "voltages_pid_loop.png",
                                           "xy_loop.png", "z_pid_loop.png"]


def test_thinning_keeps_peaks():
    from arssmc.plots import MAX_POINTS, _thin, _thin_max

    x = np.arange(123_457, dtype=float)
    y = np.zeros_like(x)
    y[77_777] = 5.0
    tx, ty = _thin(x, y)
    assert len(tx) <= MAX_POINTS + 1 and tx[-1] == x[-1]
    mx, my = _thin_max(x, y)
    assert len(mx) <= MAX_POINTS and my.max() == 5.0


def test_reference_comes_from_the_longest_run():
    from arssmc.plots import _longest

    res = results_set()
    short = fake_run("arssmc", n=500, state="diverged", time_s=2.495, reason="x")
    res["arssmc"] = (short, compute_metrics(short))
    assert len(_longest(res).t) == 2000


def test_json_text_layout():
    text = dumps_json({"a": [1.5, None, 2], "b": {"c": [], "d": {}}, "e": [{"f": "x"}], "g": "\u00e9"})
    assert text == ('{\n  "a": [1.5, null, 2],\n  "b": {\n    "c": [],\n    "d": {}\n  },\n'
                    '  "e": [\n    {\n      "f": "x"\n    }\n  ],\n  "g": "\\u00e9"\n}\n')
    assert json.loads(text)["e"] == [{"f": "x"}]
