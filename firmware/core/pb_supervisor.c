/*
 * pb_supervisor.c - the supervisor's state machine; the table is in pb_supervisor.h.
 */
#include "pb_supervisor.h"

#include <stddef.h>

#define STALE_NEVER UINT16_MAX

static uint16_t stale_next(uint16_t stale, bool fresh)
{
    if (fresh) {
        return 0u;
    }
    return (stale < STALE_NEVER) ? (uint16_t)(stale + 1u) : stale;
}

static uint16_t stale_add(uint16_t stale, uint16_t missed)
{
    return (missed >= STALE_NEVER - stale) ? STALE_NEVER : (uint16_t)(stale + missed);
}

/* The stream found lost (stale beyond N, IMU first), or NONE. */
static pb_sup_reason_t lost(const pb_sup_t *S)
{
    if (S->imu_stale > S->watchdog) {
        return PB_SUP_REASON_IMU_TIMEOUT;
    }
    if (S->wheels_stale > S->watchdog) {
        return PB_SUP_REASON_WHEELS_TIMEOUT;
    }
    return PB_SUP_REASON_NONE;
}

static bool go(pb_sup_t *S, pb_sup_state_t state, pb_sup_reason_t reason)
{
    const bool changed = (S->state != (uint8_t)state);
    S->state = (uint8_t)state;
    S->reason = (uint8_t)reason;
    return changed;
}

void pb_sup_init(pb_sup_t *S, unsigned watchdog_periods)
{
    if (S == NULL) {
        return;
    }
    S->state = (uint8_t)PB_SUP_INIT;
    S->reason = (uint8_t)PB_SUP_REASON_NONE;
    /* N + 1 must stay below STALE_NEVER so that "stale > N" is reachable. */
    S->watchdog = (uint16_t)((watchdog_periods < STALE_NEVER - 1u) ? watchdog_periods : STALE_NEVER - 1u);
    S->imu_stale = STALE_NEVER;
    S->wheels_stale = STALE_NEVER;
}

bool pb_sup_period(pb_sup_t *S, const pb_sup_input_t *in)
{
    pb_sup_reason_t why = PB_SUP_REASON_NONE;
    if (S == NULL || in == NULL) {
        return false;
    }
    if (in->missed > 0u) {
        S->imu_stale = stale_add(S->imu_stale, in->missed);
        S->wheels_stale = stale_add(S->wheels_stale, in->missed);
        if (S->state == (uint8_t)PB_SUP_RUN) {
            why = lost(S); /* judged on the gap, before this period's data */
        }
    }
    S->imu_stale = stale_next(S->imu_stale, in->imu_fresh);
    S->wheels_stale = stale_next(S->wheels_stale, in->wheels_fresh);
    if (why != PB_SUP_REASON_NONE) {
        return go(S, PB_SUP_SAFE, why);
    }

    switch ((pb_sup_state_t)S->state) {
    case PB_SUP_INIT:
        if (in->imu_seen && in->setpoint_seen && in->wheels_fresh && in->link_up
            && S->imu_stale <= S->watchdog) {
            return go(S, PB_SUP_RUN, PB_SUP_REASON_NONE);
        }
        return false;
    case PB_SUP_RUN:
        why = lost(S);
        return (why != PB_SUP_REASON_NONE) ? go(S, PB_SUP_SAFE, why) : false;
    case PB_SUP_SAFE:
        if (in->imu_fresh && in->wheels_fresh && in->link_up) {
            return go(S, PB_SUP_RUN, PB_SUP_REASON_NONE);
        }
        return false;
    case PB_SUP_FAULT:
    default:
        return false;
    }
}

bool pb_sup_link_timeout(pb_sup_t *S)
{
    if (S == NULL || S->state != (uint8_t)PB_SUP_RUN) {
        return false;
    }
    return go(S, PB_SUP_SAFE, PB_SUP_REASON_LINK_TIMEOUT);
}

bool pb_sup_out_of_range(pb_sup_t *S)
{
    if (S == NULL || S->state == (uint8_t)PB_SUP_FAULT) {
        return false;
    }
    return go(S, PB_SUP_FAULT, PB_SUP_REASON_OUT_OF_RANGE);
}

bool pb_sup_reset(pb_sup_t *S)
{
    if (S == NULL || (S->state != (uint8_t)PB_SUP_SAFE && S->state != (uint8_t)PB_SUP_FAULT)) {
        return false;
    }
    S->imu_stale = STALE_NEVER;
    S->wheels_stale = STALE_NEVER;
    return go(S, PB_SUP_INIT, PB_SUP_REASON_RESET);
}

pb_sup_state_t pb_sup_state(const pb_sup_t *S)
{
    return (S == NULL) ? PB_SUP_INIT : (pb_sup_state_t)S->state;
}

pb_sup_reason_t pb_sup_reason(const pb_sup_t *S)
{
    return (S == NULL) ? PB_SUP_REASON_NONE : (pb_sup_reason_t)S->reason;
}
