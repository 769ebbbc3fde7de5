/*
 * ctl_core.h -- the control core's API: its structs and calls, and their contract.
 *
 * The control core: one fixed-step sample of the generated controller (ARSSMC, ARSMC or PID)
 * per call, pure C++ (no Arduino.h, no heap, no globals: all state lives in a ctl_state the
 * caller owns), so the same core builds for the ATmega2560 and for the host (SIL:
 * host/arssmc/sil.py loads it with ctypes). Its definitions are the generated src/control_core.cpp,
 * one translation unit made of the ctl_*.h headers beside this one around the generated
 * reference (reference.h) and law gains (control_law.h).
 *
 * Needs from the generated code: CTL_CORE_SHAPER (0 or 1), defined by src/control_core.h,
 * which includes this header (include that one, not this): 1 when the reference shaper runs,
 * ctl_state then carries its state (ctl_axis_shp).
 *
 * Per control sample k (t = k h, h = CTL_H), in this order:
 *   ctl_input(st, meas)   pose (and velocity, or the on-board estimate of it)      phase 3
 *   ctl_reference(st)     compiled reference at tick k (pos, vel, acc)             phase 4
 *                         then, with CTL_CORE_SHAPER, the reference shaper (ctl_shape)
 *   ctl_heun(st)          errors e, edot; one Heun step of the internal states,
 *                         the output's sigmadot and what the next step needs        phase 6
 *   ctl_law(st, out)      output law, one sin/cos of phi, closed-form g+ -> u      phase 5
 *   ctl_output(st, out)   clip to the supply, anti-windup flag, duty + direction,
 *                         advance the tick                                         phase 7
 *   ctl_diag(st, out)     sigma, lambda, mu, sigmadot, integral into out (diagnostics only: the
 *                         firmware calls it when it sends DIAG)
 * ctl_step() runs all six in order. ctl_reset() returns to sample 0 (initial states; the
 * first sample after a reset makes no Heun step, as the Python reference controllers).
 * ctl_restart(st, k): ctl_reset, then the reference clock set to tick k (the host's), the
 * next sample being again a first one.
 * ctl_seek(st, k): the reference clock set to tick k (the next sample), nothing else changed.
 * ctl_hold(st, out): a period without a usable pose: no law step (integrators, adaptive
 * gains and outputs untouched); the tick and the reference advance, and each axis' last pose
 * moves on by its velocity estimate (the estimator's next difference is then taken from that
 * prediction, the pose gate's too).
 * With CTL_CORE_SHAPER the reference shaper steps in a held period too (the shaped reference is
 * a function of the tick sequence alone).
 * Pose gate: ctl_input returns 1 and changes nothing when some axis' new pose is farther from
 * the last one used than the limit in gate_xy (x, y) or gate_phi (phi): the top 16 bits of a
 * positive float32 (a jump is refused when the top 16 bits of its |d| exceed them). ctl_reset
 * opens it (0x7F80, +Inf: never refuses); the caller sets the limits.
 * The arithmetic is the float32 path of host/arssmc/core/controllers.py, operation for operation.
 *
 * Outputs: u_v is the commanded voltage before any clip (what the reference controller
 * returns); u_applied_v is clipped to +-CTL_VMAX and drives the PWM:
 *   duty = |u_applied| * 255 / V_supply rounded to the nearest integer (ties to even) in 0..255,
 *   direction bit i = 1 when u_i < 0 (first direction pin high = reverse).
 */
#ifndef ARSSMC_CTL_CORE_H
#define ARSSMC_CTL_CORE_H

#include <stdint.h>

#if !defined(CTL_CORE_SHAPER)
#error "ctl_core.h: include the generated control_core.h (it defines CTL_CORE_SHAPER)"
#endif
#if defined(CTL_SHAPER) && CTL_SHAPER != CTL_CORE_SHAPER
#error "ctl_core.h: config.h and control_core.h disagree on the reference shaper: regenerate"
#endif

#ifdef __cplusplus
extern "C" {
#endif

/* Layout version of the structs below (host/arssmc/sil.py mirrors them with ctypes). */
#define CTL_ABI_VERSION 2

#define CTL_FLAG_SATURATED 0x01u    /* some |u_i| > V_supply: clipped */
#define CTL_FLAG_ADAPT_FROZEN 0x02u /* anti-windup held lambda/mu in this sample */
#define CTL_FLAG_NONFINITE 0x04u    /* a commanded voltage was NaN: that wheel gets no drive */

typedef struct {
    float pose[3];   /* measured x_m, y_m, phi_rad (world frame) */
    float vel[3];    /* measured xd, yd, phid (world frame); ignored with pose-only feedback */
    float f_ex_n;    /* measured external force magnitude, N (paper Remark 4) */
} ctl_meas;

typedef struct {
    float u_v[4];          /* commanded wheel voltages, before the clip */
    float u_applied_v[4];  /* clipped to +-V_supply: what the PWM applies */
    /* sigma .. sigmadot: written by ctl_diag() (ctl_step calls it; the firmware before DIAG) */
    float sigma[3];        /* ARSSMC sigma / ARSMC s / PID 0 */
    float lam[3];          /* adaptive lambda / ARSMC fixed lam / PID 0 */
    float mu[3];           /* adaptive mu / PID 0 */
    float sigmadot[3];     /* ARSSMC sigmadot / 0 */
    float ref_pos[3];      /* reference used at this sample */
    float ref_vel[3];
    float ref_acc[3];
    float vel[3];          /* velocity used (measured or estimated), world frame */
    uint32_t tick;         /* sample index k of this output */
    uint8_t duty[4];       /* PWM compare values 0..255 */
    uint8_t dir_bits;      /* bit i: wheel i reverse */
    uint8_t flags;         /* CTL_FLAG_* */
    uint8_t pad_[2];
    float integral[3];     /* written by ctl_diag(): ARSSMC sigma / ARSMC and PID z, the integral of the error */
} ctl_out;

/* Per-axis inputs (x, y, phi). */
typedef struct {
    float pose;     /* this sample's measured pose */
    float vel;      /* velocity used (measured, or the estimator's state), world frame */
    float est_p;    /* ctl_input's scratch: this sample's p minus the last pose used (`pose` before it) */
    float ref_pos;  /* this sample's reference */
    float ref_vel;
    float ref_acc;
} ctl_axis_in;

/* Per-axis law state (meaning per law in control_law.h). Each struct stays below 64 bytes, so
 * every field is within the AVR's 63-byte load/store displacement from the axis pointer. */
typedef struct {
    float ed;       /* this sample's velocity error */
    float e;        /* ARSMC: this sample's error; PID: P (kp e + kd edot, scaled) */
    float sd;       /* sigmadot (ARSSMC) / s (ARSMC) of this output: the next F(s_prev, m_prev) */
    float dn;       /* ARSSMC: ki h/2 e - kappa h/2 sd; PID: Z */
    float a;        /* next predictor's constant part (A / Zp) */
    float b;        /* next corrector's constant part (B / E) */
    float sig;      /* ARSSMC sigma */
    float lam;      /* adaptive lambda */
    float mu;       /* adaptive mu / delta */
} ctl_axis_law;

#if CTL_CORE_SHAPER
/* Per-axis state of the reference shaper: its last output (arssmc.core.shaper). */
typedef struct {
    float pos;
    float vel;
    float acc;      /* over the period after that output */
} ctl_axis_shp;
#endif

typedef struct {
    uint32_t tick;        /* index k of the next sample (0 after reset) */
    uint32_t ref_lo;      /* reference time index (64 bits, reference.h): low word */
    uint32_t ref_hi;      /* and high word */
    uint32_t ref_first;   /* first index (high word) of that piece */
    uint32_t ref_next;    /* and of the next one (0xffffffff after the last) */
    uint16_t ref_piece;   /* the table piece of the last evaluation */
    uint8_t sat_prev;     /* previous output had some |u_i| > V_supply (or NaN) */
    uint8_t frozen;       /* anti-windup holds lambda/mu in this sample */
    uint8_t first;        /* the next sample is the first after a reset: no estimator or Heun step */
    float f_ex_n;         /* this sample's measured external force */
    float u[4];           /* last commanded output */
    ctl_axis_in in[3];    /* x, y, phi */
    ctl_axis_law lx[3];
    uint16_t gate_xy;     /* pose gate: top 16 bits of the largest |jump| taken in x and y */
    uint16_t gate_phi;    /* and in phi */
#if CTL_CORE_SHAPER
    ctl_axis_shp shp[3];  /* the reference shaper */
#endif
} ctl_state;

#define CTL_GATE_OPEN 0x7F80u /* +Inf's top 16 bits: the gate refuses no finite jump */

void ctl_reset(ctl_state *st);
void ctl_restart(ctl_state *st, uint32_t tick);
void ctl_seek(ctl_state *st, uint32_t tick);
void ctl_hold(ctl_state *st, ctl_out *out);
uint8_t ctl_input(ctl_state *st, const ctl_meas *meas);
void ctl_reference(ctl_state *st);
void ctl_heun(ctl_state *st);
void ctl_law(ctl_state *st, ctl_out *out);
void ctl_output(ctl_state *st, ctl_out *out);
void ctl_diag(const ctl_state *st, ctl_out *out);
void ctl_step(ctl_state *st, const ctl_meas *meas, ctl_out *out);

/* sizeof the structs, for callers that allocate them without the header (ctypes). */
uint16_t ctl_state_size(void);
uint16_t ctl_out_size(void);
uint16_t ctl_meas_size(void);
/* CTL_ABI_VERSION, ARSSMC_RT_VERSION the core was generated for, and the controller kind. */
uint16_t ctl_abi_version(void);
uint8_t ctl_controller_kind(void);

#ifdef __cplusplus
}
#endif

#endif /* ARSSMC_CTL_CORE_H */
