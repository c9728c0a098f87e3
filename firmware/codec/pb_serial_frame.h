/*
 * pb_serial_frame.h - framing of pipebot messages on the serial link.
 *
 * Wire format (fixed; hil/links/framing.py is the Python twin and must agree):
 *
 *   payload = msg_id  seq  data[0 .. len-1]  crc_lo  crc_hi
 *     msg_id  u8   the message id (the same message set as on CAN)
 *     seq     u8   the sender's sequence number; +1 per frame sent, wraps
 *                  255 -> 0 (each direction has its own counter)
 *     data    0..8 bytes: exactly the data field of the CAN frame for that
 *                  message, so serial and CAN carry the same messages
 *     crc     CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection,
 *                  xorout 0, check 0x29B1) over msg_id, seq and data,
 *                  little-endian (low byte first)
 *   payload is 4..12 bytes
 *
 *   frame = COBS(payload) 0x00
 *     COBS as in pb_cobs.h (Cheshire & Baker); the encoding of 4..12 bytes
 *     is 5..13 bytes with no 0x00, then one 0x00 delimiter. The largest
 *     frame on the wire is 13 + 1 = 14 bytes (PB_FRAME_MAX_WIRE).
 *
 * Example: msg_id 0x21, seq 0x07, data 00 01:
 *   CRC over 21 07 00 01 = 0x508B
 *   payload  21 07 00 01 8B 50
 *   frame    03 21 07 04 01 8B 50 00
 *
 * Receiving: pb_frame_parser_t splits the byte stream at 0x00 and checks
 * each frame; what fails is dropped and counted by reason (see
 * pb_frame_counters_t). Unknown message ids and sequence gaps are the
 * business of the message codec above this layer; pb_seq_gap() helps it.
 *
 * Portable C11, integer-only, no heap, no globals: all state lives in the
 * caller's pb_frame_parser_t.
 */
#ifndef PB_SERIAL_FRAME_H
#define PB_SERIAL_FRAME_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/** Most data bytes in one message (a classic CAN data field). */
#define PB_FRAME_MAX_DATA 8u
/** Payload bytes that are not data: msg_id, seq, two CRC bytes. */
#define PB_FRAME_OVERHEAD 4u
/** Smallest payload: msg_id, seq, CRC (no data). */
#define PB_FRAME_MIN_PAYLOAD PB_FRAME_OVERHEAD
/** Largest payload: msg_id, seq, 8 data bytes, CRC. */
#define PB_FRAME_MAX_PAYLOAD (PB_FRAME_MAX_DATA + PB_FRAME_OVERHEAD)
/** Largest COBS encoding of a payload (one code byte: payload < 254). */
#define PB_FRAME_MAX_ENCODED (PB_FRAME_MAX_PAYLOAD + 1u)
/** Largest frame on the wire: encoding plus the 0x00 delimiter. */
#define PB_FRAME_MAX_WIRE (PB_FRAME_MAX_ENCODED + 1u)
/** Wire length of a frame with `n` data bytes (n <= 8): n + 6. */
#define PB_FRAME_WIRE_LEN(n) ((size_t)(n) + PB_FRAME_OVERHEAD + 2u)

/** One good frame, as the parser hands it up. */
typedef struct {
    uint8_t msg_id;                  /**< message id, not checked here */
    uint8_t seq;                     /**< sender's sequence number */
    uint8_t len;                     /**< number of valid bytes in data, 0..8 */
    uint8_t data[PB_FRAME_MAX_DATA]; /**< data[len..7] are zero */
} pb_frame_t;

/**
 * What the parser has seen, by outcome. Each counter saturates at
 * UINT32_MAX instead of wrapping. Every non-empty run of bytes ended by a
 * 0x00 adds exactly one to exactly one counter; an oversized run is counted
 * when its 14th non-zero byte arrives, and its delimiter then adds nothing.
 */
typedef struct {
    uint32_t frames_ok;  /**< good frames handed up */
    uint32_t oversized;  /**< more than PB_FRAME_MAX_ENCODED bytes before a 0x00 */
    uint32_t cobs_error; /**< the COBS encoding was invalid (truncated block) */
    uint32_t too_short;  /**< payload shorter than PB_FRAME_MIN_PAYLOAD */
    uint32_t bad_crc;    /**< the CRC did not match */
} pb_frame_counters_t;

/**
 * Streaming frame parser: one instance per link, passed first as S.
 * Treat the fields as private except `counters`, which may be read (and
 * reset by assigning zeros) at any time between calls.
 */
typedef struct {
    uint8_t buf[PB_FRAME_MAX_ENCODED]; /**< encoded bytes since the last 0x00 */
    uint8_t len;                       /**< bytes in buf, 0..PB_FRAME_MAX_ENCODED */
    bool discarding;                   /**< oversized: skip to the next 0x00 */
    pb_frame_counters_t counters;
} pb_frame_parser_t;

/**
 * Encode one message as a complete frame (COBS payload + 0x00) into
 * out[0 .. cap-1].
 *
 * Returns the number of bytes written, PB_FRAME_WIRE_LEN(len) (6..14), or 0
 * if the frame was not written: len > PB_FRAME_MAX_DATA, cap too small, or
 * bad pointers. A buffer of PB_FRAME_MAX_WIRE bytes always suffices.
 *
 * Bounds: reads data[0 .. len-1], writes only out[0 .. cap-1]; on 0, out
 * is left unchanged.
 * Bad input: `out == NULL`, or `data == NULL` with len > 0, returns 0.
 */
size_t pb_frame_encode(uint8_t msg_id, uint8_t seq, const uint8_t *data,
                       size_t len, uint8_t *out, size_t cap);

/**
 * Put a parser in its start state: empty buffer, all counters zero.
 * The first bytes fed are taken as the start of a frame; if the link was
 * joined mid-frame, that partial frame is dropped and counted like any
 * other malformed one. `S == NULL` does nothing.
 */
void pb_frame_parser_init(pb_frame_parser_t *S);

/**
 * Feed one received byte.
 *
 * Returns true when `byte` is the 0x00 that ends a good frame; then *out
 * holds it (msg_id, seq, len, data; data[len..7] zeroed). Otherwise returns
 * false and *out is not touched.
 *
 * Bad input never crashes or overruns: any byte sequence is valid input.
 *   - a 0x00 with nothing before it (empty frame, e.g. 00 00) is ignored,
 *     uncounted, so a sender may use extra 0x00 to resynchronize;
 *   - a 14th non-zero byte before a 0x00 counts `oversized`, and all bytes
 *     up to and including the next 0x00 are discarded;
 *   - at a 0x00, an invalid COBS encoding counts `cobs_error`, a payload
 *     of fewer than 4 bytes counts `too_short`, a CRC mismatch counts
 *     `bad_crc`, in that order of checking; each drops the frame;
 *   - the parser is back in sync after any 0x00.
 * `S == NULL` or `out == NULL` returns false and changes nothing.
 * Cost: O(1) per byte, O(13) at a delimiter (decode + CRC).
 */
bool pb_frame_parser_feed(pb_frame_parser_t *S, uint8_t byte, pb_frame_t *out);

/**
 * Feed bytes buf[0 .. len-1] until one good frame completes.
 *
 * Returns the number of bytes consumed (1..len, or 0 if len == 0) and sets
 * *got to whether the last consumed byte completed a good frame, which is
 * then in *out. Call again with buf + consumed, len - consumed until all are
 * consumed. Equivalent, byte for byte, to pb_frame_parser_feed() in a loop.
 *
 * Bounds: reads only buf[0 .. len-1].
 * Bad input: `S`, `out` or `got` NULL, or `buf` NULL with len > 0, returns 0
 * (with *got = false when `got` is not NULL) and changes nothing.
 */
size_t pb_frame_parser_feed_buf(pb_frame_parser_t *S, const uint8_t *buf,
                                size_t len, pb_frame_t *out, bool *got);

/**
 * Number of frames missed between two received sequence numbers: the u8
 * modular difference (now - prev) minus 1.
 *
 * 0 for consecutive frames (prev 7 -> now 8, or 255 -> 0), k for k frames
 * lost in between (up to 254). A repeated number (now == prev) gives 255:
 * from the numbers alone, a duplicate is indistinguishable from 255 losses,
 * so the caller decides. The firmware's ports drop a repeat (now == prev:
 * a link that delivers one frame twice) and count it as a duplicate, count
 * 1..127 as lost, and take >= 128 (other than 255) as a reorder or a
 * restarted sender, not counted.
 * Total function: defined for all inputs.
 */
static inline uint8_t pb_seq_gap(uint8_t prev, uint8_t now)
{
    return (uint8_t)((uint8_t)(now - prev) - 1u);
}

#ifdef __cplusplus
}
#endif

#endif /* PB_SERIAL_FRAME_H */
