"""Kinematics and the control-affine model ``qdd = f(q, qd) + g(phi) u + xi`` (paper eqs. 5, 19).

This module is the *controller's* model (the one ARSSMC inverts); :mod:`arssmc.core.plant` is an
independent Newton-Euler implementation of the same physics, and the tests check that the two
agree. All equations follow ``docs/design.md`` (the paper corrected per ``docs/paper.md``).

Symbols (``robot`` is an :class:`arssmc.core.spec.Robot`):

- ``a = robot.half_length_m``, ``b = robot.half_width_m``, ``L = a + b``;
- ``M = robot.mass_kg``, ``I = robot.inertia_kgm2``;
- ``alpha = robot.alpha_n_per_v`` (wheel force per volt), ``beta = robot.beta_kg_per_s``
  (back-EMF wheel force per m/s of rim speed);
- ``beta_x, beta_y, beta_z = robot.friction_x, friction_y, friction_z``.

Frames: pose ``q = (x, y, phi)`` in the world frame, body velocity ``v_r = (v_xr, v_yr, phidot)``
with ``(xd, yd) = Rot(phi) (v_xr, v_yr)``, ``Rot(phi) = [[c, -s], [s, c]]``.

- ``W = [[-1, 1, L], [1, 1, -L], [-1, 1, -L], [1, 1, L]]``: wheel rim speeds
  ``R thetadot = W v_r``. Eq. 5 (corrected: its third row reads ``1/(a+b)``) is the left
  inverse of this map, ``v_r = R W^+ thetadot`` with ``W^+ = diag(1/4, 1/4, 1/(4 L^2)) W^T``.
- ``B = 1/2 [[-1, 1, -1, 1], [1, 1, 1, 1], [L, -L, -L, L]]`` maps wheel forces to
  ``(F_xr, F_yr, tau)`` (eqs. 16-18); ``B W = diag(2, 2, 2 L^2)``: back-EMF is pure damping.
- ``f_xy = Rot(phi) [-(beta_x + 2 beta) v_xr - F_ex cos psi, -(beta_y + 2 beta) v_yr + F_ex sin psi] / M``,
  ``f_phi = (-(beta_z + 2 beta L^2) phidot + F_ex (a cos psi - (b - h) sin psi)) / I``;
  ``psi`` is the angle of the external force ``F_ex`` and ``h`` its lever (paper eqs. 11/12).
- ``g(phi) = [[Rot(phi) alpha B_12 / M], [alpha B_3 / I]]`` (3x4); its rows are orthogonal,
  ``g g^T = diag(4 gt^2, 4 gt^2, 4 gr^2)``, ``gt = alpha / (2 M)``, ``gr = alpha L / (2 I)``.
- Right pseudo-inverse in closed form (:func:`g_pinv_apply`): for a desired acceleration
  ``v = (v_x, v_y, v_phi)``, ``a_r = Rot(phi)^T (v_x, v_y)`` and
  ``u_i = (M / (2 alpha)) (s1_i a_rx + a_ry) + (I / (2 alpha L)) s3_i v_phi`` with
  ``s1 = (-1, 1, -1, 1)``, ``s3 = (1, -1, -1, 1)``.

The scalar functions (:func:`wheel_rim_speeds`, :func:`body_from_world`, :func:`f_vector`,
:func:`g_pinv_apply`) use ``math`` only; :func:`g_matrix`, :func:`w_matrix`, :func:`b_matrix`
return numpy arrays for tests and documentation.
"""

from __future__ import annotations

import math

import numpy as np

from .spec import Robot

S1 = (-1.0, 1.0, -1.0, 1.0)  # wheel signs of the body-x force / rim speed
S3 = (1.0, -1.0, -1.0, 1.0)  # wheel signs of the torque / spin rim speed


def w_matrix(lever_m: float) -> np.ndarray:
    """``W`` (4x3): rim speeds ``R thetadot = W v_r`` for ``L = lever_m``."""
    L = lever_m
    return np.array([[-1.0, 1.0, L], [1.0, 1.0, -L], [-1.0, 1.0, -L], [1.0, 1.0, L]])


def b_matrix(lever_m: float) -> np.ndarray:
    """``B`` (3x4): wheel forces to ``(F_xr, F_yr, tau)`` (eqs. 16-18, eq. 18 simplified)."""
    L = lever_m
    return 0.5 * np.array([[-1.0, 1.0, -1.0, 1.0], [1.0, 1.0, 1.0, 1.0], [L, -L, -L, L]])


def eq5_matrix(radius_m: float, half_length_m: float, half_width_m: float) -> np.ndarray:
    """The paper's eq. 5 (3x4), corrected: ``v_r = eq5 @ thetadot``.

    ``(R/4) [[-1, 1, -1, 1], [1, 1, 1, 1], [1/L, -1/L, -1/L, 1/L]]`` with ``L = a + b``
    (the print's ``1/a + b`` means ``1/(a + b)``). It is the left inverse of ``W / R``.
    """
    L = half_length_m + half_width_m
    return (radius_m / 4.0) * np.array(
        [[-1.0, 1.0, -1.0, 1.0], [1.0, 1.0, 1.0, 1.0], [1 / L, -1 / L, -1 / L, 1 / L]])


def wheel_rim_speeds(v_r, lever_m: float) -> tuple[float, float, float, float]:
    """Wheel rim speeds ``R thetadot_i`` (m/s) of body velocity ``v_r = (v_xr, v_yr, phidot)``."""
    vx, vy, w = float(v_r[0]), float(v_r[1]), float(v_r[2])
    Lw = lever_m * w
    return (-vx + vy + Lw, vx + vy - Lw, -vx + vy - Lw, vx + vy + Lw)


def body_from_world(phi: float, vx: float, vy: float) -> tuple[float, float]:
    """``Rot(phi)^T (vx, vy)``: a world-frame planar vector in body coordinates."""
    c, s = math.cos(phi), math.sin(phi)
    return (c * vx + s * vy, -s * vx + c * vy)


def world_from_body(phi: float, vx: float, vy: float) -> tuple[float, float]:
    """``Rot(phi) (vx, vy)``: a body-frame planar vector in world coordinates."""
    c, s = math.cos(phi), math.sin(phi)
    return (c * vx - s * vy, s * vx + c * vy)


def g_matrix(phi: float, robot: Robot) -> np.ndarray:
    """``g(phi)`` (3x4, numpy): ``qdd = f + g u + xi``."""
    M, I, alpha = robot.mass_kg, robot.inertia_kgm2, robot.alpha_n_per_v
    B = b_matrix(robot.lever_m)
    c, s = math.cos(phi), math.sin(phi)
    rot = np.array([[c, -s], [s, c]])
    return np.vstack([rot @ (alpha * B[:2] / M), alpha * B[2:] / I])


def f_vector(q, qd, robot: Robot, f_ex: float = 0.0, psi: float = 0.0,
             h: float = 0.0) -> tuple[float, float, float]:
    """Drift ``f(q, qd)`` (world frame, m/s^2 and rad/s^2) incl. the external force ``F_ex``.

    ``q = (x, y, phi)``, ``qd = (xd, yd, phid)`` world-frame; ``f_ex`` in N at angle ``psi``
    (rad) and lever ``h`` (m), as in eqs. 11/12. See the module docstring for the formula.
    """
    phi = float(q[2])
    M, I = robot.mass_kg, robot.inertia_kgm2
    beta = robot.beta_kg_per_s
    L = robot.lever_m
    c, s = math.cos(phi), math.sin(phi)
    xd, yd, phid = float(qd[0]), float(qd[1]), float(qd[2])
    vxr = c * xd + s * yd
    vyr = -s * xd + c * yd
    fxr = (-(robot.friction_x + 2.0 * beta) * vxr - f_ex * math.cos(psi)) / M
    fyr = (-(robot.friction_y + 2.0 * beta) * vyr + f_ex * math.sin(psi)) / M
    fphi = (-(robot.friction_z + 2.0 * beta * L * L) * phid
            + f_ex * (robot.half_length_m * math.cos(psi)
                      - (robot.half_width_m - h) * math.sin(psi))) / I
    return (c * fxr - s * fyr, s * fxr + c * fyr, fphi)


def g_pinv_apply(phi: float, v, robot: Robot) -> tuple[float, float, float, float]:
    """Wheel voltages ``u = g(phi)^+ v`` for a desired acceleration ``v`` (closed form).

    ``a_r = Rot(phi)^T (v_x, v_y)``;
    ``u_i = (M / (2 alpha)) (s1_i a_rx + a_ry) + (I / (2 alpha L)) s3_i v_phi``,
    ``s1 = (-1, 1, -1, 1)``, ``s3 = (1, -1, -1, 1)``. Equals ``numpy.linalg.pinv(g) @ v``.
    """
    c, s = math.cos(phi), math.sin(phi)
    vx, vy, vphi = float(v[0]), float(v[1]), float(v[2])
    arx = c * vx + s * vy
    ary = -s * vx + c * vy
    kt = robot.mass_kg / (2.0 * robot.alpha_n_per_v)
    kr = robot.inertia_kgm2 / (2.0 * robot.alpha_n_per_v * robot.lever_m)
    p = kt * (arx + ary)   # wheels 2, 4 (s1 = +1)
    m = kt * (ary - arx)   # wheels 1, 3 (s1 = -1)
    r = kr * vphi
    return (m + r, p - r, m - r, p + r)
