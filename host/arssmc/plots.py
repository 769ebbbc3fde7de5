"""PNG figures of model runs, in the spirit of the paper's Figs. 10-30.

``write_figures(results, out_dir, trajectory) -> list[Path]`` with ``results`` mapping a
controller kind to ``(run, metrics)`` (as in :mod:`arssmc.report`). Files (``T`` is the
trajectory name, or the stem of a trajectory file):

- ``xy_T.png``            x-y path of every controller vs the reference (Figs. 10, 21)
- ``error_norm_T.png``    tracking error norm over time, log y (Figs. 12, 25)
- ``phi_T.png``           orientation over time vs the reference (Figs. 23, 24)
- ``voltages_K_T.png``    the four wheel voltages of controller K (Figs. 13, 27)
- ``wheel12_T.png``       wheel 1 and 2 voltages of all controllers (Figs. 14, 16), if > 1
- ``sigma_arssmc_T.png``, ``lambda_arssmc_T.png``, ``mu_arssmc_T.png``  ARSSMC's sliding
  variable and adaptive gains (Figs. 18-20, 28-30), when ARSSMC is among the results; of a
  board run only the periods its DIAG frames measured (the figure says when none was)
- ``z_K_T.png``           the integral of the error, z, of ARSMC or PID (K), when among the
  results; measured periods only, as above (ARSSMC's integral state is its sigma)

Matplotlib's Agg canvas is used directly (no pyplot, no display, no global state). A run is
drawn up to the samples its metrics cover (a diverged run ends in a cross). Lines are thinned
to at most ``MAX_POINTS`` points; the error norm keeps each bucket's maximum so that peaks
survive the thinning.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .core.metrics import covered_samples, error_norm
from .report import KIND_ORDER, LABELS
from .core.sim import format_time_s

MAX_POINTS = 5000
DPI = 110
COLORS = {"arssmc": "tab:blue", "arsmc": "tab:orange", "pid": "tab:green"}
ZORDER = {"arssmc": 2.6, "arsmc": 2.4, "pid": 2.2}  # ARSSMC in front, the reference above all
REF_STYLE = {"color": "black", "linestyle": "--", "linewidth": 1.0, "label": "reference", "zorder": 3.0}
AXIS_NAMES = ("x", "y", "phi")


def write_figures(results: Mapping[str, tuple[Any, Any]], out_dir: str | Path, trajectory: Any) -> list[Path]:
    """Write the figures of ``results`` into ``out_dir`` (created); returns the paths written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tag = _tag(trajectory)
    res = {k: results[k] for k in [*[k for k in KIND_ORDER if k in results],
                                   *sorted(k for k in results if k not in KIND_ORDER)]}
    if not res:
        return []
    paths = [
        _save(_xy(res, tag), out / f"xy_{tag}.png"),
        _save(_error_norm(res, tag), out / f"error_norm_{tag}.png"),
        _save(_phi(res, tag), out / f"phi_{tag}.png"),
    ]
    for kind, (run, _m) in res.items():
        paths.append(_save(_voltages(kind, run, tag), out / f"voltages_{kind}_{tag}.png"))
    if len(res) > 1:
        paths.append(_save(_wheel12(res, tag), out / f"wheel12_{tag}.png"))
    if "arssmc" in res:
        run = res["arssmc"][0]
        for attr, sym in (("sigma", "sigma"), ("lam", "lambda"), ("mu", "mu")):
            paths.append(_save(_states(run, attr, sym, tag), out / f"{sym}_arssmc_{tag}.png"))
    for kind in ("arsmc", "pid"):
        if kind in res and getattr(res[kind][0], "integral", None) is not None:
            run = res[kind][0]
            paths.append(_save(_states(run, "integral", "z", tag, kind), out / f"z_{kind}_{tag}.png"))
    return paths


# ---------------------------------------------------------------------------- figures
def _xy(res: dict, tag: str) -> Figure:
    fig, ax = _figure(6.4, 5.6)
    run0 = _longest(res)
    ref = np.asarray(run0.ref, dtype=float)
    ax.plot(*_thin(ref[:, 0], ref[:, 1]), **REF_STYLE)
    for kind, (run, _m) in res.items():
        n = covered_samples(run)
        pose = np.asarray(run.pose, dtype=float)[:n]
        ax.plot(*_thin(pose[:, 0], pose[:, 1]), **_style(kind), linewidth=1.0, label=_label(run, kind))
        if run.status.state != "ok" and n:
            ax.plot(pose[-1, 0], pose[-1, 1], "x", color=_color(kind), markersize=9)
    _limit_to_reference(ax, ref[:, 0], ref[:, 1])
    ax.set_aspect("equal", adjustable="datalim")
    ax.set(xlabel="x (m)", ylabel="y (m)", title=f"Trajectory {tag} in the x-y plane")
    ax.legend(loc="best", fontsize=8)
    ax.grid(True, alpha=0.3)
    return fig


def _error_norm(res: dict, tag: str) -> Figure:
    fig, ax = _figure(7.5, 4.2)
    for kind, (run, _m) in res.items():
        n = covered_samples(run)
        t = np.asarray(run.t, dtype=float)[:n]
        en = error_norm(run)[:n]
        tt, ee = _thin_max(t, np.where(en > 0, en, np.nan))  # zeros have no place on a log axis
        ax.semilogy(tt, ee, **_style(kind), linewidth=0.9, label=_label(run, kind))
    ax.set(xlabel="t (s)", ylabel="||e|| (m, rad)", title=f"Tracking error norm, trajectory {tag}")
    ax.legend(loc="best", fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    return fig


def _phi(res: dict, tag: str) -> Figure:
    fig, ax = _figure(7.5, 4.2)
    run0 = _longest(res)
    t0 = np.asarray(run0.t, dtype=float)
    ax.plot(*_thin(t0, np.asarray(run0.ref, dtype=float)[:, 2]), **REF_STYLE)
    for kind, (run, _m) in res.items():
        n = covered_samples(run)
        ax.plot(*_thin(np.asarray(run.t, dtype=float)[:n], np.asarray(run.pose, dtype=float)[:n, 2]),
                **_style(kind), linewidth=1.0, label=_label(run, kind))
    ax.set(xlabel="t (s)", ylabel="phi (rad)", title=f"Orientation, trajectory {tag}")
    ax.legend(loc="best", fontsize=8)
    ax.grid(True, alpha=0.3)
    return fig


def _voltages(kind: str, run: Any, tag: str) -> Figure:
    fig = Figure(figsize=(8.0, 6.4), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(4, 1, sharex=True)
    n = covered_samples(run)
    t = np.asarray(run.t, dtype=float)[:n]
    u = np.asarray(run.u, dtype=float)[:n]
    for i, ax in enumerate(axes):
        ax.plot(*_thin(t, u[:, i]), color=_color(kind), linewidth=0.8)
        ax.set_ylabel(f"u{i + 1} (V)")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(f"Wheel voltages of {_label(run, kind)}, trajectory {tag}")
    return fig


def _wheel12(res: dict, tag: str) -> Figure:
    fig = Figure(figsize=(8.0, 5.0), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 1, sharex=True)
    for kind, (run, _m) in res.items():
        n = covered_samples(run)
        t = np.asarray(run.t, dtype=float)[:n]
        u = np.asarray(run.u, dtype=float)[:n]
        for i, ax in enumerate(axes):
            ax.plot(*_thin(t, u[:, i]), **_style(kind), linewidth=0.8,
                    label=_label(run, kind) if i == 0 else None)
    for i, ax in enumerate(axes):
        ax.set_ylabel(f"u{i + 1} (V)")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(f"Control effort of wheels 1 and 2, trajectory {tag}")
    return fig


def _states(run: Any, attr: str, sym: str, tag: str, kind: str = "arssmc") -> Figure:
    """One controller state per axis; only its measured (finite) samples are drawn, and a run
    that measured none says so instead of drawing a line (a board that sent no DIAG)."""
    fig, ax = _figure(7.5, 4.2)
    n = covered_samples(run)
    t = np.asarray(run.t, dtype=float)[:n]
    x = np.asarray(getattr(run, attr), dtype=float)[:n]
    hat = "" if sym in ("sigma", "z") else "-hat"
    measured = np.isfinite(x).all(axis=1)
    title = f"{LABELS.get(kind, kind)} {sym}{hat}, trajectory {tag}"
    if not measured.any():
        ax.text(0.5, 0.5, f"{sym}{hat} not measured: the {run.board} board sent no DIAG frame",
                ha="center", va="center", transform=ax.transAxes)
        ax.set(xlabel="t (s)", ylabel=f"{sym}{hat}", title=title)
        return fig
    if not measured.all():
        title += f" ({int(measured.sum())} of {n} periods measured, board DIAG)"
    for j, name in enumerate(AXIS_NAMES):
        ax.plot(*_thin(t[measured], x[measured, j]), linewidth=0.9, label=f"{sym}_{j + 1} ({name})")
    ax.set(xlabel="t (s)", ylabel=f"{sym}{hat}", title=title)
    ax.legend(loc="best", fontsize=8)
    ax.grid(True, alpha=0.3)
    return fig


# ---------------------------------------------------------------------------- helpers
def _figure(w: float, h: float) -> tuple[Figure, Any]:
    fig = Figure(figsize=(w, h), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(1, 1, 1)


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, format="png", metadata={"Software": None})
    return path


def _tag(trajectory: Any) -> str:
    name = str(getattr(trajectory, "name", trajectory))
    if name not in ("I", "II"):
        name = Path(name).stem or name
    return re.sub(r"[^A-Za-z0-9_-]+", "_", name) or "trajectory"


def _longest(res: dict) -> Any:
    """The run with the most samples: its reference covers the others' (diverged runs stop)."""
    return max((run for run, _m in res.values()), key=lambda r: len(r.t))


def _color(kind: str) -> str | None:
    return COLORS.get(kind)


def _style(kind: str) -> dict[str, Any]:
    return {"color": COLORS.get(kind), "zorder": ZORDER.get(kind, 2.0)}


def _label(run: Any, kind: str) -> str:
    label = LABELS.get(kind, kind)
    if run.status.state != "ok":
        t = run.status.time_s
        label += f" ({run.status.state}" + (f" at {format_time_s(t)} s)" if t is not None else ")")
    return label


def _thin(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    step = max(1, math.ceil(len(x) / MAX_POINTS))
    if step == 1:
        return x, y
    idx = np.arange(0, len(x), step)
    if idx[-1] != len(x) - 1:
        idx = np.append(idx, len(x) - 1)
    return x[idx], y[idx]


def _thin_max(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """At most MAX_POINTS points; each keeps the largest y of its bucket."""
    step = max(1, math.ceil(len(x) / MAX_POINTS))
    if step == 1:
        return x, y
    starts = np.arange(0, len(x), step)
    return x[starts], np.fmax.reduceat(y, starts)  # fmax: a nan does not hide the bucket


def _limit_to_reference(ax: Any, rx: np.ndarray, ry: np.ndarray) -> None:
    """Keep the reference readable when a diverged path runs far off."""
    ok = np.isfinite(rx) & np.isfinite(ry)
    if not ok.any():
        return
    x0, x1, y0, y1 = rx[ok].min(), rx[ok].max(), ry[ok].min(), ry[ok].max()
    margin = max(0.5 * max(x1 - x0, y1 - y0), 0.1)
    lx, ly = (x0 - margin, x1 + margin), (y0 - margin, y1 + margin)
    cx, cy = ax.get_xlim(), ax.get_ylim()
    if cx[0] < lx[0] or cx[1] > lx[1] or cy[0] < ly[0] or cy[1] > ly[1]:
        ax.set_xlim(max(cx[0], lx[0]), min(cx[1], lx[1]))
        ax.set_ylim(max(cy[0], ly[0]), min(cy[1], ly[1]))
