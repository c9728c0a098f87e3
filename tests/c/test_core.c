/*
 * test_core.c - unit tests of the integer control core (firmware/core).
 *
 * Coefficients are written by hand here so that each test isolates one
 * behaviour; the bit-exact comparison with the designer's model on the real
 * design is tests/test_bitexact.py.
 */
#include <stdint.h>
#include <string.h>

#include "pb_control.h"
#include "pb_q.h"
#include "pb_test.h"

/* A controller with every coefficient zero but what a test sets. */
static pb_ctrl_coeffs_q_t zero_coeffs(void)
{
    pb_ctrl_coeffs_q_t c;
    memset(&c, 0, sizeof c);
    c.a_frac = 31u;
    c.round_nearest = 1u;
    c.i_limit = INT32_MAX;
    c.d_limit = INT32_MAX;
    c.tau_limit = INT16_MAX;
    return c;
}

static const int16_t X0[PB_STATES] = {0, 0, 0, 0};
static const int16_t W0[PB_WHEELS] = {0, 0, 0};

static void shr_floor_rounds_towards_minus_infinity(void)
{
    PB_CHECK(pb_shr_floor_q63(7, 1) == 3);
    PB_CHECK(pb_shr_floor_q63(-7, 1) == -4);
    PB_CHECK(pb_shr_floor_q63(-8, 3) == -1);
    PB_CHECK(pb_shr_floor_q63(-9, 3) == -2);
    PB_CHECK(pb_shr_floor_q63(INT64_MIN, 62) == -2);
    PB_CHECK(pb_shr_floor_q63(INT64_MAX, 62) == 1);
}

static void shr_round_nearest_sends_ties_up(void)
{
    PB_CHECK(pb_shr_round_q63(5, 1, 1) == 3);   /* 2.5 -> 3 */
    PB_CHECK(pb_shr_round_q63(-5, 1, 1) == -2); /* -2.5 -> -2 */
    PB_CHECK(pb_shr_round_q63(-6, 2, 1) == -1); /* -1.5 -> -1 */
    PB_CHECK(pb_shr_round_q63(-7, 2, 1) == -2); /* -1.75 -> -2 */
    PB_CHECK(pb_shr_round_q63(-7, 2, 0) == -2); /* floor */
    PB_CHECK(pb_shr_round_q63(12345, 0, 1) == 12345);
}

static void clamp_saturates_at_both_ends(void)
{
    PB_CHECK(pb_clamp_q63(INT64_MAX, 100) == 100);
    PB_CHECK(pb_clamp_q63(-INT64_MAX, 100) == -100);
    PB_CHECK(pb_clamp_q63(-100, 100) == -100);
    PB_CHECK(pb_clamp_q63(99, 100) == 99);
}

static void torque_saturates_at_both_ends(void)
{
    pb_ctrl_coeffs_q_t c = zero_coeffs();
    pb_ctrl_q_t S;
    int16_t tau[PB_WHEELS];
    const int16_t x_hi[PB_STATES] = {INT16_MAX, 0, 0, 0};
    const int16_t x_lo[PB_STATES] = {INT16_MIN, 0, 0, 0};
    for (unsigned i = 0u; i < PB_WHEELS; ++i) {
        c.lqr[i][0] = 1 << 20; /* |L| = 2^35 >> 4 far beyond any limit */
    }
    c.out_shift = 4u;
    c.tau_limit = 1000;
    pb_ctrl_init_q(&S, &c);
    pb_ctrl_step_q(&S, x_hi, W0, 0, tau);
    PB_CHECK(tau[0] == 1000 && tau[1] == 1000 && tau[2] == 1000);
    PB_CHECK(S.flags & PB_CTRL_FLAG_TORQUE_SATURATED);
    PB_CHECK(S.w[0].sat_prev == 1);
    pb_ctrl_step_q(&S, x_lo, W0, 0, tau);
    PB_CHECK(tau[0] == -1000 && tau[2] == -1000);
    PB_CHECK(S.w[2].sat_prev == -1);
}

static void pure_p_gives_kp_times_error_rounded_to_nearest(void)
{
    /* K_p = 3 per v_ref LSB at f_a = 4; out_shift 4: tau = round(3 * v / 16) */
    pb_ctrl_coeffs_q_t c = zero_coeffs();
    pb_ctrl_q_t S;
    int16_t tau[PB_WHEELS];
    c.pv = 3;
    c.out_shift = 4u;
    pb_ctrl_init_q(&S, &c);
    for (int16_t v = -40; v <= 40; ++v) {
        pb_ctrl_step_q(&S, X0, W0, v, tau);
        const int32_t num = 3 * v;                        /* exact product */
        const int32_t expect = (num + 8 - ((num + 8) % 16 + 16) % 16) / 16; /* floor((num + 8) / 16) */
        PB_CHECK_EQ((uint32_t)(int32_t)tau[0], (uint32_t)expect);
    }
}

static void floor_rounding_truncates_downwards(void)
{
    pb_ctrl_coeffs_q_t c = zero_coeffs();
    pb_ctrl_q_t S;
    int16_t tau[PB_WHEELS];
    c.pv = 1;
    c.out_shift = 2u;
    c.round_nearest = 0u;
    pb_ctrl_init_q(&S, &c);
    pb_ctrl_step_q(&S, X0, W0, -1, tau); /* -0.25 -> -1 */
    PB_CHECK(tau[0] == -1);
    pb_ctrl_step_q(&S, X0, W0, 3, tau);  /* 0.75 -> 0 */
    PB_CHECK(tau[0] == 0);
}

static void integrator_clamps_at_both_ends(void)
{
    pb_ctrl_coeffs_q_t c = zero_coeffs();
    pb_ctrl_q_t S;
    int16_t tau[PB_WHEELS];
    c.iv = 100;
    c.i_limit = 450;
    pb_ctrl_init_q(&S, &c);
    for (int k = 0; k < 10; ++k) {
        pb_ctrl_step_q(&S, X0, W0, 1, tau);
    }
    PB_CHECK(S.w[0].integ == 450 && tau[0] == 450);
    PB_CHECK(S.flags & PB_CTRL_FLAG_INTEGRATOR_CLAMPED);
    for (int k = 0; k < 20; ++k) {
        pb_ctrl_step_q(&S, X0, W0, -1, tau);
    }
    PB_CHECK(S.w[1].integ == -450);
}

static void integration_stops_while_the_torque_is_saturated(void)
{
    /* P alone exceeds the limit; the integral must not wind up behind it. */
    pb_ctrl_coeffs_q_t c = zero_coeffs();
    pb_ctrl_q_t S;
    int16_t tau[PB_WHEELS];
    c.pv = 1000;
    c.iv = 10;
    c.tau_limit = 500;
    pb_ctrl_init_q(&S, &c);
    for (int k = 0; k < 50; ++k) {
        pb_ctrl_step_q(&S, X0, W0, 1, tau);
    }
    PB_CHECK(tau[0] == 500);
    PB_CHECK(S.w[0].integ == 10); /* only the first step, before the limit was seen */
    /* the error reverses: integration resumes at once, unwinding */
    pb_ctrl_step_q(&S, X0, W0, -1, tau);
    PB_CHECK(S.w[0].integ == 0);
}

static void derivative_on_measurement_ignores_a_setpoint_step(void)
{
    pb_ctrl_coeffs_q_t c = zero_coeffs();
    pb_ctrl_q_t S;
    int16_t tau[PB_WHEELS];
    const int16_t w1[PB_WHEELS] = {10, 10, 10};
    c.dw = 7;
    c.a = 1 << 30; /* 0.5 */
    pb_ctrl_init_q(&S, &c);
    pb_ctrl_step_q(&S, X0, W0, 0, tau);
    pb_ctrl_step_q(&S, X0, W0, 1000, tau);
    PB_CHECK(tau[0] == 0);
    pb_ctrl_step_q(&S, X0, w1, 1000, tau);
    PB_CHECK(tau[0] == -70);
    pb_ctrl_step_q(&S, X0, w1, 1000, tau);
    PB_CHECK(tau[0] == -35); /* decays by a = 0.5 */
}

static void derivative_state_is_clamped_to_its_limit(void)
{
    pb_ctrl_coeffs_q_t c = zero_coeffs();
    pb_ctrl_q_t S;
    int16_t tau[PB_WHEELS];
    const int16_t w_hi[PB_WHEELS] = {INT16_MAX, INT16_MAX, INT16_MAX};
    c.dw = INT32_MIN + 1;
    c.d_limit = 12345;
    pb_ctrl_init_q(&S, &c);
    pb_ctrl_step_q(&S, X0, W0, 0, tau);
    pb_ctrl_step_q(&S, X0, w_hi, 0, tau);
    PB_CHECK(S.w[0].deriv == 12345);
}

static void reset_primes_inputs_so_restart_does_not_kick(void)
{
    pb_ctrl_coeffs_q_t c = zero_coeffs();
    pb_ctrl_q_t S;
    int16_t tau[PB_WHEELS];
    const int16_t w[PB_WHEELS] = {500, 500, 500};
    c.dw = 9;
    pb_ctrl_init_q(&S, &c);
    pb_ctrl_step_q(&S, X0, w, 0, tau); /* first step after init: no kick */
    PB_CHECK(tau[0] == 0);
    pb_ctrl_step_q(&S, X0, W0, 0, tau);
    PB_CHECK(tau[0] == 4500);
    pb_ctrl_reset_q(&S);
    pb_ctrl_step_q(&S, X0, w, 0, tau);
    PB_CHECK(tau[0] == 0 && S.w[0].integ == 0);
}

static void extreme_coefficients_and_inputs_do_not_overflow(void)
{
    /* Every coefficient and input at the ends of its type: built with
     * -fsanitize=undefined this fails on any signed overflow. */
    pb_ctrl_coeffs_q_t c;
    pb_ctrl_q_t S;
    int16_t tau[PB_WHEELS];
    const int16_t ends[2] = {INT16_MIN, INT16_MAX};
    memset(&c, 0, sizeof c);
    for (unsigned sign = 0u; sign < 2u; ++sign) {
        const int32_t g = sign ? INT32_MAX : INT32_MIN;
        for (unsigned i = 0u; i < PB_WHEELS; ++i) {
            for (unsigned j = 0u; j < PB_STATES; ++j) {
                c.lqr[i][j] = g;
            }
        }
        c.pv = c.pw = c.iv = c.iw = c.dv = c.dw = g;
        c.a = INT32_MAX;
        c.a_frac = 0u;
        c.out_shift = 0u;
        c.round_nearest = 1u;
        c.i_limit = INT32_MAX;
        c.d_limit = INT32_MAX;
        c.tau_limit = INT16_MAX;
        pb_ctrl_init_q(&S, &c);
        for (unsigned k = 0u; k < 64u; ++k) {
            const int16_t e = ends[(k >> 1) & 1u];
            const int16_t x[PB_STATES] = {e, e, e, e};
            const int16_t w[PB_WHEELS] = {ends[k & 1u], ends[k & 1u], ends[k & 1u]};
            pb_ctrl_step_q(&S, x, w, ends[(k + 1u) & 1u], tau);
            PB_CHECK(tau[0] >= -INT16_MAX && tau[0] <= INT16_MAX);
        }
    }
}

int main(void)
{
    PB_RUN(shr_floor_rounds_towards_minus_infinity);
    PB_RUN(shr_round_nearest_sends_ties_up);
    PB_RUN(clamp_saturates_at_both_ends);
    PB_RUN(torque_saturates_at_both_ends);
    PB_RUN(pure_p_gives_kp_times_error_rounded_to_nearest);
    PB_RUN(floor_rounding_truncates_downwards);
    PB_RUN(integrator_clamps_at_both_ends);
    PB_RUN(integration_stops_while_the_torque_is_saturated);
    PB_RUN(derivative_on_measurement_ignores_a_setpoint_step);
    PB_RUN(derivative_state_is_clamped_to_its_limit);
    PB_RUN(reset_primes_inputs_so_restart_does_not_kick);
    PB_RUN(extreme_coefficients_and_inputs_do_not_overflow);
    return pb_test_summary();
}
