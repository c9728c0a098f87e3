/*
 * pb_sil.h - the firmware as a shared library, stepped in-process (SIL).
 *
 * The same core and codec as the host program, behind a small C API that
 * ctypes can call. No globals: the caller allocates each instance with the
 * size the library reports, so several instances can run side by side.
 *
 * Two levels:
 *   - controller: pb_sil_ctrl_* wrap the two control steps, the generic
 *     pb_ctrl_step_q and pb_ctrl_step_design_q (specialised to the design the
 *     library was built from), and expose their state, for the bit-exact
 *     comparison with designer/bittrue.py;
 *   - application: pb_sil_app_* feed wire messages to pb_app_on_message, so
 *     the supervisor and codec run exactly as on the host program.
 */
#ifndef PB_SIL_H
#define PB_SIL_H

#include <stddef.h>
#include <stdint.h>

#include "pb_control.h"

/** First 32 bits of the design hash the library was built from. */
uint32_t pb_sil_design_hash32(void);

/** Bytes to allocate for one controller instance. */
size_t pb_sil_ctrl_size(void);

/** Initialise with the built-in design's coefficients (pb_design.h). */
void pb_sil_ctrl_init(void *ctrl);

/** Initialise with caller-supplied coefficients (tests of other designs). */
void pb_sil_ctrl_init_coeffs(void *ctrl, const pb_ctrl_coeffs_q_t *coeffs);

/** sizeof(pb_ctrl_coeffs_q_t), so the caller can check its mirror of the struct. */
size_t pb_sil_coeffs_size(void);

/** One control step: pb_ctrl_step_q (the generic step, any coefficients). */
void pb_sil_ctrl_step(void *ctrl, const int16_t x[4], const int16_t omega[3], int16_t v_ref, int16_t tau[3]);

/**
 * One control step: pb_ctrl_step_design_q, specialised to the design of
 * pb_sil_design_hash32(); it ignores the instance's coefficients, so it is
 * only meaningful on an instance initialised with pb_sil_ctrl_init.
 */
void pb_sil_ctrl_step_design(void *ctrl, const int16_t x[4], const int16_t omega[3], int16_t v_ref,
                             int16_t tau[3]);

/** Set wheel i's memory (i < 3; other i are ignored) and mark the controller primed. */
void pb_sil_ctrl_set_wheel(void *ctrl, unsigned i, int32_t integ, int32_t deriv, int16_t omega_prev,
                           int16_t v_ref_prev, int8_t sat_prev);

/** Read wheel i's memory into the five outputs (i < 3; others leave them untouched). */
void pb_sil_ctrl_get_wheel(const void *ctrl, unsigned i, int32_t *integ, int32_t *deriv, int16_t *omega_prev,
                           int16_t *v_ref_prev, int8_t *sat_prev);

/** Flags of the last step (PB_CTRL_FLAG_*). */
uint8_t pb_sil_ctrl_flags(const void *ctrl);

/** Bytes to allocate for one application instance. */
size_t pb_sil_app_size(void);

/** Initialise the application; mode 0 lockstep, 1 realtime. */
void pb_sil_app_init(void *app, int mode);

/**
 * Hand one received message to the application and collect what it sends.
 *
 * @param out_ids   capacity PB_APP_MAX_OUT (4)
 * @param out_lens  capacity 4
 * @param out_data  capacity 4 * 8 bytes, message j at out_data[8 j]
 * @return number of messages sent (0..4)
 */
unsigned pb_sil_app_on_message(void *app, uint32_t can_id, const uint8_t *data, size_t len,
                               uint32_t *out_ids, uint8_t *out_lens, uint8_t *out_data);

/** Realtime tick; outputs as pb_sil_app_on_message. */
unsigned pb_sil_app_on_tick(void *app, uint32_t *out_ids, uint8_t *out_lens, uint8_t *out_data);

#endif /* PB_SIL_H */
