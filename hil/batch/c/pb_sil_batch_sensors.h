/*
 * pb_sil_batch_sensors.h - step 2 of pb_sil_batch.h: what one robot's
 * sensors read in one step, as hil/robot/sensors.py reads it.
 *
 * Inside the batch (pb_sil_batch.c calls it); the channel quantization
 * itself, pb_batch_to_raw, is public (pb_sil_batch.h). Compile with
 * -ffp-contract=off and never -ffast-math, as all of the batch.
 */
#ifndef PB_SIL_BATCH_SENSORS_H
#define PB_SIL_BATCH_SENSORS_H

#include <stdint.h>

#include "pb_sil_batch.h"
#include "pb_sil_batch_robot.h"

/**
 * The readings of robot R (configuration c) before its next period: the
 * plant read as finite (Sensors.sample's test), then IMU = x_s + bias +
 * std * n and the wheel speeds (eq. (16): theta = x / R, omega = v / R;
 * encoder counts when counts_per_rev > 0) + bias + std * n, each quantized
 * by pb_batch_to_raw and pushed through its latency FIFO. n is the noise of
 * step row = k - noise_k0 in the robot's rows (drawn by the caller; no row:
 * nothing added). imu[] and wheels[] get the raw words to send.
 *
 * Scaling and overflow: the plant and the readings are binary64 in SI units,
 * the same operations in the same order as the Python (so the same bits);
 * each raw word is saturated to its signal's range. Returns 1, or 0 with
 * R->res.status set when the robot stops: PB_BATCH_DIVERGED (the state is no
 * longer finite, so nothing of the step is sent) or PB_BATCH_NAN.
 */
int pb_batch_sense(const pb_batch_t *B, const pb_batch_robot_cfg_t *c, pb_batch_robot_t *R, uint32_t row,
                   int16_t imu[PB_BATCH_IMU], int16_t wheels[PB_BATCH_WHEELS]);

#endif /* PB_SIL_BATCH_SENSORS_H */
