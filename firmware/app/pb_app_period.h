/*
 * pb_app_period.h - the application's control period and what it sends
 * (inside the application: pb_app.c calls these; a port calls pb_app.h).
 *
 * The period is the clock of the application: one SYNC in lockstep, one
 * tick in realtime (pb_app.c decides which, "Control period" in pb_app.h).
 * Here is what one period does once it is due: the supervisor, the control
 * step, and the answers in their order (STATUS, COUNTERS and REJECTS or
 * SEQUENCE and GUARDS, TORQUE last). No I/O, no clock, no heap, no globals.
 */
#ifndef PB_APP_PERIOD_H
#define PB_APP_PERIOD_H

#include <stdint.h>

#include "pb_app.h"

/**
 * One control period for step k, after `missed` periods never clocked
 * (0 in realtime and after an unbroken lockstep sequence; UINT16_MAX after
 * a resynchronised SYNC, whose gap is unknown): the supervisor
 * judges the period (pb_sup_period), then in RUN one PB_CTRL_STEP with the
 * latest inputs, else zero torque; then the answers, appended to out.
 *
 * Scaling and overflow: k is the period's STEP, taken mod 2^16 by the
 * caller (and sent as TORQUE.STEP); STATUS is due when k % 10 == 0 or the
 * state changed, COUNTERS and REJECTS when k % 100 == 0, SEQUENCE and
 * GUARDS when k % 100 == 50, so at most PB_APP_MAX_OUT messages. The torques are the
 * step's raw int16 words (pb_control.h saturates them to +-tau_limit). The
 * counters are sent mod 2^16 (their uint16 signals wrap, as the DBC says).
 * out == NULL: the period runs and nothing is sent.
 */
void pb_app_period(pb_app_t *S, uint16_t k, uint16_t missed, pb_outbox_t *out);

/**
 * After any change of the supervisor's state: a STATUS is due at the next
 * period, and out of RUN the controller is reset (no integrator or
 * derivative memory survives to a later return to RUN).
 */
void pb_app_state_changed(pb_app_t *S);

/**
 * Append a STATUS (state, reason, controller flags, heartbeat, design hash)
 * to out, and clear the STATUS-due flag. HEARTBEAT counts the STATUS
 * messages sent, mod 256 (it wraps, as its uint8 signal). Nothing when out
 * is NULL or full.
 */
void pb_app_send_status(pb_app_t *S, pb_outbox_t *out);

#endif /* PB_APP_PERIOD_H */
