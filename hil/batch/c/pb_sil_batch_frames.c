/*
 * pb_sil_batch_frames.c - step 3 of pb_sil_batch.h: the frames of one
 * robot-step handed to its firmware instance, and each answer booked as
 * the harness books it; see pb_sil_batch_frames.h.
 */
#include "pb_sil_batch_frames.h"

#include <string.h>

#include "pb_messages.h"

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

/* What the harness does with one answer (lockstep.py Lockstep.run and RunOutcome.note; handshake.py). */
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
    /* COUNTERS, REJECTS, SEQUENCE, GUARDS: the capture has them */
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

void pb_batch_send_setpoint(pb_batch_t *B, pb_batch_robot_t *R, uint32_t i, uint32_t k, int32_t v_raw)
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

/* Step 3 of robot i at step k; see pb_sil_batch_frames.h. */
void pb_batch_send_step(pb_batch_t *B, pb_batch_robot_t *R, uint32_t i, uint32_t k, int32_t want,
                        const int16_t imu[PB_BATCH_IMU], const int16_t wheels[PB_BATCH_WHEELS])
{
    const uint16_t stamp = (uint16_t)(k & 0xFFFFu);
    pb_msg_t m;

    R->got_torque = 0u;
    if (want != R->v_raw) {
        R->v_raw = want;
        pb_batch_send_setpoint(B, R, i, k, want);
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
}
