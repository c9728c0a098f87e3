/*
 * cl_ctrl.h - pipebot's controller as a CMSIS-DSP user would build it: one
 * arm_mat_vec_mult_q31 for the stabilizer and three arm_pid_q31 on the wheel
 * velocity errors, summed and saturated (cl_*: the re-implementations of
 * cl_q31.h). For measurement only (benchmarks/bench_cmsis_compare.py);
 * the numbers come from the design through the generated cl_design.h
 * (benchmarks/cmsis_dsp/cmsis_like.py).
 *
 * Per step, the same inputs and output as pb_ctrl_step_q:
 *   1. x_q31[j] = x[j] * 2^16: each input word as a q31 fraction of its
 *      format's full scale (arm_q15_to_q31);
 *   2. u = M x_q31 (cl_mat_vec_mult_q31): u = -K x_s (eq. 6) in q31 of the
 *      torque full scale CL_U_FULL_SCALE_NM; M = pipebot's quantized gains,
 *      exactly (cl_design.h);
 *   3. per wheel: e_i = V_d - R w_i (eq. 16) in q31 of CL_E_FULL_SCALE_MPS:
 *      v_ref * CL_V_SCALE minus the q31 product CL_R_Q31 x (w_i * 2^16),
 *      truncated; y_i = cl_pid_q31(e_i) in q31 of CL_U_FULL_SCALE_NM;
 *   4. tau_i = (u_i + y_i) >> CL_OUT_SHIFT (64-bit sum, truncated), clamped
 *      to +-CL_TAU_LIMIT.
 * What it does not do, because the CMSIS functions do not: round (every
 * shift truncates), filter the derivative (Kd acts on the raw difference
 * of the error, set-point included), limit or stop the integral (it is y
 * itself), start without a kick (the state starts at zero; cl_ctrl_prime
 * is what a careful user would add), saturate y (it wraps).
 *
 * Scaling and overflow behaviour: the full scales in cl_design.h are chosen
 * (cmsis_like.py) so that no q63 sum of step 2 or 3 can overflow for any
 * input words, and e_i never wraps; y_i can wrap (step 3, as in CMSIS) when
 * the error persists; the sum in step 4 is 64-bit and cannot overflow.
 */
#ifndef CL_CTRL_H
#define CL_CTRL_H

#include <stdint.h>

#include "cl_mat_vec_mult_q31.h"
#include "cl_pid_q31.h"

typedef struct {
    cl_matrix_q31_t lqr; /* 3 x 4, pData: CL_LQR_M in flash */
    cl_pid_q31_t pid[3];
} cl_ctrl_t;

/** Coefficients from cl_design.h, every state zero (arm_pid_init_q31 with reset). */
void cl_ctrl_init(cl_ctrl_t *S);

/**
 * Bumpless start, by hand: the PIDs' state as if the error had been the
 * present one forever (x[n-1] = x[n-2] = e, y[n-1] = Kp e), so the first
 * step adds no derivative kick and keeps the P term. Not in CMSIS.
 */
void cl_ctrl_prime(cl_ctrl_t *S, const int16_t omega[3], int16_t v_ref);

/** One step; see above. */
void cl_ctrl_step_q31(cl_ctrl_t *S, const int16_t x[4], const int16_t omega[3], int16_t v_ref, int16_t tau[3]);

#endif /* CL_CTRL_H */
