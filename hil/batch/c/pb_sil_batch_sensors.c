/*
 * pb_sil_batch_sensors.c - step 2 of pb_sil_batch.h: the sensors of one
 * robot-step, quantized and delayed; see pb_sil_batch_sensors.h.
 *
 * Every floating-point line below names the Python it mirrors: the same
 * binary64 operations in the same order (hil/robot/sensors.py), so the bits
 * are the same.
 */
#include "pb_sil_batch_sensors.h"

#include <math.h>
#include <string.h>

/* 2 pi as Python computes `2.0 * math.pi` (exact: a doubling). */
#define PB_TWO_PI 0x1.921fb54442d18p+2

int pb_batch_to_raw(const pb_batch_chan_t *c, double value, int32_t *raw)
{
    double v = value;
    int32_t r;
    if (isnan(value)) {
        return -1; /* Channel.to_raw: ValueError, a diverged plant has no reading */
    }
    /* min(bound, max(-bound, value)): huge values and infinities saturate */
    if (v < -c->bound) {
        v = -c->bound;
    }
    if (v > c->bound) {
        v = c->bound;
    }
    /* QFormat.to_raw: floor(abs(value) * (1 << frac) + 0.5), negated when value < 0 (-0.0 is >= 0). The
     * sum is in [0.5, bound * scale + 0.5], positive and below 2^31: the conversion's truncation IS floor
     * there, exactly, without a libm call (the hot path quantizes seven channels per robot-step). */
    r = (int32_t)(fabs(v) * c->scale + 0.5);
    if (!(v >= 0.0)) {
        r = -r;
    }
    r = (r < c->fmt_min) ? c->fmt_min : (r > c->fmt_max) ? c->fmt_max : r;
    *raw = (r < c->sig_min) ? c->sig_min : (r > c->sig_max) ? c->sig_max : r;
    return 0;
}

/* numpy's float64 add.reduce of a short array: the first element plus a plain sum of the rest from 0.0. */
static double np_sum(const double *a, unsigned n)
{
    double rest = 0.0;
    for (unsigned j = 1u; j < n; ++j) {
        rest += a[j];
    }
    return a[0] + rest;
}

/* Sensors.sample's finite test: sum(state) + sum(speeds) + sum(angles), each a numpy sum. */
static int reading_is_finite(const double y[6], double speed, double angle)
{
    const double speeds[3] = {speed, speed, speed};
    const double angles[3] = {angle, angle, angle};
    return isfinite((np_sum(y, 6u) + np_sum(speeds, 3u)) + np_sum(angles, 3u));
}

/* _Delay.push: a FIFO of n words per value, filled with the first value; n = 0 passes it through. */
static void delay_push(int16_t *fifo, uint32_t n, unsigned width, uint32_t *head, uint8_t *filled, int16_t *value)
{
    int16_t *slot;
    if (n == 0u) {
        return;
    }
    if (!*filled) {
        for (uint32_t j = 0u; j < n; ++j) {
            memcpy(&fifo[j * width], value, width * sizeof *value);
        }
        *filled = 1u;
    }
    slot = &fifo[*head * width];
    for (unsigned j = 0u; j < width; ++j) {
        const int16_t oldest = slot[j];
        slot[j] = value[j];
        value[j] = oldest;
    }
    *head = (*head + 1u == n) ? 0u : *head + 1u;
}

/* Step 2 of robot R (configuration c) at noise row `row`; see pb_sil_batch_sensors.h. */
int pb_batch_sense(const pb_batch_t *B, const pb_batch_robot_cfg_t *c, pb_batch_robot_t *R, uint32_t row,
                   int16_t imu[PB_BATCH_IMU], int16_t wheels[PB_BATCH_WHEELS])
{
    double angle, speed;
    int32_t raw;

    /* Plant.wheel_angles_rad, wheel_speeds_radps: x / R, v / R (eq. (16)) */
    angle = R->y[0] / c->wheel_radius_m;
    speed = R->y[1] / c->wheel_radius_m;
    if (!reading_is_finite(R->y, speed, angle)) {
        R->res.status = PB_BATCH_DIVERGED; /* PlantDiverged before anything of step k is sent */
        return 0;
    }

    /* Imu.sample: true + bias + std * n, numpy's order: (true + bias) + (std * n). With every std 0 nothing
     * is drawn (row -1): std * n is then +-0, and x + (+-0) is x for x != 0 and a zero for x = +-0, which
     * rounds to raw 0 either way: the same raw word. */
    for (unsigned j = 0u; j < PB_BATCH_IMU; ++j) {
        double v = R->y[2u + j] + c->imu_bias[j];
        if (c->imu_noise_row >= 0) {
            v = v + c->imu_std[j] * B->imu_noise[((size_t)c->imu_noise_row * B->noise_steps + row) * 4u + j];
        }
        if (pb_batch_to_raw(&B->chan[j], v, &raw) != 0) {
            R->res.status = PB_BATCH_NAN;
            return 0;
        }
        imu[j] = (int16_t)raw;
    }
    delay_push(&B->imu_fifo[c->imu_fifo_off], c->imu_latency, PB_BATCH_IMU, &R->imu_head, &R->imu_filled, imu);

    /* Encoders.sample: counts floor(theta C / 2 pi), the first period against theta - omega T */
    if (c->enc_cpr > 0.0) {
        const double now = floor(angle * c->enc_cpr / PB_TWO_PI);
        if (!R->enc_have_prev) {
            R->enc_prev = floor((angle - speed * B->period_s) * c->enc_cpr / PB_TWO_PI);
            R->enc_have_prev = 1u;
        }
        speed = (now - R->enc_prev) * c->enc_lsb_radps;
        R->enc_prev = now;
    }
    for (unsigned j = 0u; j < PB_BATCH_WHEELS; ++j) {
        double v = speed + c->enc_bias; /* (speeds + bias) + std * n, as the IMU */
        if (c->enc_noise_row >= 0) {
            v = v + c->enc_std * B->enc_noise[((size_t)c->enc_noise_row * B->noise_steps + row) * 3u + j];
        }
        if (pb_batch_to_raw(&B->chan[PB_BATCH_IMU + j], v, &raw) != 0) {
            R->res.status = PB_BATCH_NAN;
            return 0;
        }
        wheels[j] = (int16_t)raw;
    }
    delay_push(&B->enc_fifo[c->enc_fifo_off], c->enc_latency, PB_BATCH_WHEELS, &R->enc_head, &R->enc_filled,
               wheels);
    return 1;
}
