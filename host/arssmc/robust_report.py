"""The report of a robustness study: a table per controller, the verdict, the figures.

:func:`summarize` reduces the per-sample rows (one per sample, trajectory and controller) to
one :class:`Summary` per (trajectory, controller): the failure rate (runs that failed or
raised, over all runs), the median, 95th percentile and worst IAE per axis over the runs that
completed (m s, m s, rad s), the mean share of saturated samples and the share of runs that
saturated at all, and the largest adaptive gain mu reached per axis (ARSSMC, ARSMC).
:func:`most_robust` names, per trajectory, the controller with the lowest failure rate, ties
broken by the lowest 95th percentile of the summed IAE.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

AXES = ("x", "y", "phi")


@dataclass(frozen=True)
class Summary:
    trajectory: str
    controller: str
    runs: int
    failed: int
    errors: int
    failure_rate: float
    iae_median: tuple[float, float, float]
    iae_p95: tuple[float, float, float]
    iae_worst: tuple[float, float, float]
    iae_sum_p95: float
    saturation_share: float  # mean share of saturated samples (completed runs)
    saturated_runs: float  # share of completed runs with any saturated sample
    mu_peak: tuple[float, float, float]  # largest mu reached per axis (nan: no adaptive gain)


def _col(table, name) -> np.ndarray:
    return np.array(table.column(name).to_pylist(), dtype=object)


def summarize(table) -> list[Summary]:
    """One :class:`Summary` per (trajectory, controller) of the rows in ``table`` (pyarrow)."""
    traj = _col(table, "trajectory")
    ctl = _col(table, "controller")
    status = _col(table, "status")
    num = {k: np.array(table.column(k).to_pylist(), dtype=float) for k in
           ("iae_x", "iae_y", "iae_phi", "sat_fraction", "mu_peak_x", "mu_peak_y", "mu_peak_phi")}
    out = []
    for t in dict.fromkeys(traj):
        for c in dict.fromkeys(ctl):
            sel = (traj == t) & (ctl == c)
            n = int(sel.sum())
            if not n:
                continue
            ok = sel & (status == "ok")
            failed = int((sel & (status == "failed")).sum())
            errors = int((sel & (status == "error")).sum())
            iae = np.stack([num[f"iae_{a}"][ok] for a in AXES], axis=1) if ok.any() else np.full((0, 3), np.nan)

            def q(p):
                return tuple(float(np.percentile(iae[:, j], p)) if len(iae) else math.nan for j in range(3))

            sat = num["sat_fraction"][ok]
            mus = []
            for a in AXES:
                m = num[f"mu_peak_{a}"][sel]
                m = m[np.isfinite(m)]
                mus.append(float(m.max()) if len(m) and c != "pid" else math.nan)
            out.append(Summary(
                trajectory=t, controller=c, runs=n, failed=failed, errors=errors,
                failure_rate=(failed + errors) / n, iae_median=q(50), iae_p95=q(95),
                iae_worst=tuple(float(iae[:, j].max()) if len(iae) else math.nan for j in range(3)),
                iae_sum_p95=float(np.percentile(iae.sum(axis=1), 95)) if len(iae) else math.nan,
                saturation_share=float(sat.mean()) if len(sat) else math.nan,
                saturated_runs=float((sat > 0).mean()) if len(sat) else math.nan,
                mu_peak=tuple(mus)))
    return out


def most_robust(summaries: list[Summary]) -> dict[str, str]:
    """Per trajectory: the controller with the lowest failure rate (ties: lowest p95 of the
    summed IAE)."""
    best: dict[str, Summary] = {}
    for s in summaries:
        key = (s.failure_rate, s.iae_sum_p95 if math.isfinite(s.iae_sum_p95) else math.inf)
        b = best.get(s.trajectory)
        if b is None or key < (b.failure_rate, b.iae_sum_p95 if math.isfinite(b.iae_sum_p95) else math.inf):
            best[s.trajectory] = s
    return {t: s.controller for t, s in best.items()}


def _g(v: float, fmt: str = ".4g") -> str:
    return "-" if not math.isfinite(v) else format(v, fmt)


def table_text(summaries: list[Summary]) -> str:
    """The Markdown table of the summaries (IAE in m s / rad s, shares in %)."""
    head = ("| trajectory | controller | runs | failure rate | IAE x median / p95 / worst | "
            "IAE y median / p95 / worst | IAE phi median / p95 / worst | saturation share | "
            "runs saturating | peak mu (x, y, phi) |")
    lines = [head, "|" + "|".join(["---"] * 10) + "|"]
    for s in summaries:
        iae = [f"{_g(s.iae_median[j])} / {_g(s.iae_p95[j])} / {_g(s.iae_worst[j])}" for j in range(3)]
        mu = ", ".join(_g(m, ".3g") for m in s.mu_peak)
        lines.append(f"| {s.trajectory} | {s.controller} | {s.runs} | {100 * s.failure_rate:.2f} % "
                     f"({s.failed + s.errors}) | {iae[0]} | {iae[1]} | {iae[2]} | "
                     f"{_g(100 * s.saturation_share, '.3g')} % | {_g(100 * s.saturated_runs, '.3g')} % | {mu} |")
    return "\n".join(lines)


def write_summary(out_dir: Path, summaries: list[Summary], header: list[str]) -> Path:
    """``summary.md`` (header lines, the table, the verdict) and ``summary.json``."""
    import json

    verdict = most_robust(summaries)
    text = "\n".join(["# Robustness study", "", *header, "", table_text(summaries), "",
                      *(f"Most robust on trajectory {t}: {c} (lowest failure rate, then lowest "
                        f"p95 of IAE_x + IAE_y + IAE_phi)." for t, c in verdict.items()), ""])
    (out_dir / "summary.md").write_text(text, encoding="utf-8")
    doc = {"summaries": [asdict(s) for s in summaries], "most_robust": verdict}
    (out_dir / "summary.json").write_text(json.dumps(doc, indent=1, default=_jnum) + "\n",
                                          encoding="utf-8")
    return out_dir / "summary.md"


def _jnum(v):
    return None if isinstance(v, float) and not math.isfinite(v) else v


def worst_samples(table, trajectory: str, controller: str, k: int) -> list[dict]:
    """The ``k`` worst rows of one controller on one trajectory: failures first (earliest
    first), then by the summed IAE, largest first."""
    rows = [r for r in table.to_pylist() if r["trajectory"] == trajectory and r["controller"] == controller]

    def badness(r):
        if r["status"] != "ok":
            t = r["t_fail_s"]
            return (0, t if t is not None and math.isfinite(t) else -1.0)
        return (1, -(r["iae_x"] + r["iae_y"] + r["iae_phi"]))

    return sorted(rows, key=badness)[:k]


def plot_distributions(table, path: Path) -> Path:
    """Empirical distribution functions of the IAE per axis and of their sum, per controller
    and trajectory (completed runs; failures are listed in the legend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = table.to_pylist()
    trajs = list(dict.fromkeys(r["trajectory"] for r in rows))
    ctls = list(dict.fromkeys(r["controller"] for r in rows))
    fig, axes = plt.subplots(len(trajs), 4, figsize=(16, 3.6 * len(trajs)), squeeze=False)
    for i, t in enumerate(trajs):
        for c in ctls:
            mine = [r for r in rows if r["trajectory"] == t and r["controller"] == c]
            ok = [r for r in mine if r["status"] == "ok"]
            nf = len(mine) - len(ok)
            for j, key in enumerate((*(f"iae_{a}" for a in AXES), "sum")):
                v = np.sort([r["iae_x"] + r["iae_y"] + r["iae_phi"] if key == "sum" else r[key] for r in ok])
                if not len(v):
                    continue
                ax = axes[i][j]
                ax.step(v, np.arange(1, len(v) + 1) / len(mine), where="post",
                        label=f"{c} ({nf} failed of {len(mine)})")
                ax.set_xscale("log")
                ax.set_title(f"trajectory {t}: " + ("IAE_x + IAE_y + IAE_phi" if key == "sum" else key.replace("iae_", "IAE ")))
                ax.set_xlabel("m s / rad s")
                ax.set_ylabel("share of samples <=")
                ax.grid(True, which="both", alpha=0.3)
        axes[i][3].legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_paths(replays: list[dict], path: Path) -> Path:
    """The x-y paths of replayed worst cases against their reference, one panel each;
    ``replays``: dicts with ``title``, ``run`` (an :class:`arssmc.core.sim.RunResult`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = max(1, len(replays))
    cols = min(3, n)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 4.6 * rows), squeeze=False)
    for ax in axes.flat:
        ax.set_visible(False)
    for ax, rp in zip(axes.flat, replays):
        ax.set_visible(True)
        run = rp["run"]
        ax.plot(run.ref[:, 0], run.ref[:, 1], "k--", lw=1, label="reference")
        ax.plot(run.pose[:, 0], run.pose[:, 1], lw=1.2, label="robot")
        ax.set_title(rp["title"], fontsize=9)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
