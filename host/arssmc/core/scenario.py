"""Disturbance scenarios: the external force ``F_ex`` and the lumped uncertainty ``xi`` (Sect. 7).

``Disturbances(spec.experiment.disturbance, trajectory_name)`` evaluates

- ``f_ex(t)``: the magnitude of the external force in N, ``f_ex_n`` on the half-open window
  ``f_ex_start_s < t <= f_ex_end_s`` and 0 elsewhere (the paper: 1.5 N on ``7 < t <= 10``).
  It acts at the angle ``psi_rad`` (``f_ex_angle_rad``) with the lever ``lever_m``
  (``f_ex_lever_m``), see eqs. 11/12 and :mod:`arssmc.core.kinematics`.
- ``xi(t) -> (xi_x, xi_y, xi_phi)``: an *acceleration* (m/s^2, m/s^2, rad/s^2) added to the
  world-frame ``(xdd, ydd, phidd)`` of the plant. The controller never sees it.

Kinds (``spec.experiment.disturbance.kind``):

- ``"paper"``: ``F_ex`` from the spec fields, and the per-component reading of the paper's xi
  (docs/paper.md), sines in absolute time:

  ========  ==================================  ==========================  ==========================
  traj.     xi_1 (x)                             xi_2 (y)                    xi_3 (phi)
  ========  ==================================  ==========================  ==========================
  I         0.5 on ``20 < t <= 26``             ``0.5 sin 2t`` for t >= 40  ``0.5 sin 2t`` for t >= 60
  II        0.5 on ``41.2 < t <= 47.4``         ``0.5 sin 2t`` for t >= 50  ``0.5 sin 2t`` for t >= 60
  ========  ==================================  ==========================  ==========================

  The pulse window is open at its start and closed at its end, the sine windows are closed at
  their start (as printed). On any other trajectory the paper's windows do not apply: no
  ``F_ex`` and no xi, and :attr:`Disturbances.note` says so (the commands print it).
- ``"none"``: ``F_ex = 0`` and ``xi = 0``.
- ``"custom"``: exactly what it declares: ``F_ex`` only if ``f_ex_n`` is given, xi the sum of the ``[[experiment.disturbance.xi]]``
  terms: ``amplitude`` (``"step"``) or ``amplitude sin(omega_radps t)`` (``"sine"``, absolute
  time) on the axis ``axis`` for ``start_s < t <= end_s``.

``terms`` holds every xi term as :class:`Term` (with an explicit ``start_closed`` flag), so a
firmware or a compiled kernel can evaluate the same windows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .spec import Disturbance

INF = math.inf


@dataclass(frozen=True)
class Term:
    """One xi component: active on ``(start_s, end_s]`` (``[start_s, end_s]`` if start_closed)."""

    axis: int  # 0 x, 1 y, 2 phi
    shape: str  # "step" or "sine"
    amplitude: float
    omega_radps: float
    start_s: float
    end_s: float
    start_closed: bool = False

    def active(self, t: float) -> bool:
        if self.start_closed:
            return self.start_s <= t <= self.end_s
        return self.start_s < t <= self.end_s

    def value(self, t: float) -> float:
        """Contribution at time ``t`` (0 outside the window)."""
        if not self.active(t):
            return 0.0
        if self.shape == "sine":
            return self.amplitude * math.sin(self.omega_radps * t)
        return self.amplitude


PAPER_TERMS = {
    "I": (Term(0, "step", 0.5, 0.0, 20.0, 26.0),
          Term(1, "sine", 0.5, 2.0, 40.0, INF, True),
          Term(2, "sine", 0.5, 2.0, 60.0, INF, True)),
    "II": (Term(0, "step", 0.5, 0.0, 41.2, 47.4),
           Term(1, "sine", 0.5, 2.0, 50.0, INF, True),
           Term(2, "sine", 0.5, 2.0, 60.0, INF, True)),
}

SHAPE_CODES = {"step": 0, "sine": 1}


class Disturbances:
    """``F_ex(t)`` and ``xi(t)`` of one experiment (see the module docstring)."""

    def __init__(self, disturbance: Disturbance, trajectory_name: str):
        d = disturbance
        self.kind = d.kind
        self.psi_rad = float(d.f_ex_angle_rad)
        self.lever_m = float(d.f_ex_lever_m)
        self.note = ""  # why the spec's disturbance does not apply here, if it does not
        if d.kind == "paper" and trajectory_name not in PAPER_TERMS:
            self.note = (f"experiment.disturbance.kind = 'paper' applies to trajectories I and II only: "
                         f"no disturbance on trajectory {trajectory_name!r} (use 'custom' to inject one)")
        if d.kind == "none" or self.note:
            self.f_ex_n, self.f_ex_start_s, self.f_ex_end_s = 0.0, 0.0, 0.0
            self.terms: tuple[Term, ...] = ()
            return
        self.f_ex_n = float(d.f_ex_n)
        self.f_ex_start_s = float(d.f_ex_start_s)
        self.f_ex_end_s = float(d.f_ex_end_s)
        if d.kind == "paper":
            self.terms = PAPER_TERMS[trajectory_name]
        else:
            self.terms = tuple(Term(x.axis, x.shape, x.amplitude, x.omega_radps, x.start_s, x.end_s)
                               for x in d.xi)

    @classmethod
    def none(cls) -> "Disturbances":
        """No external force and no xi."""
        return cls(Disturbance("none", 0.0, 0.0, 0.0, 0.0, 0.0, ()), "")

    def f_ex(self, t: float) -> float:
        """Magnitude of the external force (N) at ``t``: active on ``start < t <= end``."""
        return self.f_ex_n if self.f_ex_start_s < t <= self.f_ex_end_s else 0.0

    def xi(self, t: float) -> tuple[float, float, float]:
        """The lumped uncertainty (world-frame accelerations) at ``t``."""
        out = [0.0, 0.0, 0.0]
        for term in self.terms:
            out[term.axis] += term.value(t)
        return (out[0], out[1], out[2])

    def term_rows(self) -> list[tuple[float, float, float, float, float, float, float]]:
        """Terms as numeric rows ``(axis, shape 0 step/1 sine, amplitude, omega, start, end, start_closed)``."""
        return [(float(x.axis), float(SHAPE_CODES[x.shape]), x.amplitude, x.omega_radps,
                 x.start_s, x.end_s, 1.0 if x.start_closed else 0.0) for x in self.terms]
