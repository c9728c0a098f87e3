/*
 * pb_sil_batch.h - N simulated robots in lockstep with N firmware instances, in one C loop.
 *
 * The batched engine of hil/batch/engine.py. Per robot, each step k does
 * what one `pipebot hil --transport sil` run does in Python
 * (hil/runners/lockstep.py Lockstep.run), with the same operations in the same
 * order, so every torque and every recorded float is the same bit for bit:
 *
 *   1. the set-point: the raw V_REF of step k (from the robot's segments);
 *      a SETPOINT(V_REF, MODE = RUN) when it differs from the last one sent;
 *   2. the sensors (hil/robot/sensors.py): the plant read as finite (else the
 *      robot stops: PB_BATCH_DIVERGED), IMU = x_s + bias + std * n, the
 *      encoders (eq. (16): theta = x / R, omega = v / R; counts when
 *      counts_per_rev > 0) + bias + std * n, each quantized like
 *      Channel.to_raw (pb_batch_to_raw) and delayed by its latency FIFO;
 *   3. IMU, WHEELS(STEP = k), SYNC(STEP = k), packed with the firmware's own
 *      codec (pb_messages.h) and handed to pb_app_on_message; each answer is
 *      booked as the harness books it: the first TORQUE with STEP = k is the
 *      step's answer, another TORQUE is late, a STATUS is the firmware's
 *      state from then on;
 *   4. Hold (hil/contract/hold.py): the answered torque raw * TORQUE scale, or the
 *      last one for hold_periods periods without an answer, then zero;
 *   5. the recorded row (hil/results/recorder.py): the state BEFORE the
 *      period, the torques applied, the last STATUS's state and reason;
 *   6. the plant period: pb_plant_period (pb_plant_model.h, C generated
 *      from designer/model.py), zero-order hold over the period.
 *
 * The noise n is drawn by the caller from the very generators the single run
 * uses (numpy, one per sensor, spawned from the scenario's seed), in blocks
 * of steps, and passed in: this file draws nothing.
 *
 * Memory: every array is the caller's (no heap, no globals); the instances
 * are pb_batch_robot_t, sized by pb_batch_robot_size(). Steps are run in
 * blocks k0 <= k < k1 (pb_batch_run), robot after robot within a block, so
 * the noise of only one block need exist at a time. Single-threaded; two
 * batches (two pb_batch_t with their own arrays) may run in two threads.
 *
 * Floating point: compile with -ffp-contract=off and never -ffast-math (a
 * fused multiply-add or a reassociation would change bits); floor() is the
 * C library's, like Python's math.floor / numpy.floor.
 */
#ifndef PB_SIL_BATCH_H
#define PB_SIL_BATCH_H

#include <stddef.h>
#include <stdint.h>

#include "pb_app.h"

#define PB_BATCH_IMU 4u      /**< PHI, PHIDOT, PSI, PSIDOT */
#define PB_BATCH_WHEELS 3u   /**< OMEGA1, OMEGA2, OMEGA3 */
#define PB_BATCH_CHANNELS 7u /**< the IMU's four, then the wheels' three */
#define PB_BATCH_COLUMNS 8u  /**< recorded doubles per step: v, phi, phidot, psi, psidot, tau1..3 */
#define PB_BATCH_MAX_SEEN 16u /**< supervisor states remembered per robot (states_seen) */

/*
 * max |raw| per robot (PB_BATCH_ABS_*): the eight input signals as sent, the
 * three torques as answered, the three integrators and the three derivative
 * states of the controller after each period.
 */
#define PB_BATCH_ABS_INPUTS 0u  /* 0..6: PHI, PHIDOT, PSI, PSIDOT, OMEGA1..3 */
#define PB_BATCH_ABS_V_REF 7u
#define PB_BATCH_ABS_TAU 8u     /* 8..10 */
#define PB_BATCH_ABS_INTEG 11u  /* 11..13 */
#define PB_BATCH_ABS_DERIV 14u  /* 14..16 */
#define PB_BATCH_N_ABS 17u

/* pb_batch_result_t.status */
#define PB_BATCH_RUNNING 0   /**< steps left */
#define PB_BATCH_DONE 1      /**< all n_steps run */
#define PB_BATCH_DIVERGED 2  /**< stopped at step steps_done: the plant state was not finite */
#define PB_BATCH_NO_STATUS 3 /**< the firmware did not answer the set-point with a STATUS */
#define PB_BATCH_NAN 4       /**< a reading to quantize was NaN (cannot happen after the finite check) */
#define PB_BATCH_BAD_CALL 5  /**< the noise or output arrays did not cover a step: nothing of it done */

/**
 * One channel's way onto the wire: hil.robot.sensors.Channel.to_raw.
 * All fields are exact in binary64 (powers of two and small integers).
 */
typedef struct {
    double scale;   /**< 2^frac_bits of the channel's QFormat */
    double bound;   /**< (max(|sig_min|, |sig_max|) + 1) * 2^-frac_bits: the pre-clip */
    int32_t fmt_min, fmt_max; /**< the QFormat's word */
    int32_t sig_min, sig_max; /**< the signal's DBC range */
} pb_batch_chan_t;

/** One robot's scenario (caller-filled; hil/batch/inputs.py). */
typedef struct {
    double y0[6];           /**< initial [x, v, phi, phidot, psi, psidot], SI */
    double wheel_radius_m;  /**< R of eq. (16) */
    double imu_bias[4];     /**< rad, rad/s */
    double imu_std[4];
    double enc_bias;        /**< rad/s */
    double enc_std;
    double enc_cpr;         /**< counts per revolution (an integer); 0: ideal encoder */
    double enc_lsb_radps;   /**< 2 pi / (C T), as Encoders.speed_lsb_radps computes it; 0 when C = 0 */
    int32_t imu_noise_row;  /**< this robot's row in imu_noise, -1: every IMU std is 0 and nothing is drawn */
    int32_t enc_noise_row;  /**< the same for enc_noise */
    uint32_t imu_latency;   /**< periods (the caller bounds it: sensors.py MAX_LATENCY_PERIODS) */
    uint32_t enc_latency;
    uint32_t imu_fifo_off;  /**< its first word in imu_fifo (imu_latency * 4 words are its own) */
    uint32_t enc_fifo_off;  /**< its first word in enc_fifo (enc_latency * 3 words) */
    uint32_t n_steps;       /**< steps this robot runs */
    uint32_t hold_periods;  /**< [actuators] hold_periods */
    uint32_t seg_off;       /**< its first set-point segment in seg_step / seg_raw */
    uint32_t seg_n;         /**< its segments (>= 1; seg_step[seg_off] == 0) */
} pb_batch_robot_cfg_t;

/** What one robot did (pb_batch_results). */
typedef struct {
    double y[6];           /**< the plant state now (after the last period run; at a stop, the state read) */
    int32_t max_abs[PB_BATCH_N_ABS]; /**< PB_BATCH_ABS_* */
    uint32_t steps_done;   /**< rows recorded */
    uint32_t sat_steps;    /**< steps whose answered torque hit +-tau_limit on some wheel */
    uint32_t missed_steps; /**< steps without an answer (Hold acted) */
    uint32_t late_answers; /**< TORQUEs answering another step: booked, not acted on */
    int32_t status;        /**< PB_BATCH_RUNNING, _DONE, _DIVERGED, _NO_STATUS, _NAN */
    uint32_t n_seen;       /**< supervisor states seen (may exceed PB_BATCH_MAX_SEEN: then the rest is cut) */
    uint8_t seen[PB_BATCH_MAX_SEEN]; /**< STATUS.STATE, each differing from the one before */
    uint8_t last_state;    /**< STATE of the last STATUS */
    uint8_t last_reason;   /**< REASON of the last STATUS */
    uint8_t pad[2];
} pb_batch_result_t;

/** One frame of the capture, in the order it crossed (tx: harness to firmware). */
typedef struct {
    uint32_t step;   /**< k of the step it belongs to; the handshake's are step 0 with handshake = 1 */
    uint32_t can_id;
    uint8_t len;
    uint8_t tx;      /**< 1: sent to the firmware, 0: received from it */
    uint8_t handshake; /**< 1: the set-point exchange before the first step */
    uint8_t pad;
    uint8_t data[8];
} pb_batch_frame_t;

/**
 * The batch: sizes, the design's constants and every array (caller-owned).
 * Output pointers may be NULL (nothing recorded there). A per-step output of
 * robot i at step k is at [i * out_stride + (k - out_k0)] (times 3 for
 * out_tau_raw), so the caller may pass whole-run arrays (out_k0 = 0) or
 * block buffers (out_k0 = the block's k0).
 */
typedef struct {
    uint32_t n_robots;
    uint32_t n_params;      /**< doubles per robot in params: PB_PLANT_N_PARAMS */
    uint32_t substeps;      /**< RK4 sub-steps per period (hil/robot/plant.py HIL_SUBSTEPS) */
    int32_t capture_robot;  /**< robot whose frames are captured, -1: none */
    double period_s;        /**< T = 1 / rate_hz */
    double tau_lsb;         /**< N*m per raw torque (the DBC's TORQUE scale) */
    pb_batch_chan_t chan[PB_BATCH_CHANNELS];
    const pb_batch_robot_cfg_t *cfg; /**< [n_robots] */
    const double *params;   /**< [n_robots][n_params]: hil.robot.plant_c.plant_params */
    const uint32_t *seg_step; /**< set-point segments: first step of each, increasing per robot */
    const int32_t *seg_raw;   /**< raw V_REF from that step on */
    int16_t *imu_fifo;      /**< latency FIFO words, see cfg offsets */
    int16_t *enc_fifo;
    const double *imu_noise; /**< [rows][noise_steps][4]: standard normal draws of steps noise_k0.. */
    const double *enc_noise; /**< [rows][noise_steps][3] */
    uint32_t noise_steps;
    uint32_t noise_k0;
    uint32_t out_stride;
    uint32_t out_k0;
    double *out_col[PB_BATCH_COLUMNS]; /**< v, phi, phidot, psi, psidot (before the period), tau1..3 (applied) */
    uint8_t *out_fw_state;  /**< STATE of the last STATUS at the row */
    uint8_t *out_fw_reason;
    int16_t *out_tau_raw;   /**< the answered raw torques (0 without an answer) */
    pb_batch_frame_t *capture; /**< capture_cap frames; capture_n counts those written */
    uint32_t capture_cap;
    uint32_t capture_n;     /**< written by the library; frames beyond capture_cap are counted, not stored */
} pb_batch_t;

/** One robot and its firmware instance (opaque: defined in pb_sil_batch_robot.h). */
typedef struct pb_batch_robot pb_batch_robot_t;

/** Bytes of one instance (the caller allocates n_robots of them, contiguous). */
size_t pb_batch_robot_size(void);

/**
 * sizeof and field offsets of the shared structs, for the caller's mirror
 * (hil/batch/clib.py checks them): which = 0 pb_batch_t, 1
 * pb_batch_robot_cfg_t, 2 pb_batch_result_t, 3 pb_batch_frame_t,
 * 4 pb_batch_chan_t. Writes up to max offsets into offsets (in declaration
 * order) and returns sizeof, or 0 for an unknown which.
 */
size_t pb_batch_layout(unsigned which, size_t *offsets, size_t max);

/**
 * Channel.to_raw: clip to +-bound, round half away from zero
 * (floor(|v| 2^f + 0.5) with its sign), clamp to the word, then to the
 * signal's range. Infinities saturate.
 *
 * Scaling and overflow: value is a real number; the result is the raw word
 * of the channel's format, never outside [sig_min, sig_max]. |v| 2^f + 0.5 is
 * at most bound 2^f + 0.5 < 2^31 for 16-bit words, so the conversion to
 * int32 is exact. Returns 0, or -1 for NaN (then *raw is untouched).
 */
int pb_batch_to_raw(const pb_batch_chan_t *c, double value, int32_t *raw);

/**
 * Initialise every robot: the firmware application (pb_app_init, lockstep,
 * as pb_sil_app_init(app, 0)), the plant at y0, the set-point handshake
 * (SETPOINT of step 0's V_REF answered by a STATUS: PB_BATCH_NO_STATUS
 * otherwise) and the counters. The capture (if any) restarts.
 */
void pb_batch_init(pb_batch_t *B, pb_batch_robot_t *robots);

/**
 * Run every robot that has not stopped from the step it is at up to k1
 * (exclusive) or its n_steps. The noise arrays must hold steps noise_k0 ..
 * noise_k0 + noise_steps - 1 and the outputs steps out_k0 .. out_k0 +
 * out_stride - 1 of those steps, else the robot stops with
 * PB_BATCH_BAD_CALL and nothing of that step is done.
 * Returns the number of robots still running afterwards.
 *
 * Scaling and overflow: the plant and the sensors are binary64 in SI units
 * (no scaling); a state that is no longer finite stops its robot before it
 * is read (PB_BATCH_DIVERGED), so no NaN reaches the quantization, which
 * saturates every other value to its signal's range. The firmware's
 * integers are its own (pb_control.h). Every counter of pb_batch_result_t
 * saturates at UINT32_MAX; max_abs saturates at INT32_MAX.
 */
uint32_t pb_batch_run(pb_batch_t *B, pb_batch_robot_t *robots, uint32_t k1);

/** Copy every robot's result into out[n_robots]. */
void pb_batch_results(const pb_batch_t *B, const pb_batch_robot_t *robots, pb_batch_result_t *out);

#endif /* PB_SIL_BATCH_H */
