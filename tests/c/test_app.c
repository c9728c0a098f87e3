/*
 * test_app.c - unit tests of the supervisor (pb_supervisor.c) and the
 * application layer (firmware/app: pb_app.c, pb_app_period.c), through wire
 * messages as the harness sends them. Built against a generated design
 * (pb_design.h, pb_messages.h) by tests/test_app_c.py.
 */
#include <stdint.h>
#include <string.h>

#include "pb_app.h"
#include "pb_control.h"
#include "pb_design.h"
#include "pb_messages.h"
#include "pb_supervisor.h"
#include "pb_test.h"

/* ---- message helpers ---------------------------------------------------- */

static void put_i16(uint8_t *p, int32_t v)
{
    const uint32_t u = (uint32_t)(uint16_t)v;
    p[0] = (uint8_t)(u & 0xFFu);
    p[1] = (uint8_t)(u >> 8);
}

/* IMU with raw words written as given (no saturation: may be out of range). */
static pb_msg_t imu_raw(int32_t phi, int32_t phidot, int32_t psi, int32_t psidot)
{
    pb_msg_t m;
    memset(&m, 0, sizeof m);
    m.can_id = PB_MSG_IMU_ID;
    m.len = (uint8_t)PB_MSG_IMU_DLC;
    put_i16(&m.data[0], phi);
    put_i16(&m.data[2], phidot);
    put_i16(&m.data[4], psi);
    put_i16(&m.data[6], psidot);
    return m;
}

static pb_msg_t imu(int32_t phi, int32_t phidot, int32_t psi, int32_t psidot)
{
    pb_msg_t m;
    pb_msg_imu_t v = {phi, phidot, psi, psidot};
    memset(&m, 0, sizeof m);
    m.can_id = PB_MSG_IMU_ID;
    m.len = (uint8_t)PB_MSG_IMU_DLC;
    PB_CHECK_EQ(pb_msg_imu_pack(m.data, &v), 0u);
    return m;
}

static pb_msg_t wheels(int32_t w1, int32_t w2, int32_t w3, uint16_t step)
{
    pb_msg_t m;
    pb_msg_wheels_t v = {w1, w2, w3, (int32_t)step};
    memset(&m, 0, sizeof m);
    m.can_id = PB_MSG_WHEELS_ID;
    m.len = (uint8_t)PB_MSG_WHEELS_DLC;
    PB_CHECK_EQ(pb_msg_wheels_pack(m.data, &v), 0u);
    return m;
}

static pb_msg_t sync_msg(uint16_t step)
{
    pb_msg_t m;
    pb_msg_sync_t v = {(int32_t)step};
    memset(&m, 0, sizeof m);
    m.can_id = PB_MSG_SYNC_ID;
    m.len = (uint8_t)PB_MSG_SYNC_DLC;
    PB_CHECK_EQ(pb_msg_sync_pack(m.data, &v), 0u);
    return m;
}

static pb_msg_t setpoint(int32_t v_ref, int32_t mode)
{
    pb_msg_t m;
    pb_msg_setpoint_t v = {v_ref, mode};
    memset(&m, 0, sizeof m);
    m.can_id = PB_MSG_SETPOINT_ID;
    m.len = (uint8_t)PB_MSG_SETPOINT_DLC;
    PB_CHECK_EQ(pb_msg_setpoint_pack(m.data, &v), 0u);
    return m;
}

static const pb_msg_t *find(const pb_outbox_t *out, uint32_t can_id)
{
    for (unsigned i = 0u; i < out->n; ++i) {
        if (out->msg[i].can_id == can_id) {
            return &out->msg[i];
        }
    }
    return NULL;
}

/* The STATUS in out (checked present); state 0xFF marks "absent". */
static pb_msg_status_t status_in(const pb_outbox_t *out)
{
    pb_msg_status_t st;
    const pb_msg_t *m = find(out, PB_MSG_STATUS_ID);
    memset(&st, 0, sizeof st);
    st.state = 0xFF;
    PB_CHECK(m != NULL);
    if (m != NULL) {
        PB_CHECK_EQ(m->len, PB_MSG_STATUS_DLC);
        PB_CHECK_EQ(pb_msg_status_unpack(&st, m->data, m->len), PB_MSG_OK);
    }
    return st;
}

static pb_msg_torque_t torque_in(const pb_outbox_t *out)
{
    pb_msg_torque_t t;
    const pb_msg_t *m = find(out, PB_MSG_TORQUE_ID);
    memset(&t, 0, sizeof t);
    t.step = -1;
    PB_CHECK(m != NULL);
    if (m != NULL) {
        PB_CHECK_EQ(m->len, PB_MSG_TORQUE_DLC);
        PB_CHECK_EQ(pb_msg_torque_unpack(&t, m->data, m->len), PB_MSG_OK);
    }
    return t;
}

static pb_msg_counters_t counters_in(const pb_outbox_t *out)
{
    pb_msg_counters_t c;
    const pb_msg_t *m = find(out, PB_MSG_COUNTERS_ID);
    memset(&c, 0xFF, sizeof c);
    PB_CHECK(m != NULL);
    if (m != NULL) {
        PB_CHECK_EQ(pb_msg_counters_unpack(&c, m->data, m->len), PB_MSG_OK);
    }
    return c;
}

static pb_msg_rejects_t rejects_in(const pb_outbox_t *out)
{
    pb_msg_rejects_t r;
    const pb_msg_t *m = find(out, PB_MSG_REJECTS_ID);
    memset(&r, 0xFF, sizeof r);
    PB_CHECK(m != NULL);
    if (m != NULL) {
        PB_CHECK_EQ(pb_msg_rejects_unpack(&r, m->data, m->len), PB_MSG_OK);
    }
    return r;
}

static pb_msg_sequence_t sequence_in(const pb_outbox_t *out)
{
    pb_msg_sequence_t q;
    const pb_msg_t *m = find(out, PB_MSG_SEQUENCE_ID);
    memset(&q, 0xFF, sizeof q);
    PB_CHECK(m != NULL);
    if (m != NULL) {
        PB_CHECK_EQ(pb_msg_sequence_unpack(&q, m->data, m->len), PB_MSG_OK);
    }
    return q;
}

static pb_msg_guards_t guards_in(const pb_outbox_t *out)
{
    pb_msg_guards_t g;
    const pb_msg_t *m = find(out, PB_MSG_GUARDS_ID);
    memset(&g, 0xFF, sizeof g);
    PB_CHECK(m != NULL);
    if (m != NULL) {
        PB_CHECK_EQ(pb_msg_guards_unpack(&g, m->data, m->len), PB_MSG_OK);
    }
    return g;
}

static void send(pb_app_t *S, pb_msg_t m, pb_outbox_t *out)
{
    pb_app_on_message(S, &m, out);
}

/* WHEELS (nothing answered), then SYNC: the lockstep period for k. */
static void wheels_sync(pb_app_t *S, int32_t w1, int32_t w2, int32_t w3, uint16_t k, pb_outbox_t *out)
{
    send(S, wheels(w1, w2, w3, k), out);
    PB_CHECK_EQ(out->n, 0u);
    send(S, sync_msg(k), out);
}

static bool torque_is_zero(const pb_msg_torque_t *t)
{
    return t->tau1 == 0 && t->tau2 == 0 && t->tau3 == 0;
}

/* A non-trivial operating point: tilted, spinning, with a set-point, so
 * the torque in RUN is far from zero. */
#define PHI 3000
#define PSI (-2000)
#define W 1500
#define V_REF 8000

/* Lockstep app in RUN after SETPOINT, IMU, WHEELS and SYNC of step 0. */
static void start_running(pb_app_t *S, pb_outbox_t *out)
{
    pb_app_init(S, PB_RUN_LOCKSTEP);
    send(S, setpoint(V_REF, PB_SETPOINT_MODE_RUN), out);
    send(S, imu(PHI, 100, PSI, -50), out);
    wheels_sync(S, W, W, W, 0u, out);
}

/* One lockstep step k as the harness sends it: IMU and WHEELS (each
 * optional), then SYNC(k). */
static void step_streams(pb_app_t *S, bool with_imu, bool with_wheels, uint16_t k, pb_outbox_t *out)
{
    if (with_imu) {
        send(S, imu(PHI, 100, PSI, -50), out);
        PB_CHECK_EQ(out->n, 0u);
    }
    if (with_wheels) {
        send(S, wheels(W, W, W, k), out);
        PB_CHECK_EQ(out->n, 0u);
    }
    send(S, sync_msg(k), out);
}

/* One lockstep step k: IMU (optional), WHEELS, SYNC. */
static void step(pb_app_t *S, bool with_imu, uint16_t k, pb_outbox_t *out)
{
    step_streams(S, with_imu, true, k, out);
}

/* ---- supervisor, through its own API ------------------------------------- */

static pb_sup_input_t all_fresh(void)
{
    pb_sup_input_t in = {true, true, true, true, true, 0u};
    return in;
}

static void supervisor_follows_its_transition_table(void)
{
    pb_sup_t s;
    pb_sup_input_t in = all_fresh();
    pb_sup_init(&s, 2u);
    PB_CHECK_EQ(pb_sup_state(&s), PB_SUP_INIT);
    PB_CHECK(!pb_sup_link_timeout(&s)); /* only from RUN */
    PB_CHECK(!pb_sup_reset(&s));        /* only from SAFE or FAULT */
    PB_CHECK(pb_sup_period(&s, &in));
    PB_CHECK_EQ(pb_sup_state(&s), PB_SUP_RUN);
    /* wheels lost: 2 periods tolerated, the third goes SAFE */
    in.wheels_fresh = false;
    PB_CHECK(!pb_sup_period(&s, &in));
    PB_CHECK(!pb_sup_period(&s, &in));
    PB_CHECK(pb_sup_period(&s, &in));
    PB_CHECK_EQ(pb_sup_state(&s), PB_SUP_SAFE);
    PB_CHECK_EQ(pb_sup_reason(&s), PB_SUP_REASON_WHEELS_TIMEOUT);
    /* SAFE -> RUN needs both streams fresh and the link up */
    in.imu_fresh = true;
    in.wheels_fresh = true;
    in.link_up = false;
    PB_CHECK(!pb_sup_period(&s, &in));
    in.link_up = true;
    PB_CHECK(pb_sup_period(&s, &in));
    PB_CHECK_EQ(pb_sup_reason(&s), PB_SUP_REASON_NONE);
    PB_CHECK(pb_sup_link_timeout(&s));
    PB_CHECK_EQ(pb_sup_reason(&s), PB_SUP_REASON_LINK_TIMEOUT);
    PB_CHECK(pb_sup_out_of_range(&s));
    PB_CHECK(!pb_sup_out_of_range(&s)); /* already latched */
    PB_CHECK(!pb_sup_period(&s, &in));  /* FAULT ignores fresh streams */
    PB_CHECK_EQ(pb_sup_state(&s), PB_SUP_FAULT);
    PB_CHECK(pb_sup_reset(&s));
    PB_CHECK_EQ(pb_sup_state(&s), PB_SUP_INIT);
    PB_CHECK_EQ(pb_sup_reason(&s), PB_SUP_REASON_RESET);
    /* NULL is harmless */
    pb_sup_init(NULL, 1u);
    PB_CHECK(!pb_sup_period(NULL, &in));
    PB_CHECK(!pb_sup_period(&s, NULL));
    PB_CHECK_EQ(pb_sup_state(NULL), PB_SUP_INIT);
}

static void supervisor_counts_missed_periods_as_without_data(void)
{
    pb_sup_t s;
    pb_sup_input_t in = all_fresh();
    pb_sup_init(&s, 2u);
    PB_CHECK(pb_sup_period(&s, &in));
    /* a gap of N = 2 periods, fresh data after it: tolerated */
    in.missed = 2u;
    PB_CHECK(!pb_sup_period(&s, &in));
    PB_CHECK_EQ(pb_sup_state(&s), PB_SUP_RUN);
    /* a gap of N + 1 = 3: SAFE at once, although this period's data is fresh */
    in.missed = 3u;
    PB_CHECK(pb_sup_period(&s, &in));
    PB_CHECK_EQ(pb_sup_state(&s), PB_SUP_SAFE);
    PB_CHECK_EQ(pb_sup_reason(&s), PB_SUP_REASON_IMU_TIMEOUT);
    /* the next fresh period resumes */
    in.missed = 0u;
    PB_CHECK(pb_sup_period(&s, &in));
    PB_CHECK_EQ(pb_sup_state(&s), PB_SUP_RUN);
    /* stale periods before a gap add up: 1 without wheels, then a gap of 2 */
    in.wheels_fresh = false;
    PB_CHECK(!pb_sup_period(&s, &in));
    in.wheels_fresh = true;
    in.missed = 2u;
    PB_CHECK(pb_sup_period(&s, &in));
    PB_CHECK_EQ(pb_sup_reason(&s), PB_SUP_REASON_WHEELS_TIMEOUT);
    /* a huge gap saturates, and resumes as well */
    in.missed = 0u;
    PB_CHECK(pb_sup_period(&s, &in));
    in.missed = UINT16_MAX;
    PB_CHECK(pb_sup_period(&s, &in));
    PB_CHECK_EQ(pb_sup_state(&s), PB_SUP_SAFE);
    in.missed = 0u;
    PB_CHECK(pb_sup_period(&s, &in));
    /* N = 0: every period must bring both streams, and any gap is SAFE */
    pb_sup_init(&s, 0u);
    PB_CHECK(pb_sup_period(&s, &in));
    in.missed = 1u;
    PB_CHECK(pb_sup_period(&s, &in));
    PB_CHECK_EQ(pb_sup_state(&s), PB_SUP_SAFE);
}

static void supervisor_watches_the_wheels(void)
{
    pb_sup_t s;
    pb_sup_input_t in = all_fresh();
    pb_sup_init(&s, 1u);
    PB_CHECK(pb_sup_period(&s, &in));
    in.wheels_fresh = false;
    PB_CHECK(!pb_sup_period(&s, &in)); /* the first period without: held */
    PB_CHECK(pb_sup_period(&s, &in));  /* the second: SAFE */
    PB_CHECK_EQ(pb_sup_reason(&s), PB_SUP_REASON_WHEELS_TIMEOUT);
}

/* ---- application, lockstep ---------------------------------------------- */

static void init_to_run_needs_imu_and_setpoint(void)
{
    pb_app_t S;
    pb_outbox_t out;

    /* wheels alone: INIT */
    pb_app_init(&S, PB_RUN_LOCKSTEP);
    wheels_sync(&S, 0, 0, 0, 0u, &out);
    PB_CHECK_EQ(status_in(&out).state, PB_STATUS_STATE_INIT);
    /* IMU and wheels, no set-point: still INIT */
    send(&S, imu(0, 0, 0, 0), &out);
    wheels_sync(&S, 0, 0, 0, 1u, &out);
    PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_INIT);
    /* set-point and wheels, no IMU since init: INIT */
    pb_app_init(&S, PB_RUN_LOCKSTEP);
    send(&S, setpoint(0, PB_SETPOINT_MODE_RUN), &out);
    wheels_sync(&S, 0, 0, 0, 0u, &out);
    PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_INIT);
    /* IMU + SETPOINT + WHEELS: RUN at the next SYNC (not before), reported at once */
    send(&S, imu(0, 0, 0, 0), &out);
    PB_CHECK_EQ(out.n, 0u);
    PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_INIT);
    send(&S, wheels(0, 0, 0, 1u), &out);
    PB_CHECK_EQ(out.n, 0u); /* WHEELS is data: no period */
    PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_INIT);
    send(&S, sync_msg(1u), &out);
    PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_RUN);
    PB_CHECK_EQ(status_in(&out).state, PB_STATUS_STATE_RUN); /* k = 1: sent because it changed */
    PB_CHECK_EQ(status_in(&out).reason, PB_STATUS_REASON_NONE);
}

static void torque_zero_until_run(void)
{
    pb_app_t S;
    pb_outbox_t out;
    pb_msg_torque_t t;
    pb_app_init(&S, PB_RUN_LOCKSTEP);
    send(&S, imu(PHI, 100, PSI, -50), &out);
    wheels_sync(&S, W, W, W, 0u, &out);
    t = torque_in(&out);
    PB_CHECK(torque_is_zero(&t));
    PB_CHECK_EQ(t.step, 0);
    send(&S, setpoint(V_REF, PB_SETPOINT_MODE_RUN), &out);
    step(&S, true, 1u, &out);
    t = torque_in(&out);
    PB_CHECK(!torque_is_zero(&t));
    PB_CHECK_EQ(t.step, 1);
}

static void run_torque_is_the_control_step_of_the_latest_inputs(void)
{
    pb_app_t S;
    pb_outbox_t out;
    pb_ctrl_q_t ref;
    const pb_ctrl_coeffs_q_t coeffs = PB_CTRL_COEFFS_INIT;
    const int16_t x[PB_STATES] = {PHI, 100, PSI, -50};
    const int16_t w[PB_WHEELS] = {W, W, W};
    int16_t tau[PB_WHEELS];

    pb_ctrl_init_q(&ref, &coeffs);
    start_running(&S, &out);
    for (uint16_t k = 0u; k < 30u; ++k) {
        pb_msg_torque_t t;
        if (k > 0u) {
            step(&S, true, k, &out);
        }
        pb_ctrl_step_q(&ref, x, w, V_REF, tau);
        t = torque_in(&out);
        PB_CHECK_EQ((uint32_t)t.tau1, (uint32_t)(int32_t)tau[0]);
        PB_CHECK_EQ((uint32_t)t.tau2, (uint32_t)(int32_t)tau[1]);
        PB_CHECK_EQ((uint32_t)t.tau3, (uint32_t)(int32_t)tau[2]);
        PB_CHECK_EQ(t.step, k);
    }
}

static void watchdog_goes_safe_after_n_periods_without_imu_and_back(void)
{
    pb_app_t S;
    pb_outbox_t out;
    pb_msg_torque_t t;
    uint16_t k = 1u;

    start_running(&S, &out);
    /* N periods without IMU are tolerated: the last IMU is held */
    for (unsigned i = 0u; i < PB_WATCHDOG_PERIODS; ++i, ++k) {
        step(&S, false, k, &out);
        t = torque_in(&out);
        PB_CHECK(!torque_is_zero(&t));
        PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_RUN);
    }
    /* period N+1: SAFE, and the change is reported in this very answer */
    step(&S, false, k++, &out);
    PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_SAFE);
    PB_CHECK_EQ(status_in(&out).state, PB_STATUS_STATE_SAFE);
    PB_CHECK_EQ(status_in(&out).reason, PB_STATUS_REASON_IMU_TIMEOUT);
    /* IMU again: back to RUN, restarted primed (same torque as a fresh controller) */
    step(&S, true, k++, &out);
    PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_RUN);
    PB_CHECK_EQ(status_in(&out).state, PB_STATUS_STATE_RUN);
    {
        pb_app_t fresh;
        pb_outbox_t out2;
        start_running(&fresh, &out2);
        PB_CHECK_EQ((uint32_t)torque_in(&out).tau1, (uint32_t)torque_in(&out2).tau1);
        PB_CHECK_EQ((uint32_t)torque_in(&out).tau2, (uint32_t)torque_in(&out2).tau2);
    }
}

static void safe_zeroes_torque_and_says_why(void)
{
    pb_app_t S;
    pb_outbox_t out;
    uint16_t k = 1u;
    start_running(&S, &out);
    for (unsigned i = 0u; i <= PB_WATCHDOG_PERIODS; ++i) {
        step(&S, false, k++, &out);
    }
    for (int i = 0; i < 25; ++i, ++k) {
        pb_msg_torque_t t;
        step(&S, false, k, &out);
        t = torque_in(&out);
        PB_CHECK(torque_is_zero(&t));
        PB_CHECK_EQ(t.step, k);
        if (k % 10u == 0u) {
            PB_CHECK_EQ(status_in(&out).state, PB_STATUS_STATE_SAFE);
            PB_CHECK_EQ(status_in(&out).reason, PB_STATUS_REASON_IMU_TIMEOUT);
            PB_CHECK_EQ(status_in(&out).flags, 0);
        } else {
            PB_CHECK(find(&out, PB_MSG_STATUS_ID) == NULL); /* no change, not a tenth step */
        }
    }
}

static void out_of_range_imu_faults_until_reset(void)
{
    pb_app_t S;
    pb_outbox_t out;
    pb_msg_torque_t t;
    uint16_t k = 1u;

    start_running(&S, &out);
    /* exactly at the limit, either sign: accepted, RUN */
    send(&S, imu_raw(PB_ANGLE_RAW_LIMIT, 0, -PB_ANGLE_RAW_LIMIT, 0), &out);
    PB_CHECK_EQ(S.count.out_of_range, 0u);
    step_streams(&S, false, true, k++, &out);
    PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_RUN);
    t = torque_in(&out);
    PB_CHECK(!torque_is_zero(&t));
    /* one LSB beyond: FAULT at once, zero torque in the very next period */
    send(&S, imu_raw(PB_ANGLE_RAW_LIMIT + 1, 0, 0, 0), &out);
    PB_CHECK_EQ(out.n, 0u);
    PB_CHECK_EQ(S.count.out_of_range, 1u);
    PB_CHECK_EQ(S.count.rx_rejected, 1u);
    PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_FAULT);
    step(&S, false, k++, &out);
    PB_CHECK_EQ(status_in(&out).state, PB_STATUS_STATE_FAULT);
    PB_CHECK_EQ(status_in(&out).reason, PB_STATUS_REASON_OUT_OF_RANGE);
    t = torque_in(&out);
    PB_CHECK(torque_is_zero(&t));
    /* good IMUs do not clear it */
    for (int i = 0; i < 20; ++i) {
        step(&S, true, k++, &out);
        t = torque_in(&out);
        PB_CHECK(torque_is_zero(&t));
    }
    PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_FAULT);
    /* -psi beyond the limit faults too (checked on a fresh app) */
    {
        pb_app_t S2;
        pb_outbox_t out2;
        start_running(&S2, &out2);
        send(&S2, imu_raw(0, 0, -PB_ANGLE_RAW_LIMIT - 1, 0), &out2);
        PB_CHECK_EQ(pb_sup_state(&S2.sup), PB_SUP_FAULT);
    }
    /* RESET: INIT (answered), then RUN only after a new IMU */
    /* the word's ends (a saturated sensor) fault too, and the wire range holds them */
    {
        const int32_t ends[] = {INT16_MIN, INT16_MAX};
        for (unsigned i = 0u; i < 2u; ++i) {
            pb_app_t S3;
            pb_outbox_t out3;
            PB_CHECK(PB_MSG_IMU_PHI_RAW_MIN <= ends[i] && ends[i] <= PB_MSG_IMU_PHI_RAW_MAX);
            start_running(&S3, &out3);
            send(&S3, imu_raw(ends[i], 0, 0, 0), &out3);
            PB_CHECK_EQ(pb_sup_state(&S3.sup), PB_SUP_FAULT);
            start_running(&S3, &out3);
            send(&S3, imu_raw(0, 0, ends[i], 0), &out3);
            PB_CHECK_EQ(pb_sup_state(&S3.sup), PB_SUP_FAULT);
        }
    }
    send(&S, setpoint(V_REF, PB_SETPOINT_MODE_RESET), &out);
    PB_CHECK_EQ(status_in(&out).state, PB_STATUS_STATE_INIT);
    PB_CHECK_EQ(status_in(&out).reason, PB_STATUS_REASON_RESET);
    step(&S, false, 0u, &out);
    PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_INIT);
    step(&S, true, 1u, &out);
    PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_RUN);
    t = torque_in(&out);
    PB_CHECK(!torque_is_zero(&t));
}

static void imu_layout_is_the_one_the_fault_check_reads(void)
{
    /* pb_app.c reads PHI and PSI as little-endian int16 at bytes 0 and 4 */
    const pb_msg_t m = imu(-2, 0, 0x1234, 0);
    PB_CHECK_EQ(m.data[0], 0xFEu);
    PB_CHECK_EQ(m.data[1], 0xFFu);
    PB_CHECK_EQ(m.data[4], 0x34u);
    PB_CHECK_EQ(m.data[5], 0x12u);
}

static void out_of_range_rate_is_rejected_without_fault(void)
{
    pb_app_t S;
    pb_outbox_t out;
    start_running(&S, &out);
    send(&S, imu_raw(PHI, PB_MSG_IMU_PHIDOT_RAW_MAX + 1, PSI, 0), &out);
    PB_CHECK_EQ(S.count.out_of_range, 1u);
    PB_CHECK_EQ(S.count.rx_rejected, 1u);
    PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_RUN);
    PB_CHECK(!S.imu_fresh);
    /* an out-of-range wheel speed is rejected too, and not answered */
    send(&S, wheels(0, 0, 0, 1u), &out);
    out.n = 99u;
    {
        pb_msg_t m = wheels(0, 0, 0, 2u);
        put_i16(&m.data[2], PB_MSG_WHEELS_OMEGA2_RAW_MIN - 1);
        send(&S, m, &out);
    }
    PB_CHECK_EQ(out.n, 0u);
    PB_CHECK_EQ(S.count.out_of_range, 2u);
}

static void unknown_id_is_rejected_and_counted(void)
{
    pb_app_t S;
    pb_outbox_t out;
    pb_msg_t m = imu(0, 0, 0, 0);
    const uint32_t not_received[] = {0u, 0x7FFu, PB_MSG_IMU_ID + 0x100u, PB_MSG_GUARDS_ID + 1u};
    pb_app_init(&S, PB_RUN_LOCKSTEP);
    for (unsigned i = 0u; i < sizeof not_received / sizeof not_received[0]; ++i) {
        m.can_id = not_received[i];
        send(&S, m, &out);
        PB_CHECK_EQ(out.n, 0u);
    }
    PB_CHECK_EQ(S.count.unknown_id, 4u);
    PB_CHECK_EQ(S.count.own_id, 0u);
    PB_CHECK_EQ(S.count.rx_rejected, 4u);
    PB_CHECK_EQ(S.count.rx_ok, 0u);
    PB_CHECK(!S.imu_seen);
    wheels_sync(&S, 0, 0, 0, 0u, &out);
    PB_CHECK_EQ(rejects_in(&out).unknown_id, 4);
    PB_CHECK_EQ(counters_in(&out).rx_rejected, 4);
    PB_CHECK_EQ(counters_in(&out).rx_ok, 2);
}

/* Another node sending with this firmware's own ids (a second firmware on the
 * bus): OWN_ID, not UNKNOWN_ID, sent in GUARDS at k % 100 == 50. */
static void own_id_is_rejected_and_counted_apart(void)
{
    pb_app_t S;
    pb_outbox_t out;
    pb_msg_t m = imu(0, 0, 0, 0);
    const uint32_t own[] = {PB_MSG_TORQUE_ID, PB_MSG_STATUS_ID, PB_MSG_COUNTERS_ID, PB_MSG_REJECTS_ID,
                            PB_MSG_SEQUENCE_ID, PB_MSG_GUARDS_ID};
    start_running(&S, &out);
    for (unsigned i = 0u; i < sizeof own / sizeof own[0]; ++i) {
        m.can_id = own[i];
        m.len = (uint8_t)pb_msg_dlc(own[i]); /* a well-formed frame of that message */
        send(&S, m, &out);
        PB_CHECK_EQ(out.n, 0u);
    }
    PB_CHECK_EQ(S.count.own_id, 6u);
    PB_CHECK_EQ(S.count.unknown_id, 0u);
    PB_CHECK_EQ(S.count.rx_rejected, 6u);
    for (uint16_t k = 1u; k <= 50u; ++k) {
        step(&S, true, k, &out);
    }
    PB_CHECK_EQ(guards_in(&out).own_id, 6);
    PB_CHECK_EQ(guards_in(&out).far_step, 0);
    PB_CHECK_EQ(sequence_in(&out).late, 0);
    PB_CHECK_EQ(out.msg[out.n - 1u].can_id, PB_MSG_TORQUE_ID);
    PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_RUN);
}

static void bad_length_is_rejected_and_counted(void)
{
    pb_app_t S;
    pb_outbox_t out;
    pb_msg_t m;
    pb_app_init(&S, PB_RUN_LOCKSTEP);
    m = imu(0, 0, 0, 0);
    m.len = 7u;
    send(&S, m, &out);
    m = wheels(0, 0, 0, 0u);
    m.len = 0u;
    send(&S, m, &out);
    PB_CHECK_EQ(out.n, 0u); /* a rejected WHEELS is not a period */
    m = setpoint(0, 0);
    m.len = 4u;
    send(&S, m, &out);
    PB_CHECK_EQ(out.n, 0u); /* a rejected SETPOINT is not answered */
    m = wheels(0, 0, 0, 0u);
    m.len = 255u; /* longer than a CAN data field: only data[0..7] exists */
    send(&S, m, &out);
    m = sync_msg(0u);
    m.len = 1u;
    send(&S, m, &out);
    PB_CHECK_EQ(out.n, 0u); /* a rejected SYNC is not a period */
    PB_CHECK_EQ(S.count.bad_length, 5u);
    PB_CHECK_EQ(S.count.rx_rejected, 5u);
    PB_CHECK(!S.imu_seen && !S.setpoint_seen);
    wheels_sync(&S, 0, 0, 0, 0u, &out);
    PB_CHECK_EQ(rejects_in(&out).bad_length, 5);
    PB_CHECK_EQ(rejects_in(&out).unknown_id, 0);
    PB_CHECK_EQ(rejects_in(&out).out_of_range, 0);
}

static void step_gap_counts_seq_gaps(void)
{
    pb_app_t S;
    pb_outbox_t out;
    pb_app_init(&S, PB_RUN_LOCKSTEP);
    send(&S, wheels(0, 0, 0, 500u), &out); /* first: no gap whatever its STEP */
    PB_CHECK_EQ(S.count.seq_gaps, 0u);
    send(&S, wheels(0, 0, 0, 501u), &out);
    PB_CHECK_EQ(S.count.seq_gaps, 0u);
    send(&S, wheels(0, 0, 0, 504u), &out); /* 502, 503 missing */
    PB_CHECK_EQ(S.count.seq_gaps, 2u);
    /* gaps up to the window, W - 1 stamps skipped each, up to the wrap */
    {
        uint32_t k = 504u;
        uint32_t want = 2u;
        while (65535u - k >= PB_STAMP_WINDOW) {
            k += PB_STAMP_WINDOW;
            want += PB_STAMP_WINDOW - 1u;
            send(&S, wheels(0, 0, 0, (uint16_t)k), &out);
        }
        send(&S, wheels(0, 0, 0, 65535u), &out);
        want += 65535u - k - 1u;
        send(&S, wheels(0, 0, 0, 0u), &out); /* wraps: consecutive */
        PB_CHECK_EQ(S.count.seq_gaps, want);
    }
    {
        const uint32_t gaps = S.count.seq_gaps;
        const uint32_t ok = S.count.rx_ok;
        /* a repeat and an older STEP are dropped: counted apart, SEQ_GAPS unchanged */
        send(&S, wheels(0, 0, 0, 0u), &out);
        send(&S, wheels(0, 0, 0, (uint16_t)(0u - PB_STAMP_WINDOW)), &out); /* W behind: late */
        /* one further ahead or behind is a stranger's: rejected, the reference kept */
        send(&S, wheels(0, 0, 0, (uint16_t)(PB_STAMP_WINDOW + 1u)), &out);
        send(&S, wheels(0, 0, 0, (uint16_t)(0u - PB_STAMP_WINDOW - 1u)), &out);
        send(&S, wheels(0, 0, 0, 0x8000u), &out);
        PB_CHECK_EQ(S.count.seq_gaps, gaps);
        PB_CHECK_EQ(S.count.duplicates, 1u);
        PB_CHECK_EQ(S.count.late, 1u);
        PB_CHECK_EQ(S.count.far_step, 3u);
        PB_CHECK_EQ(S.count.rx_rejected, 3u);
        PB_CHECK_EQ(S.count.rx_ok, ok); /* none of them is */
        send(&S, wheels(0, 0, 0, 1u), &out); /* the next real one: no gap */
        PB_CHECK_EQ(S.count.seq_gaps, gaps);
        /* the port's serial gaps add to the same counter, sent mod 2^16 */
        pb_app_count_seq_gap(&S, 3u);
        PB_CHECK_EQ(S.count.seq_gaps, gaps + 3u);
        send(&S, wheels(0, 0, 0, 100u), &out); /* 98 more */
        send(&S, sync_msg(100u), &out);        /* the first SYNC: no gap */
        PB_CHECK_EQ(counters_in(&out).seq_gaps, (gaps + 3u + 98u) % 65536u);
    }
    /* after a link timeout or a reset a new run may start anywhere */
    {
        const uint32_t before = S.count.seq_gaps;
        pb_app_on_link_timeout(&S, &out);
        send(&S, wheels(0, 0, 0, 7u), &out);
        send(&S, sync_msg(2u), &out);
        PB_CHECK_EQ(S.count.seq_gaps, before);
        send(&S, wheels(0, 0, 0, 9u), &out);
        send(&S, sync_msg(4u), &out);
        PB_CHECK_EQ(S.count.seq_gaps, before + 2u);
        PB_CHECK_EQ(S.count.missed_periods, 1u);
    }
    {
        pb_app_t R;
        start_running(&R, &out);
        step(&R, true, 100u, &out); /* 99 WHEELS and 99 SYNC missing */
        PB_CHECK_EQ(R.count.seq_gaps, 2u * 99u);
        PB_CHECK_EQ(R.count.missed_periods, 99u);
        PB_CHECK_EQ(pb_sup_state(&R.sup), PB_SUP_SAFE);
        send(&R, setpoint(V_REF, PB_SETPOINT_MODE_RESET), &out);
        step(&R, true, 0u, &out);
        PB_CHECK_EQ(R.count.seq_gaps, 2u * 99u);
    }
}

static void duplicated_wheels_is_dropped_and_counted(void)
{
    pb_app_t S, ref;
    pb_outbox_t out, out_ref;
    start_running(&S, &out);
    start_running(&ref, &out_ref);
    for (uint16_t k = 1u; k < 50u; ++k) {
        const uint32_t gaps = S.count.seq_gaps;
        const uint32_t ok = S.count.rx_ok;
        send(&S, imu(PHI, 100, PSI, -50), &out);
        send(&S, wheels(W, W, W, k), &out);
        /* the same frame again, then one with the same STEP but other speeds: neither is taken */
        send(&S, wheels(W, W, W, k), &out);
        send(&S, wheels(-W, 0, W, k), &out);
        PB_CHECK_EQ(out.n, 0u);
        send(&S, sync_msg(k), &out);
        step(&ref, true, k, &out_ref);
        PB_CHECK_EQ((uint32_t)torque_in(&out).tau1, (uint32_t)torque_in(&out_ref).tau1);
        PB_CHECK_EQ((uint32_t)torque_in(&out).tau3, (uint32_t)torque_in(&out_ref).tau3);
        PB_CHECK_EQ(S.omega[0], W);
        PB_CHECK_EQ(S.count.duplicates, 2u * k);
        PB_CHECK_EQ(S.count.seq_gaps, gaps); /* never down, and a repeat is no gap */
        PB_CHECK_EQ(S.count.rx_ok, ok + 3u);
    }
    /* the port's own duplicates (a repeated serial sequence number) count in the same place */
    pb_app_count_duplicate(&S);
    pb_app_count_duplicate(NULL);
    step(&S, true, 50u, &out); /* k % 100 == 50: SEQUENCE */
    PB_CHECK_EQ(sequence_in(&out).duplicates, 2 * 49 + 1);
    PB_CHECK_EQ(sequence_in(&out).late, 0);
}

static void repeated_or_older_sync_runs_no_period(void)
{
    pb_app_t S, ref;
    pb_outbox_t out, out_ref;
    start_running(&S, &out);
    start_running(&ref, &out_ref);
    for (uint16_t k = 1u; k < 20u; ++k) {
        step(&S, true, k, &out);
        step(&ref, true, k, &out_ref);
        send(&S, sync_msg(k), &out); /* a repeat */
        PB_CHECK_EQ(out.n, 0u);
        send(&S, sync_msg((uint16_t)(k - 1u)), &out); /* older */
        PB_CHECK_EQ(out.n, 0u);
        send(&S, sync_msg((uint16_t)(k + 0x8000u)), &out); /* half the circle away: far */
        PB_CHECK_EQ(out.n, 0u);
    }
    step(&S, true, 20u, &out);
    step(&ref, true, 20u, &out_ref);
    PB_CHECK_EQ((uint32_t)torque_in(&out).tau2, (uint32_t)torque_in(&out_ref).tau2); /* no extra period ran */
    PB_CHECK_EQ(S.count.duplicates, 19u);
    PB_CHECK_EQ(S.count.late, 19u);
    PB_CHECK_EQ(S.count.far_step, 19u);
    PB_CHECK_EQ(S.count.seq_gaps, 0u);
    PB_CHECK_EQ(S.count.missed_periods, 0u);
    /* W ahead is new: a gap of W - 1 periods */
    send(&S, sync_msg((uint16_t)(20u + PB_STAMP_WINDOW)), &out);
    PB_CHECK_EQ(torque_in(&out).step, (int32_t)(20u + PB_STAMP_WINDOW));
    PB_CHECK_EQ(S.count.missed_periods, PB_STAMP_WINDOW - 1u);
}

/* A stranger's SYNC or WHEELS far ahead costs no period; a sender that truly
 * jumped is followed at its PB_STAMP_RESYNC-th stamp (docs: pb_app.h Stamps). */
static void far_stamp_is_rejected_and_a_real_jump_adopted(void)
{
    pb_app_t S, ref;
    pb_outbox_t out, out_ref;
    const uint16_t far[] = {1000u, 20000u, 0x7FFFu, 0x8000u, (uint16_t)(0u - PB_STAMP_WINDOW - 2u)};
    start_running(&S, &out);
    start_running(&ref, &out_ref);
    for (uint16_t k = 1u; k < 40u; ++k) {
        const uint16_t j = far[k % (sizeof far / sizeof far[0])];
        if (k % 2u == 0u) {
            send(&S, sync_msg((uint16_t)(k - 1u + j)), &out); /* after step k - 1's answer */
        } else {
            send(&S, wheels(-W, W, -W, (uint16_t)(k + j)), &out); /* before step k's */
        }
        PB_CHECK_EQ(out.n, 0u);
        step(&S, true, k, &out);
        step(&ref, true, k, &out_ref);
        PB_CHECK_EQ(torque_in(&out).step, (int32_t)k); /* the very next real step is answered */
        PB_CHECK_EQ((uint32_t)torque_in(&out).tau1, (uint32_t)torque_in(&out_ref).tau1);
        PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_RUN);
    }
    PB_CHECK_EQ(S.count.far_step, 39u);
    PB_CHECK_EQ(S.count.rx_rejected, 39u);
    PB_CHECK_EQ(S.count.resyncs, 0u);
    PB_CHECK_EQ(S.count.late + S.count.missed_periods + S.count.seq_gaps, 0u);
    /* stranger frames that agree with each other but come between real ones never take over */
    for (uint16_t k = 40u; k < 50u; ++k) {
        send(&S, sync_msg((uint16_t)(k + 5000u)), &out);
        step(&S, true, k, &out);
        PB_CHECK_EQ(torque_in(&out).step, (int32_t)k);
    }
    PB_CHECK_EQ(S.count.resyncs, 0u);
    step(&S, true, 50u, &out);
    PB_CHECK_EQ(guards_in(&out).far_step, 49);
    /* the harness jumps (its count starts again elsewhere): R - 1 steps unanswered, the R-th answered
     * (SAFE: an unknown gap is a missed-period row), then RUN */
    for (uint16_t j = 0u; j < PB_STAMP_RESYNC; ++j) {
        step(&S, true, (uint16_t)(30000u + j), &out);
        if (j + 1u < PB_STAMP_RESYNC) {
            PB_CHECK_EQ(out.n, 0u);
        } else {
            PB_CHECK_EQ(torque_in(&out).step, (int32_t)(30000u + j));
            PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_SAFE);
            PB_CHECK(torque_is_zero(&(pb_msg_torque_t){torque_in(&out).tau1, torque_in(&out).tau2,
                                                       torque_in(&out).tau3, 0}));
        }
    }
    PB_CHECK_EQ(S.count.resyncs, 2u); /* WHEELS and SYNC */
    PB_CHECK_EQ(S.count.far_step, 49u + 2u * (PB_STAMP_RESYNC - 1u));
    PB_CHECK_EQ(S.count.missed_periods, 0u); /* the gap is unknown: not counted */
    step(&S, true, (uint16_t)(30000u + PB_STAMP_RESYNC), &out);
    PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_RUN);
    PB_CHECK_EQ(torque_in(&out).step, (int32_t)(30000u + PB_STAMP_RESYNC));
}

static void missed_syncs_count_as_periods_without_data(void)
{
    pb_app_t S;
    pb_outbox_t out;
    pb_msg_torque_t t;
    uint16_t k;
    /* N periods lost: fresh data at the next SYNC, RUN goes on */
    start_running(&S, &out);
    step(&S, true, (uint16_t)(1u + PB_WATCHDOG_PERIODS), &out);
    PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_RUN);
    t = torque_in(&out);
    PB_CHECK(!torque_is_zero(&t));
    PB_CHECK_EQ(S.count.missed_periods, PB_WATCHDOG_PERIODS);
    /* N + 1 lost: the first SYNC after the gap answers SAFE and zero torque, the next RUN */
    k = (uint16_t)(2u + 2u * PB_WATCHDOG_PERIODS + 1u);
    step(&S, true, k, &out);
    PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_SAFE);
    PB_CHECK_EQ(status_in(&out).state, PB_STATUS_STATE_SAFE);
    PB_CHECK_EQ(status_in(&out).reason, PB_STATUS_REASON_IMU_TIMEOUT);
    t = torque_in(&out);
    PB_CHECK(torque_is_zero(&t));
    PB_CHECK_EQ(t.step, k);
    step(&S, true, (uint16_t)(k + 1u), &out);
    PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_RUN);
    t = torque_in(&out);
    PB_CHECK(!torque_is_zero(&t));
    PB_CHECK_EQ(S.count.missed_periods, 2u * PB_WATCHDOG_PERIODS + 1u);
    PB_CHECK_EQ(S.count.seq_gaps, 2u * (2u * PB_WATCHDOG_PERIODS + 1u)); /* WHEELS and SYNC stamps */
}

static void wheels_lost_in_lockstep_goes_safe(void)
{
    pb_app_t S;
    pb_outbox_t out;
    pb_msg_torque_t t;
    uint16_t k = 1u;
    start_running(&S, &out);
    /* IMU and SYNC go on, WHEELS stops: N periods held, then WHEELS_TIMEOUT */
    for (unsigned i = 0u; i < PB_WATCHDOG_PERIODS; ++i, ++k) {
        step_streams(&S, true, false, k, &out);
        t = torque_in(&out);
        PB_CHECK(!torque_is_zero(&t));
    }
    step_streams(&S, true, false, k, &out);
    PB_CHECK_EQ(status_in(&out).state, PB_STATUS_STATE_SAFE);
    PB_CHECK_EQ(status_in(&out).reason, PB_STATUS_REASON_WHEELS_TIMEOUT);
    t = torque_in(&out);
    PB_CHECK(torque_is_zero(&t));
    /* WHEELS again (with a STEP gap): RUN */
    step(&S, true, ++k, &out);
    PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_RUN);
}

static void torque_is_last_in_the_outbox(void)
{
    pb_app_t S;
    pb_outbox_t out;
    start_running(&S, &out);
    /* k = 0: STATUS (changed, and k % 10 == 0), COUNTERS, REJECTS, TORQUE */
    PB_CHECK_EQ(out.n, 4u);
    PB_CHECK_EQ(out.msg[0].can_id, PB_MSG_STATUS_ID);
    PB_CHECK_EQ(out.msg[1].can_id, PB_MSG_COUNTERS_ID);
    PB_CHECK_EQ(out.msg[2].can_id, PB_MSG_REJECTS_ID);
    PB_CHECK_EQ(out.msg[3].can_id, PB_MSG_TORQUE_ID);
    for (uint16_t k = 1u; k <= 200u; ++k) {
        const unsigned expected = 1u + ((k % 10u == 0u) ? 1u : 0u) + ((k % 100u == 0u) ? 2u : 0u)
                                  + ((k % 100u == 50u) ? 2u : 0u); /* SEQUENCE, GUARDS */
        step(&S, true, k, &out);
        PB_CHECK_EQ(out.n, expected);
        if (k % 100u == 50u) {
            PB_CHECK_EQ(out.msg[1].can_id, PB_MSG_SEQUENCE_ID);
            PB_CHECK_EQ(out.msg[2].can_id, PB_MSG_GUARDS_ID);
        }
        PB_CHECK(out.n >= 1u && out.msg[out.n - 1u].can_id == PB_MSG_TORQUE_ID);
        PB_CHECK_EQ(torque_in(&out).step, k);
        for (unsigned i = 0u; i < out.n; ++i) {
            PB_CHECK_EQ(out.msg[i].len, pb_msg_dlc(out.msg[i].can_id));
        }
    }
}

static void status_answers_setpoint_with_design_hash(void)
{
    pb_app_t S;
    pb_outbox_t out;
    pb_msg_status_t st;
    unsigned hb;
    pb_app_init(&S, PB_RUN_LOCKSTEP);
    send(&S, setpoint(V_REF, PB_SETPOINT_MODE_RUN), &out);
    PB_CHECK_EQ(out.n, 1u);
    st = status_in(&out);
    PB_CHECK_EQ(st.design_hash, PB_DESIGN_HASH32);
    PB_CHECK_EQ(st.state, PB_STATUS_STATE_INIT);
    PB_CHECK_EQ(st.reason, PB_STATUS_REASON_NONE);
    hb = (unsigned)st.heartbeat;
    /* the heartbeat counts every STATUS, mod 256 */
    for (unsigned i = 1u; i <= 300u; ++i) {
        send(&S, setpoint(V_REF, PB_SETPOINT_MODE_RUN), &out);
        PB_CHECK_EQ(status_in(&out).heartbeat, (hb + i) % 256u);
    }
    PB_CHECK_EQ(S.count.rx_ok, 301u);
}

static void reset_in_run_only_sets_the_setpoint(void)
{
    pb_app_t S;
    pb_outbox_t out;
    start_running(&S, &out);
    send(&S, setpoint(0, PB_SETPOINT_MODE_RESET), &out);
    PB_CHECK_EQ(status_in(&out).state, PB_STATUS_STATE_RUN);
    PB_CHECK_EQ(S.v_ref, 0);
}

static void link_timeout_goes_safe_until_traffic_returns(void)
{
    pb_app_t S;
    pb_outbox_t out;
    start_running(&S, &out);
    pb_app_on_link_timeout(&S, &out);
    PB_CHECK_EQ(status_in(&out).state, PB_STATUS_STATE_SAFE);
    PB_CHECK_EQ(status_in(&out).reason, PB_STATUS_REASON_LINK_TIMEOUT);
    pb_app_on_link_timeout(&S, &out); /* no change: nothing to say */
    PB_CHECK_EQ(out.n, 0u);
    step(&S, true, 1u, &out); /* traffic again, both streams fresh */
    PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_RUN);
    /* in INIT a link timeout changes nothing */
    pb_app_init(&S, PB_RUN_LOCKSTEP);
    pb_app_on_link_timeout(&S, &out);
    PB_CHECK_EQ(out.n, 0u);
    PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_INIT);
}

static void counters_count_every_outcome_and_wrap_on_the_wire(void)
{
    pb_app_t S;
    pb_outbox_t out;
    pb_app_init(&S, PB_RUN_LOCKSTEP);
    for (int i = 0; i < 3; ++i) {
        pb_app_count_bad_frame(&S);
    }
    pb_app_count_overrun(&S);
    pb_app_count_overrun(&S);
    wheels_sync(&S, 0, 0, 0, 0u, &out);
    PB_CHECK_EQ(rejects_in(&out).bad_frame, 3);
    PB_CHECK_EQ(counters_in(&out).rx_rejected, 3);
    PB_CHECK_EQ(counters_in(&out).overruns, 2);
    PB_CHECK_EQ(counters_in(&out).rx_ok, 2);
    /* near the top: internal counters saturate, the wire carries v mod 2^16 */
    S.count.rx_ok = 65536u + 10u;
    S.count.overruns = UINT32_MAX;
    pb_app_count_overrun(&S);
    PB_CHECK_EQ(S.count.overruns, UINT32_MAX);
    pb_app_count_seq_gap(&S, 5u);
    S.count.seq_gaps = UINT32_MAX - 1u;
    pb_app_count_seq_gap(&S, 5u);
    PB_CHECK_EQ(S.count.seq_gaps, UINT32_MAX);
    wheels_sync(&S, 0, 0, 0, 100u, &out); /* a STEP gap of 99 on a saturated counter */
    PB_CHECK_EQ(S.count.seq_gaps, UINT32_MAX);
    PB_CHECK_EQ(counters_in(&out).rx_ok, 10 + 2);
    PB_CHECK_EQ(counters_in(&out).overruns, 0xFFFF);
    /* SEQUENCE wraps the same way */
    S.count.duplicates = 65536u + 4u;
    S.count.missed_periods = UINT32_MAX;
    wheels_sync(&S, 0, 0, 0, 150u, &out);
    PB_CHECK_EQ(S.count.missed_periods, UINT32_MAX);
    PB_CHECK_EQ(sequence_in(&out).duplicates, 4);
    PB_CHECK_EQ(sequence_in(&out).missed_periods, 0xFFFF);
}

/* ---- application, realtime ---------------------------------------------- */

static void realtime_ticks_run_periods_and_watch_the_wheels(void)
{
    pb_app_t S;
    pb_outbox_t out;
    pb_app_init(&S, PB_RUN_REALTIME);
    send(&S, setpoint(V_REF, PB_SETPOINT_MODE_RUN), &out);
    send(&S, imu(PHI, 100, PSI, -50), &out);
    send(&S, wheels(W, W, W, 1234u), &out);
    PB_CHECK_EQ(out.n, 0u); /* WHEELS only updates the inputs */
    pb_app_on_tick(&S, &out);
    PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_RUN);
    PB_CHECK_EQ(torque_in(&out).step, 0); /* the firmware's own tick counter */
    PB_CHECK_EQ(out.n, 4u);
    /* a SYNC in realtime is counted and ignored: no period, no answer */
    send(&S, sync_msg(1u), &out);
    PB_CHECK_EQ(out.n, 0u);
    PB_CHECK_EQ(S.count.sync_ignored, 1u);
    PB_CHECK_EQ(S.tick, 1u);
    /* IMU keeps coming, wheels stop: N ticks tolerated, then WHEELS_TIMEOUT */
    for (unsigned i = 0u; i < PB_WATCHDOG_PERIODS; ++i) {
        pb_msg_torque_t t;
        send(&S, imu(PHI, 100, PSI, -50), &out);
        pb_app_on_tick(&S, &out);
        t = torque_in(&out);
        PB_CHECK(!torque_is_zero(&t));
        PB_CHECK_EQ(t.step, i + 1u);
    }
    send(&S, imu(PHI, 100, PSI, -50), &out);
    pb_app_on_tick(&S, &out);
    PB_CHECK_EQ(status_in(&out).state, PB_STATUS_STATE_SAFE);
    PB_CHECK_EQ(status_in(&out).reason, PB_STATUS_REASON_WHEELS_TIMEOUT);
    send(&S, imu(PHI, 100, PSI, -50), &out);
    send(&S, wheels(W, W, W, 1235u), &out);
    pb_app_on_tick(&S, &out);
    PB_CHECK_EQ(pb_sup_state(&S.sup), PB_SUP_RUN);
    /* lockstep ignores ticks */
    pb_app_init(&S, PB_RUN_LOCKSTEP);
    pb_app_on_tick(&S, &out);
    PB_CHECK_EQ(out.n, 0u);
}

static void null_arguments_are_harmless(void)
{
    pb_app_t S;
    pb_outbox_t out;
    pb_msg_t m = sync_msg(0u);
    pb_app_init(NULL, PB_RUN_LOCKSTEP);
    pb_app_init(&S, (pb_run_mode_t)7); /* unknown mode: lockstep */
    PB_CHECK_EQ(S.mode, PB_RUN_LOCKSTEP);
    pb_app_on_message(NULL, &m, &out);
    PB_CHECK_EQ(out.n, 0u);
    pb_app_on_message(&S, NULL, &out);
    pb_app_on_message(&S, &m, NULL); /* runs the period, sends nothing */
    PB_CHECK_EQ(S.count.rx_ok, 1u);
    pb_app_on_tick(NULL, &out);
    pb_app_on_link_timeout(NULL, &out);
    pb_app_count_bad_frame(NULL);
    pb_app_count_seq_gap(NULL, 1u);
    pb_app_count_overrun(NULL);
}

int main(void)
{
    PB_RUN(supervisor_follows_its_transition_table);
    PB_RUN(supervisor_counts_missed_periods_as_without_data);
    PB_RUN(supervisor_watches_the_wheels);
    PB_RUN(init_to_run_needs_imu_and_setpoint);
    PB_RUN(torque_zero_until_run);
    PB_RUN(run_torque_is_the_control_step_of_the_latest_inputs);
    PB_RUN(watchdog_goes_safe_after_n_periods_without_imu_and_back);
    PB_RUN(safe_zeroes_torque_and_says_why);
    PB_RUN(out_of_range_imu_faults_until_reset);
    PB_RUN(imu_layout_is_the_one_the_fault_check_reads);
    PB_RUN(out_of_range_rate_is_rejected_without_fault);
    PB_RUN(unknown_id_is_rejected_and_counted);
    PB_RUN(own_id_is_rejected_and_counted_apart);
    PB_RUN(far_stamp_is_rejected_and_a_real_jump_adopted);
    PB_RUN(bad_length_is_rejected_and_counted);
    PB_RUN(step_gap_counts_seq_gaps);
    PB_RUN(duplicated_wheels_is_dropped_and_counted);
    PB_RUN(repeated_or_older_sync_runs_no_period);
    PB_RUN(missed_syncs_count_as_periods_without_data);
    PB_RUN(wheels_lost_in_lockstep_goes_safe);
    PB_RUN(torque_is_last_in_the_outbox);
    PB_RUN(status_answers_setpoint_with_design_hash);
    PB_RUN(reset_in_run_only_sets_the_setpoint);
    PB_RUN(link_timeout_goes_safe_until_traffic_returns);
    PB_RUN(counters_count_every_outcome_and_wrap_on_the_wire);
    PB_RUN(realtime_ticks_run_periods_and_watch_the_wheels);
    PB_RUN(null_arguments_are_harmless);
    return pb_test_summary();
}
