/*
 * cl_mat_vec_mult_q31.c - A vec in q31; scaling and overflow behaviour in the header.
 */
#include "cl_mat_vec_mult_q31.h"

void cl_mat_vec_mult_q31(const cl_matrix_q31_t *A, const cl_q31_t *vec, cl_q31_t *dst)
{
    const unsigned cols = A->numCols;
    const cl_q31_t *row = A->pData;

    for (unsigned r = 0u; r < A->numRows; ++r, row += cols) {
        cl_q63_t sum = 0;
        unsigned c = 0u;
        for (; c + 2u <= cols; c += 2u) { /* two columns a turn */
            sum += (cl_q63_t)row[c] * vec[c];
            sum += (cl_q63_t)row[c + 1u] * vec[c + 1u];
        }
        if (c < cols) {
            sum += (cl_q63_t)row[c] * vec[c];
        }
        dst[r] = cl_wrap32(cl_asr63(sum, 31u));
    }
}
