/*
 * fuzz_app.c - the generated message decoders ($(GEN)/pb_messages.c) and the
 * application that consumes them (app/), one application instance
 * kept across all the events of one input.
 *
 * Input: byte 0 picks the run mode (bit 0: realtime); then events, each an
 * opcode byte and its operands:
 *   op % 8 in 0..4  a message: a serial id byte (pb_msg_can_id_of_serial; an
 *                   id no message has takes a second byte and is used as an
 *                   11-bit CAN id), a length byte (bit 7: the message's DLC,
 *                   else bits 0..3, so lengths beyond 8 come too) and up to
 *                   8 data bytes;
 *   5  pb_app_on_tick        6  pb_app_on_link_timeout
 *   7  pb_app_count_bad_frame; with bit 3 of op pb_app_count_seq_gap by the
 *      next byte; with bit 4 (and not 3) pb_app_count_duplicate.
 * Properties, after every event:
 *   - what the application sends is at most PB_APP_MAX_OUT messages, each a
 *     firmware message with its DLC that the generated decoder accepts (so
 *     every signal is in its DBC range); TORQUE comes last, answers the step
 *     just run and is zero unless the supervisor is in RUN; a STATUS carries
 *     the supervisor's state and the design hash;
 *   - every message and every dropped frame is counted once: RX_OK +
 *     RX_REJECTED + DUPLICATES + LATE + SYNC_IGNORED = messages + bad
 *     frames + the port's duplicates (each lands in exactly one), and
 *     RX_REJECTED is the sum of its reasons (REJECTS' four, GUARDS' OWN_ID
 *     and FAR_STEP); a stamp sequence's far run stays below PB_STAMP_RESYNC
 *     and each resync follows PB_STAMP_RESYNC - 1 far stamps (RESYNCS <=
 *     FAR_STEP / (R - 1)); GUARDS comes right after SEQUENCE;
 *   - a second instance fed the same events sends the same bytes (no
 *     uninitialised state).
 * And each received message is given to every decoder of the harness's
 * messages: a length other than the DLC is refused and leaves the struct
 * untouched; an accepted one packs back, without saturating, to a message
 * that decodes to the same fields.
 */
#include <string.h>

#include "pb_app.h"
#include "pb_design.h"
#include "pb_fuzz.h"
#include "pb_messages.h"

/* Unpack `src` with `name`'s decoder and check what the header promises. */
#define CHECK_DECODER(name, NAME, src, len)                                                     \
    do {                                                                                        \
        pb_msg_##name##_t m, before, again;                                                     \
        uint8_t packed[PB_MSG_##NAME##_DLC];                                                    \
        memset(&m, 0xA5, sizeof m);                                                             \
        before = m;                                                                             \
        const int rc = pb_msg_##name##_unpack(&m, (src), (len));                                \
        PB_FUZZ_CHECK(rc == PB_MSG_OK || rc == PB_MSG_ERR_LENGTH || rc == PB_MSG_ERR_RANGE);     \
        PB_FUZZ_CHECK(((len) == PB_MSG_##NAME##_DLC) || rc == PB_MSG_ERR_LENGTH);               \
        if (rc != PB_MSG_OK) {                                                                  \
            PB_FUZZ_CHECK(memcmp(&m, &before, sizeof m) == 0);                                  \
        } else {                                                                                \
            PB_FUZZ_CHECK(pb_msg_##name##_pack(packed, &m) == 0u);                              \
            PB_FUZZ_CHECK(pb_msg_##name##_unpack(&again, packed, sizeof packed) == PB_MSG_OK);  \
            PB_FUZZ_CHECK(memcmp(&m, &again, sizeof m) == 0);                                   \
        }                                                                                       \
    } while (0)

static void check_decoders(const pb_msg_t *in)
{
    const size_t len = in->len;
    /* The decoders read at most DLC bytes, and only when len is the DLC. */
    CHECK_DECODER(imu, IMU, in->data, len);
    CHECK_DECODER(wheels, WHEELS, in->data, len);
    CHECK_DECODER(setpoint, SETPOINT, in->data, len);
    CHECK_DECODER(torque, TORQUE, in->data, len);
    CHECK_DECODER(status, STATUS, in->data, len);
    CHECK_DECODER(counters, COUNTERS, in->data, len);
    CHECK_DECODER(rejects, REJECTS, in->data, len);
#ifdef PB_MSG_SYNC_ID
    CHECK_DECODER(sync, SYNC, in->data, len);
#endif
#ifdef PB_MSG_SEQUENCE_ID
    CHECK_DECODER(sequence, SEQUENCE, in->data, len);
#endif
#ifdef PB_MSG_GUARDS_ID
    CHECK_DECODER(guards, GUARDS, in->data, len);
#endif
}

static void check_outbox(const pb_app_t *S, const pb_outbox_t *out)
{
    PB_FUZZ_CHECK(out->n <= (unsigned)PB_APP_MAX_OUT);
    for (unsigned i = 0u; i < out->n; i++) {
        const pb_msg_t *m = &out->msg[i];
        PB_FUZZ_CHECK(m->len <= PB_MSG_MAX_DLC && (int)m->len == pb_msg_dlc(m->can_id));
        switch (m->can_id) {
        case PB_MSG_TORQUE_ID: {
            pb_msg_torque_t t;
            PB_FUZZ_CHECK(pb_msg_torque_unpack(&t, m->data, m->len) == PB_MSG_OK);
            PB_FUZZ_CHECK(i + 1u == out->n);
            PB_FUZZ_CHECK(t.step == (int32_t)S->last_step);
            if (pb_sup_state(&S->sup) != PB_SUP_RUN) {
                PB_FUZZ_CHECK(t.tau1 == 0 && t.tau2 == 0 && t.tau3 == 0);
            }
            break;
        }
        case PB_MSG_STATUS_ID: {
            pb_msg_status_t st;
            PB_FUZZ_CHECK(pb_msg_status_unpack(&st, m->data, m->len) == PB_MSG_OK);
            PB_FUZZ_CHECK(st.state == (int32_t)pb_sup_state(&S->sup));
            PB_FUZZ_CHECK(st.design_hash == (uint32_t)PB_DESIGN_HASH32);
            break;
        }
        case PB_MSG_COUNTERS_ID: {
            pb_msg_counters_t c;
            PB_FUZZ_CHECK(pb_msg_counters_unpack(&c, m->data, m->len) == PB_MSG_OK);
            break;
        }
        case PB_MSG_REJECTS_ID: {
            pb_msg_rejects_t r;
            PB_FUZZ_CHECK(pb_msg_rejects_unpack(&r, m->data, m->len) == PB_MSG_OK);
            break;
        }
#ifdef PB_MSG_SEQUENCE_ID
        case PB_MSG_SEQUENCE_ID: {
            pb_msg_sequence_t q;
            PB_FUZZ_CHECK(pb_msg_sequence_unpack(&q, m->data, m->len) == PB_MSG_OK);
            break;
        }
#endif
#ifdef PB_MSG_GUARDS_ID
        case PB_MSG_GUARDS_ID: {
            pb_msg_guards_t g;
            PB_FUZZ_CHECK(pb_msg_guards_unpack(&g, m->data, m->len) == PB_MSG_OK);
            PB_FUZZ_CHECK(i > 0u && out->msg[i - 1u].can_id == PB_MSG_SEQUENCE_ID); /* sent with SEQUENCE */
            break;
        }
#endif
        default:
            PB_FUZZ_FAIL("the app sent a message that is not the firmware's");
        }
    }
}

static void check_same(const pb_outbox_t *a, const pb_outbox_t *b)
{
    PB_FUZZ_CHECK(a->n == b->n);
    for (unsigned i = 0u; i < a->n && i < (unsigned)PB_APP_MAX_OUT; i++) {
        PB_FUZZ_CHECK(a->msg[i].can_id == b->msg[i].can_id && a->msg[i].len == b->msg[i].len);
        PB_FUZZ_CHECK(memcmp(a->msg[i].data, b->msg[i].data, a->msg[i].len) == 0);
    }
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    pb_fuzz_in_t in = {data, size};
    const pb_run_mode_t mode = (pb_fuzz_u8(&in) & 1u) ? PB_RUN_REALTIME : PB_RUN_LOCKSTEP;
    static pb_app_t app, twin; /* static: their size is the firmware's business, not the stack's */
    uint64_t messages = 0u, bad_frames = 0u, port_duplicates = 0u;

    pb_app_init(&app, mode);
    pb_app_init(&twin, mode);
    while (in.n > 0u) {
        const uint8_t op = pb_fuzz_u8(&in);
        pb_outbox_t out, out_twin;
        memset(&out, 0xEE, sizeof out);      /* the call must set n and every message it sends */
        memset(&out_twin, 0x11, sizeof out_twin);
        switch (op % 8u) {
        case 5u:
            pb_app_on_tick(&app, &out);
            pb_app_on_tick(&twin, &out_twin);
            break;
        case 6u:
            pb_app_on_link_timeout(&app, &out);
            pb_app_on_link_timeout(&twin, &out_twin);
            break;
        case 7u:
            out.n = out_twin.n = 0u;
            if (op & 8u) {
                const unsigned missing = pb_fuzz_u8(&in);
                pb_app_count_seq_gap(&app, missing);
                pb_app_count_seq_gap(&twin, missing);
            } else if (op & 16u) {
                pb_app_count_duplicate(&app);
                pb_app_count_duplicate(&twin);
                port_duplicates++;
            } else {
                pb_app_count_bad_frame(&app);
                pb_app_count_bad_frame(&twin);
                bad_frames++;
            }
            break;
        default: {
            pb_msg_t msg;
            size_t got;
            memset(&msg, 0, sizeof msg);
            const uint8_t sel = pb_fuzz_u8(&in);
            msg.can_id = pb_msg_can_id_of_serial(sel);
            if (msg.can_id == 0u) {
                msg.can_id = ((uint32_t)sel | ((uint32_t)pb_fuzz_u8(&in) << 8)) & 0x7FFu;
            }
            const uint8_t len = pb_fuzz_u8(&in);
            const int dlc = pb_msg_dlc(msg.can_id);
            msg.len = (uint8_t)(((len & 0x80u) && dlc >= 0) ? (unsigned)dlc : (len & 0x0Fu));
            const uint8_t *p = pb_fuzz_take(&in, msg.len < 8u ? msg.len : 8u, &got);
            memcpy(msg.data, p, got);
            check_decoders(&msg);
            pb_app_on_message(&app, &msg, &out);
            pb_app_on_message(&twin, &msg, &out_twin);
            messages++;
            if (out.n > 0u) {
                pb_fuzz_plant((int)msg.can_id);
            }
            break;
        }
        }
        check_outbox(&app, &out);
        check_same(&out, &out_twin);
        const pb_app_counters_t *c = &app.count;
        PB_FUZZ_CHECK((uint64_t)c->rx_ok + c->rx_rejected + c->duplicates + c->late + c->sync_ignored
                      == messages + bad_frames + port_duplicates);
        PB_FUZZ_CHECK(c->rx_rejected == c->bad_frame + c->unknown_id + c->bad_length + c->out_of_range
                                            + c->own_id + c->far_step);
        /* the stamp guards' bounds (pb_app.h "Stamps"): a far run never reaches R without adopting */
        PB_FUZZ_CHECK(app.wheels_steps.far_run < PB_STAMP_RESYNC && app.sync_steps.far_run < PB_STAMP_RESYNC);
        PB_FUZZ_CHECK(c->resyncs <= c->far_step / (PB_STAMP_RESYNC - 1u));
    }
    return 0;
}
