/*
 * pb_sil_batch_robot.h - one robot of the batch and its firmware instance
 * (the state pb_batch_robot_t is opaque in pb_sil_batch.h; the batch's own
 * files share it here).
 */
#ifndef PB_SIL_BATCH_ROBOT_H
#define PB_SIL_BATCH_ROBOT_H

#include <stdint.h>

#include "pb_app.h"
#include "pb_sil_batch.h"

struct pb_batch_robot {
    pb_app_t app;
    double y[6];            /* plant state [x, v, phi, phidot, psi, psidot] */
    double hold_last[3];    /* Hold.last, N*m */
    double enc_prev;        /* Encoders._prev (the same count for the three wheels) */
    uint32_t hold_missed;   /* Hold.missed */
    uint32_t k;             /* the next step */
    uint32_t seg_i;         /* current set-point segment */
    uint32_t imu_head, enc_head; /* oldest word of each FIFO */
    int32_t v_raw;          /* V_REF last sent */
    uint8_t enc_have_prev;
    uint8_t imu_filled, enc_filled; /* the FIFO got its first value */
    uint8_t in_handshake;   /* a STATUS is the handshake's: not a state seen (hil/runners/handshake.py) */
    uint8_t got_status;     /* a STATUS came since the flag was cleared */
    uint8_t got_torque;     /* the step's answer came */
    int16_t torque[3];      /* its raw torques */
    pb_batch_result_t res;
};

#endif /* PB_SIL_BATCH_ROBOT_H */
