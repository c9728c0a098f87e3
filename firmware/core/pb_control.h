/*
 * pb_control.h - one control step of the in-pipe robot, integer only.
 *
 * The stabilizer of Section 4.1.2 (u = -K x_s, eq. 6) and the three wheel
 * PIDs of Section 4.1.3 (error e = V_d - R w_i in m/s, eq. 16), summed per
 * wheel ("combined", Section 4) and saturated. designer/bittrue.py is the
 * exact model of pb_ctrl_step_q() and of pb_ctrl_step_design_q(), the same
 * step specialised to one design (generated, below); designer/fixedpoint.py
 * chooses the coefficients and proves the ranges, designer/step_plan.py the
 * widths of the specialised step.
 *
 * Formats. Inputs are raw signal words (int16_t) in their own Q formats; every
 * coefficient G is round(real * 2^(f_a - f_in)), so a product G * input is
 * already in the accumulator format Q(f_a) and the sums need no alignment.
 * The states I and D are Q(f_a) values stored in int32_t.
 *
 * Scaling and overflow behaviour of pb_ctrl_step_q(), for ANY coefficients of
 * the declared types (not only designed ones):
 *   - products int32 x int16 are below 2^46; the LQR sum of four is below
 *     2^48; P and the integrator increment (two products) below 2^47;
 *   - the derivative drive multiplies int32 by a difference of two int16
 *     (below 2^16): below 2^47 per term;
 *   - a * D is int32 x int32 (a >= 0): below 2^62, then rounded right by
 *     a_frac;
 *   - I is clamped to +-i_limit and D to +-d_limit (int32), so the output sum
 *     L + P + I + D is below 2^50 and the rounding add cannot overflow int64;
 *   - the torque is the sum shifted right by out_shift with the design's
 *     rounding (pb_shr_round_q63) and saturated to +-tau_limit.
 * For designed coefficients the designer proves in addition that the clamp
 * of D never acts and that every intermediate fits the configured
 * accumulator width.
 *
 * Anti-windup: I is clamped, and is not integrated in a step where the
 * previous torque of that wheel was saturated in the direction the increment
 * would push it (conditional integration).
 */
#ifndef PB_CONTROL_H
#define PB_CONTROL_H

#include <stdint.h>

#define PB_WHEELS 3
#define PB_STATES 4

/* pb_ctrl_q_t.flags */
#define PB_CTRL_FLAG_TORQUE_SATURATED 0x01u
#define PB_CTRL_FLAG_INTEGRATOR_CLAMPED 0x02u

/** Per-sample coefficients; pb_design.h's PB_CTRL_COEFFS_INIT fills one. */
typedef struct {
    int32_t lqr[PB_WHEELS][PB_STATES]; /* G[i][j] = round(-K[i][j] 2^(f_a - f_xj)) */
    int32_t pv, pw;                    /* K_p, K_p R, per v_ref / omega LSB */
    int32_t iv, iw;                    /* K_i T_s, K_i T_s R */
    int32_t dv, dw;                    /* K_d/(T_f+T_s) (0 on measurement), times R */
    int32_t a;                         /* T_f/(T_f+T_s) in Q(a_frac), >= 0 */
    uint8_t a_frac;                    /* fraction bits of a */
    uint8_t out_shift;                 /* f_a - f_tau */
    uint8_t round_nearest;             /* 1: round to nearest (ties up), 0: floor */
    int32_t i_limit;                   /* |I| clamp, Q(f_a), >= 0 */
    int32_t d_limit;                   /* |D| clamp, Q(f_a), >= 0 */
    int16_t tau_limit;                 /* |tau| saturation, raw torque, >= 0 */
} pb_ctrl_coeffs_q_t;

/** One wheel's memory. */
typedef struct {
    int32_t integ;      /* I, Q(f_a) */
    int32_t deriv;      /* D, Q(f_a) */
    int16_t omega_prev; /* previous wheel speed, raw */
    int16_t v_ref_prev; /* previous set-point, raw */
    int8_t sat_prev;    /* -1, 0, +1: which limit the previous torque hit */
} pb_wheel_state_q_t;

/** Controller instance (CMSIS style: passed first as S). */
typedef struct {
    pb_ctrl_coeffs_q_t c;
    pb_wheel_state_q_t w[PB_WHEELS];
    uint8_t primed; /* 0 after reset: the first step takes its inputs as the previous ones */
    uint8_t flags;  /* PB_CTRL_FLAG_* of the last step */
} pb_ctrl_q_t;

/** Copy the coefficients into S and reset its memory. */
void pb_ctrl_init_q(pb_ctrl_q_t *S, const pb_ctrl_coeffs_q_t *coeffs);

/** Zero the integrators and filters; the next step primes the previous inputs. */
void pb_ctrl_reset_q(pb_ctrl_q_t *S);

/**
 * One control step.
 *
 * @param S      instance
 * @param x      raw [phi, phidot, psi, psidot]
 * @param omega  raw wheel speeds
 * @param v_ref  raw velocity set-point
 * @param tau    out: raw torques, |tau[i]| <= tau_limit
 */
void pb_ctrl_step_q(pb_ctrl_q_t *S, const int16_t x[PB_STATES], const int16_t omega[PB_WHEELS],
                    int16_t v_ref, int16_t tau[PB_WHEELS]);

/**
 * One control step specialised to the built-in design (generated: `pipebot
 * generate` renders it into build/pipebot/generated/pb_ctrl_step_design.c
 * from templates/pb_ctrl_step_design.c.j2).
 *
 * The same arithmetic, bit for bit, as pb_ctrl_step_q() with the
 * coefficients of pb_design.h (PB_CTRL_COEFFS_INIT), on the same instance
 * memory: S->w, S->primed and S->flags are read and written as there, S->c
 * is not read, so an instance initialised with pb_ctrl_init_q() can be
 * stepped by either. Gains, shifts, rounding constants and limits are
 * compile-time constants, zero gains are dropped, and every intermediate is
 * int32 where the designer proves it fits (designer/step_plan.py; the proof
 * of each intermediate is in the generated file's header comment and in
 * design.json, fixed_point.specialised_step), else int64.
 *
 * Scaling and overflow behaviour: no overflow for inputs inside their signal
 * words (an int16 argument is saturated to its word first when the design's
 * words are narrower) and a state reachable from pb_ctrl_reset_q();
 * outputs, flags and state as pb_ctrl_step_q().
 *
 * @param S, x, omega, v_ref, tau  as pb_ctrl_step_q()
 */
void pb_ctrl_step_design_q(pb_ctrl_q_t *S, const int16_t x[PB_STATES], const int16_t omega[PB_WHEELS],
                           int16_t v_ref, int16_t tau[PB_WHEELS]);

/*
 * The step the application calls (app/pb_app_period.c): the specialised one by
 * default, the generic pb_ctrl_step_q() when PB_CTRL_GENERIC is defined
 * (`make CTRL=generic`). Both are always built; the generic one stays the
 * reference and serves coefficients loaded at run time.
 */
#ifdef PB_CTRL_GENERIC
#define PB_CTRL_STEP pb_ctrl_step_q
#else
#define PB_CTRL_STEP pb_ctrl_step_design_q
#endif

#endif /* PB_CONTROL_H */
