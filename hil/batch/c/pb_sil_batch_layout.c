/*
 * pb_sil_batch_layout.c - the sizes and field offsets of the batch's shared
 * structs, for the caller's mirror (hil/batch/clib.py); see pb_sil_batch.h.
 */
#include "pb_sil_batch.h"

#include <stddef.h>

#include "pb_sil_batch_robot.h"

size_t pb_batch_robot_size(void)
{
    return sizeof(pb_batch_robot_t);
}

#define PUT(type, field)                                                                                    \
    do {                                                                                                    \
        if (n < max) {                                                                                      \
            offsets[n] = offsetof(type, field);                                                             \
        }                                                                                                   \
        ++n;                                                                                                \
    } while (0)

size_t pb_batch_layout(unsigned which, size_t *offsets, size_t max)
{
    size_t n = 0u;
    if (offsets == NULL) {
        max = 0u;
    }
    switch (which) {
    case 0u:
        PUT(pb_batch_t, n_robots); PUT(pb_batch_t, n_params); PUT(pb_batch_t, substeps);
        PUT(pb_batch_t, capture_robot); PUT(pb_batch_t, period_s); PUT(pb_batch_t, tau_lsb);
        PUT(pb_batch_t, chan); PUT(pb_batch_t, cfg); PUT(pb_batch_t, params); PUT(pb_batch_t, seg_step);
        PUT(pb_batch_t, seg_raw); PUT(pb_batch_t, imu_fifo); PUT(pb_batch_t, enc_fifo);
        PUT(pb_batch_t, imu_noise); PUT(pb_batch_t, enc_noise); PUT(pb_batch_t, noise_steps);
        PUT(pb_batch_t, noise_k0); PUT(pb_batch_t, out_stride); PUT(pb_batch_t, out_k0);
        PUT(pb_batch_t, out_col); PUT(pb_batch_t, out_fw_state); PUT(pb_batch_t, out_fw_reason);
        PUT(pb_batch_t, out_tau_raw); PUT(pb_batch_t, capture); PUT(pb_batch_t, capture_cap);
        PUT(pb_batch_t, capture_n);
        return sizeof(pb_batch_t);
    case 1u:
        PUT(pb_batch_robot_cfg_t, y0); PUT(pb_batch_robot_cfg_t, wheel_radius_m);
        PUT(pb_batch_robot_cfg_t, imu_bias); PUT(pb_batch_robot_cfg_t, imu_std);
        PUT(pb_batch_robot_cfg_t, enc_bias); PUT(pb_batch_robot_cfg_t, enc_std);
        PUT(pb_batch_robot_cfg_t, enc_cpr); PUT(pb_batch_robot_cfg_t, enc_lsb_radps);
        PUT(pb_batch_robot_cfg_t, imu_noise_row); PUT(pb_batch_robot_cfg_t, enc_noise_row);
        PUT(pb_batch_robot_cfg_t, imu_latency); PUT(pb_batch_robot_cfg_t, enc_latency);
        PUT(pb_batch_robot_cfg_t, imu_fifo_off); PUT(pb_batch_robot_cfg_t, enc_fifo_off);
        PUT(pb_batch_robot_cfg_t, n_steps); PUT(pb_batch_robot_cfg_t, hold_periods);
        PUT(pb_batch_robot_cfg_t, seg_off); PUT(pb_batch_robot_cfg_t, seg_n);
        return sizeof(pb_batch_robot_cfg_t);
    case 2u:
        PUT(pb_batch_result_t, y); PUT(pb_batch_result_t, max_abs); PUT(pb_batch_result_t, steps_done); PUT(pb_batch_result_t, sat_steps);
        PUT(pb_batch_result_t, missed_steps); PUT(pb_batch_result_t, late_answers);
        PUT(pb_batch_result_t, status); PUT(pb_batch_result_t, n_seen); PUT(pb_batch_result_t, seen);
        PUT(pb_batch_result_t, last_state); PUT(pb_batch_result_t, last_reason);
        return sizeof(pb_batch_result_t);
    case 3u:
        PUT(pb_batch_frame_t, step); PUT(pb_batch_frame_t, can_id); PUT(pb_batch_frame_t, len);
        PUT(pb_batch_frame_t, tx); PUT(pb_batch_frame_t, handshake); PUT(pb_batch_frame_t, data);
        return sizeof(pb_batch_frame_t);
    case 4u:
        PUT(pb_batch_chan_t, scale); PUT(pb_batch_chan_t, bound); PUT(pb_batch_chan_t, fmt_min);
        PUT(pb_batch_chan_t, fmt_max); PUT(pb_batch_chan_t, sig_min); PUT(pb_batch_chan_t, sig_max);
        return sizeof(pb_batch_chan_t);
    default:
        return 0u;
    }
}
