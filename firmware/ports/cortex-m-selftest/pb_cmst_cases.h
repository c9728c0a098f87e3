/*
 * pb_cmst_cases.h - the self-test's three sets of inputs, generated on the target.
 *
 * The same sets as tests/test_bitexact.py runs on x86 through the SIL
 * library, generated here from a seed so that the host sends a few bytes,
 * not megabytes, and regenerates them in Python to run designer/bittrue.py.
 * Every draw is pb_cmst_draw() (pb_cmst_rng.h) on one xorshift32 stream,
 * in exactly the order written below; "word" is the int16 range
 * [-32768, 32767] (every input format of the design is a full int16 word:
 * the Python side checks it), IL and DL are PB_PID_I_LIMIT and
 * PB_PID_D_LIMIT.
 *
 * Random states (pb_cmst_random): n steps, each from freshly drawn memory:
 *     x[0..3], omega[0..2], v_ref: word each;
 *     then per wheel 0..2: integ in [-IL, IL], deriv in [-DL, DL],
 *     omega_prev, v_ref_prev: word, sat_prev in [-1, 1];
 *   loaded into both controllers (primed), one step.
 *
 * Extremes (pb_cmst_extremes): no stream. Every combination of
 *     (phi, phidot, psi, psidot, omega_a, omega_b, v_ref), each one of
 *     (-32768, 0, 32767), in itertools.product order (the last changes
 *     fastest), omega = (omega_a, omega_b, omega_a); for each, the three
 *     memories, every wheel the same:
 *       (0, 0, 0, 0, 0), (IL, DL, 32767, 32767, +1), (-IL, -DL, -32768, -32768, -1);
 *   3^7 x 3 = 6561 steps.
 *
 * Trajectories (pb_cmst_trajectories): runs x steps; each run from reset
 *     (unprimed, memory zero) with x = omega = v_ref = 0; every step
 *     x[j] += draw(-800, 800) for j = 0..3, omega[i] += draw(-300, 300) for
 *     i = 0..2, v_ref += draw(-500, 500), each clamped to the word, then one
 *     step: the memory is carried from step to step.
 *
 * Results accumulate in p->r (pb_cmst_pair.h).
 */
#ifndef PB_CMST_CASES_H
#define PB_CMST_CASES_H

#include <stdint.h>

#include "pb_cmst_pair.h"

/** 3^7 combinations of input extremes x 3 memories. */
#define PB_CMST_EXTREME_STEPS (3u * 3u * 3u * 3u * 3u * 3u * 3u * 3u)

/** n random states from seed (non-zero). */
void pb_cmst_random(pb_cmst_pair_t *p, uint32_t seed, uint32_t n);

/** Every combination of input extremes, with each of the three memories. */
void pb_cmst_extremes(pb_cmst_pair_t *p);

/** runs random-walk trajectories of steps steps each, from seed (non-zero). */
void pb_cmst_trajectories(pb_cmst_pair_t *p, uint32_t seed, uint32_t runs, uint32_t steps);

#endif /* PB_CMST_CASES_H */
