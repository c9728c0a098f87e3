/*
 * pb_q.h - the integer primitives of the pipebot controller core.
 *
 * Every right shift in the core goes through pb_shr_round_q63() and every
 * clamp through pb_clamp_q63(), so the rounding and saturation behaviour is
 * stated once, here, and mirrored by designer/qformat.py.
 *
 * Portability: only exact-width types (two's complement by C11 7.20.1.1) and
 * shifts of non-negative values; no implementation-defined right shift of a
 * negative number, no signed overflow.
 */
#ifndef PB_Q_H
#define PB_Q_H

#include <stdint.h>

/**
 * floor(x / 2^s) for 0 <= s <= 62.
 *
 * Scaling and overflow: exact, never overflows. A negative x is complemented
 * first (~x = -x - 1 >= 0), shifted as a non-negative value, and complemented
 * back, which is floor division without relying on arithmetic right shift.
 */
static inline int64_t pb_shr_floor_q63(int64_t x, unsigned s)
{
    return (x >= 0) ? (int64_t)((uint64_t)x >> s) : ~(int64_t)((uint64_t)~x >> s);
}

/**
 * x / 2^s rounded: to nearest with ties towards +inf when round_nearest is
 * non-zero (adds 2^(s-1), then floors), else floored. 0 <= s <= 62.
 *
 * Scaling and overflow: the caller guarantees |x| < 2^62 so that adding half
 * an output LSB cannot overflow; every caller in the core stays below 2^50
 * (see pb_control.h). s = 0 returns x unchanged.
 */
static inline int64_t pb_shr_round_q63(int64_t x, unsigned s, int round_nearest)
{
    if (s == 0u) {
        return x;
    }
    if (round_nearest) {
        x += (int64_t)1 << (s - 1u);
    }
    return pb_shr_floor_q63(x, s);
}

/**
 * Clamp x to [-limit, limit] (limit >= 0).
 *
 * Scaling and overflow: none; the result has the magnitude of at most limit.
 */
static inline int64_t pb_clamp_q63(int64_t x, int64_t limit)
{
    return (x > limit) ? limit : ((x < -limit) ? -limit : x);
}

#endif /* PB_Q_H */
