/*
 * pb_app_period.c - the application's control period and its answers;
 * behaviour documented in pb_app_period.h and pb_app.h ("Control period").
 */
#include "pb_app_period.h"

#include <stddef.h>
#include <string.h>

#include "pb_design.h"
#include "pb_messages.h"

/* The supervisor's enums are the STATUS value tables of the DBC. */
_Static_assert(PB_SUP_INIT == PB_STATUS_STATE_INIT && PB_SUP_RUN == PB_STATUS_STATE_RUN
                   && PB_SUP_SAFE == PB_STATUS_STATE_SAFE && PB_SUP_FAULT == PB_STATUS_STATE_FAULT,
               "supervisor states differ from STATUS.STATE");
_Static_assert(PB_SUP_REASON_NONE == PB_STATUS_REASON_NONE
                   && PB_SUP_REASON_IMU_TIMEOUT == PB_STATUS_REASON_IMU_TIMEOUT
                   && PB_SUP_REASON_WHEELS_TIMEOUT == PB_STATUS_REASON_WHEELS_TIMEOUT
                   && PB_SUP_REASON_LINK_TIMEOUT == PB_STATUS_REASON_LINK_TIMEOUT
                   && PB_SUP_REASON_OUT_OF_RANGE == PB_STATUS_REASON_OUT_OF_RANGE
                   && PB_SUP_REASON_RESET == PB_STATUS_REASON_RESET
                   && PB_SUP_REASON_SETPOINT_TIMEOUT == PB_STATUS_REASON_SETPOINT_TIMEOUT,
               "supervisor reasons differ from STATUS.REASON");

#define STATUS_EVERY 10u
#define COUNTERS_EVERY 100u
#define SEQUENCE_AT (COUNTERS_EVERY / 2u) /* k % 100 == 50, SEQUENCE and GUARDS: never with COUNTERS, so 4 at most */

/* A counter as its uint16 wire signal: wraps (v mod 2^16), as the DBC says. */
static int32_t wire_u16(uint32_t v)
{
    return (int32_t)(v & 0xFFFFu);
}

static pb_msg_t *out_next(pb_outbox_t *out, uint32_t can_id, uint8_t len)
{
    pb_msg_t *m;
    if (out == NULL || out->n >= (unsigned)PB_APP_MAX_OUT) {
        return NULL; /* cannot happen: a call sends at most PB_APP_MAX_OUT */
    }
    m = &out->msg[out->n++];
    memset(m, 0, sizeof *m);
    m->can_id = can_id;
    m->len = len;
    return m;
}

void pb_app_send_status(pb_app_t *S, pb_outbox_t *out)
{
    pb_msg_t *m = out_next(out, PB_MSG_STATUS_ID, (uint8_t)PB_MSG_STATUS_DLC);
    pb_msg_status_t st;
    if (m == NULL) {
        return;
    }
    S->heartbeat = (uint8_t)(S->heartbeat + 1u);
    st.state = (int32_t)pb_sup_state(&S->sup);
    st.reason = (int32_t)pb_sup_reason(&S->sup);
    st.flags = (int32_t)S->ctrl.flags;
    st.heartbeat = (int32_t)S->heartbeat;
    st.design_hash = PB_DESIGN_HASH32;
    (void)pb_msg_status_pack(m->data, &st);
    S->status_due = false;
}

static void send_counters(const pb_app_t *S, pb_outbox_t *out)
{
    pb_msg_t *c = out_next(out, PB_MSG_COUNTERS_ID, (uint8_t)PB_MSG_COUNTERS_DLC);
    pb_msg_t *r = out_next(out, PB_MSG_REJECTS_ID, (uint8_t)PB_MSG_REJECTS_DLC);
    if (c != NULL) {
        pb_msg_counters_t v;
        v.rx_ok = wire_u16(S->count.rx_ok);
        v.rx_rejected = wire_u16(S->count.rx_rejected);
        v.seq_gaps = wire_u16(S->count.seq_gaps);
        v.overruns = wire_u16(S->count.overruns);
        (void)pb_msg_counters_pack(c->data, &v);
    }
    if (r != NULL) {
        pb_msg_rejects_t v;
        v.bad_frame = wire_u16(S->count.bad_frame);
        v.unknown_id = wire_u16(S->count.unknown_id);
        v.bad_length = wire_u16(S->count.bad_length);
        v.out_of_range = wire_u16(S->count.out_of_range);
        (void)pb_msg_rejects_pack(r->data, &v);
    }
}

/* SEQUENCE, then GUARDS (REJECTS and SEQUENCE are full: the guards have a message of their own). */
static void send_sequence(const pb_app_t *S, pb_outbox_t *out)
{
    pb_msg_t *m = out_next(out, PB_MSG_SEQUENCE_ID, (uint8_t)PB_MSG_SEQUENCE_DLC);
    pb_msg_t *g = out_next(out, PB_MSG_GUARDS_ID, (uint8_t)PB_MSG_GUARDS_DLC);
    if (m != NULL) {
        pb_msg_sequence_t v;
        v.duplicates = wire_u16(S->count.duplicates);
        v.late = wire_u16(S->count.late);
        v.missed_periods = wire_u16(S->count.missed_periods);
        v.sync_ignored = wire_u16(S->count.sync_ignored);
        (void)pb_msg_sequence_pack(m->data, &v);
    }
    if (g != NULL) {
        pb_msg_guards_t v;
        v.far_step = wire_u16(S->count.far_step);
        v.own_id = wire_u16(S->count.own_id);
        v.resyncs = wire_u16(S->count.resyncs);
        (void)pb_msg_guards_pack(g->data, &v);
    }
}

static void send_torque(const pb_app_t *S, uint16_t k, pb_outbox_t *out)
{
    pb_msg_t *m = out_next(out, PB_MSG_TORQUE_ID, (uint8_t)PB_MSG_TORQUE_DLC);
    pb_msg_torque_t t;
    if (m == NULL) {
        return;
    }
    t.tau1 = S->tau[0];
    t.tau2 = S->tau[1];
    t.tau3 = S->tau[2];
    t.step = (int32_t)k;
    (void)pb_msg_torque_pack(m->data, &t);
}

/* After any state change: report it, and leave no memory for a return to RUN. */
void pb_app_state_changed(pb_app_t *S)
{
    S->status_due = true;
    if (pb_sup_state(&S->sup) != PB_SUP_RUN) {
        pb_ctrl_reset_q(&S->ctrl);
    }
}

/* One control period for step k, after `missed` periods never clocked; see
 * "Control period" in pb_app.h. */
void pb_app_period(pb_app_t *S, uint16_t k, uint16_t missed, pb_outbox_t *out)
{
    pb_sup_input_t in;
    in.imu_fresh = S->imu_fresh;
    in.wheels_fresh = S->wheels_fresh;
    in.imu_seen = S->imu_seen;
    in.setpoint_seen = S->setpoint_seen;
    in.link_up = !S->link_lost;
    in.missed = missed;
    S->imu_fresh = false;
    S->wheels_fresh = false;
    if (pb_sup_period(&S->sup, &in)) {
        pb_app_state_changed(S);
    }
    if (pb_sup_state(&S->sup) == PB_SUP_RUN) {
        PB_CTRL_STEP(&S->ctrl, S->x, S->omega, S->v_ref, S->tau); /* pb_control.h: specialised or generic */
    } else {
        memset(S->tau, 0, sizeof S->tau);
    }
    S->last_step = k;
    if (k % STATUS_EVERY == 0u || S->status_due) {
        pb_app_send_status(S, out);
    }
    if (k % COUNTERS_EVERY == 0u) {
        send_counters(S, out);
    } else if (k % COUNTERS_EVERY == SEQUENCE_AT) {
        send_sequence(S, out);
    }
    send_torque(S, k, out);
}
