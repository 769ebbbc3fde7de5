"""Fast closed-loop evaluation for the tuner: the whole run in one numba-compiled loop.

:func:`closed_loop` runs what :func:`arssmc.core.sim.simulate` runs for an ARSSMC controller in
float32 (sensor -> estimator -> controller -> clip -> plant, the same order, the same
divergence rules), without any per-step Python: the plant step is the RK4 kernel of
:mod:`arssmc.core.plant` (``plant._rk4_advance``, plain ``math`` code) compiled here by
``numba.njit``, the controller is the float32 path of :class:`arssmc.core.controllers.Arssmc`
itself, the functions of :mod:`arssmc.core.law32` (``arssmc_step32``: the law, its
``sincos32``, its allocation) compiled into the loop (``numba.extending.register_jitable``; no
fast-math, so no re-association and no FMA contraction), with the constants of
``law32.arssmc_table`` (:func:`fold_gains`); the estimator is that of
:class:`arssmc.core.estimator.VelocityEstimator`. The run is measured on the fly as
:func:`arssmc.core.metrics.compute_metrics` would measure it (IAE, control energy and total
variation of the applied voltage, share of saturated samples, largest mu reached), so
nothing is recorded.

What is precomputed in Python, once per scenario (:func:`prepare`): the reference at every
sample (``trajectory.reference(t_k)``), ``F_ex(t_k)``, the sensor noise (the stream of
:class:`arssmc.core.sensor.PoseSensor`: ``default_rng(seed)`` normals in blocks, times the
deviations), the plant parameter tuple and the xi rows. The reference the *controller* is
given may be another array than the one the errors are measured against: the tuner can
feed it the reference the generated firmware core computes itself (float32, from its tick
count), recorded once from the core's host build (:func:`arssmc.tune.reference.firmware_references`).
With the reference shaper on (``controller.shaper.enabled``) the controller is given the
shaped reference: the shaper is a function of the reference's samples alone, so it is run
here once, in float32 (:class:`arssmc.core.shaper.ReferenceShaper`, the core's arithmetic),
over the reference (the core's own reference, when given, is shaped by the core already).

Two tuner-specific rules, both on the fly (``limits``, ``bound``):

- the sampled-data condition: the run becomes *infeasible* at the first sample where some
  ``mu_j`` exceeds ``limits[j]`` (the tuner passes ``2 delta_j / (kd_j h) / margin``);
- pruning: the run stops as soon as its weighted partial cost (which only grows) reaches
  ``bound`` -- its final cost could not be below it.

The law being the code of the float32 path of :class:`arssmc.core.controllers.Arssmc`, which
is the arithmetic of the generated firmware core, a run is the reference model's float32 run
to the last bit, and, given the core's own reference, the SIL run of the core
(``tests/test_tune.py``). numba caches the compiled loops (``cache=True``) under a name that
carries a digest of the sources compiled into them (:func:`jit_cached`), so a change of the law
compiles them anew.

Result vector (:data:`RESULT_FIELDS`): ``status`` (:data:`OK`, :data:`DIVERGED`,
:data:`CONDITION`, :data:`PRUNED`), ``t_bad`` (time of divergence / of the violation / of
the prune, else nan), ``iae`` (3), ``energy`` (4), ``tv`` (4), ``sat_fraction``, ``mu_peak`` (3),
``cost`` (the weighted cost; partial for a stopped run), ``samples`` (integral samples).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from .core import heading, law32, plant
from .core.controllers import model_constants
from .core.heading import wrap32, wrap_pi
from .core.law32 import ARSSMC_ROWS, arssmc_flags, arssmc_initial32, arssmc_outputs32, arssmc_step32
from .core.plant import _rk4_advance, plant_params
from .core.scenario import Disturbances
from .core.shaper import ReferenceShaper
from .core.spec import ArssmcGains, Robot, Spec
from .core.trajectory import Trajectory

OK, DIVERGED, CONDITION, PRUNED = 0, 1, 2, 3
STATUS_NAMES = {OK: "ok", DIVERGED: "diverged", CONDITION: "sampled-data condition violated",
                PRUNED: "pruned"}

RESULT_FIELDS = ("status", "t_bad", "iae_x", "iae_y", "iae_phi", "energy_1", "energy_2",
                 "energy_3", "energy_4", "tv_1", "tv_2", "tv_3", "tv_4", "sat_fraction",
                 "mu_peak_x", "mu_peak_y", "mu_peak_phi", "cost", "samples")
N_RESULT = len(RESULT_FIELDS)

# the folded ARSSMC constants of an axis (law32.ARSSMC_ROWS: the float32 path of
# controllers.Arssmc, the firmware's arithmetic; each computed in float64, rounded once)
GAIN_ROWS = ARSSMC_ROWS
# entries of the float32 constant vector (kfx_u .. kpsi_r: the drift constants times their
# row's g+ scale, as controllers._Controller)
CONST_NAMES = ("kfx_u", "kfy_u", "kfz_r", "kcx_u", "ksy_u", "kpsi_r", "ku", "kr", "h", "h2", "vmax",
               "est_a", "est_b")


def fold_gains(g: ArssmcGains, period_s: float, gscale=(1.0, 1.0, 1.0), drag=(0.0, 0.0, 0.0)) -> tuple:
    """The law's constants per axis, 3 tuples of float32 in the order of :data:`GAIN_ROWS`
    (``law32.arssmc_table``, as ``controllers.Arssmc``); ``gscale`` = the g+ scales ``(ku, ku, kr)``
    of the robot and ``drag`` its drag constants ``(kfx_u, kfy_u, kfz_r)`` (float64,
    :attr:`Prepared.gscale`, :attr:`Prepared.drag`)."""
    return law32.rows32(law32.arssmc_table(g, period_s, gscale, drag), ARSSMC_ROWS)


@dataclass(frozen=True)
class Prepared:
    """Everything of one scenario that does not depend on the gains (see :func:`prepare`)."""

    consts: np.ndarray  # (13,) float32, CONST_NAMES
    iflags: np.ndarray  # (7,) int64: freeze, estimator, latency, n_steps, n_sub, clip, pwm
    scal: np.ndarray  # (9,) float64: rate, e_max, u_max, v_supply, fex_n, fex_t0, fex_t1, duration,
    #                   output delay (periods)
    quant: np.ndarray  # (3,) float64
    ref: np.ndarray  # (N + 1, 9) float64: pos, vel, acc at t_k (the errors that are measured)
    cref: np.ndarray  # (N + 1, 9): the reference the controller is given (rounded to float32)
    fex: np.ndarray  # (N + 1,) float64
    noise: np.ndarray  # (N + 1, 3) float64 (already times the deviations)
    x0: np.ndarray  # (6,) float64
    p: tuple  # plant parameter tuple (plant_params)
    terms: tuple  # xi rows (7-tuples of floats), at least one
    period_s: float
    duration_s: float
    gscale: tuple  # (ku, ku, kr) of the controller's robot, float64 (fold_gains)
    drag: tuple  # (kfx_u, kfy_u, kfz_r) of the controller's robot, float64 (fold_gains)


_NO_TERM = (0.0, 0.0, 0.0, 0.0, math.inf, math.inf, 0.0)  # window (inf, inf]: never active


def prepare(spec: Spec, traj: Trajectory, duration_s: float, plant_robot: Robot | None = None,
            disturbance_kind: str | None = None,
            controller_reference: np.ndarray | None = None, output_delay: float = 0.0,
            pwm: bool = False) -> Prepared:
    """Precompute one scenario of ``spec`` (at its control rate) on ``traj``.

    ``plant_robot``: the robot the *plant* simulates (Monte-Carlo parameter errors); the
    controller always uses ``spec.robot``. ``disturbance_kind``: ``"none"`` drops F_ex and xi
    (None: the spec's disturbance). ``controller_reference``: (at least N + 1, 9) pos/vel/acc
    given to the controller instead of ``traj.reference(t_k)`` (e.g. the reference the
    generated firmware core computes in float32 from its tick count); the tracking errors
    that are measured stay those against ``traj.reference``. Without it the controller is
    given ``traj.reference(t_k)``, through the spec's reference shaper when it is on (float32).

    Board-like actuation (the model has neither): ``output_delay`` (periods, >= 0) holds the
    previous voltages for that long after each sample before the new ones act, as when the
    pose frame's transfer and the control step take time on the MCU (``d = q + r``: over
    ``[t_k, t_k + r h)`` the plant sees ``u_{k-q-1}``, then ``u_{k-q}``; zero before the first
    output); ``pwm`` makes the applied voltage what the board's 8-bit PWM gives: clipped to
    the supply whatever ``supply.saturate`` says, duty ``(uint8)(|u| 255 / V + 0.5)`` (float32,
    as the generated core), voltage ``V duty / 255``.
    """
    ctl = spec.controller
    if ctl.kind != "arssmc":
        raise ValueError(f"the compiled evaluator runs ARSSMC only, got controller {ctl.kind!r}")
    import dataclasses

    d = spec.experiment.disturbance
    if disturbance_kind == "none":
        d = dataclasses.replace(d, kind="none")
    dist = Disturbances(d, traj.name)
    h = ctl.period_s
    rate = float(ctl.rate_hz)
    n_steps = int(round(duration_s / h))
    mc = model_constants(spec.robot, dist.psi_rad, dist.lever_m)
    est_a = math.exp(-2.0 * math.pi * ctl.estimator_cutoff_hz * h)
    est_b = (1.0 - est_a) / h
    ku, kr = mc["ku"], mc["kr"]
    scaled = {"kfx_u": ku * mc["kfx"], "kfy_u": ku * mc["kfy"], "kfz_r": kr * mc["kfz"],
              "kcx_u": ku * mc["kcx"], "ksy_u": ku * mc["ksy"], "kpsi_r": kr * mc["kpsi"], "ku": ku, "kr": kr}
    consts = np.array([scaled[k] for k in CONST_NAMES[:8]] + [h, 0.5 * h, float(spec.supply.voltage_v),
                                                              est_a, est_b], dtype=np.float64)
    consts = consts.astype(np.float32)
    ref = np.empty((n_steps + 1, 9))
    fex = np.empty(n_steps + 1)
    for k in range(n_steps + 1):
        t = k / rate
        pos, vel, acc = traj.reference(t)
        ref[k, 0:3] = pos
        ref[k, 3:6] = vel
        ref[k, 6:9] = acc
        fex[k] = dist.f_ex(t)
    s = spec.sensor
    sd = np.array([s.position_noise_m, s.position_noise_m, s.angle_noise_rad], dtype=np.float64)
    if np.any(sd > 0):
        blocks = -(-(n_steps + 1) // 1024)
        z = np.random.default_rng(s.seed).standard_normal((blocks * 1024, 3))[: n_steps + 1]
        noise = z * sd  # PoseSensor: n[i] * sd[i]
    else:
        noise = np.zeros((n_steps + 1, 3))
    robot = plant_robot if plant_robot is not None else spec.robot
    x0 = np.array([*traj.initial_pose, 0.0, 0.0, 0.0], dtype=np.float64)
    # xi rows as a tuple of 7-tuples: numba iterates a homogeneous tuple without creating array
    # views (3-4x faster than a 2-D array here); a row that is never active pads an empty set
    terms = tuple(tuple(float(v) for v in r) for r in dist.term_rows()) or (_NO_TERM,)
    iflags = np.array([ctl.anti_windup == "freeze", ctl.feedback == "pose", s.latency_periods,
                       n_steps, ctl.plant_substeps, spec.supply.saturate, pwm], dtype=np.int64)
    if not (output_delay >= 0.0 and math.isfinite(output_delay)):
        raise ValueError(f"output_delay: expected a number of periods >= 0, got {output_delay!r}")
    scal = np.array([rate, spec.experiment.divergence_error_m, spec.experiment.divergence_voltage_v,
                     spec.supply.voltage_v, dist.f_ex_n, dist.f_ex_start_s, dist.f_ex_end_s,
                     duration_s, output_delay], dtype=np.float64)
    quant = np.array([s.position_quantum_m, s.position_quantum_m, s.angle_quantum_rad])
    if controller_reference is None:
        cref = _shaped(spec, ref)
        if not np.all(np.abs(cref[:, 2]) <= math.pi):  # the heading reduced as sim gives it
            cref = cref.copy()
            cref[:, 2] = [wrap_pi(float(v)) for v in cref[:, 2]]
    else:
        cref = np.ascontiguousarray(np.asarray(controller_reference, dtype=np.float64)[: n_steps + 1])
        if cref.shape != ref.shape:
            raise ValueError(f"controller_reference: expected at least {n_steps + 1} rows of 9, "
                             f"got shape {np.shape(controller_reference)}")
    return Prepared(consts, iflags, scal, quant, ref, cref, fex, noise, x0,
                    plant_params(robot, dist.psi_rad, dist.lever_m), terms, h, float(duration_s),
                    (ku, ku, kr), (scaled["kfx_u"], scaled["kfy_u"], scaled["kfz_r"]))


def _shaped(spec: Spec, ref: np.ndarray) -> np.ndarray:
    """``ref`` (rows pos, vel, acc) through the spec's reference shaper in float32, or ``ref``
    itself when the shaper is off."""
    shaper = ReferenceShaper.from_spec(spec, np.float32)
    if shaper is None:
        return ref
    out = np.empty_like(ref)
    for k in range(len(ref)):
        r = ref[k]
        p, v, a = shaper.step(((r[0], r[1], r[2]), (r[3], r[4], r[5]), (r[6], r[7], r[8])))
        out[k, 0:3], out[k, 3:6], out[k, 6:9] = p, v, a
    return out


def run(prep: Prepared, gains: ArssmcGains, limits=(math.inf,) * 3,
        weights=(1.0, 1.0, 1.0, 0.0, 0.0, 0.0), bound: float = math.inf) -> np.ndarray:
    """One closed-loop run; returns the :data:`RESULT_FIELDS` vector (see the module docstring).

    ``weights = (w_iae_x, w_iae_y, w_iae_phi, w_energy, w_tv, w_saturation)`` define the cost
    ``sum_j w_j IAE_j + w_energy sum_i E_i + w_tv sum_i TV_i + w_saturation sat_fraction``.
    """
    out = np.empty(N_RESULT)
    call_quiet(closed_loop, fold_gains(gains, prep.period_s, prep.gscale, prep.drag), arssmc_flags(gains),
               prep.consts, prep.iflags, prep.scal, prep.quant, prep.ref, prep.cref, prep.fex, prep.noise, prep.x0,
               prep.p, prep.terms, np.asarray(limits, dtype=np.float64), np.asarray(weights, dtype=np.float64),
               float(bound), out)
    return out


def _closed_loop(G, flags, consts, iflags, scal, quant, ref, cref, fexs, noise, x0, p, terms, limits, weights,
                 bound, out):
    """The compiled loop (see the module docstring); writes the result vector into ``out``."""
    n_steps = iflags[3]
    h = 1.0 / scal[0]
    m32 = (consts[0], consts[1], consts[2], consts[3], consts[4], consts[5])
    S = (arssmc_initial32(G[0]), arssmc_initial32(G[1]), arssmc_initial32(G[2]))  # the law's states
    hist, est, meas, u_hist, acc, u_prev, mu_peak = _buffers(iflags, scal)
    first = True
    adapt = True
    n_all = n_steps + 1
    x, y, phi, xd, yd, phid = x0[0], x0[1], x0[2], x0[3], x0[4], x0[5]
    status = 0
    cost = 0.0
    for k in range(n_steps + 1):
        status = _sense(k, x, y, phi, xd, yd, phid, noise, quant, iflags, consts, hist, est, meas)
        if status != 0:  # non-finite plant state: not recorded
            break
        pose, vel, fex, pos, rvel, racc = _law_inputs(k, meas, cref, fexs)
        a, b, c, u = arssmc_step32(G, S, pose, vel, fex, pos, rvel, racc, first, adapt, flags, m32)
        S = (a[:6], b[:6], c[:6])
        oa = arssmc_outputs32(G[0], a)
        ob = arssmc_outputs32(G[1], b)
        oc = arssmc_outputs32(G[2], c)
        first = False
        ex = ref[k, 0] - x
        ey = ref[k, 1] - y
        ep = ref[k, 2] - phi
        sq = np.float64(oa[0] + ob[0] + oc[0] + oa[1] + ob[1] + oc[1] + oa[2] + ob[2] + oc[2]
                        + oa[3] + ob[3] + oc[3])  # the outputs sigma, lambda, mu, sigmadot
        a1_, a2_, a3_, a4_, adapt, recorded, bad = _record(k, h, u, sq, ex, ey, ep, iflags, scal, consts,
                                                           u_hist, acc, u_prev)
        if not recorded:  # non-finite controller output
            status = 1
            break
        violated = False
        mu3 = (oa[2], ob[2], oc[2])
        for j in range(3):
            m = np.float64(mu3[j])
            if m > mu_peak[j]:
                mu_peak[j] = m
            if m > limits[j]:
                violated = True
        cost = (weights[0] * acc[0] + weights[1] * acc[1] + weights[2] * acc[2]
                + weights[3] * (acc[3] + acc[4] + acc[5] + acc[6])
                + weights[4] * (acc[7] + acc[8] + acc[9] + acc[10])
                + weights[5] * acc[12] / n_all)
        if bad:
            status = 1
            break
        if violated:
            status = 2
            break
        if cost >= bound:
            status = 3
            break
        x, y, phi, xd, yd, phid = _advance(k, h, x, y, phi, xd, yd, phid, a1_, a2_, a3_, a4_, iflags,
                                           scal, u_hist, p, terms)
    _write_result(out, status, k, scal, acc, mu_peak, cost)


import numba  # noqa: E402  (a dependency of the tuner's fast path)
from numba.core.errors import NumbaIRAssumptionWarning  # noqa: E402
from numba.extending import register_jitable  # noqa: E402

# the float32 laws (arssmc.core.law32) and the heading's reductions, compiled where the loops call
# them; the laws' per-sample steps inlined into the loops by numba (called, they cost a run ~4 %
# more: their arguments and results are tuples of up to 66 floats; inlining the per-axis steps
# too gains nothing and doubles the compile time)
for _fn in (*law32.JITABLE, wrap_pi):
    register_jitable(inline="always" if _fn in law32.INLINE else "never")(_fn)


def call_quiet(loop, *args):
    """``loop(*args)`` with numba's NumbaIRAssumptionWarning ignored: its IR inliner leaves the
    renamed variables of an inlined body out of the caller's scope, which its pedantic SSA check
    reports when it compiles the loop ("variable ... is not in scope", one per variable; harmless)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NumbaIRAssumptionWarning)
        return loop(*args)


def _sources_tag() -> str:
    """A digest of the sources the compiled loops are built from besides their own module."""
    import hashlib
    from pathlib import Path

    digest = hashlib.sha256()
    for path in (law32.__file__, heading.__file__, plant.__file__, __file__):
        digest.update(Path(path).read_bytes())
    return digest.hexdigest()[:16]


_SOURCES_TAG = _sources_tag()


def jit_cached(fn):
    """``numba.njit(cache=True)`` of ``fn``, its cache entry named after :func:`_sources_tag`: numba
    checks only the file of the function it caches, and the law, the heading's reductions, the
    plant and this module's stepping are compiled into it from other files."""
    fn.__qualname__ = f"{fn.__name__}_{_SOURCES_TAG}"
    return numba.njit(cache=True)(fn)



@numba.njit(cache=True)
def _pwm_volts(u, vsup, scale32):
    """The voltage an 8-bit PWM of the supply gives for ``u`` (already within +-vsup): the
    firmware's duty, fl(|u| scale32) rounded to the nearest integer, ties to even
    (ctl_output.h's ctl_round_byte)."""
    mag = np.float32(-u if u < 0.0 else u)
    duty = min(255, int(np.rint(mag * scale32)))
    v = vsup * duty / 255.0
    return -v if u < 0.0 else v


_KERNEL = numba.njit(cache=True)(_rk4_advance)  # the plant's own RK4 source, compiled
closed_loop = jit_cached(_closed_loop)


# ---------------------------------------------------------------------------- shared stepping
# The sensor, estimator, actuation, metrics and plant stepping of a closed loop, shared by the
# ARSSMC loop here and the ARSMC/PID loop of arssmc.baseline_eval (the laws stay in the loops).
# They read the scenario's arrays (Prepared: consts, iflags, scal) themselves.

N_ACC = 14  # the metrics a run accumulates: IAE (3), energy (4), total variation (4), samples
#             covered, saturated and integrated


@numba.njit(cache=True, inline="always")
def _buffers(iflags, scal):
    """The state of the shared stepping of a run, ``(hist, est, meas, u_hist, acc, u_prev,
    mu_peak)``: the latency ring (measured pose, true velocity), the estimator's pose and
    velocity (float32, (2, 3)), the pose and velocity the law is given (float32, 6), the
    applied voltages of the last ``dq + 2`` samples, the metrics (:data:`N_ACC`), the last
    applied voltages and the largest mu per axis."""
    return (np.empty((iflags[2] + 1, 6)), np.zeros((2, 3), dtype=np.float32), np.zeros(6, dtype=np.float32),
            np.zeros((int(scal[8]) + 2, 4)), np.zeros(N_ACC), np.zeros(4), np.full(3, -np.inf))


@numba.njit(cache=True)
def _delay_split(delay, n_sub):
    """An output delay of ``delay`` periods as ``(dq, dr, n_a, n_b)``: whole periods ``dq``, the
    fraction ``dr``, and the RK4 steps of the two parts of a period (the older voltages over
    ``dr h``, then the newer ones)."""
    dq = int(delay)
    dr = delay - dq
    n_a = 0
    if dr > 0.0:
        n_a = int(round(n_sub * dr))
        n_a = 1 if n_a < 1 else (n_sub - 1 if n_a > n_sub - 1 and n_sub > 1 else n_a)
    n_b = n_sub - n_a if n_sub - n_a >= 1 else 1
    return dq, dr, n_a, n_b


@numba.njit(cache=True, inline="always")
def _sense(k, x, y, phi, xd, yd, phid, noise, quant, iflags, consts, hist, est, meas):
    """Sample ``k`` of the sensor (noise, quantisation, latency through the ring ``hist``) and
    of the velocity estimator (state ``est``): writes the float32 pose and velocity the law is
    given into ``meas`` (the estimate when the feedback is the pose, else the true velocity)
    and returns 0, or 1 (diverged, nothing written) when the plant state is not finite."""
    f32 = np.float32
    s = x + y + phi + xd + yd + phid
    if s - s != 0.0:
        return 1
    lat = iflags[2]
    mx = x + noise[k, 0]
    my = y + noise[k, 1]
    mp = phi + noise[k, 2]
    if quant[0] > 0.0:
        mx = quant[0] * math.floor(mx / quant[0] + 0.5)
    if quant[1] > 0.0:
        my = quant[1] * math.floor(my / quant[1] + 0.5)
    if quant[2] > 0.0:
        mp = quant[2] * math.floor(mp / quant[2] + 0.5)
    mp = wrap_pi(mp)
    slot = k % (lat + 1)
    hist[slot, 0] = mx
    hist[slot, 1] = my
    hist[slot, 2] = mp
    hist[slot, 3] = xd
    hist[slot, 4] = yd
    hist[slot, 5] = phid
    src = (k - lat) % (lat + 1) if k >= lat else 0
    p0 = f32(hist[src, 0])
    p1 = f32(hist[src, 1])
    p2 = f32(hist[src, 2])
    if iflags[1] != 0:
        est_a, est_b = consts[11], consts[12]
        if k == 0:
            est[0, 0] = p0
            est[0, 1] = p1
            est[0, 2] = p2
        else:
            est[1, 0] = est_a * est[1, 0] + est_b * (p0 - est[0, 0])
            est[1, 1] = est_a * est[1, 1] + est_b * (p1 - est[0, 1])
            est[1, 2] = est_a * est[1, 2] + est_b * wrap32(p2 - est[0, 2])
            est[0, 0] = p0
            est[0, 1] = p1
            est[0, 2] = p2
        meas[3] = est[1, 0]
        meas[4] = est[1, 1]
        meas[5] = est[1, 2]
    else:
        meas[3] = f32(hist[src, 3])
        meas[4] = f32(hist[src, 4])
        meas[5] = f32(hist[src, 5])
    meas[0] = p0
    meas[1] = p1
    meas[2] = p2
    return 0


@numba.njit(cache=True, inline="always")
def _law_inputs(k, meas, cref, fexs):
    """What a law is given at sample ``k`` (float32, as ``controllers._Controller._inputs``):
    ``(pose, vel, fex, pos, rvel, racc)`` from the sensed ``meas`` (:func:`_sense`), the
    controller's reference ``cref`` and F_ex ``fexs``."""
    f32 = np.float32
    return ((meas[0], meas[1], meas[2]), (meas[3], meas[4], meas[5]), f32(fexs[k]),
            (f32(cref[k, 0]), f32(cref[k, 1]), f32(cref[k, 2])),
            (f32(cref[k, 3]), f32(cref[k, 4]), f32(cref[k, 5])),
            (f32(cref[k, 6]), f32(cref[k, 7]), f32(cref[k, 8])))


@numba.njit(cache=True, inline="always")
def _record(k, h, u, sq, ex, ey, ep, iflags, scal, consts, u_hist, acc, u_prev):
    """Sample ``k``'s (period ``h`` = 1 / rate) commanded float32 wheel voltages ``u``
    (``law32.allocate32``; ``sq``: the sum of the law's outputs, for the finiteness check) and
    tracking errors. Returns ``(a1, a2, a3, a4, adapt,
    recorded, bad)``: the applied voltages (the supply's clip with ``clip`` or ``pwm``, the
    8-bit PWM with ``pwm``, also stored in the ring ``u_hist``), whether the next step adapts
    (not frozen by saturation), whether the sample was recorded (``False``: a non-finite
    output, diverged, nothing recorded) and whether it diverged (an error beyond ``e_max`` or
    a command beyond ``u_max``); updates the metrics ``acc`` and ``u_prev``."""
    uc0, uc1, uc2, uc3 = u
    vmax32 = consts[10]
    sat_cmd = law32.saturated32(u, vmax32)  # the anti-windup's test, as the controllers'
    adapt = not (iflags[0] != 0 and sat_cmd)
    u1 = np.float64(uc0)
    u2 = np.float64(uc1)
    u3 = np.float64(uc2)
    u4 = np.float64(uc3)
    su = u1 + u2 + u3 + u4
    if su - su != 0.0 or sq - sq != 0.0:
        return 0.0, 0.0, 0.0, 0.0, adapt, False, True
    e_max = scal[1]
    u_max = scal[2]
    vsup = scal[3]
    clip = iflags[5] != 0
    pwm = iflags[6] != 0
    bad = (abs(ex) > e_max or abs(ey) > e_max or abs(ep) > e_max or abs(u1) > u_max
           or abs(u2) > u_max or abs(u3) > u_max or abs(u4) > u_max)
    a1_ = u1
    a2_ = u2
    a3_ = u3
    a4_ = u4
    if clip or pwm:
        a1_ = -vsup if a1_ < -vsup else (vsup if a1_ > vsup else a1_)
        a2_ = -vsup if a2_ < -vsup else (vsup if a2_ > vsup else a2_)
        a3_ = -vsup if a3_ < -vsup else (vsup if a3_ > vsup else a3_)
        a4_ = -vsup if a4_ < -vsup else (vsup if a4_ > vsup else a4_)
    if pwm:
        pwm_scale = np.float32(255.0 / vsup)
        a1_ = _pwm_volts(a1_, vsup, pwm_scale)
        a2_ = _pwm_volts(a2_, vsup, pwm_scale)
        a3_ = _pwm_volts(a3_, vsup, pwm_scale)
        a4_ = _pwm_volts(a4_, vsup, pwm_scale)
    us = k % (int(scal[8]) + 2)
    u_hist[us, 0] = a1_
    u_hist[us, 1] = a2_
    u_hist[us, 2] = a3_
    u_hist[us, 3] = a4_
    acc[11] += 1.0
    if not (abs(u1) <= vsup and abs(u2) <= vsup and abs(u3) <= vsup and abs(u4) <= vsup):
        acc[12] += 1.0
    if k > 0:
        acc[7] += abs(a1_ - u_prev[0])
        acc[8] += abs(a2_ - u_prev[1])
        acc[9] += abs(a3_ - u_prev[2])
        acc[10] += abs(a4_ - u_prev[3])
    u_prev[0] = a1_
    u_prev[1] = a2_
    u_prev[2] = a3_
    u_prev[3] = a4_
    if k < iflags[3]:
        acc[13] += 1.0
        acc[0] += abs(ex) * h
        acc[1] += abs(ey) * h
        acc[2] += abs(ep) * h
        acc[3] += a1_ * a1_ * h
        acc[4] += a2_ * a2_ * h
        acc[5] += a3_ * a3_ * h
        acc[6] += a4_ * a4_ * h
    return a1_, a2_, a3_, a4_, adapt, True, bad


@numba.njit(cache=True, inline="always")
def _advance(k, h, x, y, phi, xd, yd, phid, a1_, a2_, a3_, a4_, iflags, scal, u_hist, p, terms):
    """The plant over the period ``h`` (= 1 / rate) after sample ``k`` (none after the last): the applied voltages
    ``a1_ .. a4_``, or with an output delay (:func:`_delay_split`) those of the ring ``u_hist``
    (zero before the first output); returns the new state."""
    kernel = _KERNEL
    n_sub = iflags[4]
    if k >= iflags[3]:
        return x, y, phi, xd, yd, phid
    t = k / scal[0]
    fex_n, fex_t0, fex_t1 = scal[4], scal[5], scal[6]
    delay = scal[8]
    if delay == 0.0:
        return kernel(x, y, phi, xd, yd, phid, a1_, a2_, a3_, a4_, t, h, n_sub, p, terms, fex_n,
                      fex_t0, fex_t1)
    dq, dr, n_a, n_b = _delay_split(delay, n_sub)
    if dr > 0.0:  # older voltages over [t, t + dr h)
        i = k - dq - 1
        b1 = b2 = b3 = b4 = 0.0
        if i >= 0:
            r_ = i % (dq + 2)
            b1, b2, b3, b4 = u_hist[r_, 0], u_hist[r_, 1], u_hist[r_, 2], u_hist[r_, 3]
        x, y, phi, xd, yd, phid = kernel(x, y, phi, xd, yd, phid, b1, b2, b3, b4, t, dr * h, n_a, p,
                                         terms, fex_n, fex_t0, fex_t1)
    i = k - dq
    b1 = b2 = b3 = b4 = 0.0
    if i >= 0:
        r_ = i % (dq + 2)
        b1, b2, b3, b4 = u_hist[r_, 0], u_hist[r_, 1], u_hist[r_, 2], u_hist[r_, 3]
    return kernel(x, y, phi, xd, yd, phid, b1, b2, b3, b4, t + dr * h, h - dr * h, n_b, p, terms,
                  fex_n, fex_t0, fex_t1)


@numba.njit(cache=True)
def _write_result(out, status, k, scal, acc, mu_peak, cost):
    """The :data:`RESULT_FIELDS` vector of a run that ended at sample ``k`` with ``status``
    into ``out`` (``acc``, ``mu_peak``: :func:`_buffers`)."""
    out[0] = status
    out[1] = k / scal[0] if status != 0 else np.nan
    for i in range(11):
        out[2 + i] = acc[i]
    covered = acc[11]
    out[13] = acc[12] / covered if covered > 0 else np.nan
    for j in range(3):
        out[14 + j] = mu_peak[j] if covered > 0 else np.nan
    out[17] = cost
    out[18] = acc[13]
