/*
 * pb_cmst_rng.h - the self-test's input generator: xorshift32 and a draw in a range.
 *
 * xorshift32 is Marsaglia's generator with the shift triple (13, 17, 5)
 * (G. Marsaglia, "Xorshift RNGs", J. Stat. Softw. 8(14), 2003): period
 * 2^32 - 1 over the non-zero states, three shifts and three xors a number,
 * and trivially the same in Python (tests/test_cortex_m_selftest.py), which
 * is all the self-test needs of it. State 0 is a fixed point: the caller
 * refuses seed 0.
 *
 * pb_cmst_draw(lo, hi) = lo + (next % (hi - lo + 1)), the modulo taken in
 * uint32_t (the slight bias of a modulo is irrelevant here; what matters
 * is that Python computes the same number). hi - lo + 1 must be at most
 * 2^32 - 1: every range drawn here is (int16 words, the integrator and
 * derivative limits of pb_design.h, -1..1).
 */
#ifndef PB_CMST_RNG_H
#define PB_CMST_RNG_H

#include <stdint.h>

/** The next number of the stream; *s must be non-zero (it stays so). */
static inline uint32_t pb_cmst_xorshift32(uint32_t *s)
{
    uint32_t x = *s;
    x ^= x << 13;
    x ^= x >> 17;
    x ^= x << 5;
    *s = x;
    return x;
}

/** A number in [lo, hi] (lo <= hi, hi - lo < 2^32 - 1); one step of the stream. */
static inline int64_t pb_cmst_draw(uint32_t *s, int64_t lo, int64_t hi)
{
    const uint32_t span = (uint32_t)(hi - lo) + 1u;
    return lo + (int64_t)(pb_cmst_xorshift32(s) % span);
}

#endif /* PB_CMST_RNG_H */
