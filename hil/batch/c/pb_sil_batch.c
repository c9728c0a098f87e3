/*
 * pb_sil_batch.c - the batched engine's loop; behaviour documented in pb_sil_batch.h.
 *
 * One robot-step is steps 1 to 6 of pb_sil_batch.h: the sensors
 * (pb_sil_batch_sensors.c) and the frames (pb_sil_batch_frames.c) apart,
 * the set-point, Hold, the recorded row, the headroom and the plant here.
 * Every floating-point line names the Python it mirrors: the same binary64
 * operations in the same order (hil/robot/sensors.py,
 * hil/runners/lockstep.py), so the bits are the same.
 */
#include "pb_sil_batch.h"

#include <string.h>

#include "pb_plant_model.h"
#include "pb_sil_batch_frames.h"
#include "pb_sil_batch_robot.h"
#include "pb_sil_batch_sensors.h"

/* max_abs[at] = max(max_abs[at], |v|); |INT32_MIN| saturates at INT32_MAX. */
static void track_abs(int32_t *max_abs, unsigned at, int32_t v)
{
    const int64_t a = (v < 0) ? -(int64_t)v : (int64_t)v;
    const int32_t a32 = (a > INT32_MAX) ? INT32_MAX : (int32_t)a;
    if (a32 > max_abs[at]) {
        max_abs[at] = a32;
    }
}

static int32_t set_point_of(const pb_batch_t *B, const pb_batch_robot_cfg_t *c, pb_batch_robot_t *R, uint32_t k)
{
    while (R->seg_i + 1u < c->seg_n && B->seg_step[c->seg_off + R->seg_i + 1u] <= k) {
        ++R->seg_i;
    }
    return B->seg_raw[c->seg_off + R->seg_i];
}

void pb_batch_init(pb_batch_t *B, pb_batch_robot_t *robots)
{
    if (B == NULL || robots == NULL) {
        return;
    }
    B->capture_n = 0u;
    for (uint32_t i = 0u; i < B->n_robots; ++i) {
        const pb_batch_robot_cfg_t *c = &B->cfg[i];
        pb_batch_robot_t *R = &robots[i];
        memset(R, 0, sizeof *R);
        pb_app_init(&R->app, PB_RUN_LOCKSTEP);
        memcpy(R->y, c->y0, sizeof R->y);
        R->v_raw = set_point_of(B, c, R, 0u); /* setpoint_raw(scenario.setpoint(0.0)) */
        R->in_handshake = 1u;
        pb_batch_send_setpoint(B, R, i, 0u, R->v_raw);
        R->in_handshake = 0u;
        if (!R->got_status) {
            R->res.status = PB_BATCH_NO_STATUS;
        } else if (c->n_steps == 0u) {
            R->res.status = PB_BATCH_DONE;
        }
    }
}

/* One step k of robot i: lockstep.py Lockstep.run, one iteration. Returns 0 when the robot stopped. */
static int step_robot(pb_batch_t *B, pb_batch_robot_t *R, uint32_t i, uint32_t k)
{
    const pb_batch_robot_cfg_t *c = &B->cfg[i];
    const int32_t want = set_point_of(B, c, R, k);
    int16_t imu[PB_BATCH_IMU], wheels[PB_BATCH_WHEELS];
    double tau[3];
    uint32_t row;

    if ((c->imu_noise_row >= 0 || c->enc_noise_row >= 0)
        && (k < B->noise_k0 || k - B->noise_k0 >= B->noise_steps)) {
        R->res.status = PB_BATCH_BAD_CALL;
        return 0;
    }
    if (k < B->out_k0 || k - B->out_k0 >= B->out_stride) {
        R->res.status = PB_BATCH_BAD_CALL;
        return 0;
    }
    row = k - B->noise_k0;

    /* Sensors.sample (pb_sil_batch_sensors.h) */
    if (!pb_batch_sense(B, c, R, row, imu, wheels)) {
        return 0;
    }

    /* the step's messages: SETPOINT when V_REF changed, IMU, WHEELS(k), SYNC(k) */
    pb_batch_send_step(B, R, i, k, want, imu, wheels);

    /* Hold.apply: np.array(raw, dtype=float) * tau_lsb, or the last command, or zero */
    if (R->got_torque) {
        for (unsigned j = 0u; j < 3u; ++j) {
            tau[j] = (double)R->torque[j] * B->tau_lsb;
            R->hold_last[j] = tau[j];
        }
        R->hold_missed = 0u;
    } else {
        if (R->res.missed_steps < UINT32_MAX) {
            ++R->res.missed_steps;
        }
        if (R->hold_missed < UINT32_MAX) {
            ++R->hold_missed;
        }
        for (unsigned j = 0u; j < 3u; ++j) {
            tau[j] = (R->hold_missed <= c->hold_periods) ? R->hold_last[j] : 0.0;
        }
    }

    /* the row: the state before the period, the torques applied, the last STATUS */
    {
        const size_t at = (size_t)i * B->out_stride + (k - B->out_k0);
        for (unsigned j = 0u; j < 5u; ++j) {
            if (B->out_col[j] != NULL) {
                B->out_col[j][at] = R->y[1u + j];
            }
        }
        for (unsigned j = 0u; j < 3u; ++j) {
            if (B->out_col[5u + j] != NULL) {
                B->out_col[5u + j][at] = tau[j];
            }
        }
        if (B->out_fw_state != NULL) {
            B->out_fw_state[at] = R->res.last_state;
        }
        if (B->out_fw_reason != NULL) {
            B->out_fw_reason[at] = R->res.last_reason;
        }
        if (B->out_tau_raw != NULL) {
            for (unsigned j = 0u; j < 3u; ++j) {
                B->out_tau_raw[3u * at + j] = R->got_torque ? R->torque[j] : (int16_t)0;
            }
        }
    }

    /* headroom and saturation */
    for (unsigned j = 0u; j < PB_BATCH_IMU; ++j) {
        track_abs(R->res.max_abs, PB_BATCH_ABS_INPUTS + j, imu[j]);
    }
    for (unsigned j = 0u; j < PB_BATCH_WHEELS; ++j) {
        track_abs(R->res.max_abs, PB_BATCH_ABS_INPUTS + PB_BATCH_IMU + j, wheels[j]);
    }
    track_abs(R->res.max_abs, PB_BATCH_ABS_V_REF, R->v_raw);
    if (R->got_torque) {
        int sat = 0;
        for (unsigned j = 0u; j < 3u; ++j) {
            track_abs(R->res.max_abs, PB_BATCH_ABS_TAU + j, R->torque[j]);
            sat |= (R->torque[j] >= R->app.ctrl.c.tau_limit || R->torque[j] <= -R->app.ctrl.c.tau_limit);
        }
        if (sat && R->res.sat_steps < UINT32_MAX) {
            ++R->res.sat_steps;
        }
    }
    for (unsigned j = 0u; j < PB_WHEELS; ++j) {
        track_abs(R->res.max_abs, PB_BATCH_ABS_INTEG + j, R->app.ctrl.w[j].integ);
        track_abs(R->res.max_abs, PB_BATCH_ABS_DERIV + j, R->app.ctrl.w[j].deriv);
    }

    /* Plant.step(tau, ts): substeps RK4 steps, the torques held */
    pb_plant_period(&B->params[(size_t)i * B->n_params], R->y, tau, B->period_s, B->substeps);
    ++R->res.steps_done;
    return 1;
}

uint32_t pb_batch_run(pb_batch_t *B, pb_batch_robot_t *robots, uint32_t k1)
{
    uint32_t running = 0u;
    if (B == NULL || robots == NULL) {
        return 0u;
    }
    for (uint32_t i = 0u; i < B->n_robots; ++i) {
        pb_batch_robot_t *R = &robots[i];
        const uint32_t n = B->cfg[i].n_steps;
        const uint32_t end = (k1 < n) ? k1 : n;
        if (R->res.status != PB_BATCH_RUNNING) {
            continue;
        }
        while (R->k < end && step_robot(B, R, i, R->k)) {
            ++R->k;
        }
        if (R->res.status == PB_BATCH_RUNNING) {
            if (R->k >= n) {
                R->res.status = PB_BATCH_DONE;
            } else {
                ++running;
            }
        }
    }
    return running;
}

void pb_batch_results(const pb_batch_t *B, const pb_batch_robot_t *robots, pb_batch_result_t *out)
{
    if (B == NULL || robots == NULL || out == NULL) {
        return;
    }
    for (uint32_t i = 0u; i < B->n_robots; ++i) {
        out[i] = robots[i].res;
        memcpy(out[i].y, robots[i].y, sizeof out[i].y);
    }
}
