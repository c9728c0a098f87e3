/*
 * fuzz_serial_app.c - structure-aware: the whole serial receive path (the
 * deframer, the generated decoders, the application) fed valid frames
 * (COBS + CRC-16, pb_frame_encode) built around mutated payloads, mixed
 * with junk and bit flips, so the fuzzer spends its time past the CRC.
 *
 * Input: byte 0 picks the run mode (bit 0: realtime), byte 1 seeds the read
 * sizes (1..32 bytes, xorshift8 steps); then records, each an opcode byte
 * and its operands:
 *   op % 4 in 0..2  a frame: msg_id byte, length byte (% 9), that many data
 *                   bytes; seq is the sender's counter (+1 a frame) unless
 *                   bit 2 of op is set (then a seq byte follows); bit 3 of
 *                   op flips one bit (a byte follows: which) of the encoded
 *                   frame. Every frame goes on the wire after a 0x00, so
 *                   the parser is in sync at its start;
 *   op % 4 == 3     junk: a length byte (% 32) and that many raw bytes.
 * The receive side is what pb_link_serial.c's serial_recv and
 * pb_host_loop.c's drain do with it: dropped frames to
 * pb_app_count_bad_frame, a repeated sequence number to
 * pb_app_count_duplicate (the frame not delivered), a gap below 128 to
 * pb_app_count_seq_gap, a good frame as the message with
 * pb_msg_can_id_of_serial(msg_id) to pb_app_on_message.
 * Properties:
 *   - every frame that was not flipped comes out of the parser exactly
 *     where it ends on the wire, equal to what was encoded;
 *   - the application's BAD_FRAME equals the parser's drops;
 *   - what the application sends is at most PB_APP_MAX_OUT messages, each a
 *     firmware message with its DLC that its generated decoder accepts;
 *     TORQUE is last and zero unless the supervisor is in RUN.
 */
#include <string.h>

#include "pb_app.h"
#include "pb_fuzz.h"
#include "pb_messages.h"
#include "pb_serial_frame.h"

#define STREAM_MAX 65536u

static uint8_t xorshift8(uint8_t x)
{
    x = (uint8_t)(x ^ (uint8_t)(x << 3));
    x = (uint8_t)(x ^ (uint8_t)(x >> 5));
    return (uint8_t)(x ^ (uint8_t)(x << 4));
}

/* The wire, and for each byte whether an intact frame ends there (and which). */
static uint8_t stream[STREAM_MAX];
static int16_t ends_frame[STREAM_MAX]; /* -1, or an index into frames[] */
static pb_frame_t frames[STREAM_MAX / PB_FRAME_WIRE_LEN(0)];

static uint32_t drops(const pb_frame_counters_t *c)
{
    return c->oversized + c->cobs_error + c->too_short + c->bad_crc;
}

static void check_outbox(const pb_app_t *S, const pb_outbox_t *out)
{
    PB_FUZZ_CHECK(out->n <= (unsigned)PB_APP_MAX_OUT);
    for (unsigned i = 0u; i < out->n; i++) {
        const pb_msg_t *m = &out->msg[i];
        PB_FUZZ_CHECK(m->len <= PB_MSG_MAX_DLC && (int)m->len == pb_msg_dlc(m->can_id));
        if (m->can_id == PB_MSG_TORQUE_ID) {
            pb_msg_torque_t t;
            PB_FUZZ_CHECK(pb_msg_torque_unpack(&t, m->data, m->len) == PB_MSG_OK);
            PB_FUZZ_CHECK(i + 1u == out->n);
            if (pb_sup_state(&S->sup) != PB_SUP_RUN) {
                PB_FUZZ_CHECK(t.tau1 == 0 && t.tau2 == 0 && t.tau3 == 0);
            }
        } else if (m->can_id == PB_MSG_STATUS_ID) {
            pb_msg_status_t st;
            PB_FUZZ_CHECK(pb_msg_status_unpack(&st, m->data, m->len) == PB_MSG_OK);
        } else if (m->can_id == PB_MSG_COUNTERS_ID) {
            pb_msg_counters_t c;
            PB_FUZZ_CHECK(pb_msg_counters_unpack(&c, m->data, m->len) == PB_MSG_OK);
        } else if (m->can_id == PB_MSG_REJECTS_ID) {
            pb_msg_rejects_t r;
            PB_FUZZ_CHECK(pb_msg_rejects_unpack(&r, m->data, m->len) == PB_MSG_OK);
#ifdef PB_MSG_SEQUENCE_ID
        } else if (m->can_id == PB_MSG_SEQUENCE_ID) {
            pb_msg_sequence_t q;
            PB_FUZZ_CHECK(pb_msg_sequence_unpack(&q, m->data, m->len) == PB_MSG_OK);
#endif
#ifdef PB_MSG_GUARDS_ID
        } else if (m->can_id == PB_MSG_GUARDS_ID) {
            pb_msg_guards_t g;
            PB_FUZZ_CHECK(pb_msg_guards_unpack(&g, m->data, m->len) == PB_MSG_OK);
#endif
        } else {
            PB_FUZZ_FAIL("the app sent a message that is not the firmware's");
        }
    }
}

/* Build the wire from the records; returns its length. */
static size_t build_stream(pb_fuzz_in_t *in)
{
    size_t n = 0u, nframes = 0u;
    uint8_t tx_seq = 0u;
    while (in->n > 0u) {
        const uint8_t op = pb_fuzz_u8(in);
        if (op % 4u == 3u) {
            size_t got;
            const uint8_t *junk = pb_fuzz_take(in, pb_fuzz_u8(in) % 32u, &got);
            if (n + got > STREAM_MAX) {
                break;
            }
            memcpy(&stream[n], junk, got);
            for (size_t i = 0u; i < got; i++) {
                ends_frame[n + i] = -1;
            }
            n += got;
            continue;
        }
        uint8_t wire[PB_FRAME_MAX_WIRE];
        size_t len;
        const uint8_t msg_id = pb_fuzz_u8(in);
        const uint8_t dlen = (uint8_t)(pb_fuzz_u8(in) % 9u);
        const uint8_t seq = (op & 4u) ? pb_fuzz_u8(in) : tx_seq;
        const uint8_t *data = pb_fuzz_take(in, dlen, &len);
        tx_seq = (uint8_t)(seq + 1u);
        const size_t w = pb_frame_encode(msg_id, seq, data, len, wire, sizeof wire);
        PB_FUZZ_CHECK(w == PB_FRAME_WIRE_LEN(len));
        const bool flip = (op & 8u) != 0u;
        if (flip) {
            const uint8_t bit = pb_fuzz_u8(in);
            wire[(bit >> 3) % w] ^= (uint8_t)(1u << (bit & 7u));
        }
        if (n + 1u + w > STREAM_MAX) {
            break;
        }
        stream[n] = 0u; /* the parser is in sync when the frame starts */
        ends_frame[n] = -1;
        memcpy(&stream[n + 1u], wire, w);
        for (size_t i = 0u; i < w; i++) {
            ends_frame[n + 1u + i] = -1;
        }
        if (!flip) {
            pb_frame_t *f = &frames[nframes];
            memset(f, 0, sizeof *f);
            f->msg_id = msg_id;
            f->seq = seq;
            f->len = (uint8_t)len;
            memcpy(f->data, data, len);
            ends_frame[n + w] = (int16_t)nframes;
            nframes++;
        }
        n += 1u + w;
    }
    return n;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    pb_fuzz_in_t in = {data, size};
    const pb_run_mode_t mode = (pb_fuzz_u8(&in) & 1u) ? PB_RUN_REALTIME : PB_RUN_LOCKSTEP;
    uint8_t seed = pb_fuzz_u8(&in);
    static pb_app_t app;
    pb_frame_parser_t parser;
    bool have_rx_seq = false;
    uint8_t rx_seq = 0u;
    uint32_t dropped_seen = 0u;
    const size_t n = build_stream(&in);

    pb_app_init(&app, mode);
    pb_frame_parser_init(&parser);
    if (seed == 0u) {
        seed = 0x5Au;
    }
    size_t pos = 0u;
    while (pos < n) {
        seed = xorshift8(seed);
        const size_t read = ((size_t)(seed % 32u) + 1u < n - pos) ? (size_t)(seed % 32u) + 1u : n - pos;
        size_t off = 0u;
        while (off < read) {
            pb_frame_t frame;
            bool got = false;
            off += pb_frame_parser_feed_buf(&parser, &stream[pos + off], read - off, &frame, &got);
            const size_t at = pos + off - 1u; /* the last byte consumed */
            const uint32_t d = drops(&parser.counters);
            for (uint32_t k = dropped_seen; k < d; k++) {
                pb_app_count_bad_frame(&app);
            }
            dropped_seen = d;
            if (ends_frame[at] >= 0) {
                PB_FUZZ_CHECK(got);
                PB_FUZZ_CHECK(memcmp(&frame, &frames[ends_frame[at]], sizeof frame) == 0);
                pb_fuzz_plant(frame.msg_id);
            }
            if (!got) {
                continue;
            }
            if (have_rx_seq && frame.seq == rx_seq) {
                pb_app_count_duplicate(&app);
                continue;
            }
            if (have_rx_seq) {
                const uint8_t gap = pb_seq_gap(rx_seq, frame.seq);
                if (gap < 128u) {
                    pb_app_count_seq_gap(&app, gap);
                }
            }
            rx_seq = frame.seq;
            have_rx_seq = true;
            pb_msg_t msg;
            pb_outbox_t out;
            memset(&msg, 0, sizeof msg);
            memset(&out, 0xEE, sizeof out);
            msg.can_id = pb_msg_can_id_of_serial(frame.msg_id);
            msg.len = frame.len;
            memcpy(msg.data, frame.data, sizeof msg.data);
            pb_app_on_message(&app, &msg, &out);
            check_outbox(&app, &out);
            if (mode == PB_RUN_REALTIME && (frame.seq & 3u) == 0u) {
                pb_app_on_tick(&app, &out); /* some periods between the frames */
                check_outbox(&app, &out);
            }
        }
        pos += read;
    }
    PB_FUZZ_CHECK(app.count.bad_frame == drops(&parser.counters));
    return 0;
}
