/*
 * pb_serial_frame.c - frame encoder and streaming parser (format in the
 * header).
 */
#include "pb_serial_frame.h"

#include <string.h>

#include "pb_cobs.h"
#include "pb_crc16.h"

/* COBS with a payload < 254 bytes is always exactly one byte longer. */
_Static_assert(PB_FRAME_MAX_ENCODED == PB_COBS_MAX_ENCODED_LEN(PB_FRAME_MAX_PAYLOAD),
               "encoded frame bound must match COBS");
_Static_assert(PB_FRAME_MAX_ENCODED <= UINT8_MAX, "parser length is a uint8_t");

size_t pb_frame_encode(uint8_t msg_id, uint8_t seq, const uint8_t *data,
                       size_t len, uint8_t *out, size_t cap)
{
    if ((out == NULL) || ((data == NULL) && (len > 0u)) ||
        (len > PB_FRAME_MAX_DATA) || (cap < PB_FRAME_WIRE_LEN(len))) {
        return 0u;
    }
    uint8_t payload[PB_FRAME_MAX_PAYLOAD];
    payload[0] = msg_id;
    payload[1] = seq;
    if (len > 0u) {
        (void)memcpy(&payload[2], data, len);
    }
    const uint16_t crc = pb_crc16_ccitt_false(payload, len + 2u);
    payload[len + 2u] = (uint8_t)(crc & 0xFFu);
    payload[len + 3u] = (uint8_t)(crc >> 8);

    /* cap >= wire length was checked, so this cannot fail; checked anyway. */
    const size_t n = pb_cobs_encode(payload, len + PB_FRAME_OVERHEAD, out, cap - 1u);
    if (n == 0u) {
        return 0u;
    }
    out[n] = 0u;
    return n + 1u;
}

void pb_frame_parser_init(pb_frame_parser_t *S)
{
    if (S == NULL) {
        return;
    }
    (void)memset(S, 0, sizeof(*S));
}

static void pb_count(uint32_t *counter)
{
    if (*counter < UINT32_MAX) {
        (*counter)++;
    }
}

/* Check the frame in S->buf[0 .. S->len-1]; count it; true if good. */
static bool pb_frame_parser_finish(pb_frame_parser_t *S, pb_frame_t *out)
{
    uint8_t payload[PB_FRAME_MAX_PAYLOAD];
    size_t n = 0u;
    if (pb_cobs_decode(S->buf, S->len, payload, sizeof(payload), &n) != PB_COBS_OK) {
        pb_count(&S->counters.cobs_error);
        return false;
    }
    if (n < PB_FRAME_MIN_PAYLOAD) {
        pb_count(&S->counters.too_short);
        return false;
    }
    const size_t body = n - 2u; /* msg_id, seq, data */
    const uint16_t want = (uint16_t)((uint16_t)payload[body] |
                                     (uint16_t)((uint16_t)payload[body + 1u] << 8));
    if (pb_crc16_ccitt_false(payload, body) != want) {
        pb_count(&S->counters.bad_crc);
        return false;
    }
    /* n <= PB_FRAME_MAX_PAYLOAD (decode capacity), so len <= 8. */
    out->msg_id = payload[0];
    out->seq = payload[1];
    out->len = (uint8_t)(n - PB_FRAME_OVERHEAD);
    (void)memset(out->data, 0, sizeof(out->data));
    (void)memcpy(out->data, &payload[2], out->len);
    pb_count(&S->counters.frames_ok);
    return true;
}

bool pb_frame_parser_feed(pb_frame_parser_t *S, uint8_t byte, pb_frame_t *out)
{
    if ((S == NULL) || (out == NULL)) {
        return false;
    }
    if (byte != 0u) {
        if (S->discarding) {
            return false;
        }
        if (S->len >= PB_FRAME_MAX_ENCODED) {
            /* Too long to be a frame: drop it and skip to the next 0x00. */
            pb_count(&S->counters.oversized);
            S->discarding = true;
            S->len = 0u;
            return false;
        }
        S->buf[S->len] = byte;
        S->len++;
        return false;
    }
    /* Delimiter: whatever came before it is complete (or nothing). */
    bool good = false;
    if (!S->discarding && (S->len > 0u)) {
        good = pb_frame_parser_finish(S, out);
    }
    S->discarding = false;
    S->len = 0u;
    return good;
}

size_t pb_frame_parser_feed_buf(pb_frame_parser_t *S, const uint8_t *buf,
                                size_t len, pb_frame_t *out, bool *got)
{
    if (got != NULL) {
        *got = false;
    }
    if ((S == NULL) || (out == NULL) || (got == NULL) ||
        ((buf == NULL) && (len > 0u))) {
        return 0u;
    }
    for (size_t i = 0u; i < len; i++) {
        if (pb_frame_parser_feed(S, buf[i], out)) {
            *got = true;
            return i + 1u;
        }
    }
    return len;
}
