/*
 * rt_app.h -- the board application around the generated control core: serial bytes ->
 * rt_link -> POSE_ONLY (feedback = "pose") / POSE / COMMAND; a fixed-period scheduler on
 * rt_hal_micros() (CTL_PERIOD_US); the control core once per period while running; the motor
 * outputs; TELEMETRY every period, DIAG every CTL_DIAG_EVERY periods, HELLO at boot and on
 * HELLO_REQUEST. The same code runs on the board (Arduino setup()/loop()) and in the host
 * build (int main(), POSIX HAL on a pty: --port PATH).
 *
 * Contract. Not part of the umbrella arssmc_rt.h: the generated src/main.cpp includes it once,
 * at its end, and it becomes the rest of that translation unit (every function and object here
 * is static: the compiler sees the application, the motor writes and the core's inline parts
 * together). It needs
 *   - the generated headers, which it includes: config.h (CTL_* constants of the spec: rate,
 *     baud, fail-safe, soft start, pose gate, DIAG period, controller kind, spec hash, phase
 *     ids CTL_PHASE_*), control_core.h (ctl_*) and protocol_messages.h (ARSSMC_* frames);
 *   - the motor outputs of the spec's pins and timers, defined before the include:
 *       static void pwm_setup(void);                                  pins and timers, duty 0
 *       static void motors_write(const uint8_t duty[4], uint8_t dir_bits);  bit i: wheel i reverses
 *       static void motors_off(void);                                 every duty 0
 *     (rt_motors_hal.h defines the last two by the HAL's pin calls).
 * The preprocessor switches are config.h's: CTL_FEEDBACK_POSE (POSE_ONLY taken, the velocity
 * estimated on board), CTL_POSE_GATE (the pose gate), CTL_DIAG_EVERY (0: no DIAG); ARDUINO
 * selects the entry points (setup()/loop() or main()).
 *
 * Commands: START re-arms from a clean state: the fail-safe armed, the pose seq history
 * cleared, the controller reset (integrators, adaptive gains, estimator) with its reference
 * clock set to the host tick the START carries; a START after an earlier one (a re-arm after
 * STOP or a trip; not the first after boot or RESET_STATE, which starts as the model does)
 * also soft-starts: in the n-th period after it every duty <= floor(n CTL_SOFT_START_STEP_Q8 /
 * 256), so |u_i| <= V_supply n / CTL_SOFT_START_PERIODS + V_supply / 255; the controller runs
 * from the first valid POSE after it. STOP: motors off, disarmed.
 * RESET_STATE: controller back to sample 0 (initial states, reference time 0), pose history
 * forgotten. HELLO_REQUEST: a HELLO is queued, sent after the TELEMETRY of a period whose
 * telemetry phase finds the transmit ring empty, framed in the ring (never a blocking write;
 * several requests before it give one HELLO).
 * Fail-safe: while armed, CTL_FAILSAFE_US microseconds of board time (CTL_FAILSAFE_PERIODS
 * periods) since the last valid POSE trip it at the next period start: motors to zero,
 * status FAILSAFE, latched until the next START (rt_failsafe.h).
 * Samples follow the host's clock, not the board's: a pose's seq is its host control tick
 * (START carries the tick of the next pose), and the controller's sample index is that tick.
 * Each period takes the oldest pose not yet taken, of at most two (two arrived in one period:
 * the older steps this period, the newer the next; a third drops the oldest); a pose n > 0 samples
 * ahead of the controller's next sample (poses dropped, or two in one period) first holds the
 * n samples it skipped (ctl_hold: reference and tick advance, the pose moves on by its
 * velocity estimate), then steps on its own sample, so the reference is always the one of the
 * pose's time wherever it falls in the board's period, early, late or in pairs. A pose more
 * than kMaxCatchup samples ahead (the board itself stalled, or the host's clock jumped) holds
 * kMaxCatchup samples and sets the reference clock to its tick (ctl_seek); one behind the
 * controller's clock (a seq before START's tick) is not used (STALE_INPUT, the fail-safe not
 * fed; START re-synchronises).
 * A period without a new usable POSE (STALE_INPUT: none arrived, the pose gate refused it, or
 * it was behind) holds: no law step (integrators and adaptive gains untouched), the
 * wheel outputs keep their last values, the sample index stays (the next pose catches up).
 * Pose gate (CTL_POSE_GATE): a pose whose x, y or phi is farther from the last pose used (or
 * its prediction) than n CTL_GATE_*_STEP + CTL_GATE_*_MARGIN, n the periods since that pose,
 * is refused: counted in the link's rejected counter (reason RT_REJECT_IMPLAUSIBLE), it
 * neither steps the law nor feeds the fail-safe, so a run of them trips it.
 * Receive work is bounded: one poll decodes at most kDrainRuns runs of the receive ring.
 *
 * Scheduler: period n starts at next_us; a start later than one whole period skips the lost
 * periods (each counted as an overrun), counts a slip and re-anchors; a period whose work
 * (step + telemetry) ends after its own length is an overrun too (OVERRUN flag in the next
 * telemetry). TELEMETRY carries both counters since boot (overruns, slips). Telemetry: tick =
 * the controller sample of the period's step when RUNNING (a stale period repeats the last
 * one), else the controller's next sample; step_cycles = rt_hal_cycles() from the start of the
 * period to the start of the telemetry phase.
 *
 * Control-step regions (rt_hal_mark_begin/end, GPIOR0 on the AVR, ids CTL_PHASE_* in config.h):
 * STEP (app_loop_once: a period's whole work), inside it DECODE, ESTIMATOR, REFERENCE, HEUN,
 * LAW, PWM, TELEMETRY (control_period).
 */
#ifndef RT_APP_H
#define RT_APP_H

#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "arssmc_rt.h"
#include "config.h"
#include "control_core.h"
#include "protocol_messages.h"

typedef struct {
    rt_link link;
    rt_failsafe fs;
    ctl_state ctl;
    ctl_out out;
    ctl_meas meas;          /* the pose the next period takes */
    ctl_meas meas_next;     /* a newer one, for the period after (two in one period) */
    uint16_t pose_seq;      /* meas's seq */
    uint16_t seq_next;      /* meas_next's seq */
    uint8_t have_pose;      /* a pose was accepted since START / RESET_STATE */
    uint8_t fresh;          /* meas holds a pose not yet taken */
    uint8_t have_next;      /* meas_next holds one too */
    uint8_t overrun_flag;   /* the previous period overran */
    uint8_t hello_pending;  /* a HELLO_REQUEST waits for its HELLO */
    uint8_t gate_wide;      /* the gate's limits are widened (periods without a pose used) */
    uint16_t held;          /* periods since the last pose used (0: the last period used one) */
    uint16_t soft_q8;       /* soft start: duty limit in 1/256 counts, 0xFFFF when over */
    uint8_t rearm;          /* a START since boot / RESET_STATE: the next one soft-starts */
    uint16_t overruns;      /* periods overrun or skipped (wraps) */
    uint16_t slips;         /* late starts that skipped periods (wraps) */
    uint16_t diag_countdown;
    uint32_t next_us;       /* start of the next period */
    uint32_t step_cycles;
} app_state;

static app_state g_app; /* the one instance; every function below takes it by pointer */

static const uint8_t kSpecSha8[8] = CTL_SPEC_SHA8_INIT;

/* ------------------------------------------------------------------ link */
static void send_body(app_state *a, uint8_t type, uint8_t body_len)
{
    const uint8_t n = rt_link_send(&a->link, type, rt_link_tx_body(&a->link), body_len);
    if (n != 0) {
        rt_hal_serial_write(a->link.tx_buf, n);
    }
}

/* The HELLO body (this board's identification) into body[0 .. ARSSMC_HELLO_BODY_LEN). */
static void hello_pack(uint8_t *body)
{
    arssmc_hello_t m;
    m.protocol_version = (uint8_t)ARSSMC_PROTOCOL_VERSION;
    m.fw_version = (uint16_t)ARSSMC_RT_VERSION;
    memcpy(m.spec_sha8, kSpecSha8, sizeof m.spec_sha8);
    m.controller_kind = (uint8_t)CTL_CONTROLLER_KIND_ID;
    m.rate_hz = (uint16_t)CTL_RATE_HZ;
    m.baud = (uint32_t)CTL_BAUD;
    arssmc_hello_pack(body, &m);
}

static void send_hello(app_state *a)
{
    hello_pack(rt_link_tx_body(&a->link));
    /* A leading delimiter ends whatever partial frame the host holds (a frame cut by a
     * reset), so the HELLO after a reset is never glued to it and lost. */
    static const uint8_t kDelimiter = 0;
    rt_hal_serial_write(&kDelimiter, 1);
    send_body(a, ARSSMC_MSG_HELLO, ARSSMC_HELLO_BODY_LEN);
}

/* HELLO framed in the transmit ring (called once it is empty: the next TELEMETRY still finds
 * room), no blocking write. Returns 1 if sent. */
static uint8_t send_hello_queued(app_state *a)
{
    static const uint8_t kLen = (uint8_t)(1u + RT_LINK_WIRE_LEN(ARSSMC_HELLO_BODY_LEN));
    uint8_t *const frame = rt_hal_serial_tx_reserve(kLen);
    if (frame == 0) {
        return 0;
    }
    frame[0] = 0; /* the leading delimiter, as send_hello */
    hello_pack(frame + 1u + RT_LINK_BODY_OFFSET);
    rt_hal_serial_tx_commit(
        (uint8_t)(1u + rt_link_frame_in_place(&a->link, frame + 1, ARSSMC_MSG_HELLO, ARSSMC_HELLO_BODY_LEN)));
    return 1;
}

/* A HELLO queued by HELLO_REQUEST, after this period's TELEMETRY, if that frame is all the
 * transmit ring holds (the previous frames gone: the line's backlog never grows). Out of line:
 * off the usual path. */
static __attribute__((noinline)) void hello_after_telemetry(app_state *a)
{
    if (rt_hal_serial_tx_queued() <= (uint8_t)ARSSMC_TELEMETRY_WIRE_LEN && send_hello_queued(a)) {
        a->hello_pending = 0;
    }
}

/* The pose gate's limits for the next pose: one period's (held = 0), else widened by the
 * periods since the last pose used. Off: open. */
static void gate_set(app_state *a)
{
#if CTL_POSE_GATE
    if (a->held == 0) {
        a->ctl.gate_xy = (uint16_t)CTL_GATE_XY_HI;
        a->ctl.gate_phi = (uint16_t)CTL_GATE_PHI_HI;
        a->gate_wide = 0;
        return;
    }
    const float n = (float)(uint16_t)(a->held + 1u);
    const float xy = n * CTL_GATE_XY_STEP_M + CTL_GATE_XY_MARGIN_M;
    const float phi = n * CTL_GATE_PHI_STEP_RAD + CTL_GATE_PHI_MARGIN_RAD;
    uint32_t b;
    memcpy(&b, &xy, sizeof b);
    a->ctl.gate_xy = (uint16_t)(b >> 16);
    memcpy(&b, &phi, sizeof b);
    a->ctl.gate_phi = (uint16_t)(b >> 16);
    a->gate_wide = 1;
#else
    (void)a;
#endif
}

static void on_command(app_state *a, uint8_t op, uint32_t tick)
{
    switch (op) {
    case ARSSMC_COMMAND_OP_START:
        rt_failsafe_arm(&a->fs, rt_hal_micros());
        rt_link_reset_seq(&a->link);
        a->have_pose = 0;
        a->fresh = 0;
        a->have_next = 0;
        ctl_restart(&a->ctl, tick);
        a->held = 0;
        gate_set(a);
        a->soft_q8 = a->rearm ? (uint16_t)0u : (uint16_t)0xFFFFu;
        a->rearm = 1;
        break;
    case ARSSMC_COMMAND_OP_STOP:
        rt_failsafe_disarm(&a->fs);
        motors_off();
        break;
    case ARSSMC_COMMAND_OP_RESET_STATE:
        ctl_reset(&a->ctl);
        rt_link_reset_seq(&a->link);
        a->have_pose = 0;
        a->fresh = 0;
        a->have_next = 0;
        a->held = 0;
        gate_set(a);
        a->rearm = 0;
        break;
    case ARSSMC_COMMAND_OP_HELLO_REQUEST:
        a->hello_pending = 1;
        break;
    default:
        break; /* the link's enum check already rejected it */
    }
}

/* The newer pose waiting becomes the one the next period takes. Out of line: two poses in
 * one period are off the usual path. */
static __attribute__((noinline)) void pose_next(app_state *a)
{
    memcpy(&a->meas, &a->meas_next, sizeof a->meas);
    a->pose_seq = a->seq_next;
    a->have_next = 0;
    a->fresh = 1;
}

/* Where a new pose's fields go: meas when no pose waits, else meas_next (both taken: the
 * oldest is dropped first; the catch-up holds its sample). */
static ctl_meas *pose_slot(app_state *a)
{
    if (!a->fresh) {
        return &a->meas;
    }
    if (a->have_next) {
        pose_next(a);
    }
    return &a->meas_next;
}

/* A POSE or POSE_ONLY frame, its fields now in `slot` (the period judges it: pose gate,
 * fail-safe feed). */
static void on_pose(app_state *a, const rt_link_frame *f, const ctl_meas *slot)
{
    a->have_pose = 1;
    if (slot == &a->meas) {
        a->pose_seq = f->seq;
        a->fresh = 1;
    } else {
        a->seq_next = f->seq;
        a->have_next = 1;
    }
}

static void on_frame(app_state *a, const rt_link_frame *f)
{
#if CTL_FEEDBACK_POSE
    if (f->type == ARSSMC_MSG_POSE_ONLY) {
        /* the fields straight into the slot, a float at a time (unrolled loads and stores) */
        ctl_meas *const m = pose_slot(a);
        memcpy(&m->pose[0], f->body + ARSSMC_POSE_ONLY_OFF_X_M, sizeof(float));
        memcpy(&m->pose[1], f->body + ARSSMC_POSE_ONLY_OFF_Y_M, sizeof(float));
        memcpy(&m->pose[2], f->body + ARSSMC_POSE_ONLY_OFF_PHI_RAD, sizeof(float));
        memcpy(&m->f_ex_n, f->body + ARSSMC_POSE_ONLY_OFF_F_EX_N, sizeof(float));
        on_pose(a, f, m);
        return;
    }
#endif
    if (f->type == ARSSMC_MSG_POSE) {
        arssmc_pose_t p;
        arssmc_pose_unpack(f->body, &p);
        ctl_meas *const m = pose_slot(a);
        m->pose[0] = p.x_m;
        m->pose[1] = p.y_m;
        m->pose[2] = p.phi_rad;
        m->vel[0] = p.vx_mps; /* unused under feedback = "pose" */
        m->vel[1] = p.vy_mps;
        m->vel[2] = p.wz_radps;
        m->f_ex_n = p.f_ex_n;
        on_pose(a, f, m);
    } else if (f->type == ARSSMC_MSG_COMMAND) {
        arssmc_command_t c;
        arssmc_command_unpack(f->body, &c);
        on_command(a, c.op, c.tick);
    }
}

/* Runs of the receive ring one poll decodes at most (each up to the ring's end or a loss):
 * bytes that keep arriving wait for the next poll, so input cannot hold the loop. */
static const uint8_t kDrainRuns = 3;

/* Feed the waiting bytes to the link, a contiguous run of the receive ring at a time, at most
 * kDrainRuns runs; returns 1 if there was any. Out of line: called once per frame, not per
 * poll. */
static __attribute__((noinline)) uint8_t link_drain(app_state *a)
{
    uint8_t any = 0;
    rt_link_frame f;
    for (uint8_t runs = kDrainRuns; runs != 0; --runs) {
        const uint8_t *run;
        const int16_t n = rt_hal_serial_rx_run(&run);
        if (n == 0) {
            break;
        }
        if (n < 0) {
            /* RT_HAL_SERIAL_LOST: the driver lost bytes here: drop the frame they belonged to
             * (counted) */
            (void)rt_link_input_lost(&a->link);
            continue;
        }
        any = 1;
        uint8_t left = (uint8_t)n;
        do {
            uint8_t used;
            const uint8_t st = rt_link_push_run(&a->link, run, left, &used, &f);
            rt_hal_serial_rx_consume(used);
            run += used;
            left = (uint8_t)(left - used);
            if (st == RT_LINK_ACCEPTED) {
                on_frame(a, &f);
            }
        } while (left != 0);
    }
    return any;
}

/* Decode once there is a frame to decode: its delimiter has arrived, a loss is pending or the
 * ring is half full (rt_hal_serial_rx_ready; bytes before that wait in the ring). Returns 1 if
 * it decoded any byte. Not inlined: arssmc timing profiles it by name. */
static __attribute__((noinline)) uint8_t poll_serial(app_state *a)
{
    if (!rt_hal_serial_rx_ready()) {
        return 0;
    }
    return link_drain(a);
}

/* ------------------------------------------------------------------ one period */
/* Copy `value` (an lvalue) into a TELEMETRY body at FIELD's offset; its size is checked
 * against the message's field `member`. */
#define TEL_PUT(body, FIELD, member, value)                                                        \
    do {                                                                                         \
        static_assert(sizeof(value) == sizeof(((arssmc_telemetry_t *)0)->member), #member);     \
        memcpy((body) + ARSSMC_TELEMETRY_OFF_##FIELD, &(value), sizeof(value));                  \
    } while (0)

/* u_volts, duty and dir_bits: one run of the body, zeroed while not driving */
static const uint8_t kTelDriveBytes = ARSSMC_TELEMETRY_OFF_STATUS - ARSSMC_TELEMETRY_OFF_U_VOLTS;
static_assert(ARSSMC_TELEMETRY_OFF_DUTY == ARSSMC_TELEMETRY_OFF_U_VOLTS + 16u &&
                  ARSSMC_TELEMETRY_OFF_DIR_BITS == ARSSMC_TELEMETRY_OFF_DUTY + 4u &&
                  ARSSMC_TELEMETRY_OFF_STATUS == ARSSMC_TELEMETRY_OFF_DIR_BITS + 1u,
              "TELEMETRY: u_volts, duty, dir_bits adjacent");
static_assert(ARSSMC_TELEMETRY_WIRE_LEN == RT_LINK_WIRE_LEN(ARSSMC_TELEMETRY_BODY_LEN),
              "TELEMETRY: the reserved run holds the whole frame");

/* Soft start, the n-th period after START: every duty clipped to
 * floor(n CTL_SOFT_START_STEP_Q8 / 256) (<= 255 n / N + n / 256) and its voltage to match, the
 * law told it saturated (anti-windup holds the adaptive gains); then the next step. */
static __attribute__((noinline)) void soft_start_clip(app_state *a, ctl_out *out)
{
    const uint32_t next = (uint32_t)a->soft_q8 + (uint32_t)CTL_SOFT_START_STEP_Q8;
    const uint8_t lim = next >= 255u * 256u ? (uint8_t)255u : (uint8_t)(next >> 8);
    const float lim_v = (float)lim * CTL_VOLTS_PER_DUTY;
    for (uint8_t i = 0; i < 4; ++i) {
        if (out->duty[i] > lim) {
            out->duty[i] = lim;
            out->u_applied_v[i] = out->u_applied_v[i] < 0.0f ? -lim_v : lim_v;
            a->ctl.sat_prev = 1;
            out->flags = (uint8_t)(out->flags | CTL_FLAG_SATURATED);
        }
    }
    a->soft_q8 = next >= 255u * 256u ? (uint16_t)0xFFFFu : (uint16_t)next;
}

/* Skipped samples held one by one (their pose predicted): a gap a link can have while the
 * fail-safe stays armed (CTL_FAILSAFE_PERIODS periods), plus the pose's own period and one of
 * arrival jitter; beyond, the reference clock jumps (ctl_seek). */
static const uint16_t kMaxCatchup = (uint16_t)(CTL_FAILSAFE_PERIODS + 2u);

/* The n samples a pose skipped (n = its seq minus the controller's next sample, mod 2^16, > 0),
 * held (ctl_hold) before it steps, at most kMaxCatchup of them, the reference clock then set
 * to the pose's tick; returns 0 for a pose behind the controller's clock (n >= 2^15: not
 * used). Out of line: off the usual path. */
static __attribute__((noinline)) uint8_t catch_up(app_state *a, uint16_t n)
{
    if (n >= 0x8000u) {
        return 0;
    }
    uint16_t k = n > kMaxCatchup ? kMaxCatchup : n;
    const uint16_t rest = (uint16_t)(n - k);
    do {
        ctl_hold(&a->ctl, &a->out);
    } while (--k != 0);
    if (rest != 0) {
        ctl_seek(&a->ctl, a->ctl.tick + rest);
    }
    return 1;
}

/* A period that holds (no usable pose): the law is not stepped, the outputs keep their values,
 * the sample index stays; the gate widens with the periods since the last pose used. Out of
 * line: off the usual path. */
static __attribute__((noinline)) void hold_period(app_state *a)
{
    if (a->held != 0xFFFFu) {
        ++a->held;
    }
    gate_set(a);
}

/* A pose refused by the gate: counted with the link's rejects. */
static __attribute__((noinline)) void pose_refused(app_state *a)
{
    a->link.counters.rejected++;
    a->link.last_reject.reason = RT_REJECT_IMPLAUSIBLE;
    a->link.last_reject.type = 0;
    a->link.last_reject.seq = a->pose_seq;
    a->link.last_reject.detail = 0;
}

#if CTL_DIAG_EVERY > 0
/* sigma, lam and mu: one run of ctl_out and of the DIAG body */
static_assert(ARSSMC_DIAG_OFF_LAM == ARSSMC_DIAG_OFF_SIGMA + 12u && ARSSMC_DIAG_OFF_MU == ARSSMC_DIAG_OFF_LAM + 12u &&
                  offsetof(ctl_out, lam) == offsetof(ctl_out, sigma) + 12u &&
                  offsetof(ctl_out, mu) == offsetof(ctl_out, lam) + 12u,
              "DIAG: sigma, lam, mu adjacent");
static_assert(ARSSMC_DIAG_WIRE_LEN == RT_LINK_WIRE_LEN(ARSSMC_DIAG_BODY_LEN) &&
                  ARSSMC_DIAG_WIRE_LEN <= RT_HAL_SERIAL_TX_RESERVE_MAX,
              "DIAG: the reserved run holds the whole frame");

/* DIAG of the last sample (sigma, lambda, mu, integral state) at board tick `tick`, written
 * where it is sent from as TELEMETRY is (a free run of the transmit ring, else the link's
 * transmit body). Out of line: one period in CTL_DIAG_EVERY. */
static __attribute__((noinline)) void send_diag(app_state *a, uint32_t tick)
{
    ctl_diag(&a->ctl, &a->out);
    uint8_t *const frame = rt_hal_serial_tx_reserve(ARSSMC_DIAG_WIRE_LEN);
    uint8_t *const body = frame != 0 ? frame + RT_LINK_BODY_OFFSET : rt_link_tx_body(&a->link);
    memcpy(body + ARSSMC_DIAG_OFF_TICK, &tick, sizeof tick);
    memcpy(body + ARSSMC_DIAG_OFF_SIGMA, a->out.sigma, 36u); /* sigma, lam, mu */
    memcpy(body + ARSSMC_DIAG_OFF_INTEGRAL, a->out.integral, sizeof a->out.integral);
    if (frame != 0) {
        rt_hal_serial_tx_commit(rt_link_frame_in_place(&a->link, frame, ARSSMC_MSG_DIAG, ARSSMC_DIAG_BODY_LEN));
    } else {
        send_body(a, ARSSMC_MSG_DIAG, ARSSMC_DIAG_BODY_LEN);
    }
}
#endif

/* The period's work inside the step region (app_loop_once marks it); start_us = its start. */
static void control_period(app_state *a, uint32_t start_us)
{
    const uint32_t c0 = rt_hal_cycles();

    rt_hal_mark_begin(CTL_PHASE_DECODE);
    poll_serial(a);
    rt_hal_mark_end(CTL_PHASE_DECODE);

    uint8_t fresh = a->fresh;
    a->fresh = 0;
    const uint16_t seq_taken = a->pose_seq;
    const uint8_t drive = (uint8_t)(rt_failsafe_state(&a->fs) == RT_FS_ARMED && a->have_pose);
    if (drive && fresh) {
        const uint16_t ahead = (uint16_t)(a->pose_seq - (uint16_t)a->ctl.tick);
        if (ahead != 0 && !catch_up(a, ahead)) {
            fresh = 0;
        }
    }
    if (drive && fresh) {
        rt_hal_mark_begin(CTL_PHASE_ESTIMATOR);
        const uint8_t refused = ctl_input(&a->ctl, &a->meas);
        rt_hal_mark_end(CTL_PHASE_ESTIMATOR);
        if (refused) {
            pose_refused(a);
            fresh = 0;
        } else {
            rt_failsafe_feed(&a->fs);
        }
    }
    if (a->have_next) {
        pose_next(a); /* the newer of two poses: the next period's */
    }
    const uint8_t fs = rt_failsafe_tick(&a->fs, start_us);
    uint8_t status = a->overrun_flag ? (uint8_t)ARSSMC_STATUS_OVERRUN : (uint8_t)0u;
    if (!fresh) {
        status |= (uint8_t)ARSSMC_STATUS_STALE_INPUT;
    }

    uint32_t tick;
    const uint8_t running = (uint8_t)(fs == RT_FS_ARMED && drive);
    if (running) {
        ctl_state *st = &a->ctl;
        ctl_out *out = &a->out;
        if (fresh) {
            rt_hal_mark_begin(CTL_PHASE_REFERENCE);
            ctl_reference(st);
            rt_hal_mark_end(CTL_PHASE_REFERENCE);
            rt_hal_mark_begin(CTL_PHASE_HEUN);
            ctl_heun(st);
            rt_hal_mark_end(CTL_PHASE_HEUN);
            rt_hal_mark_begin(CTL_PHASE_LAW);
            ctl_law(st, out);
            rt_hal_mark_end(CTL_PHASE_LAW);
            rt_hal_mark_begin(CTL_PHASE_PWM);
            ctl_output(st, out);
            if (a->soft_q8 != 0xFFFFu) {
                soft_start_clip(a, out);
            }
            motors_write(out->duty, out->dir_bits);
            rt_hal_mark_end(CTL_PHASE_PWM);
            if (a->gate_wide) {
                a->held = 0;
                gate_set(a);
            }
        } else {
            hold_period(a);
        }
        status |= (uint8_t)ARSSMC_STATUS_RUNNING;
        if (out->flags & CTL_FLAG_SATURATED) {
            status |= (uint8_t)ARSSMC_STATUS_SATURATED;
        }
        if (out->flags & CTL_FLAG_ADAPT_FROZEN) {
            status |= (uint8_t)ARSSMC_STATUS_ADAPT_FROZEN;
        }
        tick = out->tick;
    } else {
        motors_off();
        if (fs == RT_FS_TRIPPED) {
            status |= (uint8_t)ARSSMC_STATUS_FAILSAFE;
        }
        tick = a->ctl.tick;
    }
    a->step_cycles = rt_hal_cycles() - c0;

    rt_hal_mark_begin(CTL_PHASE_TELEMETRY);
    /* TELEMETRY is written where it is sent from: a free run of the serial transmit ring when
     * there is one (framed there, no copy; reserved only now, when the previous frame has had
     * most of a period to go out), else the link's transmit body; no struct, no pack */
    uint8_t *const frame = rt_hal_serial_tx_reserve(ARSSMC_TELEMETRY_WIRE_LEN);
    uint8_t *const tb = frame != 0 ? frame + RT_LINK_BODY_OFFSET : rt_link_tx_body(&a->link);
    if (running) {
        const ctl_out *out = &a->out;
        TEL_PUT(tb, U_VOLTS, u_volts, out->u_v); /* before the clip: the host counts saturation */
        TEL_PUT(tb, DUTY, duty, out->duty);
        TEL_PUT(tb, DIR_BITS, dir_bits, out->dir_bits);
    } else {
        memset(tb + ARSSMC_TELEMETRY_OFF_U_VOLTS, 0, kTelDriveBytes); /* u_volts, duty, dir_bits */
    }
    TEL_PUT(tb, POSE_SEQ, pose_seq, seq_taken);
    TEL_PUT(tb, TICK, tick, tick);
    TEL_PUT(tb, STATUS, status, status);
    TEL_PUT(tb, STEP_CYCLES, step_cycles, a->step_cycles);
    TEL_PUT(tb, OVERRUNS, overruns, a->overruns);
    TEL_PUT(tb, SLIPS, slips, a->slips);
    TEL_PUT(tb, CRC_ERRORS, crc_errors, a->link.counters.crc_errors);
    TEL_PUT(tb, FRAMING_ERRORS, framing_errors, a->link.counters.framing_errors);
    TEL_PUT(tb, REJECTED, rejected, a->link.counters.rejected);
    if (frame != 0) {
        rt_hal_serial_tx_commit(
            rt_link_frame_in_place(&a->link, frame, ARSSMC_MSG_TELEMETRY, ARSSMC_TELEMETRY_BODY_LEN));
    } else {
        send_body(a, ARSSMC_MSG_TELEMETRY, ARSSMC_TELEMETRY_BODY_LEN);
    }
    if (a->hello_pending) {
        hello_after_telemetry(a);
    }
#if CTL_DIAG_EVERY > 0
    if (--a->diag_countdown == 0) {
        a->diag_countdown = (uint16_t)CTL_DIAG_EVERY;
        send_diag(a, tick);
    }
#endif
    rt_hal_mark_end(CTL_PHASE_TELEMETRY);
}

/* The frames this board takes, the one sent every period first (the link looks types up in
 * order). POSE_ONLY only when the board estimates the velocity itself (feedback = "pose"); a
 * board that needs the measured velocity refuses it as an unknown type. */
static const rt_msg_desc kRxTable[] = {
#if CTL_FEEDBACK_POSE
    ARSSMC_POSE_ONLY_RX_DESC,
#endif
    ARSSMC_POSE_RX_DESC,
    ARSSMC_COMMAND_RX_DESC,
};

/* ------------------------------------------------------------------ scheduler */
static void app_setup(app_state *a)
{
    memset(a, 0, sizeof *a);
    rt_hal_init();
    pwm_setup();
    rt_hal_serial_begin((uint32_t)CTL_BAUD);
    rt_link_init(&a->link, kRxTable, (uint8_t)(sizeof kRxTable / sizeof kRxTable[0]));
    rt_failsafe_init(&a->fs, (uint32_t)CTL_FAILSAFE_US);
    ctl_reset(&a->ctl);
    gate_set(a);
    a->soft_q8 = 0xFFFFu;
    a->diag_countdown = (uint16_t)CTL_DIAG_EVERY;
    send_hello(a);
    a->next_us = rt_hal_micros() + (uint32_t)CTL_PERIOD_US;
}

/* One pass of the main loop; returns 1 when it did some work. */
static uint8_t app_loop_once(app_state *a)
{
    const uint8_t busy = poll_serial(a);
    const uint32_t now = rt_hal_micros();
    if ((int32_t)(now - a->next_us) < 0) {
        return busy;
    }
    /* the step region: all the period's work, the scheduler's bookkeeping around the control
     * period included (the CPU budget counts it) */
    rt_hal_mark_begin(CTL_PHASE_STEP);
    uint32_t start = a->next_us;
    const uint32_t late = now - start;
    if (late >= (uint32_t)CTL_PERIOD_US) {
        const uint32_t lost = late / (uint32_t)CTL_PERIOD_US;
        a->overruns = (uint16_t)(a->overruns + lost);
        ++a->slips;
        start += lost * (uint32_t)CTL_PERIOD_US;
    }
    a->next_us = start + (uint32_t)CTL_PERIOD_US;
    control_period(a, start);
    a->overrun_flag = (uint8_t)((rt_hal_micros() - start) > (uint32_t)CTL_PERIOD_US);
    if (a->overrun_flag) {
        ++a->overruns;
    }
    rt_hal_mark_end(CTL_PHASE_STEP);
    return 1;
}

#if defined(ARDUINO)
/* Arduino's main() calls these; Arduino.h (not included here) declares them extern "C". */
extern "C" void setup(void);
extern "C" void loop(void);

void setup(void)
{
    app_setup(&g_app);
}

void loop(void)
{
    if (!app_loop_once(&g_app)) {
        rt_hal_idle(g_app.next_us); /* sleeps until an interrupt while the period start is > 1.1 ms away */
    }
}
#else
int main(int argc, char **argv)
{
    (void)rt_hal_posix_parse_args(argc, argv);
    app_setup(&g_app);
    for (;;) {
        if (!app_loop_once(&g_app)) {
            if (rt_hal_posix_record()->serial_eof) {
                break;
            }
            rt_hal_idle(g_app.next_us); /* real time: 20 us nap; lockstep: clock to next event */
        }
    }
    return 0;
}
#endif

#endif /* RT_APP_H */
