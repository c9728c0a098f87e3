/*
 * cl_q31.h - the q31/q63 arithmetic of CMSIS-DSP, as its code does it on GCC.
 *
 * Part of a re-implementation, for measurement only, of the two CMSIS-DSP
 * functions a Cortex-M user would reach for to build pipebot's controller:
 * arm_mat_vec_mult_q31 (cl_mat_vec_mult_q31.h) and arm_pid_q31
 * (cl_pid_q31.h). Written from the library's documentation and its
 * algorithm (CMSIS-DSP, github.com/ARM-software/CMSIS-DSP, commit ec1bb75,
 * Include/dsp/controller_functions.h and
 * Source/MatrixFunctions/arm_mat_vec_mult_q31.c; the PID group page,
 * arm-software.github.io/CMSIS_5/DSP/html/group__PID.html), not copied.
 * CMSIS-DSP is not a dependency of pipebot: these files exist to measure
 * what it would cost and what it would compute (benchmarks/bench_cmsis_compare.py).
 *
 * q31_t is a Q1.31 fraction in an int32_t, q63_t an int64_t accumulator.
 * CMSIS's code relies on three behaviours C11 leaves to the implementation,
 * all defined by GCC ("Integers implementation" in the GCC manual) the way
 * CMSIS needs them; the helpers below name them so the reader sees where:
 *   - cl_asr63: `acc >> 31` on a negative q63 is an arithmetic shift (floor),
 *     i.e. truncation towards minus infinity, never rounding;
 *   - cl_wrap32: `(q31_t) acc` keeps the low 32 bits: wrap-around, no
 *     saturation (arm_pid_q31's documentation says "saturated to 1.31",
 *     its code does not saturate);
 *   - cl_add32_wrap: `out += state` on q31 wraps as two's complement.
 * pipebot's core (firmware/core/pb_q.h) avoids all three on purpose.
 */
#ifndef CL_Q31_H
#define CL_Q31_H

#include <stdint.h>

typedef int32_t cl_q31_t;
typedef int64_t cl_q63_t;

/** floor(x / 2^s): GCC's arithmetic right shift of a signed value. */
static inline cl_q63_t cl_asr63(cl_q63_t x, unsigned s)
{
    return x >> s;
}

/** The low 32 bits of x as a signed number: CMSIS's (q31_t) cast (GCC: modulo 2^32). */
static inline cl_q31_t cl_wrap32(cl_q63_t x)
{
    return (cl_q31_t)x;
}

/** a + b modulo 2^32, as two's-complement q31 addition wraps on Cortex-M. */
static inline cl_q31_t cl_add32_wrap(cl_q31_t a, cl_q31_t b)
{
    return (cl_q31_t)((uint32_t)a + (uint32_t)b);
}

/** Saturate to q31: CMSIS's clip_q63_to_q31 (used by arm_pid_init_q31 without DSP extensions). */
static inline cl_q31_t cl_clip_q63_to_q31(cl_q63_t x)
{
    return (x > INT32_MAX) ? INT32_MAX : ((x < INT32_MIN) ? INT32_MIN : (cl_q31_t)x);
}

#endif /* CL_Q31_H */
