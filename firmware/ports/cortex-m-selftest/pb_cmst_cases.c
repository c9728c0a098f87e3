/*
 * pb_cmst_cases.c - the self-test's inputs; the order of every draw is in pb_cmst_cases.h.
 */
#include "pb_cmst_cases.h"

#include "pb_cmst_rng.h"
#include "pb_design.h"

#define WORD_MIN (-32768)
#define WORD_MAX 32767

static int16_t word(uint32_t *s)
{
    return (int16_t)pb_cmst_draw(s, WORD_MIN, WORD_MAX);
}

void pb_cmst_random(pb_cmst_pair_t *p, uint32_t seed, uint32_t n)
{
    uint32_t s = seed;
    for (uint32_t k = 0u; k < n; ++k) {
        int16_t x[PB_STATES], omega[PB_WHEELS];
        pb_wheel_state_q_t w[PB_WHEELS];
        for (unsigned j = 0u; j < PB_STATES; ++j) {
            x[j] = word(&s);
        }
        for (unsigned i = 0u; i < PB_WHEELS; ++i) {
            omega[i] = word(&s);
        }
        const int16_t v_ref = word(&s);
        for (unsigned i = 0u; i < PB_WHEELS; ++i) {
            w[i].integ = (int32_t)pb_cmst_draw(&s, -(int64_t)PB_PID_I_LIMIT, PB_PID_I_LIMIT);
            w[i].deriv = (int32_t)pb_cmst_draw(&s, -(int64_t)PB_PID_D_LIMIT, PB_PID_D_LIMIT);
            w[i].omega_prev = word(&s);
            w[i].v_ref_prev = word(&s);
            w[i].sat_prev = (int8_t)pb_cmst_draw(&s, -1, 1);
        }
        pb_cmst_pair_load(p, w);
        pb_cmst_pair_step(p, x, omega, v_ref);
    }
}

void pb_cmst_extremes(pb_cmst_pair_t *p)
{
    static const int16_t ends[3] = {WORD_MIN, 0, WORD_MAX};
    static const pb_wheel_state_q_t memories[3] = {
        {0, 0, 0, 0, 0},
        {PB_PID_I_LIMIT, PB_PID_D_LIMIT, WORD_MAX, WORD_MAX, 1},
        {-PB_PID_I_LIMIT, -PB_PID_D_LIMIT, WORD_MIN, WORD_MIN, -1},
    };
    for (uint32_t combo = 0u; combo < PB_CMST_EXTREME_STEPS / 3u; ++combo) {
        int16_t v[7];
        uint32_t c = combo;
        for (unsigned d = 7u; d-- > 0u;) { /* the last of the seven changes fastest */
            v[d] = ends[c % 3u];
            c /= 3u;
        }
        const int16_t x[PB_STATES] = {v[0], v[1], v[2], v[3]};
        const int16_t omega[PB_WHEELS] = {v[4], v[5], v[4]};
        for (unsigned m = 0u; m < 3u; ++m) {
            const pb_wheel_state_q_t w[PB_WHEELS] = {memories[m], memories[m], memories[m]};
            pb_cmst_pair_load(p, w);
            pb_cmst_pair_step(p, x, omega, v[6]);
        }
    }
}

static int16_t walk(uint32_t *s, int16_t v, int32_t step)
{
    const int64_t n = (int64_t)v + pb_cmst_draw(s, -step, step);
    return (int16_t)((n > WORD_MAX) ? WORD_MAX : ((n < WORD_MIN) ? WORD_MIN : n));
}

void pb_cmst_trajectories(pb_cmst_pair_t *p, uint32_t seed, uint32_t runs, uint32_t steps)
{
    uint32_t s = seed;
    for (uint32_t run = 0u; run < runs; ++run) {
        int16_t x[PB_STATES] = {0, 0, 0, 0};
        int16_t omega[PB_WHEELS] = {0, 0, 0};
        int16_t v_ref = 0;
        pb_cmst_pair_reset(p);
        for (uint32_t k = 0u; k < steps; ++k) {
            for (unsigned j = 0u; j < PB_STATES; ++j) {
                x[j] = walk(&s, x[j], 800);
            }
            for (unsigned i = 0u; i < PB_WHEELS; ++i) {
                omega[i] = walk(&s, omega[i], 300);
            }
            v_ref = walk(&s, v_ref, 500);
            pb_cmst_pair_step(p, x, omega, v_ref);
        }
    }
}
