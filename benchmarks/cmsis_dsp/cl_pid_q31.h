/*
 * cl_pid_q31.h - CMSIS-DSP's Q31 PID (arm_pid_init_q31, arm_pid_q31), re-implemented
 * from its documented algorithm for measurement; see cl_q31.h for the source.
 *
 * The algorithm (CMSIS-DSP "PID Motor Control"):
 *     y[n] = y[n-1] + A0 x[n] + A1 x[n-1] + A2 x[n-2]
 *     A0 = Kp + Ki + Kd,  A1 = -Kp - 2 Kd,  A2 = Kd
 * the incremental ("velocity") form: the integral is y itself, so there is
 * no separate integrator to clamp, no derivative filter (Kd acts on the raw
 * second difference of the input), and nothing limits y.
 *
 * Scaling and overflow behaviour (as CMSIS's arm_pid_q31): the three
 * products are q31 x q31 in a 64-bit accumulator (2.62 format, one guard
 * bit, additions not saturated); the accumulator is shifted right by 31
 * (truncation: floor, cl_asr63) and its low 32 bits kept (wrap-around,
 * cl_wrap32); y[n-1] is added with 32-bit wrap-around (cl_add32_wrap).
 * The documentation's "then saturated to 1.31 format" is not what the code
 * does, and not what this does: a y that leaves [-1, 1) wraps to the other
 * end. The init saturates A0 and A1 (clip_q63_to_q31, the non-DSP path of
 * arm_pid_init_q31; the DSP path's __QADD saturates the same way).
 *
 * State: state[0] = x[n-1], state[1] = x[n-2], state[2] = y[n-1].
 */
#ifndef CL_PID_Q31_H
#define CL_PID_Q31_H

#include <string.h>

#include "cl_q31.h"

typedef struct {
    cl_q31_t A0, A1, A2;
    cl_q31_t state[3];
    cl_q31_t Kp, Ki, Kd;
} cl_pid_q31_t;

/** A0, A1, A2 from Kp, Ki, Kd (saturating); the state zeroed when reset_state is non-zero. */
static inline void cl_pid_init_q31(cl_pid_q31_t *S, int reset_state)
{
    S->A0 = cl_clip_q63_to_q31((cl_q63_t)cl_clip_q63_to_q31((cl_q63_t)S->Kp + S->Ki) + S->Kd);
    S->A1 = -cl_clip_q63_to_q31((cl_q63_t)cl_clip_q63_to_q31((cl_q63_t)S->Kd + S->Kd) + S->Kp);
    S->A2 = S->Kd;
    if (reset_state) {
        memset(S->state, 0, sizeof S->state);
    }
}

/** One sample: y[n] from x[n] = in; see the scaling and overflow behaviour above. */
static inline cl_q31_t cl_pid_q31(cl_pid_q31_t *S, cl_q31_t in)
{
    cl_q63_t acc = (cl_q63_t)S->A0 * in;
    acc += (cl_q63_t)S->A1 * S->state[0];
    acc += (cl_q63_t)S->A2 * S->state[1];
    const cl_q31_t out = cl_add32_wrap(cl_wrap32(cl_asr63(acc, 31u)), S->state[2]);
    S->state[1] = S->state[0];
    S->state[0] = in;
    S->state[2] = out;
    return out;
}

#endif /* CL_PID_Q31_H */
