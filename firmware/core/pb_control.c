/*
 * pb_control.c - the control step; scaling and overflow behaviour in pb_control.h.
 *
 * This is the generic step: coefficients read from the instance, 64-bit sums,
 * overflow-free for any coefficient of its types. The firmware calls the step
 * specialised to its design by default (pb_ctrl_step_design_q, generated from
 * templates/pb_ctrl_step_design.c.j2; PB_CTRL_STEP in pb_control.h); this one
 * is the reference it is tested against and serves coefficients loaded at
 * run time.
 */
#include "pb_control.h"

#include <string.h>

#include "pb_q.h"

void pb_ctrl_init_q(pb_ctrl_q_t *S, const pb_ctrl_coeffs_q_t *coeffs)
{
    S->c = *coeffs;
    pb_ctrl_reset_q(S);
}

void pb_ctrl_reset_q(pb_ctrl_q_t *S)
{
    memset(S->w, 0, sizeof S->w);
    S->primed = 0u;
    S->flags = 0u;
}

/* u = -K x_s for wheel i (eq. 6): four products in Q(f_a), below 2^48. */
static int64_t lqr_q(const pb_ctrl_coeffs_q_t *c, unsigned i, const int16_t x[PB_STATES])
{
    int64_t acc = 0;
    for (unsigned j = 0u; j < PB_STATES; ++j) {
        acc += (int64_t)c->lqr[i][j] * x[j];
    }
    return acc;
}

void pb_ctrl_step_q(pb_ctrl_q_t *S, const int16_t x[PB_STATES], const int16_t omega[PB_WHEELS],
                    int16_t v_ref, int16_t tau[PB_WHEELS])
{
    const pb_ctrl_coeffs_q_t *c = &S->c;
    uint8_t flags = 0u;

    if (!S->primed) {
        for (unsigned i = 0u; i < PB_WHEELS; ++i) {
            S->w[i].omega_prev = omega[i];
            S->w[i].v_ref_prev = v_ref;
        }
        S->primed = 1u;
    }
    for (unsigned i = 0u; i < PB_WHEELS; ++i) {
        pb_wheel_state_q_t *w = &S->w[i];
        const int64_t lqr = lqr_q(c, i, x);
        /* K_p e, e = V_d - R w_i: two products, below 2^47 */
        const int64_t prop = (int64_t)c->pv * v_ref - (int64_t)c->pw * omega[i];
        /* K_i T_s e: backward-Euler increment, below 2^47 */
        const int64_t inc = (int64_t)c->iv * v_ref - (int64_t)c->iw * omega[i];
        if (!((w->sat_prev > 0 && inc > 0) || (w->sat_prev < 0 && inc < 0))) {
            const int64_t integ = (int64_t)w->integ + inc;
            const int64_t clamped = pb_clamp_q63(integ, c->i_limit);
            if (clamped != integ) {
                flags |= PB_CTRL_FLAG_INTEGRATOR_CLAMPED;
            }
            w->integ = (int32_t)clamped;
        }
        /* D_k = a D_{k-1} + d_gain (d_k - d_{k-1}), backward Euler */
        const int64_t drive = (int64_t)c->dv * ((int32_t)v_ref - w->v_ref_prev)
                            - (int64_t)c->dw * ((int32_t)omega[i] - w->omega_prev);
        const int64_t decay = pb_shr_round_q63((int64_t)c->a * w->deriv, c->a_frac, c->round_nearest);
        w->deriv = (int32_t)pb_clamp_q63(decay + drive, c->d_limit);

        const int64_t total = lqr + prop + w->integ + w->deriv;
        const int64_t out = pb_shr_round_q63(total, c->out_shift, c->round_nearest);
        w->sat_prev = (int8_t)((out > c->tau_limit) ? 1 : ((out < -c->tau_limit) ? -1 : 0));
        if (w->sat_prev != 0) {
            flags |= PB_CTRL_FLAG_TORQUE_SATURATED;
        }
        tau[i] = (int16_t)pb_clamp_q63(out, c->tau_limit);
        w->omega_prev = omega[i];
        w->v_ref_prev = v_ref;
    }
    S->flags = flags;
}
