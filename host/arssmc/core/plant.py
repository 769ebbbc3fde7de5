"""The simulated robot: Newton-Euler rigid body on four Mecanum wheels with DC motors.

Written from the paper's equations of motion, *not* from the controller's ``f + g u``
(:mod:`arssmc.core.kinematics`), so the two implementations can be compared in tests:

1. body velocity ``v_xr = c xd + s yd``, ``v_yr = -s xd + c yd`` (``c, s = cos phi, sin phi``);
2. rim speeds ``r = W (v_xr, v_yr, phid)`` (eq. 5 corrected);
3. wheel forces ``F_i = alpha u_i - beta r_i`` (eq. 13);
4. ``F_xr = (-F1 + F2 - F3 + F4)/2``, ``F_yr = (F1 + F2 + F3 + F4)/2`` (eqs. 16/17),
   ``tau = (a/2)(F1 - F2 - F3 + F4) + (b/2)(F1 - F2 - F3 + F4)`` (eq. 18);
5. eq. 11, body frame: ``a_xr = (F_xr - beta_x v_xr - F_ex cos psi) / M``,
   ``a_yr = (F_yr - beta_y v_yr + F_ex sin psi) / M`` are the body components of the world
   acceleration, ``(xdd, ydd) = Rot(phi) (a_xr, a_yr) + (xi_x, xi_y)``;
6. eq. 12: ``phidd = (tau - beta_z phid + F_ex (a cos psi - (b - h) sin psi)) / I + xi_phi``.

State ``(x, y, phi, xd, yd, phid)`` in the world frame. :meth:`Plant.advance` integrates one
control period with classical RK4 (``substeps`` equal steps), the voltages held constant
(zero-order hold) and clipped to ``+-supply.voltage_v`` when ``supply.saturate``. ``F_ex(t)``
(angle ``psi``, lever ``h``) and ``xi(t)`` are evaluated at each RK4 stage time.

The RK4 kernel :func:`_rk4_advance` is plain Python ``math`` code (scalar locals, no numpy),
the Newton-Euler equations written out per stage; ``benchmarks/bench_model.py`` measures it.
It is kept numba-compatible (scalars, tuples, a 2-D float array for ``terms``): the tuner's
fast path (:mod:`arssmc.tune_eval`) compiles this very source.
"""

from __future__ import annotations

import math

from .scenario import Disturbances
from .spec import Robot, Supply


def _newton_euler(phi, xd, yd, phid, u1, u2, u3, u4, fex, xix, xiy, xip, p):
    """World accelerations ``(xdd, ydd, phidd)`` from the Newton-Euler equations (see module doc).

    ``p = (M, I, a, b, alpha, beta, beta_x, beta_y, beta_z, cos psi, sin psi, h)``.
    """
    M = p[0]
    I = p[1]
    a = p[2]
    b = p[3]
    alpha = p[4]
    beta = p[5]
    L = a + b
    c = math.cos(phi)
    s = math.sin(phi)
    vxr = c * xd + s * yd
    vyr = -s * xd + c * yd
    Lw = L * phid
    f1 = alpha * u1 - beta * (-vxr + vyr + Lw)
    f2 = alpha * u2 - beta * (vxr + vyr - Lw)
    f3 = alpha * u3 - beta * (-vxr + vyr - Lw)
    f4 = alpha * u4 - beta * (vxr + vyr + Lw)
    fxr = 0.5 * (-f1 + f2 - f3 + f4)
    fyr = 0.5 * (f1 + f2 + f3 + f4)
    tau = 0.5 * a * (f1 - f2 - f3 + f4) + 0.5 * b * (f1 - f2 - f3 + f4)
    axr = (fxr - p[6] * vxr - fex * p[9]) / M
    ayr = (fyr - p[7] * vyr + fex * p[10]) / M
    phidd = (tau - p[8] * phid + fex * (a * p[9] - (b - p[11]) * p[10])) / I
    return c * axr - s * ayr + xix, s * axr + c * ayr + xiy, phidd + xip


def _rk4_advance(x, y, phi, xd, yd, phid, u1, u2, u3, u4, t0, h, n, p, terms, fex_n, fex_t0, fex_t1):
    """``n`` classical RK4 steps of length ``h / n`` from ``t0``; returns the new 6-state.

    The Newton-Euler equations of :func:`_newton_euler` are written out once per RK4 stage
    (speed; ``tests/test_plant.py`` checks this kernel against a plain RK4 over
    :func:`_newton_euler`). ``terms`` are xi rows ``(axis, is_sine, amplitude, omega, start, end,
    start_closed)``; every row's window is checked at each stage time (the caller may drop rows
    whose window does not meet ``[t0, t0 + h]``, as :meth:`Plant.advance` does).
    """
    M, I, a, b, alpha, beta, bx, by, bz, cpsi, spsi, lev = p
    L = a + b
    hL = 0.5 * L  # eq. 18: (a/2 + b/2)(F1 - F2 - F3 + F4)
    iM = 1.0 / M
    iI = 1.0 / I
    t_end = t0 + h
    fex_live = fex_t0 < t_end and fex_t1 >= t0 and fex_n != 0.0
    fex_cx = fex_n * cpsi
    fex_sy = fex_n * spsi
    fex_tq = fex_n * (a * cpsi - (b - lev) * spsi)
    sin = math.sin
    cos = math.cos
    dt = h / n
    hd = 0.5 * dt
    w6 = dt / 6.0
    for k in range(n):
        # --- stage 1
        ts = t0 + k * dt
        ph, vx, vy, vp = phi, xd, yd, phid
        xix = xiy = xip = 0.0
        for r in terms:
            if (r[4] <= ts if r[6] else r[4] < ts) and ts <= r[5]:
                v = r[2] * sin(r[3] * ts) if r[1] else r[2]
                if r[0] == 0:
                    xix += v
                elif r[0] == 1:
                    xiy += v
                else:
                    xip += v
        c = cos(ph)
        s = sin(ph)
        vxr = c * vx + s * vy
        vyr = c * vy - s * vx
        Lw = L * vp
        f1 = alpha * u1 - beta * (-vxr + vyr + Lw)
        f2 = alpha * u2 - beta * (vxr + vyr - Lw)
        f3 = alpha * u3 - beta * (-vxr + vyr - Lw)
        f4 = alpha * u4 - beta * (vxr + vyr + Lw)
        fxr = 0.5 * (-f1 + f2 - f3 + f4) - bx * vxr
        fyr = 0.5 * (f1 + f2 + f3 + f4) - by * vyr
        tq = hL * (f1 - f2 - f3 + f4) - bz * vp
        if fex_live and fex_t0 < ts <= fex_t1:
            fxr -= fex_cx
            fyr += fex_sy
            tq += fex_tq
        axr = fxr * iM
        ayr = fyr * iM
        ax1 = c * axr - s * ayr + xix
        ay1 = s * axr + c * ayr + xiy
        ap1 = tq * iI + xip
        vx1, vy1, vp1 = vx, vy, vp

        # --- stage 2
        ts = ts + hd
        ph, vx, vy, vp = phi + hd * vp1, xd + hd * ax1, yd + hd * ay1, phid + hd * ap1
        xix = xiy = xip = 0.0
        for r in terms:
            if (r[4] <= ts if r[6] else r[4] < ts) and ts <= r[5]:
                v = r[2] * sin(r[3] * ts) if r[1] else r[2]
                if r[0] == 0:
                    xix += v
                elif r[0] == 1:
                    xiy += v
                else:
                    xip += v
        c = cos(ph)
        s = sin(ph)
        vxr = c * vx + s * vy
        vyr = c * vy - s * vx
        Lw = L * vp
        f1 = alpha * u1 - beta * (-vxr + vyr + Lw)
        f2 = alpha * u2 - beta * (vxr + vyr - Lw)
        f3 = alpha * u3 - beta * (-vxr + vyr - Lw)
        f4 = alpha * u4 - beta * (vxr + vyr + Lw)
        fxr = 0.5 * (-f1 + f2 - f3 + f4) - bx * vxr
        fyr = 0.5 * (f1 + f2 + f3 + f4) - by * vyr
        tq = hL * (f1 - f2 - f3 + f4) - bz * vp
        if fex_live and fex_t0 < ts <= fex_t1:
            fxr -= fex_cx
            fyr += fex_sy
            tq += fex_tq
        axr = fxr * iM
        ayr = fyr * iM
        ax2 = c * axr - s * ayr + xix
        ay2 = s * axr + c * ayr + xiy
        ap2 = tq * iI + xip
        vx2, vy2, vp2 = vx, vy, vp

        # --- stage 3
        ph, vx, vy, vp = phi + hd * vp2, xd + hd * ax2, yd + hd * ay2, phid + hd * ap2
        xix = xiy = xip = 0.0
        for r in terms:
            if (r[4] <= ts if r[6] else r[4] < ts) and ts <= r[5]:
                v = r[2] * sin(r[3] * ts) if r[1] else r[2]
                if r[0] == 0:
                    xix += v
                elif r[0] == 1:
                    xiy += v
                else:
                    xip += v
        c = cos(ph)
        s = sin(ph)
        vxr = c * vx + s * vy
        vyr = c * vy - s * vx
        Lw = L * vp
        f1 = alpha * u1 - beta * (-vxr + vyr + Lw)
        f2 = alpha * u2 - beta * (vxr + vyr - Lw)
        f3 = alpha * u3 - beta * (-vxr + vyr - Lw)
        f4 = alpha * u4 - beta * (vxr + vyr + Lw)
        fxr = 0.5 * (-f1 + f2 - f3 + f4) - bx * vxr
        fyr = 0.5 * (f1 + f2 + f3 + f4) - by * vyr
        tq = hL * (f1 - f2 - f3 + f4) - bz * vp
        if fex_live and fex_t0 < ts <= fex_t1:
            fxr -= fex_cx
            fyr += fex_sy
            tq += fex_tq
        axr = fxr * iM
        ayr = fyr * iM
        ax3 = c * axr - s * ayr + xix
        ay3 = s * axr + c * ayr + xiy
        ap3 = tq * iI + xip
        vx3, vy3, vp3 = vx, vy, vp

        # --- stage 4
        ts = t0 + (k + 1) * dt
        ph, vx, vy, vp = phi + dt * vp3, xd + dt * ax3, yd + dt * ay3, phid + dt * ap3
        xix = xiy = xip = 0.0
        for r in terms:
            if (r[4] <= ts if r[6] else r[4] < ts) and ts <= r[5]:
                v = r[2] * sin(r[3] * ts) if r[1] else r[2]
                if r[0] == 0:
                    xix += v
                elif r[0] == 1:
                    xiy += v
                else:
                    xip += v
        c = cos(ph)
        s = sin(ph)
        vxr = c * vx + s * vy
        vyr = c * vy - s * vx
        Lw = L * vp
        f1 = alpha * u1 - beta * (-vxr + vyr + Lw)
        f2 = alpha * u2 - beta * (vxr + vyr - Lw)
        f3 = alpha * u3 - beta * (-vxr + vyr - Lw)
        f4 = alpha * u4 - beta * (vxr + vyr + Lw)
        fxr = 0.5 * (-f1 + f2 - f3 + f4) - bx * vxr
        fyr = 0.5 * (f1 + f2 + f3 + f4) - by * vyr
        tq = hL * (f1 - f2 - f3 + f4) - bz * vp
        if fex_live and fex_t0 < ts <= fex_t1:
            fxr -= fex_cx
            fyr += fex_sy
            tq += fex_tq
        axr = fxr * iM
        ayr = fyr * iM
        ax4 = c * axr - s * ayr + xix
        ay4 = s * axr + c * ayr + xiy
        ap4 = tq * iI + xip
        vx4, vy4, vp4 = vx, vy, vp
        x += w6 * (vx1 + 2.0 * (vx2 + vx3) + vx4)
        y += w6 * (vy1 + 2.0 * (vy2 + vy3) + vy4)
        phi += w6 * (vp1 + 2.0 * (vp2 + vp3) + vp4)
        xd += w6 * (ax1 + 2.0 * (ax2 + ax3) + ax4)
        yd += w6 * (ay1 + 2.0 * (ay2 + ay3) + ay4)
        phid += w6 * (ap1 + 2.0 * (ap2 + ap3) + ap4)
    return x, y, phi, xd, yd, phid


def plant_params(robot: Robot, psi_rad: float = 0.0, lever_m: float = 0.0) -> tuple:
    """The parameter tuple of the kernels: ``(M, I, a, b, alpha, beta, beta_x, beta_y, beta_z, cos psi, sin psi, h)``."""
    return (float(robot.mass_kg), float(robot.inertia_kgm2), float(robot.half_length_m),
            float(robot.half_width_m), float(robot.alpha_n_per_v), float(robot.beta_kg_per_s),
            float(robot.friction_x), float(robot.friction_y), float(robot.friction_z),
            math.cos(psi_rad), math.sin(psi_rad), float(lever_m))


class Plant:
    """The robot. ``state`` = ``(x, y, phi, xd, yd, phid)`` (world frame, m, rad, m/s, rad/s).

    ``disturbances`` is a :class:`arssmc.core.scenario.Disturbances` (``None``: no F_ex, no xi).
    """

    def __init__(self, robot: Robot, supply: Supply, disturbances: Disturbances | None = None,
                 initial_pose=(0.0, 0.0, 0.0), initial_velocity=(0.0, 0.0, 0.0)):
        self.robot = robot
        self.supply = supply
        self.disturbances = disturbances if disturbances is not None else Disturbances.none()
        d = self.disturbances
        self._p = plant_params(robot, d.psi_rad, d.lever_m)
        self._terms = [(int(r[0]), bool(r[1]), r[2], r[3], r[4], r[5], bool(r[6]))
                       for r in d.term_rows()]
        self._fex = (float(d.f_ex_n), float(d.f_ex_start_s), float(d.f_ex_end_s))
        self._vmax = float(supply.voltage_v)
        self._clip = bool(supply.saturate)
        self.state = tuple(float(v) for v in (*initial_pose, *initial_velocity))

    def reset(self, initial_pose=(0.0, 0.0, 0.0), initial_velocity=(0.0, 0.0, 0.0)) -> None:
        self.state = tuple(float(v) for v in (*initial_pose, *initial_velocity))

    def clip(self, u_v) -> tuple[float, float, float, float]:
        """The applied voltages: ``u_v`` clipped to ``+-supply.voltage_v`` if ``supply.saturate``."""
        u1, u2, u3, u4 = float(u_v[0]), float(u_v[1]), float(u_v[2]), float(u_v[3])
        if self._clip:
            m = self._vmax
            u1 = -m if u1 < -m else (m if u1 > m else u1)
            u2 = -m if u2 < -m else (m if u2 > m else u2)
            u3 = -m if u3 < -m else (m if u3 > m else u3)
            u4 = -m if u4 < -m else (m if u4 > m else u4)
        return (u1, u2, u3, u4)

    def acceleration(self, t: float, state, u_v) -> tuple[float, float, float]:
        """World accelerations ``(xdd, ydd, phidd)`` at ``t`` for ``state`` and the *applied* ``u_v``."""
        d = self.disturbances
        xi = d.xi(t)
        u = [float(v) for v in u_v]
        return _newton_euler(float(state[2]), float(state[3]), float(state[4]), float(state[5]),
                             u[0], u[1], u[2], u[3], d.f_ex(t), xi[0], xi[1], xi[2], self._p)

    def advance(self, u_v, t0: float, h: float, substeps: int = 1) -> tuple[float, float, float, float]:
        """Integrate ``[t0, t0 + h]`` with ``substeps`` RK4 steps, ``u_v`` held; returns the applied voltages."""
        u1, u2, u3, u4 = self.clip(u_v)
        x, y, phi, xd, yd, phid = self.state
        t0, h = float(t0), float(h)
        terms = self._terms
        if terms:  # only the xi terms whose window meets [t0, t0 + h]
            t1 = t0 + h
            terms = [r for r in terms if r[4] <= t1 and r[5] >= t0]
        self.state = _rk4_advance(x, y, phi, xd, yd, phid, u1, u2, u3, u4, t0, h,
                                  int(substeps), self._p, terms, *self._fex)
        return (u1, u2, u3, u4)
