/*
 * pb_cobs.h - Consistent Overhead Byte Stuffing (Cheshire & Baker, 1999).
 *
 * COBS rewrites a byte string so that it contains no 0x00, at a cost of one
 * code byte per run of up to 254 non-zero bytes, so 0x00 can delimit frames.
 * Encoding: the input is cut at each 0x00 (and after every 254 non-zero
 * bytes); each piece becomes one code byte (piece length + 1; 0xFF for a
 * full 254-byte piece, which implies no 0x00 after it) followed by the
 * piece. This is the basic method of the paper (no zero-pair elimination)
 * and gives byte-identical output to the `cobs` Python package
 * (cobs.cobs.encode / decode), which the harness uses.
 *
 * Portable C11, integer-only, no heap, no state: every call works only on
 * the caller's buffers and never touches a byte outside them.
 */
#ifndef PB_COBS_H
#define PB_COBS_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/**
 * Upper bound on the encoded length of `n` input bytes: n + n/254 + 1.
 * Exact except when n is a non-zero multiple of 254 (then one more than
 * needed). For n <= 254 it is n + 1 (n < 254) or 256 (n == 254).
 */
#define PB_COBS_MAX_ENCODED_LEN(n) ((size_t)(n) + (size_t)(n) / 254u + 1u)

/** Result of pb_cobs_decode(). */
typedef enum {
    PB_COBS_OK = 0,          /**< decoded; *out_len is valid */
    PB_COBS_ERR_ZERO_BYTE,   /**< a 0x00 inside the encoded data */
    PB_COBS_ERR_OVERRUN,     /**< decoded data would exceed `cap` */
    PB_COBS_ERR_TRUNCATED,   /**< a code byte promises more bytes than remain */
    PB_COBS_ERR_ARG          /**< NULL pointer where a buffer was needed */
} pb_cobs_status_t;

/**
 * COBS-encode src[0 .. len-1] into dst[0 .. cap-1].
 *
 * Returns the encoded length (always >= 1: the empty string encodes to the
 * single byte 0x01), or 0 if the encoding does not fit in `cap` bytes. The
 * output contains no 0x00 and no delimiter; the caller appends 0x00.
 * A buffer of PB_COBS_MAX_ENCODED_LEN(len) bytes always suffices.
 *
 * Bounds: reads only src[0 .. len-1], writes only dst[0 .. cap-1]. When it
 * returns 0, dst[0 .. cap-1] may hold a partial encoding.
 * Bad input: `dst == NULL`, or `src == NULL` with len > 0, returns 0.
 * `src` and `dst` must not overlap.
 */
size_t pb_cobs_encode(const uint8_t *src, size_t len, uint8_t *dst,
                      size_t cap);

/**
 * COBS-decode src[0 .. len-1] (no delimiter) into dst[0 .. cap-1].
 *
 * On PB_COBS_OK, *out_len is the decoded length; decoding n >= 1 bytes
 * never yields more than n - 1 bytes, so cap = len - 1 always suffices.
 * Empty input decodes to zero bytes (PB_COBS_OK, *out_len = 0).
 *
 * Bounds: reads only src[0 .. len-1], writes only dst[0 .. cap-1].
 * Bad input is reported, never read or written past:
 *   PB_COBS_ERR_ZERO_BYTE  a 0x00 in src (a delimiter left in, or corruption);
 *   PB_COBS_ERR_TRUNCATED  the last code byte points past the end of src;
 *   PB_COBS_ERR_OVERRUN    the decoded data does not fit in cap bytes;
 *   PB_COBS_ERR_ARG        out_len == NULL, src == NULL with len > 0, or
 *                          dst == NULL with cap > 0.
 * On any error *out_len (if not NULL) is 0 and dst[0 .. cap-1] may hold a
 * partial result. `src` and `dst` must not overlap.
 */
pb_cobs_status_t pb_cobs_decode(const uint8_t *src, size_t len, uint8_t *dst,
                                size_t cap, size_t *out_len);

#ifdef __cplusplus
}
#endif

#endif /* PB_COBS_H */
