/*
 * step_extremes.c - both control steps on every combination of input
 * extremes, from the ends of the controller's state, compared in C.
 *
 * Built by tests/test_bitexact.py against one design's generated files
 * (pb_design.h, pb_messages.h, pb_ctrl_step_design.c) and pb_control.c, with
 * UBSan in front: an overflow the step plan failed to prove would stop the
 * program. PB_TEST_WORD_BITS (-D) is the design's signal word. Every signal
 * is at its word's minimum, zero or maximum
 * (omega[2] = omega[0], so 3^7 combinations), from five controller states
 * (rest, both clamps at +-limit with the previous inputs at either end, and
 * mixed); torques, memory and flags of pb_ctrl_step_design_q must equal those
 * of pb_ctrl_step_q. Then every int16 end (INT16_MIN, INT16_MAX) goes to the
 * specialised step alone, which saturates to the word when the word is
 * narrower: it must not overflow (no comparison there, the generic step
 * takes such a value as it is).
 *
 * Prints "<cases> cases, <mismatches> mismatches" and exits 0 only if there
 * were none.
 */
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "pb_control.h"
#include "pb_design.h"

#define ENDS 3
#define WORD_MIN (-(INT32_C(1) << (PB_TEST_WORD_BITS - 1)))
#define WORD_MAX ((INT32_C(1) << (PB_TEST_WORD_BITS - 1)) - 1)

static const pb_ctrl_coeffs_q_t coeffs = PB_CTRL_COEFFS_INIT;

static void set_memory(pb_ctrl_q_t *S, unsigned kind)
{
    static const int32_t sign[5][2] = {{0, 0}, {1, 1}, {-1, -1}, {1, -1}, {-1, 1}};
    pb_ctrl_init_q(S, &coeffs);
    for (unsigned i = 0u; i < PB_WHEELS; ++i) {
        const int32_t si = sign[kind][0], sd = sign[kind][(i % 2u == 0u) ? 1 : 0];
        S->w[i].integ = si * PB_PID_I_LIMIT;
        S->w[i].deriv = sd * PB_PID_D_LIMIT;
        S->w[i].omega_prev = (int16_t)((si > 0) ? WORD_MAX : (si < 0) ? WORD_MIN : 0);
        S->w[i].v_ref_prev = (int16_t)((sd > 0) ? WORD_MIN : (sd < 0) ? WORD_MAX : 0);
        S->w[i].sat_prev = (int8_t)si;
    }
    S->primed = 1u;
}

static int same(const pb_ctrl_q_t *a, const pb_ctrl_q_t *b, const int16_t ta[PB_WHEELS], const int16_t tb[PB_WHEELS])
{
    if (memcmp(ta, tb, PB_WHEELS * sizeof ta[0]) != 0 || a->flags != b->flags || a->primed != b->primed) {
        return 0;
    }
    for (unsigned i = 0u; i < PB_WHEELS; ++i) {
        const pb_wheel_state_q_t *u = &a->w[i], *v = &b->w[i];
        if (u->integ != v->integ || u->deriv != v->deriv || u->omega_prev != v->omega_prev
            || u->v_ref_prev != v->v_ref_prev || u->sat_prev != v->sat_prev) {
            return 0;
        }
    }
    return 1;
}

int main(void)
{
    static const int16_t wide[ENDS] = {INT16_MIN, 0, INT16_MAX};
    unsigned long cases = 0u, mismatches = 0u;
    pb_ctrl_q_t a, b;
    int16_t ta[PB_WHEELS], tb[PB_WHEELS];

    for (unsigned kind = 0u; kind < 5u; ++kind) {
        for (unsigned combo = 0u; combo < 2187u; ++combo) { /* 3^7 */
            int16_t v[7];
            unsigned c = combo;
            for (unsigned k = 0u; k < 7u; ++k, c /= ENDS) {
                const unsigned e = c % ENDS;
                v[k] = (int16_t)((e == 0u) ? WORD_MIN : (e == 1u) ? 0 : WORD_MAX);
            }
            {
                const int16_t x[PB_STATES] = {v[0], v[1], v[2], v[3]};
                const int16_t omega[PB_WHEELS] = {v[4], v[5], v[4]};
                set_memory(&a, kind);
                set_memory(&b, kind);
                pb_ctrl_step_q(&a, x, omega, v[6], ta);
                pb_ctrl_step_design_q(&b, x, omega, v[6], tb);
                ++cases;
                mismatches += same(&a, &b, ta, tb) ? 0u : 1u;
            }
            {
                int16_t x[PB_STATES], omega[PB_WHEELS];
                c = combo;
                for (unsigned k = 0u; k < PB_STATES; ++k, c /= ENDS) {
                    x[k] = wide[c % ENDS];
                }
                omega[0] = omega[2] = wide[c % ENDS];
                c /= ENDS;
                omega[1] = wide[c % ENDS];
                c /= ENDS;
                set_memory(&b, kind);
                pb_ctrl_step_design_q(&b, x, omega, wide[c % ENDS], tb);
            }
        }
    }
    (void)printf("%lu cases, %lu mismatches\n", cases, mismatches);
    return mismatches == 0u ? 0 : 1;
}
