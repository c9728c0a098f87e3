/*
 * pb_sil_batch_frames.h - step 3 of pb_sil_batch.h: the frames between the
 * harness and one robot's firmware instance, as hil/runners/lockstep.py
 * sends and books them.
 *
 * Inside the batch (pb_sil_batch.c calls these). Each message is packed
 * with the firmware's own codec (pb_messages.h), captured when its robot is
 * the batch's capture_robot, and handed to pb_app_on_message; each answer
 * is captured and booked: the first TORQUE with STEP = k mod 2^16 is the
 * step's answer (got_torque, torque[]), another TORQUE is late
 * (res.late_answers), a STATUS is the firmware's state from then on
 * (res.last_state, res.last_reason, and res.seen unless in the handshake).
 * Integers only; every count saturates at UINT32_MAX, but res.n_seen,
 * which stops at PB_BATCH_MAX_SEEN + 1 ("cut").
 */
#ifndef PB_SIL_BATCH_FRAMES_H
#define PB_SIL_BATCH_FRAMES_H

#include <stdint.h>

#include "pb_sil_batch.h"
#include "pb_sil_batch_robot.h"

/** SETPOINT(V_REF = v_raw, MODE = RUN) to robot i in step k, its answers booked. */
void pb_batch_send_setpoint(pb_batch_t *B, pb_batch_robot_t *R, uint32_t i, uint32_t k, int32_t v_raw);

/**
 * The messages of step k to robot i: a SETPOINT when `want` (the step's raw
 * V_REF) differs from the last one sent, then IMU (imu[]), WHEELS (wheels[],
 * STEP = k mod 2^16) and SYNC (STEP = k mod 2^16), the answers booked. The
 * step's answer is cleared first, so R->got_torque says whether it came.
 */
void pb_batch_send_step(pb_batch_t *B, pb_batch_robot_t *R, uint32_t i, uint32_t k, int32_t want,
                        const int16_t imu[PB_BATCH_IMU], const int16_t wheels[PB_BATCH_WHEELS]);

#endif /* PB_SIL_BATCH_FRAMES_H */
