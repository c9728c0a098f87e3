/*
 * pb_cmst_pair.h - the two control steps side by side, on the same inputs.
 *
 * A pair holds two controller instances with the design's coefficients
 * (PB_CTRL_COEFFS_INIT): one stepped by the generic pb_ctrl_step_q
 * (core/pb_control.c), the other by the step specialised to the design,
 * pb_ctrl_step_design_q (generated, build/generated/pb_ctrl_step_design.c).
 * Every pb_cmst_pair_step() gives both the same inputs and then, per step:
 *
 *   - the record of each: per wheel, little-endian, 15 bytes:
 *       tau (int16), integ (int32), deriv (int32), omega_prev (int16),
 *       v_ref_prev (int16), sat_prev (int8)
 *     i.e. the torque and every memory word the step leaves behind, 45
 *     bytes a step, is folded into that step's CRC-32 (pb_cmst_crc32.h);
 *   - the two records, and the two flags bytes, are compared: a step where
 *     they differ is a mismatch (the first one's index is kept);
 *   - each call is timed with SysTick (interrupts masked around it, the
 *     CPU clock, as the product image's PIL_CYCLES): min, max and sum of
 *     the ticks per step.
 *
 * The Python side (tests/test_cortex_m_selftest.py) builds the same
 * records from designer/bittrue.py and compares CRCs: the model holds
 * both steps to account, the on-target comparison each to the other.
 */
#ifndef PB_CMST_PAIR_H
#define PB_CMST_PAIR_H

#include <stdint.h>

#include "pb_control.h"

#define PB_CMST_GENERIC 0u
#define PB_CMST_DESIGN 1u
#define PB_CMST_NO_MISMATCH UINT32_MAX

typedef struct {
    uint32_t steps;
    uint32_t mismatches;     /* steps whose records or flags differ */
    uint32_t first_mismatch; /* index of the first, PB_CMST_NO_MISMATCH if none */
    uint32_t crc[2];         /* [PB_CMST_GENERIC], [PB_CMST_DESIGN] */
    uint32_t ticks_min[2];
    uint32_t ticks_max[2];
    uint64_t ticks_sum[2];
} pb_cmst_result_t;

typedef struct {
    pb_ctrl_q_t ctrl[2]; /* [PB_CMST_GENERIC], [PB_CMST_DESIGN] */
    pb_cmst_result_t r;
} pb_cmst_pair_t;

/** Both controllers initialised (unprimed) and the results zeroed. */
void pb_cmst_pair_init(pb_cmst_pair_t *p);

/** Both controllers reset (unprimed, memory zero); the results are kept. */
void pb_cmst_pair_reset(pb_cmst_pair_t *p);

/** The same memory into both: every wheel w[i], primed, flags 0. */
void pb_cmst_pair_load(pb_cmst_pair_t *p, const pb_wheel_state_q_t w[PB_WHEELS]);

/** One step of each on the same inputs; records, compares and times it. */
void pb_cmst_pair_step(pb_cmst_pair_t *p, const int16_t x[PB_STATES], const int16_t omega[PB_WHEELS],
                       int16_t v_ref);

#endif /* PB_CMST_PAIR_H */
