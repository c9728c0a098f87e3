/*
 * cl_ctrl_cmsis_dsp.c - cl_ctrl.h's controller on CMSIS-DSP itself: the cross-check.
 *
 * The same step as cl_ctrl.c, line for line, but calling the library's
 * arm_mat_vec_mult_q31, arm_pid_init_q31 and arm_pid_q31 instead of this
 * folder's re-implementations. Built only when bench_cmsis_compare.py is
 * given a CMSIS-DSP checkout (--cmsis-dsp DIR; CMSIS-DSP is not a pipebot
 * dependency and is never downloaded), compiled with -D__GNUC_PYTHON__:
 * the library's portable C path without CMSIS-Core, which is the path a
 * Cortex-M3 takes (no DSP extension). On a Cortex-M4 the library would use
 * __QADD in arm_pid_init_q31 (init only: same saturating sums); neither
 * arm_pid_q31 nor arm_mat_vec_mult_q31 has a DSP-extension path. The bench
 * requires its torques to equal the re-implementation's on every step.
 *
 * The library's instances are kept here (the layouts of cl_ctrl_t's match
 * them, but one type is not read through another): one controller only.
 */
#include "arm_math.h"
#include "cl_ctrl.h"
#include "cl_design.h"

static arm_pid_instance_q31 pid[3];
static const q31_t lqr_m[3 * 4] = CL_LQR_M;
static const arm_matrix_instance_q31 lqr = {3u, 4u, (q31_t *)lqr_m};

void cl_ctrl_init(cl_ctrl_t *S)
{
    (void)S;
    for (unsigned i = 0u; i < 3u; ++i) {
        pid[i].Kp = CL_KP;
        pid[i].Ki = CL_KI;
        pid[i].Kd = CL_KD;
        arm_pid_init_q31(&pid[i], 1);
    }
}

static q31_t velocity_error(int16_t omega, int16_t v_ref)
{
    const q31_t w = (q31_t)omega * 65536;
    return (q31_t)v_ref * CL_V_SCALE - (q31_t)(((q63_t)CL_R_Q31 * w) >> 31);
}

void cl_ctrl_prime(cl_ctrl_t *S, const int16_t omega[3], int16_t v_ref)
{
    (void)S;
    for (unsigned i = 0u; i < 3u; ++i) {
        const q31_t e = velocity_error(omega[i], v_ref);
        pid[i].state[0] = e;
        pid[i].state[1] = e;
        pid[i].state[2] = (q31_t)(((q63_t)pid[i].Kp * e) >> 31);
    }
}

void cl_ctrl_step_q31(cl_ctrl_t *S, const int16_t x[4], const int16_t omega[3], int16_t v_ref, int16_t tau[3])
{
    q31_t xv[4], u[3];
    (void)S;
    for (unsigned j = 0u; j < 4u; ++j) {
        xv[j] = (q31_t)x[j] * 65536;
    }
    arm_mat_vec_mult_q31(&lqr, xv, u);
    for (unsigned i = 0u; i < 3u; ++i) {
        const q31_t y = arm_pid_q31(&pid[i], velocity_error(omega[i], v_ref));
        const q63_t t = ((q63_t)u[i] + y) >> CL_OUT_SHIFT;
        tau[i] = (int16_t)((t > CL_TAU_LIMIT) ? CL_TAU_LIMIT : ((t < -CL_TAU_LIMIT) ? -CL_TAU_LIMIT : t));
    }
}
