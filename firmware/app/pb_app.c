/*
 * pb_app.c - the firmware application: the entry points of pb_app.h and
 * the handling of each received message (checks, stamps, counters); the
 * control period itself is pb_app_period.c.
 */
#include "pb_app.h"

#include <stddef.h>
#include <string.h>

#include "pb_app_period.h"
#include "pb_design.h"
#include "pb_messages.h"

_Static_assert(PB_MSG_MAX_DLC <= sizeof(((pb_msg_t *)0)->data), "a message must fit pb_msg_t");
/* The raw signals are int16 words: the codec's int32 fields fit int16_t. */
_Static_assert(PB_MSG_IMU_PHI_RAW_MAX <= INT16_MAX && PB_MSG_IMU_PHIDOT_RAW_MAX <= INT16_MAX
                   && PB_MSG_IMU_PSI_RAW_MAX <= INT16_MAX && PB_MSG_IMU_PSIDOT_RAW_MAX <= INT16_MAX
                   && PB_MSG_WHEELS_OMEGA1_RAW_MAX <= INT16_MAX && PB_MSG_WHEELS_OMEGA2_RAW_MAX <= INT16_MAX
                   && PB_MSG_WHEELS_OMEGA3_RAW_MAX <= INT16_MAX && PB_MSG_SETPOINT_V_REF_RAW_MAX <= INT16_MAX
                   && PB_MSG_IMU_PHI_RAW_MIN >= INT16_MIN && PB_MSG_IMU_PHIDOT_RAW_MIN >= INT16_MIN
                   && PB_MSG_IMU_PSI_RAW_MIN >= INT16_MIN && PB_MSG_IMU_PSIDOT_RAW_MIN >= INT16_MIN
                   && PB_MSG_WHEELS_OMEGA1_RAW_MIN >= INT16_MIN && PB_MSG_WHEELS_OMEGA2_RAW_MIN >= INT16_MIN
                   && PB_MSG_WHEELS_OMEGA3_RAW_MIN >= INT16_MIN && PB_MSG_SETPOINT_V_REF_RAW_MIN >= INT16_MIN,
               "raw signals must be int16");

/* The stamps' window W and resynchronisation R ("Stamps" in pb_app.h): W below half the STEP circle,
 * so "ahead" and "behind" never overlap; R at least 2, so one frame never moves the reference, and it
 * fits pb_stamps_t.far_run. */
_Static_assert(PB_STAMP_WINDOW >= 1u && PB_STAMP_WINDOW < 0x8000u, "PB_STAMP_WINDOW must be 1 .. 2^15 - 1");
_Static_assert(PB_STAMP_RESYNC >= 2u && PB_STAMP_RESYNC <= 255u, "PB_STAMP_RESYNC must be 2 .. 255");
/* d = (STEP - last) mod 2^16 at or above this is 1..W behind the last. */
#define STAMP_BEHIND ((uint16_t)(0x10000u - PB_STAMP_WINDOW))
/* The gap an adopted SYNC reports to the supervisor: unknown, so longer than any watchdog. */
#define STAMP_GAP_UNKNOWN UINT16_MAX

/* *v + by, saturating at UINT32_MAX: every counter of pb_app_counters_t (no wrap inside). */
static void inc_sat(uint32_t *v, uint32_t by)
{
    *v = (*v > UINT32_MAX - by) ? UINT32_MAX : *v + by;
}

static void out_clear(pb_outbox_t *out)
{
    if (out != NULL) {
        out->n = 0u;
    }
}

void pb_app_init(pb_app_t *S, pb_run_mode_t mode)
{
    const pb_ctrl_coeffs_q_t coeffs = PB_CTRL_COEFFS_INIT;
    if (S == NULL) {
        return;
    }
    memset(S, 0, sizeof *S);
    S->mode = (uint8_t)((mode == PB_RUN_REALTIME) ? PB_RUN_REALTIME : PB_RUN_LOCKSTEP);
    pb_ctrl_init_q(&S->ctrl, &coeffs);
    pb_sup_init(&S->sup, PB_WATCHDOG_PERIODS);
}

/* Little-endian int16 at p, without implementation-defined conversion. */
static int32_t le_i16(const uint8_t *p)
{
    const int32_t u = (int32_t)((uint32_t)p[0] | ((uint32_t)p[1] << 8));
    return (u >= 0x8000) ? u - 0x10000 : u;
}

static bool angle_beyond_design(int32_t raw)
{
    return raw > PB_ANGLE_RAW_LIMIT || raw < -PB_ANGLE_RAW_LIMIT;
}

static void reject(pb_app_t *S, uint32_t *reason)
{
    inc_sat(reason, 1u);
    inc_sat(&S->count.rx_rejected, 1u);
}

/*
 * A far stamp (see "Stamps" in pb_app.h): true when it is the PB_STAMP_RESYNC-th
 * in a row that agrees with the far one before (1..W ahead of it; a repeat of
 * it neither breaks nor extends the run), so the sequence is adopted (RESYNCS);
 * else it is rejected (FAR_STEP, RX_REJECTED). STEP arithmetic is mod 2^16 on
 * uint16_t; far_run stays below PB_STAMP_RESYNC (<= 255, uint8_t): no overflow.
 */
static bool far_stamp_adopted(pb_app_t *S, pb_stamps_t *q, uint16_t now)
{
    const uint16_t e = (uint16_t)(now - q->far_last);
    if (q->far_run == 0u || (e != 0u && e > PB_STAMP_WINDOW)) {
        q->far_run = 1u; /* the first of a new run */
    } else if (e != 0u) {
        q->far_run = (uint8_t)(q->far_run + 1u);
    }
    q->far_last = now;
    if (q->far_run < PB_STAMP_RESYNC) {
        reject(S, &S->count.far_step);
        return false;
    }
    inc_sat(&S->count.resyncs, 1u);
    return true;
}

/*
 * A stamp against the last of its sequence q (see "Stamps" in pb_app.h): true
 * when it is taken, and then q holds it; *gap = the stamps skipped (0 for the
 * first of a sequence and for an adopted far one), *gap_unknown = it was
 * adopted after far ones. A repeat, an older or a far one is counted and false.
 * d is computed mod 2^16 on uint16_t; SEQ_GAPS saturates (inc_sat).
 */
static bool stamp_taken(pb_app_t *S, pb_stamps_t *q, uint16_t now, uint16_t *gap, bool *gap_unknown)
{
    const uint16_t d = (uint16_t)(now - q->last);
    *gap = 0u;
    *gap_unknown = false;
    if (q->have) {
        if (d == 0u) {
            inc_sat(&S->count.duplicates, 1u);
            return false;
        }
        if (d >= STAMP_BEHIND) {
            inc_sat(&S->count.late, 1u);
            return false;
        }
        if (d > PB_STAMP_WINDOW) {
            if (!far_stamp_adopted(S, q, now)) {
                return false;
            }
            *gap_unknown = true;
        } else {
            *gap = (uint16_t)(d - 1u);
            inc_sat(&S->count.seq_gaps, *gap);
        }
    }
    q->have = true;
    q->last = now;
    q->far_run = 0u;
    return true;
}

/* A sequence starts again: its next stamp sets the reference (init, RESET, link timeout). */
static void stamps_forget(pb_stamps_t *q)
{
    q->have = false;
    q->far_run = 0u;
}

/* One of the ids this firmware sends (pb_messages.h; the FIRMWARE messages of the DBC). */
static bool own_transmit_id(uint32_t can_id)
{
    return can_id == PB_MSG_TORQUE_ID || can_id == PB_MSG_STATUS_ID || can_id == PB_MSG_COUNTERS_ID
           || can_id == PB_MSG_REJECTS_ID || can_id == PB_MSG_SEQUENCE_ID || can_id == PB_MSG_GUARDS_ID;
}

/* Count a codec error; true when the message was accepted. */
static bool accepted(pb_app_t *S, int rc)
{
    if (rc == PB_MSG_OK) {
        inc_sat(&S->count.rx_ok, 1u);
        return true;
    }
    reject(S, (rc == PB_MSG_ERR_LENGTH) ? &S->count.bad_length
              : (rc == PB_MSG_ERR_RANGE) ? &S->count.out_of_range
                                         : &S->count.unknown_id);
    return false;
}

static void on_imu(pb_app_t *S, const pb_msg_t *in)
{
    pb_msg_imu_t m;
    /* The attitude bound is checked on the raw words first (PHI at byte 0,
     * PSI at byte 4: designer/wire.py; test_app.c checks the layout): it may
     * be tighter than the signal range, and it is a fault as well as a
     * rejection. */
    if (in->len == PB_MSG_IMU_DLC
        && (angle_beyond_design(le_i16(&in->data[0])) || angle_beyond_design(le_i16(&in->data[4])))) {
        reject(S, &S->count.out_of_range);
        if (pb_sup_out_of_range(&S->sup)) {
            pb_app_state_changed(S);
        }
        return;
    }
    if (!accepted(S, pb_msg_imu_unpack(&m, in->data, in->len))) {
        return;
    }
    S->x[0] = (int16_t)m.phi;
    S->x[1] = (int16_t)m.phidot;
    S->x[2] = (int16_t)m.psi;
    S->x[3] = (int16_t)m.psidot;
    S->imu_fresh = true;
    S->imu_seen = true;
}

/* A decoded message (rc) that still has its stamp checked: a codec error is
 * a rejection; true when it decoded. RX_OK is counted once the stamp is new. */
static bool decoded(pb_app_t *S, int rc)
{
    return (rc == PB_MSG_OK) || accepted(S, rc);
}

static void on_wheels(pb_app_t *S, const pb_msg_t *in)
{
    pb_msg_wheels_t m;
    uint16_t gap;
    bool gap_unknown;
    if (!decoded(S, pb_msg_wheels_unpack(&m, in->data, in->len))
        || !stamp_taken(S, &S->wheels_steps, (uint16_t)m.step, &gap, &gap_unknown)) {
        return;
    }
    inc_sat(&S->count.rx_ok, 1u);
    S->omega[0] = (int16_t)m.omega1;
    S->omega[1] = (int16_t)m.omega2;
    S->omega[2] = (int16_t)m.omega3;
    S->wheels_fresh = true;
}

static void on_sync(pb_app_t *S, const pb_msg_t *in, pb_outbox_t *out)
{
    pb_msg_sync_t m;
    uint16_t gap;
    bool gap_unknown;
    if (!decoded(S, pb_msg_sync_unpack(&m, in->data, in->len))) {
        return;
    }
    if (S->mode != (uint8_t)PB_RUN_LOCKSTEP) {
        inc_sat(&S->count.sync_ignored, 1u); /* realtime: the timer is the clock */
        return;
    }
    if (!stamp_taken(S, &S->sync_steps, (uint16_t)m.step, &gap, &gap_unknown)) {
        return;
    }
    inc_sat(&S->count.rx_ok, 1u);
    inc_sat(&S->count.missed_periods, gap);
    pb_app_period(S, (uint16_t)m.step, gap_unknown ? STAMP_GAP_UNKNOWN : gap, out);
}

static void on_setpoint(pb_app_t *S, const pb_msg_t *in, pb_outbox_t *out)
{
    pb_msg_setpoint_t m;
    if (!accepted(S, pb_msg_setpoint_unpack(&m, in->data, in->len))) {
        return;
    }
    S->v_ref = (int16_t)m.v_ref;
    S->setpoint_seen = true;
    if (m.mode == PB_SETPOINT_MODE_RESET && pb_sup_reset(&S->sup)) {
        pb_app_state_changed(S);
        S->imu_seen = false;
        S->imu_fresh = false;
        S->wheels_fresh = false;
        stamps_forget(&S->wheels_steps);
        stamps_forget(&S->sync_steps);
    }
    pb_app_send_status(S, out);
}

void pb_app_on_message(pb_app_t *S, const pb_msg_t *in, pb_outbox_t *out)
{
    out_clear(out);
    if (S == NULL || in == NULL) {
        return;
    }
    S->link_lost = false;
    switch (in->can_id) {
    case PB_MSG_IMU_ID:
        on_imu(S, in);
        break;
    case PB_MSG_WHEELS_ID:
        on_wheels(S, in);
        break;
    case PB_MSG_SYNC_ID:
        on_sync(S, in, out);
        break;
    case PB_MSG_SETPOINT_ID:
        on_setpoint(S, in, out);
        break;
    default:
        if (own_transmit_id(in->can_id)) {
            reject(S, &S->count.own_id); /* another node speaks as this one */
        } else {
            (void)accepted(S, PB_MSG_ERR_UNKNOWN_ID);
        }
        break;
    }
}

void pb_app_on_tick(pb_app_t *S, pb_outbox_t *out)
{
    out_clear(out);
    if (S == NULL || S->mode != (uint8_t)PB_RUN_REALTIME) {
        return;
    }
    pb_app_period(S, S->tick, 0u, out);
    S->tick = (uint16_t)(S->tick + 1u);
}

void pb_app_on_link_timeout(pb_app_t *S, pb_outbox_t *out)
{
    out_clear(out);
    if (S == NULL) {
        return;
    }
    S->link_lost = true;
    stamps_forget(&S->wheels_steps);
    stamps_forget(&S->sync_steps);
    if (pb_sup_link_timeout(&S->sup)) {
        pb_app_state_changed(S);
        pb_app_send_status(S, out);
    }
}

void pb_app_count_bad_frame(pb_app_t *S)
{
    if (S != NULL) {
        reject(S, &S->count.bad_frame);
    }
}

void pb_app_count_seq_gap(pb_app_t *S, unsigned missing)
{
    if (S != NULL) {
        inc_sat(&S->count.seq_gaps, (uint32_t)missing); /* unsigned has at most 32 bits on the targets */
    }
}

void pb_app_count_duplicate(pb_app_t *S)
{
    if (S != NULL) {
        inc_sat(&S->count.duplicates, 1u);
    }
}

void pb_app_count_overrun(pb_app_t *S)
{
    if (S != NULL) {
        inc_sat(&S->count.overruns, 1u);
    }
}
