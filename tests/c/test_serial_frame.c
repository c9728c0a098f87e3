/*
 * test_serial_frame.c - unit tests of firmware/codec: CRC-16/CCITT-FALSE,
 * COBS and the serial frame encoder/parser. One function per behaviour.
 * Built and run by tests/test_serial_frame_c.py (gcc and clang, strict flags).
 */
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "pb_cobs.h"
#include "pb_crc16.h"
#include "pb_serial_frame.h"
#include "pb_test.h"

#define GUARD 0xA5u

/* Deterministic xorshift32, so a failure reproduces. */
static uint32_t rng_next(uint32_t *state)
{
    uint32_t x = *state;
    x ^= x << 13;
    x ^= x >> 17;
    x ^= x << 5;
    *state = x;
    return x;
}

static uint8_t rng_byte(uint32_t *state)
{
    return (uint8_t)(rng_next(state) >> 24);
}

static bool all_guard(const uint8_t *buf, size_t from, size_t to)
{
    for (size_t i = from; i < to; i++) {
        if (buf[i] != GUARD) {
            return false;
        }
    }
    return true;
}

/* Feed a whole buffer byte by byte; collect up to max frames (the rest of
 * frames[0 .. max-1] is zeroed). Returns how many good frames completed. */
static size_t feed_all(pb_frame_parser_t *S, const uint8_t *buf, size_t len,
                       pb_frame_t *frames, size_t max)
{
    size_t n = 0u;
    memset(frames, 0, max * sizeof(*frames));
    for (size_t i = 0u; i < len; i++) {
        pb_frame_t f;
        if (pb_frame_parser_feed(S, buf[i], &f)) {
            if (n < max) {
                frames[n] = f;
            }
            n++;
        }
    }
    return n;
}

static uint32_t total_drops(const pb_frame_counters_t *c)
{
    return c->oversized + c->cobs_error + c->too_short + c->bad_crc;
}

/* COBS-encode an arbitrary payload as a delimited frame (for malformed cases). */
static size_t raw_frame(const uint8_t *payload, size_t len, uint8_t *out, size_t cap)
{
    const size_t n = pb_cobs_encode(payload, len, out, cap - 1u);
    out[n] = 0u;
    return n + 1u;
}

/* ---- CRC-16/CCITT-FALSE ------------------------------------------------ */

static void crc16_ccitt_false_catalogue_check_value(void)
{
    const uint8_t check[] = "123456789";
    PB_CHECK_EQ(pb_crc16_ccitt_false(check, 9u), 0x29B1u);
}

static void crc16_of_no_bytes_is_init(void)
{
    const uint8_t x = 0x42u;
    PB_CHECK_EQ(pb_crc16_ccitt_false(&x, 0u), 0xFFFFu);
    PB_CHECK_EQ(pb_crc16_ccitt_false(NULL, 5u), 0xFFFFu);
    PB_CHECK_EQ(pb_crc16_ccitt_false_update(0x1234u, NULL, 3u), 0x1234u);
}

static void crc16_known_vectors(void)
{
    /* Independent values (CRC catalogue / binascii.crc_hqx(x, 0xFFFF)). */
    const uint8_t zero = 0x00u;
    const uint8_t a = 'A';
    const uint8_t w[] = {0x21u, 0x07u, 0x00u, 0x01u};
    PB_CHECK_EQ(pb_crc16_ccitt_false(&zero, 1u), 0xE1F0u);
    PB_CHECK_EQ(pb_crc16_ccitt_false(&a, 1u), 0xB915u);
    PB_CHECK_EQ(pb_crc16_ccitt_false(w, sizeof(w)), 0x508Bu);
}

static void crc16_incremental_equals_one_shot_at_every_split(void)
{
    const uint8_t check[] = "123456789";
    for (size_t split = 0u; split <= 9u; split++) {
        uint16_t crc = PB_CRC16_CCITT_FALSE_INIT;
        crc = pb_crc16_ccitt_false_update(crc, check, split);
        crc = pb_crc16_ccitt_false_update(crc, &check[split], 9u - split);
        PB_CHECK_EQ(crc, 0x29B1u);
    }
}

/* ---- COBS --------------------------------------------------------------- */

static bool cobs_encodes_to(const uint8_t *src, size_t len, const uint8_t *want,
                            size_t want_len)
{
    uint8_t out[300];
    const size_t n = pb_cobs_encode(src, len, out, sizeof(out));
    return (n == want_len) && (memcmp(out, want, n) == 0);
}

static void cobs_encodes_reference_vectors(void)
{
    /* The examples of the COBS literature (Wikipedia's table). */
    const uint8_t z1[] = {0x00};
    const uint8_t z1e[] = {0x01, 0x01};
    const uint8_t z2[] = {0x00, 0x00};
    const uint8_t z2e[] = {0x01, 0x01, 0x01};
    const uint8_t m[] = {0x00, 0x11, 0x00};
    const uint8_t me[] = {0x01, 0x02, 0x11, 0x01};
    const uint8_t a[] = {0x11, 0x22, 0x00, 0x33};
    const uint8_t ae[] = {0x03, 0x11, 0x22, 0x02, 0x33};
    const uint8_t b[] = {0x11, 0x22, 0x33, 0x44};
    const uint8_t be[] = {0x05, 0x11, 0x22, 0x33, 0x44};
    const uint8_t c[] = {0x11, 0x00, 0x00, 0x00};
    const uint8_t ce[] = {0x02, 0x11, 0x01, 0x01, 0x01};
    const uint8_t empty_e[] = {0x01};
    PB_CHECK(cobs_encodes_to(NULL, 0u, empty_e, 1u));
    PB_CHECK(cobs_encodes_to(z1, sizeof(z1), z1e, sizeof(z1e)));
    PB_CHECK(cobs_encodes_to(z2, sizeof(z2), z2e, sizeof(z2e)));
    PB_CHECK(cobs_encodes_to(m, sizeof(m), me, sizeof(me)));
    PB_CHECK(cobs_encodes_to(a, sizeof(a), ae, sizeof(ae)));
    PB_CHECK(cobs_encodes_to(b, sizeof(b), be, sizeof(be)));
    PB_CHECK(cobs_encodes_to(c, sizeof(c), ce, sizeof(ce)));

    /* 01..FE (254 non-zero) -> FF 01..FE: a full block, no trailing block. */
    uint8_t src[256];
    uint8_t want[258];
    for (size_t i = 0u; i < 254u; i++) {
        src[i] = (uint8_t)(i + 1u);
        want[i + 1u] = (uint8_t)(i + 1u);
    }
    want[0] = 0xFFu;
    PB_CHECK(cobs_encodes_to(src, 254u, want, 255u));
    /* 01..FF (255 non-zero) -> FF 01..FE 02 FF. */
    src[254] = 0xFFu;
    want[255] = 0x02u;
    want[256] = 0xFFu;
    PB_CHECK(cobs_encodes_to(src, 255u, want, 257u));
    /* 00 01..FE (255 bytes) -> 01 FF 01..FE. */
    uint8_t src2[255];
    uint8_t want2[256];
    src2[0] = 0x00u;
    want2[0] = 0x01u;
    want2[1] = 0xFFu;
    for (size_t i = 0u; i < 254u; i++) {
        src2[i + 1u] = (uint8_t)(i + 1u);
        want2[i + 2u] = (uint8_t)(i + 1u);
    }
    PB_CHECK(cobs_encodes_to(src2, 255u, want2, 256u));
}

/* Fill src with pattern p (0..7) of length len. */
static void fill_pattern(uint8_t *src, size_t len, unsigned p, uint32_t *rng)
{
    for (size_t i = 0u; i < len; i++) {
        switch (p) {
        case 0u: src[i] = 0x00u; break;                                /* all zero */
        case 1u: src[i] = (uint8_t)((i % 255u) + 1u); break;           /* no zero */
        case 2u: src[i] = ((i % 2u) == 0u) ? 0x00u : 0x5Au; break;     /* alternate */
        case 3u: src[i] = (uint8_t)(((i % 254u) == 253u) ? 0x00u : 0x01u); break; /* 0 at block edge */
        case 4u: src[i] = ((i % 255u) == 254u) ? 0x00u : 0xFFu; break; /* 0 after full */
        case 5u: src[i] = (i + 1u == len) ? 0x00u : 0x77u; break;      /* trailing zero */
        case 6u: src[i] = (i == 0u) ? 0x00u : 0x33u; break;            /* leading zero */
        default: {                                                     /* random, zero-rich */
            const uint8_t r = rng_byte(rng);
            src[i] = (r < 64u) ? 0x00u : r;
            break;
        }
        }
    }
}

static void cobs_round_trips_all_lengths_and_zero_patterns(void)
{
    enum { MAXLEN = 700 };
    static uint8_t src[MAXLEN];
    static uint8_t enc[PB_COBS_MAX_ENCODED_LEN(MAXLEN) + 4u];
    static uint8_t dec[MAXLEN + 4u];
    uint32_t rng = 12345u;
    for (unsigned p = 0u; p < 8u; p++) {
        for (size_t len = 0u; len <= (size_t)MAXLEN; len++) {
            fill_pattern(src, len, p, &rng);
            const size_t bound = PB_COBS_MAX_ENCODED_LEN(len);
            memset(enc, GUARD, sizeof(enc));
            const size_t n = pb_cobs_encode(src, len, enc, bound);
            PB_CHECK(n >= 1u && n <= bound);
            PB_CHECK(all_guard(enc, bound, sizeof(enc)));
            PB_CHECK(memchr(enc, 0, n) == NULL);
            /* The exact length is enough; one byte less is refused. */
            PB_CHECK_EQ(pb_cobs_encode(src, len, enc, n), n);
            PB_CHECK_EQ(pb_cobs_encode(src, len, enc, n - 1u), 0u);
            size_t m = 9999u;
            memset(dec, GUARD, sizeof(dec));
            PB_CHECK_EQ(pb_cobs_decode(enc, n, dec, len, &m), PB_COBS_OK);
            PB_CHECK_EQ(m, len);
            PB_CHECK(memcmp(dec, src, len) == 0);
            PB_CHECK(all_guard(dec, len, sizeof(dec)));
            if (n != len + 1u && len < 254u) {
                PB_CHECK(false); /* below 254 bytes the overhead is exactly 1 */
            }
        }
    }
}

static void cobs_encode_refuses_small_buffer_without_writing_past_it(void)
{
    const uint8_t src[] = {0x11, 0x00, 0x22, 0x00, 0x00, 0x33};
    uint8_t out[16];
    for (size_t cap = 0u; cap < 7u; cap++) {
        memset(out, GUARD, sizeof(out));
        PB_CHECK_EQ(pb_cobs_encode(src, sizeof(src), out, cap), 0u);
        PB_CHECK(all_guard(out, cap, sizeof(out)));
    }
    PB_CHECK_EQ(pb_cobs_encode(src, sizeof(src), out, 7u), 7u);
    PB_CHECK_EQ(pb_cobs_encode(src, sizeof(src), NULL, 7u), 0u);
    PB_CHECK_EQ(pb_cobs_encode(NULL, 1u, out, 7u), 0u);
}

static void cobs_decode_reports_zero_byte(void)
{
    const uint8_t code_zero[] = {0x00, 0x11};
    const uint8_t data_zero[] = {0x03, 0x11, 0x00};
    uint8_t out[8];
    size_t n = 77u;
    PB_CHECK_EQ(pb_cobs_decode(code_zero, sizeof(code_zero), out, sizeof(out), &n),
                PB_COBS_ERR_ZERO_BYTE);
    PB_CHECK_EQ(n, 0u);
    PB_CHECK_EQ(pb_cobs_decode(data_zero, sizeof(data_zero), out, sizeof(out), &n),
                PB_COBS_ERR_ZERO_BYTE);
}

static void cobs_decode_reports_truncated_block(void)
{
    const uint8_t trunc[] = {0x05, 0x11, 0x22};
    const uint8_t trunc2[] = {0x02, 0x11, 0x04, 0x22};
    uint8_t out[8];
    size_t n = 77u;
    PB_CHECK_EQ(pb_cobs_decode(trunc, sizeof(trunc), out, sizeof(out), &n),
                PB_COBS_ERR_TRUNCATED);
    PB_CHECK_EQ(n, 0u);
    PB_CHECK_EQ(pb_cobs_decode(trunc2, sizeof(trunc2), out, sizeof(out), &n),
                PB_COBS_ERR_TRUNCATED);
    const uint8_t lone[] = {0x02};
    PB_CHECK_EQ(pb_cobs_decode(lone, 1u, out, sizeof(out), &n), PB_COBS_ERR_TRUNCATED);
}

static void cobs_decode_reports_overrun_without_writing_past_cap(void)
{
    const uint8_t enc[] = {0x03, 0x11, 0x22, 0x02, 0x33}; /* 11 22 00 33 */
    uint8_t out[8];
    size_t n = 0u;
    for (size_t cap = 0u; cap < 4u; cap++) {
        memset(out, GUARD, sizeof(out));
        PB_CHECK_EQ(pb_cobs_decode(enc, sizeof(enc), out, cap, &n), PB_COBS_ERR_OVERRUN);
        PB_CHECK_EQ(n, 0u);
        PB_CHECK(all_guard(out, cap, sizeof(out)));
    }
    PB_CHECK_EQ(pb_cobs_decode(enc, sizeof(enc), out, 4u, &n), PB_COBS_OK);
    PB_CHECK_EQ(n, 4u);
}

static void cobs_decode_rejects_null_arguments(void)
{
    const uint8_t enc[] = {0x01};
    uint8_t out[2];
    size_t n = 5u;
    PB_CHECK_EQ(pb_cobs_decode(enc, 1u, out, 2u, NULL), PB_COBS_ERR_ARG);
    PB_CHECK_EQ(pb_cobs_decode(NULL, 1u, out, 2u, &n), PB_COBS_ERR_ARG);
    PB_CHECK_EQ(pb_cobs_decode(enc, 1u, NULL, 2u, &n), PB_COBS_ERR_ARG);
    /* No output needed: an empty block decodes into a zero-size buffer. */
    PB_CHECK_EQ(pb_cobs_decode(enc, 1u, NULL, 0u, &n), PB_COBS_OK);
    PB_CHECK_EQ(n, 0u);
    PB_CHECK_EQ(pb_cobs_decode(NULL, 0u, NULL, 0u, &n), PB_COBS_OK);
}

/* ---- frame encoder ------------------------------------------------------ */

static void frame_encode_matches_worked_example(void)
{
    /* The example in pb_serial_frame.h, also checked from Python. */
    const uint8_t data[] = {0x00, 0x01};
    const uint8_t want[] = {0x03, 0x21, 0x07, 0x04, 0x01, 0x8B, 0x50, 0x00};
    uint8_t out[PB_FRAME_MAX_WIRE];
    const size_t n = pb_frame_encode(0x21u, 0x07u, data, sizeof(data), out, sizeof(out));
    PB_CHECK_EQ(n, sizeof(want));
    PB_CHECK(memcmp(out, want, sizeof(want)) == 0);
}

static void frame_encode_length_is_data_plus_six_and_ends_in_one_zero(void)
{
    uint8_t data[PB_FRAME_MAX_DATA];
    uint8_t out[PB_FRAME_MAX_WIRE + 4u];
    uint32_t rng = 99u;
    for (size_t len = 0u; len <= PB_FRAME_MAX_DATA; len++) {
        for (unsigned rep = 0u; rep < 50u; rep++) {
            for (size_t i = 0u; i < len; i++) {
                data[i] = rng_byte(&rng);
            }
            memset(out, GUARD, sizeof(out));
            const size_t n = pb_frame_encode(rng_byte(&rng), rng_byte(&rng), data, len,
                                             out, PB_FRAME_WIRE_LEN(len));
            PB_CHECK_EQ(n, len + 6u);
            PB_CHECK(n <= PB_FRAME_MAX_WIRE);
            PB_CHECK_EQ(out[n - 1u], 0u);
            PB_CHECK(memchr(out, 0, n - 1u) == NULL);
            PB_CHECK(all_guard(out, n, sizeof(out)));
        }
    }
}

static void frame_encode_refuses_too_much_data_small_buffer_and_null(void)
{
    uint8_t data[PB_FRAME_MAX_DATA + 1u] = {1, 2, 3, 4, 5, 6, 7, 8, 9};
    uint8_t out[32];
    memset(out, GUARD, sizeof(out));
    PB_CHECK_EQ(pb_frame_encode(1u, 2u, data, 9u, out, sizeof(out)), 0u);
    PB_CHECK_EQ(pb_frame_encode(1u, 2u, data, 3u, out, PB_FRAME_WIRE_LEN(3u) - 1u), 0u);
    PB_CHECK(all_guard(out, 0u, sizeof(out)));
    PB_CHECK_EQ(pb_frame_encode(1u, 2u, NULL, 3u, out, sizeof(out)), 0u);
    PB_CHECK_EQ(pb_frame_encode(1u, 2u, data, 3u, NULL, sizeof(out)), 0u);
    PB_CHECK_EQ(pb_frame_encode(1u, 2u, NULL, 0u, out, sizeof(out)), 6u);
}

/* ---- frame parser ------------------------------------------------------- */

static void parser_accepts_every_encoded_frame(void)
{
    pb_frame_parser_t S;
    pb_frame_parser_init(&S);
    uint8_t data[PB_FRAME_MAX_DATA];
    uint8_t wire[PB_FRAME_MAX_WIRE];
    uint32_t rng = 7u;
    uint32_t sent = 0u;
    /* Edge ids and seqs (0x00 and 0xFF need COBS), random data. */
    const uint8_t ids[] = {0x00u, 0x01u, 0x7Fu, 0xFFu};
    for (size_t len = 0u; len <= PB_FRAME_MAX_DATA; len++) {
        for (size_t k = 0u; k < sizeof(ids); k++) {
            for (unsigned rep = 0u; rep < 20u; rep++) {
                for (size_t i = 0u; i < len; i++) {
                    data[i] = (rep % 3u == 0u) ? 0x00u : rng_byte(&rng);
                }
                const uint8_t seq = (uint8_t)(rep * 13u + (unsigned)k);
                const size_t n = pb_frame_encode(ids[k], seq, data, len, wire, sizeof(wire));
                pb_frame_t f;
                memset(&f, GUARD, sizeof(f));
                const size_t got = feed_all(&S, wire, n, &f, 1u);
                sent++;
                PB_CHECK_EQ(got, 1u);
                PB_CHECK_EQ(f.msg_id, ids[k]);
                PB_CHECK_EQ(f.seq, seq);
                PB_CHECK_EQ(f.len, len);
                PB_CHECK(memcmp(f.data, data, len) == 0);
                for (size_t i = len; i < PB_FRAME_MAX_DATA; i++) {
                    PB_CHECK_EQ(f.data[i], 0u);
                }
            }
        }
    }
    PB_CHECK_EQ(S.counters.frames_ok, sent);
    PB_CHECK_EQ(total_drops(&S.counters), 0u);
}

static void parser_drops_bad_crc_and_counts_it(void)
{
    /* Every single-bit error in msg_id, seq, data or CRC (re-encoded so COBS
     * stays valid) must be caught by the CRC alone. */
    const uint8_t good[] = {0x21, 0x07, 0x00, 0x01, 0x8B, 0x50};
    pb_frame_parser_t S;
    pb_frame_parser_init(&S);
    uint32_t flips = 0u;
    for (size_t byte = 0u; byte < sizeof(good); byte++) {
        for (unsigned bit = 0u; bit < 8u; bit++) {
            uint8_t bad[sizeof(good)];
            uint8_t wire[16];
            memcpy(bad, good, sizeof(good));
            bad[byte] = (uint8_t)(bad[byte] ^ (1u << bit));
            const size_t n = raw_frame(bad, sizeof(bad), wire, sizeof(wire));
            pb_frame_t f;
            PB_CHECK_EQ(feed_all(&S, wire, n, &f, 1u), 0u);
            flips++;
        }
    }
    PB_CHECK_EQ(S.counters.bad_crc, flips);
    PB_CHECK_EQ(S.counters.frames_ok, 0u);
    PB_CHECK_EQ(total_drops(&S.counters), flips);
    /* And the unflipped payload still passes (the test is not vacuous). */
    uint8_t wire[16];
    const size_t n = raw_frame(good, sizeof(good), wire, sizeof(wire));
    pb_frame_t f;
    PB_CHECK_EQ(feed_all(&S, wire, n, &f, 1u), 1u);
}

static void parser_drops_truncated_frame(void)
{
    const uint8_t data[] = {0x11, 0x22, 0x33};
    uint8_t wire[PB_FRAME_MAX_WIRE];
    const size_t n = pb_frame_encode(0x05u, 0x01u, data, sizeof(data), wire, sizeof(wire));
    /* No zero in the payload: a single COBS block, so losing any tail byte
     * leaves a code byte that points past the end. */
    PB_CHECK_EQ(wire[0], n - 1u);
    pb_frame_parser_t S;
    pb_frame_parser_init(&S);
    pb_frame_t f;
    for (size_t keep = 1u; keep < n - 1u; keep++) {
        PB_CHECK_EQ(feed_all(&S, wire, keep, &f, 1u), 0u);
        PB_CHECK(!pb_frame_parser_feed(&S, 0x00u, &f));
    }
    PB_CHECK_EQ(S.counters.cobs_error, n - 2u);
    PB_CHECK_EQ(total_drops(&S.counters), n - 2u);
    /* The next whole frame is received. */
    PB_CHECK_EQ(feed_all(&S, wire, n, &f, 1u), 1u);
    PB_CHECK_EQ(f.msg_id, 0x05u);
}

static void parser_drops_too_short_payload(void)
{
    const uint8_t p[] = {0x21, 0x07, 0x8B};
    pb_frame_parser_t S;
    pb_frame_parser_init(&S);
    for (size_t len = 0u; len < PB_FRAME_MIN_PAYLOAD; len++) {
        uint8_t wire[8];
        const size_t n = raw_frame(p, len, wire, sizeof(wire));
        pb_frame_t f;
        PB_CHECK_EQ(feed_all(&S, wire, n, &f, 1u), 0u);
    }
    /* "01 00" is a frame whose payload is empty, not an empty frame. */
    PB_CHECK_EQ(S.counters.too_short, PB_FRAME_MIN_PAYLOAD);
    PB_CHECK_EQ(total_drops(&S.counters), PB_FRAME_MIN_PAYLOAD);
}

static void parser_drops_oversized_frame_and_resyncs(void)
{
    pb_frame_parser_t S;
    pb_frame_parser_init(&S);
    uint8_t junk[100];
    memset(junk, 0x42, sizeof(junk));
    pb_frame_t f;
    PB_CHECK_EQ(feed_all(&S, junk, sizeof(junk), &f, 1u), 0u);
    PB_CHECK_EQ(S.counters.oversized, 1u); /* counted once per run, not per byte */
    /* A good frame's bytes before the 0x00 that ends the run are still junk. */
    uint8_t wire[PB_FRAME_MAX_WIRE];
    const uint8_t d[] = {9};
    const size_t n = pb_frame_encode(0x30u, 0x02u, d, 1u, wire, sizeof(wire));
    PB_CHECK_EQ(feed_all(&S, wire, n, &f, 1u), 0u);
    PB_CHECK_EQ(S.counters.oversized, 1u);
    PB_CHECK_EQ(total_drops(&S.counters), 1u);
    /* After that 0x00 the parser is in sync again. */
    PB_CHECK_EQ(feed_all(&S, wire, n, &f, 1u), 1u);
    PB_CHECK_EQ(f.msg_id, 0x30u);
    PB_CHECK_EQ(f.data[0], 9u);
}

static void parser_oversize_limit_is_max_encoded_length(void)
{
    pb_frame_parser_t S;
    pb_frame_parser_init(&S);
    uint8_t run[PB_FRAME_MAX_ENCODED + 2u];
    memset(run, 0x42, sizeof(run));
    pb_frame_t f;
    /* 13 non-zero bytes are a candidate frame (here a bad COBS block)... */
    run[PB_FRAME_MAX_ENCODED] = 0x00u;
    PB_CHECK_EQ(feed_all(&S, run, PB_FRAME_MAX_ENCODED + 1u, &f, 1u), 0u);
    PB_CHECK_EQ(S.counters.oversized, 0u);
    PB_CHECK_EQ(S.counters.cobs_error, 1u);
    /* ...14 are oversized. */
    run[PB_FRAME_MAX_ENCODED] = 0x42u;
    run[PB_FRAME_MAX_ENCODED + 1u] = 0x00u;
    PB_CHECK_EQ(feed_all(&S, run, PB_FRAME_MAX_ENCODED + 2u, &f, 1u), 0u);
    PB_CHECK_EQ(S.counters.oversized, 1u);
    PB_CHECK_EQ(S.counters.cobs_error, 1u);
    /* The largest legal frame (8 data bytes) is exactly 13 + 1 and passes. */
    uint8_t data[PB_FRAME_MAX_DATA];
    memset(data, 0xEE, sizeof(data));
    uint8_t wire[PB_FRAME_MAX_WIRE];
    PB_CHECK_EQ(pb_frame_encode(1u, 2u, data, sizeof(data), wire, sizeof(wire)),
                PB_FRAME_MAX_WIRE);
    PB_CHECK_EQ(feed_all(&S, wire, sizeof(wire), &f, 1u), 1u);
}

static void parser_resyncs_after_garbage_between_frames(void)
{
    uint8_t stream[256];
    size_t len = 0u;
    uint32_t rng = 2024u;
    const uint8_t d[] = {0xDE, 0xAD, 0x00, 0xBE};
    for (uint8_t seq = 0u; seq < 6u; seq++) {
        len += pb_frame_encode(0x40u, seq, d, sizeof(d), &stream[len], sizeof(stream) - len);
        /* Garbage of 1..20 non-zero bytes, ended by a 0x00 (any line noise is
         * ended by the next frame's delimiter at the latest). */
        const size_t g = 1u + (rng_next(&rng) % 20u);
        for (size_t i = 0u; i < g; i++) {
            stream[len++] = (uint8_t)(rng_byte(&rng) | 1u);
        }
        stream[len++] = 0x00u;
    }
    pb_frame_parser_t S;
    pb_frame_parser_init(&S);
    pb_frame_t f[8];
    PB_CHECK_EQ(feed_all(&S, stream, len, f, 8u), 6u);
    for (uint8_t seq = 0u; seq < 6u; seq++) {
        PB_CHECK_EQ(f[seq].seq, seq);
        PB_CHECK(memcmp(f[seq].data, d, sizeof(d)) == 0);
    }
    PB_CHECK_EQ(S.counters.frames_ok, 6u);
    PB_CHECK_EQ(total_drops(&S.counters), 6u); /* one per garbage run */
}

static void parser_drops_partial_frame_when_joining_mid_stream(void)
{
    const uint8_t d[] = {1, 2, 3, 4, 5};
    uint8_t wire[PB_FRAME_MAX_WIRE];
    const size_t n = pb_frame_encode(0x11u, 0x22u, d, sizeof(d), wire, sizeof(wire));
    pb_frame_parser_t S;
    pb_frame_parser_init(&S);
    pb_frame_t f;
    PB_CHECK_EQ(feed_all(&S, &wire[3], n - 3u, &f, 1u), 0u); /* tail only */
    PB_CHECK_EQ(total_drops(&S.counters), 1u);
    PB_CHECK_EQ(feed_all(&S, wire, n, &f, 1u), 1u);
    PB_CHECK_EQ(f.seq, 0x22u);
}

static void parser_ignores_empty_frames(void)
{
    uint8_t stream[32];
    size_t len = 0u;
    stream[len++] = 0x00u;
    stream[len++] = 0x00u;
    stream[len++] = 0x00u;
    const uint8_t d[] = {0x55};
    len += pb_frame_encode(0x01u, 0x02u, d, 1u, &stream[len], sizeof(stream) - len);
    stream[len++] = 0x00u;
    stream[len++] = 0x00u;
    pb_frame_parser_t S;
    pb_frame_parser_init(&S);
    pb_frame_t f;
    PB_CHECK_EQ(feed_all(&S, stream, len, &f, 1u), 1u);
    PB_CHECK_EQ(f.data[0], 0x55u);
    PB_CHECK_EQ(S.counters.frames_ok, 1u);
    PB_CHECK_EQ(total_drops(&S.counters), 0u);
}

static void parser_feed_buf_equals_bytewise_feed(void)
{
    /* A mixed stream: good frames, junk, empties, an oversized run. */
    uint8_t stream[400];
    size_t len = 0u;
    uint32_t rng = 555u;
    while (len + 40u < sizeof(stream)) {
        const uint32_t r = rng_next(&rng) % 4u;
        if (r < 2u) {
            uint8_t d[PB_FRAME_MAX_DATA];
            const size_t dl = rng_next(&rng) % 9u;
            for (size_t i = 0u; i < dl; i++) {
                d[i] = rng_byte(&rng);
            }
            len += pb_frame_encode(rng_byte(&rng), rng_byte(&rng), d, dl, &stream[len],
                                   sizeof(stream) - len);
        } else {
            const size_t g = rng_next(&rng) % 30u;
            for (size_t i = 0u; i < g; i++) {
                stream[len++] = rng_byte(&rng);
            }
        }
    }
    pb_frame_parser_t A;
    pb_frame_parser_t B;
    pb_frame_parser_init(&A);
    pb_frame_parser_init(&B);
    pb_frame_t fa[64];
    const size_t na = feed_all(&A, stream, len, fa, 64u);
    size_t nb = 0u;
    size_t pos = 0u;
    while (pos < len) {
        pb_frame_t f;
        bool got = false;
        const size_t used = pb_frame_parser_feed_buf(&B, &stream[pos], len - pos, &f, &got);
        PB_CHECK(used >= 1u);
        if (used == 0u) {
            break;
        }
        pos += used;
        if (got) {
            PB_CHECK(nb < na && memcmp(&f, &fa[nb], sizeof(f)) == 0);
            nb++;
            PB_CHECK(stream[pos - 1u] == 0x00u); /* stops right after the delimiter */
        }
    }
    PB_CHECK(na > 3u);
    PB_CHECK_EQ(nb, na);
    PB_CHECK(memcmp(&A.counters, &B.counters, sizeof(A.counters)) == 0);
    PB_CHECK_EQ(A.len, B.len);
}

static void parser_survives_random_bytes_and_counts_every_run_once(void)
{
    /* One million random bytes, zero-rich so that runs of every length occur.
     * Each non-empty run before a 0x00 must land in exactly one counter. */
    pb_frame_parser_t S;
    pb_frame_parser_init(&S);
    uint32_t rng = 1u;
    uint32_t runs = 0u;
    size_t run_len = 0u;
    for (uint32_t i = 0u; i < 1000000u; i++) {
        const uint8_t r = rng_byte(&rng);
        const uint8_t b = (r < 20u) ? 0x00u : (uint8_t)rng_byte(&rng);
        pb_frame_t f;
        (void)pb_frame_parser_feed(&S, b, &f);
        if (b == 0x00u) {
            if (run_len > 0u) {
                runs++;
            }
            run_len = 0u;
        } else {
            run_len++;
        }
        PB_CHECK(S.len <= PB_FRAME_MAX_ENCODED);
    }
    PB_CHECK_EQ(S.counters.frames_ok + total_drops(&S.counters), runs);
    PB_CHECK(S.counters.oversized > 0u);
    PB_CHECK(S.counters.cobs_error > 0u);
    PB_CHECK(S.counters.too_short > 0u);
    PB_CHECK(S.counters.bad_crc > 0u);
}

static void parser_counters_saturate_instead_of_wrapping(void)
{
    pb_frame_parser_t S;
    pb_frame_parser_init(&S);
    S.counters.too_short = UINT32_MAX;
    const uint8_t wire[] = {0x01, 0x00};
    pb_frame_t f;
    PB_CHECK_EQ(feed_all(&S, wire, sizeof(wire), &f, 1u), 0u);
    PB_CHECK_EQ(S.counters.too_short, UINT32_MAX);
}

static void parser_rejects_null_arguments(void)
{
    pb_frame_parser_t S;
    pb_frame_parser_init(&S);
    pb_frame_parser_init(NULL);
    pb_frame_t f;
    bool got = true;
    const uint8_t b[] = {0x01, 0x00};
    PB_CHECK(!pb_frame_parser_feed(NULL, 0x00u, &f));
    PB_CHECK(!pb_frame_parser_feed(&S, 0x01u, NULL));
    PB_CHECK_EQ(S.len, 0u); /* the byte with no output was not taken */
    PB_CHECK_EQ(pb_frame_parser_feed_buf(&S, NULL, 3u, &f, &got), 0u);
    PB_CHECK(!got);
    got = true;
    PB_CHECK_EQ(pb_frame_parser_feed_buf(&S, b, 2u, NULL, &got), 0u);
    PB_CHECK(!got);
    PB_CHECK_EQ(pb_frame_parser_feed_buf(&S, b, 2u, &f, NULL), 0u);
    PB_CHECK_EQ(pb_frame_parser_feed_buf(&S, b, 0u, &f, &got), 0u);
    PB_CHECK_EQ(total_drops(&S.counters), 0u);
}

/* ---- sequence numbers --------------------------------------------------- */

static void seq_gap_wraps(void)
{
    PB_CHECK_EQ(pb_seq_gap(7u, 8u), 0u);
    PB_CHECK_EQ(pb_seq_gap(255u, 0u), 0u);
    PB_CHECK_EQ(pb_seq_gap(250u, 3u), 8u);
    PB_CHECK_EQ(pb_seq_gap(0u, 255u), 254u);
    PB_CHECK_EQ(pb_seq_gap(5u, 5u), 255u); /* duplicate */
    for (unsigned prev = 0u; prev < 256u; prev++) {
        for (unsigned lost = 0u; lost < 255u; lost++) {
            const uint8_t now = (uint8_t)(prev + lost + 1u);
            PB_CHECK_EQ(pb_seq_gap((uint8_t)prev, now), lost);
        }
    }
}

int main(void)
{
    PB_RUN(crc16_ccitt_false_catalogue_check_value);
    PB_RUN(crc16_of_no_bytes_is_init);
    PB_RUN(crc16_known_vectors);
    PB_RUN(crc16_incremental_equals_one_shot_at_every_split);
    PB_RUN(cobs_encodes_reference_vectors);
    PB_RUN(cobs_round_trips_all_lengths_and_zero_patterns);
    PB_RUN(cobs_encode_refuses_small_buffer_without_writing_past_it);
    PB_RUN(cobs_decode_reports_zero_byte);
    PB_RUN(cobs_decode_reports_truncated_block);
    PB_RUN(cobs_decode_reports_overrun_without_writing_past_cap);
    PB_RUN(cobs_decode_rejects_null_arguments);
    PB_RUN(frame_encode_matches_worked_example);
    PB_RUN(frame_encode_length_is_data_plus_six_and_ends_in_one_zero);
    PB_RUN(frame_encode_refuses_too_much_data_small_buffer_and_null);
    PB_RUN(parser_accepts_every_encoded_frame);
    PB_RUN(parser_drops_bad_crc_and_counts_it);
    PB_RUN(parser_drops_truncated_frame);
    PB_RUN(parser_drops_too_short_payload);
    PB_RUN(parser_drops_oversized_frame_and_resyncs);
    PB_RUN(parser_oversize_limit_is_max_encoded_length);
    PB_RUN(parser_resyncs_after_garbage_between_frames);
    PB_RUN(parser_drops_partial_frame_when_joining_mid_stream);
    PB_RUN(parser_ignores_empty_frames);
    PB_RUN(parser_feed_buf_equals_bytewise_feed);
    PB_RUN(parser_survives_random_bytes_and_counts_every_run_once);
    PB_RUN(parser_counters_saturate_instead_of_wrapping);
    PB_RUN(parser_rejects_null_arguments);
    PB_RUN(seq_gap_wraps);
    return pb_test_summary();
}
