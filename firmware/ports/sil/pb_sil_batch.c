/*
 * pb_sil_batch.c - the batched engine's loop; behaviour documented in pb_sil_batch.h.
 *
 * Every floating-point line below names the Python it mirrors: the same
 * binary64 operations in the same order (hil/robot/sensors.py,
 * hil/runners/lockstep.py), so the bits are the same.
 */
#include "pb_sil_batch.h"

#include <math.h>
#include <string.h>

#include "pb_messages.h"
#include "pb_plant_model.h"

/* 2 pi as Python computes `2.0 * math.pi` (exact: a doubling). */
#define PB_TWO_PI 0x1.921fb54442d18p+2

struct pb_batch_robot {
    pb_app_t app;
    double y[6];            /* plant state [x, v, phi, phidot, psi, psidot] */
    double hold_last[3];    /* Hold.last, N*m */
    double enc_prev;        /* Encoders._prev (the same count for the three wheels) */
    uint32_t hold_missed;   /* Hold.missed */
    uint32_t k;             /* the next step */
    uint32_t seg_i;         /* current set-point segment */
    uint32_t imu_head, enc_head; /* oldest word of each FIFO */
    int32_t v_raw;          /* V_REF last sent */
    uint8_t enc_have_prev;
    uint8_t imu_filled, enc_filled; /* the FIFO got its first value */
    uint8_t in_handshake;   /* a STATUS is the handshake's: not a state seen (lockstep.py handshake) */
    uint8_t got_status;     /* a STATUS came since the flag was cleared */
    uint8_t got_torque;     /* the step's answer came */
    int16_t torque[3];      /* its raw torques */
    pb_batch_result_t res;
};

size_t pb_batch_robot_size(void)
{
    return sizeof(pb_batch_robot_t);
}

#define PUT(type, field)                                                                                    \
    do {                                                                                                    \
        if (n < max) {                                                                                      \
            offsets[n] = offsetof(type, field);                                                             \
        }                                                                                                   \
        ++n;                                                                                                \
    } while (0)

size_t pb_batch_layout(unsigned which, size_t *offsets, size_t max)
{
    size_t n = 0u;
    if (offsets == NULL) {
        max = 0u;
    }
    switch (which) {
    case 0u:
        PUT(pb_batch_t, n_robots); PUT(pb_batch_t, n_params); PUT(pb_batch_t, substeps);
        PUT(pb_batch_t, capture_robot); PUT(pb_batch_t, period_s); PUT(pb_batch_t, tau_lsb);
        PUT(pb_batch_t, chan); PUT(pb_batch_t, cfg); PUT(pb_batch_t, params); PUT(pb_batch_t, seg_step);
        PUT(pb_batch_t, seg_raw); PUT(pb_batch_t, imu_fifo); PUT(pb_batch_t, enc_fifo);
        PUT(pb_batch_t, imu_noise); PUT(pb_batch_t, enc_noise); PUT(pb_batch_t, noise_steps);
        PUT(pb_batch_t, noise_k0); PUT(pb_batch_t, out_stride); PUT(pb_batch_t, out_k0);
        PUT(pb_batch_t, out_col); PUT(pb_batch_t, out_fw_state); PUT(pb_batch_t, out_fw_reason);
        PUT(pb_batch_t, out_tau_raw); PUT(pb_batch_t, capture); PUT(pb_batch_t, capture_cap);
        PUT(pb_batch_t, capture_n);
        return sizeof(pb_batch_t);
    case 1u:
        PUT(pb_batch_robot_cfg_t, y0); PUT(pb_batch_robot_cfg_t, wheel_radius_m);
        PUT(pb_batch_robot_cfg_t, imu_bias); PUT(pb_batch_robot_cfg_t, imu_std);
        PUT(pb_batch_robot_cfg_t, enc_bias); PUT(pb_batch_robot_cfg_t, enc_std);
        PUT(pb_batch_robot_cfg_t, enc_cpr); PUT(pb_batch_robot_cfg_t, enc_lsb_radps);
        PUT(pb_batch_robot_cfg_t, imu_noise_row); PUT(pb_batch_robot_cfg_t, enc_noise_row);
        PUT(pb_batch_robot_cfg_t, imu_latency); PUT(pb_batch_robot_cfg_t, enc_latency);
        PUT(pb_batch_robot_cfg_t, imu_fifo_off); PUT(pb_batch_robot_cfg_t, enc_fifo_off);
        PUT(pb_batch_robot_cfg_t, n_steps); PUT(pb_batch_robot_cfg_t, hold_periods);
        PUT(pb_batch_robot_cfg_t, seg_off); PUT(pb_batch_robot_cfg_t, seg_n);
        return sizeof(pb_batch_robot_cfg_t);
    case 2u:
        PUT(pb_batch_result_t, y); PUT(pb_batch_result_t, max_abs); PUT(pb_batch_result_t, steps_done); PUT(pb_batch_result_t, sat_steps);
        PUT(pb_batch_result_t, missed_steps); PUT(pb_batch_result_t, late_answers);
        PUT(pb_batch_result_t, status); PUT(pb_batch_result_t, n_seen); PUT(pb_batch_result_t, seen);
        PUT(pb_batch_result_t, last_state); PUT(pb_batch_result_t, last_reason);
        return sizeof(pb_batch_result_t);
    case 3u:
        PUT(pb_batch_frame_t, step); PUT(pb_batch_frame_t, can_id); PUT(pb_batch_frame_t, len);
        PUT(pb_batch_frame_t, tx); PUT(pb_batch_frame_t, handshake); PUT(pb_batch_frame_t, data);
        return sizeof(pb_batch_frame_t);
    case 4u:
        PUT(pb_batch_chan_t, scale); PUT(pb_batch_chan_t, bound); PUT(pb_batch_chan_t, fmt_min);
        PUT(pb_batch_chan_t, fmt_max); PUT(pb_batch_chan_t, sig_min); PUT(pb_batch_chan_t, sig_max);
        return sizeof(pb_batch_chan_t);
    default:
        return 0u;
    }
}

int pb_batch_to_raw(const pb_batch_chan_t *c, double value, int32_t *raw)
{
    double v = value;
    int32_t r;
    if (isnan(value)) {
        return -1; /* Channel.to_raw: ValueError, a diverged plant has no reading */
    }
    /* min(bound, max(-bound, value)): huge values and infinities saturate */
    if (v < -c->bound) {
        v = -c->bound;
    }
    if (v > c->bound) {
        v = c->bound;
    }
    /* QFormat.to_raw: floor(abs(value) * (1 << frac) + 0.5), negated when value < 0 (-0.0 is >= 0). The
     * sum is in [0.5, bound * scale + 0.5], positive and below 2^31: the conversion's truncation IS floor
     * there, exactly, without a libm call (the hot path quantizes seven channels per robot-step). */
    r = (int32_t)(fabs(v) * c->scale + 0.5);
    if (!(v >= 0.0)) {
        r = -r;
    }
    r = (r < c->fmt_min) ? c->fmt_min : (r > c->fmt_max) ? c->fmt_max : r;
    *raw = (r < c->sig_min) ? c->sig_min : (r > c->sig_max) ? c->sig_max : r;
    return 0;
}

/* numpy's float64 add.reduce of a short array: the first element plus a plain sum of the rest from 0.0. */
static double np_sum(const double *a, unsigned n)
{
    double rest = 0.0;
    for (unsigned j = 1u; j < n; ++j) {
        rest += a[j];
    }
    return a[0] + rest;
}

/* Sensors.sample's finite test: sum(state) + sum(speeds) + sum(angles), each a numpy sum. */
static int reading_is_finite(const double y[6], double speed, double angle)
{
    const double speeds[3] = {speed, speed, speed};
    const double angles[3] = {angle, angle, angle};
    return isfinite((np_sum(y, 6u) + np_sum(speeds, 3u)) + np_sum(angles, 3u));
}

/* _Delay.push: a FIFO of n words per value, filled with the first value; n = 0 passes it through. */
static void delay_push(int16_t *fifo, uint32_t n, unsigned width, uint32_t *head, uint8_t *filled, int16_t *value)
{
    int16_t *slot;
    if (n == 0u) {
        return;
    }
    if (!*filled) {
        for (uint32_t j = 0u; j < n; ++j) {
            memcpy(&fifo[j * width], value, width * sizeof *value);
        }
        *filled = 1u;
    }
    slot = &fifo[*head * width];
    for (unsigned j = 0u; j < width; ++j) {
        const int16_t oldest = slot[j];
        slot[j] = value[j];
        value[j] = oldest;
    }
    *head = (*head + 1u == n) ? 0u : *head + 1u;
}

static void capture(pb_batch_t *B, uint32_t i, uint32_t k, const pb_msg_t *m, uint8_t tx, uint8_t handshake)
{
    if (B->capture_robot < 0 || (uint32_t)B->capture_robot != i) {
        return;
    }
    if (B->capture != NULL && B->capture_n < B->capture_cap) {
        pb_batch_frame_t *f = &B->capture[B->capture_n];
        memset(f, 0, sizeof *f);
        f->step = k;
        f->can_id = m->can_id;
        f->len = m->len;
        f->tx = tx;
        f->handshake = handshake;
        memcpy(f->data, m->data, (m->len < 8u) ? m->len : 8u);
    }
    if (B->capture_n < UINT32_MAX) {
        ++B->capture_n;
    }
}

/* What the harness does with one answer (lockstep.py _steps and RunOutcome.note; handshake). */
static void book(pb_batch_robot_t *R, uint32_t k, const pb_msg_t *m)
{
    if (m->can_id == PB_MSG_TORQUE_ID) {
        pb_msg_torque_t t;
        if (pb_msg_torque_unpack(&t, m->data, m->len) != PB_MSG_OK) {
            return; /* not an answer (decode_answer: None); the firmware's own TORQUE always unpacks */
        }
        if ((uint32_t)t.step == (k & 0xFFFFu) && !R->got_torque) {
            R->got_torque = 1u;
            R->torque[0] = (int16_t)t.tau1;
            R->torque[1] = (int16_t)t.tau2;
            R->torque[2] = (int16_t)t.tau3;
        } else if (R->res.late_answers < UINT32_MAX) {
            ++R->res.late_answers;
        }
    } else if (m->can_id == PB_MSG_STATUS_ID) {
        pb_msg_status_t s;
        uint8_t state;
        if (pb_msg_status_unpack(&s, m->data, m->len) != PB_MSG_OK) {
            return;
        }
        state = (uint8_t)s.state;
        R->got_status = 1u;
        R->res.last_state = state;
        R->res.last_reason = (uint8_t)s.reason;
        if (!R->in_handshake
            && (R->res.n_seen == 0u
                || (R->res.n_seen <= PB_BATCH_MAX_SEEN && R->res.seen[R->res.n_seen - 1u] != state))) {
            if (R->res.n_seen < PB_BATCH_MAX_SEEN) {
                R->res.seen[R->res.n_seen] = state;
            }
            ++R->res.n_seen; /* past PB_BATCH_MAX_SEEN it stops at MAX + 1: "cut" */
        }
    }
    /* COUNTERS, REJECTS, SEQUENCE: the capture has them */
}

static void deliver(pb_batch_t *B, pb_batch_robot_t *R, uint32_t i, uint32_t k, const pb_msg_t *in)
{
    pb_outbox_t out;
    out.n = 0u;
    capture(B, i, k, in, 1u, R->in_handshake);
    pb_app_on_message(&R->app, in, &out);
    for (unsigned j = 0u; j < out.n; ++j) {
        capture(B, i, k, &out.msg[j], 0u, R->in_handshake);
        book(R, k, &out.msg[j]);
    }
}

static void send_setpoint(pb_batch_t *B, pb_batch_robot_t *R, uint32_t i, uint32_t k, int32_t v_raw)
{
    pb_msg_t m;
    pb_msg_setpoint_t sp;
    memset(&m, 0, sizeof m);
    sp.v_ref = v_raw;
    sp.mode = PB_SETPOINT_MODE_RUN;
    m.can_id = PB_MSG_SETPOINT_ID;
    m.len = (uint8_t)PB_MSG_SETPOINT_DLC;
    (void)pb_msg_setpoint_pack(m.data, &sp);
    deliver(B, R, i, k, &m);
}

static void track_abs(int32_t *max_abs, unsigned at, int32_t v)
{
    const int64_t a = (v < 0) ? -(int64_t)v : (int64_t)v;
    const int32_t a32 = (a > INT32_MAX) ? INT32_MAX : (int32_t)a;
    if (a32 > max_abs[at]) {
        max_abs[at] = a32;
    }
}

static int32_t set_point_of(const pb_batch_t *B, const pb_batch_robot_cfg_t *c, pb_batch_robot_t *R, uint32_t k)
{
    while (R->seg_i + 1u < c->seg_n && B->seg_step[c->seg_off + R->seg_i + 1u] <= k) {
        ++R->seg_i;
    }
    return B->seg_raw[c->seg_off + R->seg_i];
}

void pb_batch_init(pb_batch_t *B, pb_batch_robot_t *robots)
{
    if (B == NULL || robots == NULL) {
        return;
    }
    B->capture_n = 0u;
    for (uint32_t i = 0u; i < B->n_robots; ++i) {
        const pb_batch_robot_cfg_t *c = &B->cfg[i];
        pb_batch_robot_t *R = &robots[i];
        memset(R, 0, sizeof *R);
        pb_app_init(&R->app, PB_RUN_LOCKSTEP);
        memcpy(R->y, c->y0, sizeof R->y);
        R->v_raw = set_point_of(B, c, R, 0u); /* setpoint_raw(scenario.setpoint(0.0)) */
        R->in_handshake = 1u;
        send_setpoint(B, R, i, 0u, R->v_raw);
        R->in_handshake = 0u;
        if (!R->got_status) {
            R->res.status = PB_BATCH_NO_STATUS;
        } else if (c->n_steps == 0u) {
            R->res.status = PB_BATCH_DONE;
        }
    }
}

/* One step k of robot i: lockstep.py _steps, one iteration. Returns 0 when the robot stopped. */
static int step_robot(pb_batch_t *B, pb_batch_robot_t *R, uint32_t i, uint32_t k)
{
    const pb_batch_robot_cfg_t *c = &B->cfg[i];
    const uint16_t stamp = (uint16_t)(k & 0xFFFFu);
    const int32_t want = set_point_of(B, c, R, k);
    int16_t imu[PB_BATCH_IMU], wheels[PB_BATCH_WHEELS];
    double angle, speed, tau[3];
    pb_msg_t m;
    uint32_t row;
    int32_t raw;

    if ((c->imu_noise_row >= 0 || c->enc_noise_row >= 0)
        && (k < B->noise_k0 || k - B->noise_k0 >= B->noise_steps)) {
        R->res.status = PB_BATCH_BAD_CALL;
        return 0;
    }
    if (k < B->out_k0 || k - B->out_k0 >= B->out_stride) {
        R->res.status = PB_BATCH_BAD_CALL;
        return 0;
    }
    row = k - B->noise_k0;

    /* Plant.wheel_angles_rad, wheel_speeds_radps: x / R, v / R (eq. (16)) */
    angle = R->y[0] / c->wheel_radius_m;
    speed = R->y[1] / c->wheel_radius_m;
    if (!reading_is_finite(R->y, speed, angle)) {
        R->res.status = PB_BATCH_DIVERGED; /* PlantDiverged before anything of step k is sent */
        return 0;
    }

    /* Imu.sample: true + bias + std * n, numpy's order: (true + bias) + (std * n). With every std 0 nothing
     * is drawn (row -1): std * n is then +-0, and x + (+-0) is x for x != 0 and a zero for x = +-0, which
     * rounds to raw 0 either way: the same raw word. */
    for (unsigned j = 0u; j < PB_BATCH_IMU; ++j) {
        double v = R->y[2u + j] + c->imu_bias[j];
        if (c->imu_noise_row >= 0) {
            v = v + c->imu_std[j] * B->imu_noise[((size_t)c->imu_noise_row * B->noise_steps + row) * 4u + j];
        }
        if (pb_batch_to_raw(&B->chan[j], v, &raw) != 0) {
            R->res.status = PB_BATCH_NAN;
            return 0;
        }
        imu[j] = (int16_t)raw;
    }
    delay_push(&B->imu_fifo[c->imu_fifo_off], c->imu_latency, PB_BATCH_IMU, &R->imu_head, &R->imu_filled, imu);

    /* Encoders.sample: counts floor(theta C / 2 pi), the first period against theta - omega T */
    if (c->enc_cpr > 0.0) {
        const double now = floor(angle * c->enc_cpr / PB_TWO_PI);
        if (!R->enc_have_prev) {
            R->enc_prev = floor((angle - speed * B->period_s) * c->enc_cpr / PB_TWO_PI);
            R->enc_have_prev = 1u;
        }
        speed = (now - R->enc_prev) * c->enc_lsb_radps;
        R->enc_prev = now;
    }
    for (unsigned j = 0u; j < PB_BATCH_WHEELS; ++j) {
        double v = speed + c->enc_bias; /* (speeds + bias) + std * n, as the IMU */
        if (c->enc_noise_row >= 0) {
            v = v + c->enc_std * B->enc_noise[((size_t)c->enc_noise_row * B->noise_steps + row) * 3u + j];
        }
        if (pb_batch_to_raw(&B->chan[PB_BATCH_IMU + j], v, &raw) != 0) {
            R->res.status = PB_BATCH_NAN;
            return 0;
        }
        wheels[j] = (int16_t)raw;
    }
    delay_push(&B->enc_fifo[c->enc_fifo_off], c->enc_latency, PB_BATCH_WHEELS, &R->enc_head, &R->enc_filled,
               wheels);

    /* the step's messages: SETPOINT when V_REF changed, IMU, WHEELS(k), SYNC(k) */
    R->got_torque = 0u;
    if (want != R->v_raw) {
        R->v_raw = want;
        send_setpoint(B, R, i, k, want);
    }
    memset(&m, 0, sizeof m);
    {
        pb_msg_imu_t v;
        v.phi = imu[0];
        v.phidot = imu[1];
        v.psi = imu[2];
        v.psidot = imu[3];
        m.can_id = PB_MSG_IMU_ID;
        m.len = (uint8_t)PB_MSG_IMU_DLC;
        (void)pb_msg_imu_pack(m.data, &v);
        deliver(B, R, i, k, &m);
    }
    {
        pb_msg_wheels_t v;
        v.omega1 = wheels[0];
        v.omega2 = wheels[1];
        v.omega3 = wheels[2];
        v.step = (int32_t)stamp;
        memset(&m, 0, sizeof m);
        m.can_id = PB_MSG_WHEELS_ID;
        m.len = (uint8_t)PB_MSG_WHEELS_DLC;
        (void)pb_msg_wheels_pack(m.data, &v);
        deliver(B, R, i, k, &m);
    }
    {
        pb_msg_sync_t v;
        v.step = (int32_t)stamp;
        memset(&m, 0, sizeof m);
        m.can_id = PB_MSG_SYNC_ID;
        m.len = (uint8_t)PB_MSG_SYNC_DLC;
        (void)pb_msg_sync_pack(m.data, &v);
        deliver(B, R, i, k, &m);
    }

    /* Hold.apply: np.array(raw, dtype=float) * tau_lsb, or the last command, or zero */
    if (R->got_torque) {
        for (unsigned j = 0u; j < 3u; ++j) {
            tau[j] = (double)R->torque[j] * B->tau_lsb;
            R->hold_last[j] = tau[j];
        }
        R->hold_missed = 0u;
    } else {
        if (R->res.missed_steps < UINT32_MAX) {
            ++R->res.missed_steps;
        }
        if (R->hold_missed < UINT32_MAX) {
            ++R->hold_missed;
        }
        for (unsigned j = 0u; j < 3u; ++j) {
            tau[j] = (R->hold_missed <= c->hold_periods) ? R->hold_last[j] : 0.0;
        }
    }

    /* the row: the state before the period, the torques applied, the last STATUS */
    {
        const size_t at = (size_t)i * B->out_stride + (k - B->out_k0);
        for (unsigned j = 0u; j < 5u; ++j) {
            if (B->out_col[j] != NULL) {
                B->out_col[j][at] = R->y[1u + j];
            }
        }
        for (unsigned j = 0u; j < 3u; ++j) {
            if (B->out_col[5u + j] != NULL) {
                B->out_col[5u + j][at] = tau[j];
            }
        }
        if (B->out_fw_state != NULL) {
            B->out_fw_state[at] = R->res.last_state;
        }
        if (B->out_fw_reason != NULL) {
            B->out_fw_reason[at] = R->res.last_reason;
        }
        if (B->out_tau_raw != NULL) {
            for (unsigned j = 0u; j < 3u; ++j) {
                B->out_tau_raw[3u * at + j] = R->got_torque ? R->torque[j] : (int16_t)0;
            }
        }
    }

    /* headroom and saturation */
    for (unsigned j = 0u; j < PB_BATCH_IMU; ++j) {
        track_abs(R->res.max_abs, PB_BATCH_ABS_INPUTS + j, imu[j]);
    }
    for (unsigned j = 0u; j < PB_BATCH_WHEELS; ++j) {
        track_abs(R->res.max_abs, PB_BATCH_ABS_INPUTS + PB_BATCH_IMU + j, wheels[j]);
    }
    track_abs(R->res.max_abs, PB_BATCH_ABS_V_REF, R->v_raw);
    if (R->got_torque) {
        int sat = 0;
        for (unsigned j = 0u; j < 3u; ++j) {
            track_abs(R->res.max_abs, PB_BATCH_ABS_TAU + j, R->torque[j]);
            sat |= (R->torque[j] >= R->app.ctrl.c.tau_limit || R->torque[j] <= -R->app.ctrl.c.tau_limit);
        }
        if (sat && R->res.sat_steps < UINT32_MAX) {
            ++R->res.sat_steps;
        }
    }
    for (unsigned j = 0u; j < PB_WHEELS; ++j) {
        track_abs(R->res.max_abs, PB_BATCH_ABS_INTEG + j, R->app.ctrl.w[j].integ);
        track_abs(R->res.max_abs, PB_BATCH_ABS_DERIV + j, R->app.ctrl.w[j].deriv);
    }

    /* Plant.step(tau, ts): substeps RK4 steps, the torques held */
    pb_plant_period(&B->params[(size_t)i * B->n_params], R->y, tau, B->period_s, B->substeps);
    ++R->res.steps_done;
    return 1;
}

uint32_t pb_batch_run(pb_batch_t *B, pb_batch_robot_t *robots, uint32_t k1)
{
    uint32_t running = 0u;
    if (B == NULL || robots == NULL) {
        return 0u;
    }
    for (uint32_t i = 0u; i < B->n_robots; ++i) {
        pb_batch_robot_t *R = &robots[i];
        const uint32_t n = B->cfg[i].n_steps;
        const uint32_t end = (k1 < n) ? k1 : n;
        if (R->res.status != PB_BATCH_RUNNING) {
            continue;
        }
        while (R->k < end && step_robot(B, R, i, R->k)) {
            ++R->k;
        }
        if (R->res.status == PB_BATCH_RUNNING) {
            if (R->k >= n) {
                R->res.status = PB_BATCH_DONE;
            } else {
                ++running;
            }
        }
    }
    return running;
}

void pb_batch_results(const pb_batch_t *B, const pb_batch_robot_t *robots, pb_batch_result_t *out)
{
    if (B == NULL || robots == NULL || out == NULL) {
        return;
    }
    for (uint32_t i = 0u; i < B->n_robots; ++i) {
        out[i] = robots[i].res;
        memcpy(out[i].y, robots[i].y, sizeof out[i].y);
    }
}
