/*
 * pb_cobs.c - COBS encode/decode with explicit capacities.
 *
 * Both loops check the output index against `cap` before every store and
 * the input index against `len` before every load, so no input can make
 * them step outside the caller's buffers.
 */
#include "pb_cobs.h"

/* A code byte of 0xFF means "254 data bytes follow, and no zero after them". */
#define PB_COBS_FULL_BLOCK 0xFFu

size_t pb_cobs_encode(const uint8_t *src, size_t len, uint8_t *dst,
                      size_t cap)
{
    if ((dst == NULL) || ((src == NULL) && (len > 0u)) || (cap == 0u)) {
        return 0u;
    }
    size_t code_pos = 0u; /* where the current block's code byte goes */
    size_t out = 1u;      /* next free byte of dst */
    uint8_t code = 1u;    /* current block length + 1 */

    for (size_t i = 0u; i < len; i++) {
        if (src[i] == 0u) {
            /* Close the block; the zero itself is implied by the code. */
            dst[code_pos] = code;
            if (out >= cap) {
                return 0u;
            }
            code_pos = out++;
            code = 1u;
        } else {
            if (out >= cap) {
                return 0u;
            }
            dst[out++] = src[i];
            code++;
            if (code == PB_COBS_FULL_BLOCK) {
                dst[code_pos] = code;
                if ((i + 1u) == len) {
                    /* Input ends on a full block: no trailing empty block,
                     * as in the cobs Python package (the canonical form). */
                    return out;
                }
                if (out >= cap) {
                    return 0u;
                }
                code_pos = out++;
                code = 1u;
            }
        }
    }
    dst[code_pos] = code;
    return out;
}

pb_cobs_status_t pb_cobs_decode(const uint8_t *src, size_t len, uint8_t *dst,
                                size_t cap, size_t *out_len)
{
    if (out_len == NULL) {
        return PB_COBS_ERR_ARG;
    }
    *out_len = 0u;
    if (((src == NULL) && (len > 0u)) || ((dst == NULL) && (cap > 0u))) {
        return PB_COBS_ERR_ARG;
    }
    size_t in = 0u;
    size_t out = 0u;
    while (in < len) {
        const uint8_t code = src[in++];
        if (code == 0u) {
            return PB_COBS_ERR_ZERO_BYTE;
        }
        for (uint8_t k = 1u; k < code; k++) {
            if (in >= len) {
                return PB_COBS_ERR_TRUNCATED;
            }
            if (src[in] == 0u) {
                return PB_COBS_ERR_ZERO_BYTE;
            }
            if (out >= cap) {
                return PB_COBS_ERR_OVERRUN;
            }
            dst[out++] = src[in++];
        }
        /* Every block but the last, and but a full one, stands for a zero. */
        if ((in < len) && (code != PB_COBS_FULL_BLOCK)) {
            if (out >= cap) {
                return PB_COBS_ERR_OVERRUN;
            }
            dst[out++] = 0u;
        }
    }
    *out_len = out;
    return PB_COBS_OK;
}
