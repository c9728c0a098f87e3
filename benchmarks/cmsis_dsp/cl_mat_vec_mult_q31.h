/*
 * cl_mat_vec_mult_q31.h - CMSIS-DSP's arm_mat_vec_mult_q31, re-implemented from its
 * algorithm for measurement; see cl_q31.h for the source.
 *
 * dst[r] = (sum over c of A[r][c] * vec[c]) >> 31, per row.
 *
 * Scaling and overflow behaviour (as CMSIS's scalar Cortex-M path): each
 * product q31 x q31 is exact in a 64-bit accumulator (2.62, one guard bit;
 * the sums are not saturated, so more than two full-scale products can
 * overflow it: CMSIS's advice is to scale the input down by log2(numCols)
 * bits); the result is shifted right by 31 (truncation, floor) and its low
 * 32 bits kept (wrap-around: the code's comment says "saturate", the code
 * casts). Like the library, it is a function compiled on its own (a library
 * call, not specialised to the matrix), over rows that are not in a group
 * of four two columns at a time.
 */
#ifndef CL_MAT_VEC_MULT_Q31_H
#define CL_MAT_VEC_MULT_Q31_H

#include <stdint.h>

#include "cl_q31.h"

/** CMSIS's arm_matrix_instance_q31: row-major data. */
typedef struct {
    uint16_t numRows;
    uint16_t numCols;
    const cl_q31_t *pData;
} cl_matrix_q31_t;

/** dst[0 .. numRows-1] = A vec, q31; see the scaling and overflow behaviour above. */
void cl_mat_vec_mult_q31(const cl_matrix_q31_t *A, const cl_q31_t *vec, cl_q31_t *dst);

#endif /* CL_MAT_VEC_MULT_Q31_H */
