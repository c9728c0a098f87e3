/*
 * cl_ctrl.c - the CMSIS-DSP-style controller step; see cl_ctrl.h.
 */
#include "cl_ctrl.h"

#include "cl_design.h"

static const cl_q31_t lqr_m[3 * 4] = CL_LQR_M;

void cl_ctrl_init(cl_ctrl_t *S)
{
    S->lqr.numRows = 3u;
    S->lqr.numCols = 4u;
    S->lqr.pData = lqr_m;
    for (unsigned i = 0u; i < 3u; ++i) {
        S->pid[i].Kp = CL_KP;
        S->pid[i].Ki = CL_KI;
        S->pid[i].Kd = CL_KD;
        cl_pid_init_q31(&S->pid[i], 1);
    }
}

/* e_i = V_d - R w_i in q31 of CL_E_FULL_SCALE_MPS (cannot wrap: cl_design.h). */
static cl_q31_t velocity_error(int16_t omega, int16_t v_ref)
{
    const cl_q31_t w = (cl_q31_t)omega * 65536;
    return (cl_q31_t)v_ref * CL_V_SCALE - cl_wrap32(cl_asr63((cl_q63_t)CL_R_Q31 * w, 31u));
}

void cl_ctrl_prime(cl_ctrl_t *S, const int16_t omega[3], int16_t v_ref)
{
    for (unsigned i = 0u; i < 3u; ++i) {
        const cl_q31_t e = velocity_error(omega[i], v_ref);
        S->pid[i].state[0] = e;
        S->pid[i].state[1] = e;
        S->pid[i].state[2] = cl_wrap32(cl_asr63((cl_q63_t)S->pid[i].Kp * e, 31u));
    }
}

void cl_ctrl_step_q31(cl_ctrl_t *S, const int16_t x[4], const int16_t omega[3], int16_t v_ref, int16_t tau[3])
{
    cl_q31_t xv[4], u[3];
    for (unsigned j = 0u; j < 4u; ++j) {
        xv[j] = (cl_q31_t)x[j] * 65536;
    }
    cl_mat_vec_mult_q31(&S->lqr, xv, u);
    for (unsigned i = 0u; i < 3u; ++i) {
        const cl_q31_t y = cl_pid_q31(&S->pid[i], velocity_error(omega[i], v_ref));
        const cl_q63_t t = cl_asr63((cl_q63_t)u[i] + y, CL_OUT_SHIFT);
        tau[i] = (int16_t)((t > CL_TAU_LIMIT) ? CL_TAU_LIMIT : ((t < -CL_TAU_LIMIT) ? -CL_TAU_LIMIT : t));
    }
}
