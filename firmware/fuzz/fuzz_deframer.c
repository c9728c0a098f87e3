/*
 * fuzz_deframer.c - the serial deframer (codec/pb_serial_frame.c) fed any
 * byte stream in any chunks.
 *
 * Input: byte 0 and 1 seed the chunk sizes (0..31 bytes each, from a
 * xorshift16, so the stream itself is not cut into by control bytes); the
 * rest is the stream. Two parsers read it: one through
 * pb_frame_parser_feed_buf in those chunks, one byte by byte through
 * pb_frame_parser_feed. Properties (pb_serial_frame.h):
 *   - both hand up the same frames and end with the same counters
 *     ("equivalent, byte for byte");
 *   - every non-empty run ended by a 0x00 adds exactly one to exactly one
 *     counter (an oversized run counts once, at its 14th byte);
 *   - a good frame has len <= 8, data[len..7] zero, and encodes back to the
 *     exact bytes of its run (the COBS of 4..12 bytes is unique);
 *   - feed_buf consumes 1..len bytes and reads none past them (ASan).
 */
#include <string.h>

#include "pb_fuzz.h"
#include "pb_serial_frame.h"

static uint16_t xorshift16(uint16_t x)
{
    x = (uint16_t)(x ^ (uint16_t)(x << 7));
    x = (uint16_t)(x ^ (uint16_t)(x >> 9));
    return (uint16_t)(x ^ (uint16_t)(x << 8));
}

static uint32_t counted(const pb_frame_counters_t *c)
{
    return c->frames_ok + c->oversized + c->cobs_error + c->too_short + c->bad_crc;
}

/* The run of bytes since the last 0x00 (or the start), as the reference sees it. */
typedef struct {
    uint8_t bytes[PB_FRAME_MAX_ENCODED];
    size_t len;   /* bytes kept, at most PB_FRAME_MAX_ENCODED */
    size_t total; /* bytes in the run */
} run_t;

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    pb_fuzz_in_t in = {data, size};
    uint16_t seed = (uint16_t)(pb_fuzz_u8(&in) | (uint16_t)(pb_fuzz_u8(&in) << 8));
    const uint8_t *stream = in.p;
    const size_t n = in.n;
    pb_frame_parser_t chunked, bytewise;
    run_t run = {{0}, 0u, 0u};
    uint32_t runs = 0u; /* non-empty runs ended by a 0x00 */
    size_t pos = 0u;

    pb_frame_parser_init(&chunked);
    pb_frame_parser_init(&bytewise);
    if (seed == 0u) {
        seed = 0xACE1u; /* xorshift has no way out of 0 */
    }
    while (pos < n) {
        seed = xorshift16(seed);
        const size_t want = (size_t)(seed % 32u);
        const size_t len = (want < n - pos) ? want : n - pos;
        /* A copy of exactly the chunk on the heap: a read past it is an ASan report. */
        uint8_t *chunk = malloc(len > 0u ? len : 1u);
        PB_FUZZ_CHECK(chunk != NULL);
        if (len > 0u) {
            memcpy(chunk, &stream[pos], len);
        }
        size_t off = 0u;
        do {
            pb_frame_t got_frame;
            bool got = true;
            const size_t used = pb_frame_parser_feed_buf(&chunked, &chunk[off], len - off, &got_frame, &got);
            PB_FUZZ_CHECK(len - off == 0u ? used == 0u : (used >= 1u && used <= len - off));
            /* The byte-by-byte reference over the same bytes. */
            for (size_t i = 0u; i < used; i++) {
                const uint8_t b = chunk[off + i];
                pb_frame_t ref;
                const bool ref_got = pb_frame_parser_feed(&bytewise, b, &ref);
                PB_FUZZ_CHECK(ref_got == (got && i + 1u == used));
                if (b != 0u) {
                    if (run.len < sizeof run.bytes) {
                        run.bytes[run.len++] = b;
                    }
                    run.total++;
                    continue;
                }
                if (run.total > 0u) {
                    runs++;
                }
                if (ref_got) {
                    uint8_t wire[PB_FRAME_MAX_WIRE];
                    PB_FUZZ_CHECK(ref.len <= PB_FRAME_MAX_DATA);
                    for (size_t j = ref.len; j < PB_FRAME_MAX_DATA; j++) {
                        PB_FUZZ_CHECK(ref.data[j] == 0u);
                    }
                    PB_FUZZ_CHECK(memcmp(&ref, &got_frame, sizeof ref) == 0);
                    const size_t w = pb_frame_encode(ref.msg_id, ref.seq, ref.data, ref.len, wire, sizeof wire);
                    PB_FUZZ_CHECK(w == PB_FRAME_WIRE_LEN(ref.len));
                    PB_FUZZ_CHECK(run.total == w - 1u && memcmp(wire, run.bytes, w - 1u) == 0);
                    pb_fuzz_plant(ref.msg_id);
                }
                run.len = 0u;
                run.total = 0u;
            }
            PB_FUZZ_CHECK(memcmp(&chunked.counters, &bytewise.counters, sizeof chunked.counters) == 0);
            off += used;
        } while (off < len);
        free(chunk);
        pos += len; /* a chunk of 0 bytes is a read that brought nothing: fed too */
    }
    /* Each finished run counted once; an oversized run still open was counted at its 14th byte. */
    const uint32_t open_oversized = (run.total > PB_FRAME_MAX_ENCODED) ? 1u : 0u;
    PB_FUZZ_CHECK(counted(&bytewise.counters) == runs + open_oversized);
    return 0;
}
