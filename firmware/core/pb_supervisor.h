/*
 * pb_supervisor.h - the safety state machine of the firmware: when the
 * controller may drive the wheels, and why not.
 *
 * Pure: no I/O, no clock. The application (firmware/app) calls pb_sup_period()
 * once per control period with what it received in that period, and the
 * event functions when something happens between periods. The state and
 * reason values are those of the STATUS message's value tables (STATE,
 * REASON in pipebot.dbc); app/pb_app_period.c checks that at compile time.
 *
 * N = the watchdog_periods given to pb_sup_init (PB_WATCHDOG_PERIODS).
 * "imu stale" = consecutive periods, this one included, without a fresh IMU;
 * "wheels stale" the same for the wheel speeds. Both streams are watched in
 * both modes: in lockstep the period is the SYNC message (pb_app.h), so a
 * WHEELS stream can stop while IMU and SYNC go on, and must be noticed.
 * "missed" (lockstep) = periods before this one that were never clocked (a
 * SYNC STEP gap): they count as periods without fresh data for both streams,
 * so a link cut longer than N periods is noticed at the first SYNC after it.
 *
 * Transition table (first matching row wins; every other case keeps the
 * state and its reason; a period changes the state at most once):
 *
 *   from   on                                             to     reason
 *   -----  ---------------------------------------------  -----  ---------------
 *   any    pb_sup_out_of_range  (not FAULT already)       FAULT  OUT_OF_RANGE
 *   SAFE,  pb_sup_reset                                   INIT   RESET
 *   FAULT
 *   RUN    pb_sup_link_timeout                            SAFE   LINK_TIMEOUT
 *   RUN    period: missed > 0 and imu stale before this   SAFE   IMU_TIMEOUT
 *          period + missed > N
 *   RUN    period: missed > 0 and wheels stale before     SAFE   WHEELS_TIMEOUT
 *          this period + missed > N
 *   INIT   period: IMU and SETPOINT seen, wheels fresh,   RUN    NONE
 *          imu stale <= N, link up
 *   RUN    period: imu stale > N                          SAFE   IMU_TIMEOUT
 *   RUN    period: wheels stale > N                       SAFE   WHEELS_TIMEOUT
 *   SAFE   period: IMU and wheels fresh this period,      RUN    NONE
 *          link up
 *   FAULT  anything but pb_sup_reset                      FAULT  (latched)
 *
 * So a stream lost in RUN zeroes the torque in period N+1 after its last
 * message (the controller holds its last input for N periods; N = 1: one
 * period on the held value, zero torque in the second), and the supervisor
 * says which stream (IMU first when both are lost). A missed-period row
 * answers zero torque even when this period's data is fresh: the firmware
 * could not control during the gap, and says so before it resumes (in the
 * next period, through the SAFE row). SETPOINT_TIMEOUT is in the value
 * table but unused: the set-point is a command, held until the next one,
 * not a stream.
 *
 * The caller zeroes the torque in every state but RUN and resets the
 * controller whenever the state changes to anything but RUN, so that a
 * return to RUN restarts it primed (no derivative kick, no stale integral).
 */
#ifndef PB_SUPERVISOR_H
#define PB_SUPERVISOR_H

#include <stdbool.h>
#include <stdint.h>

/** Supervisor states; values are STATUS.STATE's. */
typedef enum {
    PB_SUP_INIT = 0,  /**< waiting for the first IMU, SETPOINT and wheel speeds */
    PB_SUP_RUN = 1,   /**< controlling */
    PB_SUP_SAFE = 2,  /**< a stream or the link was lost; zero torque; recovers by itself */
    PB_SUP_FAULT = 3  /**< the design no longer holds; zero torque until reset */
} pb_sup_state_t;

/** Why the supervisor is in its state; values are STATUS.REASON's. */
typedef enum {
    PB_SUP_REASON_NONE = 0,
    PB_SUP_REASON_IMU_TIMEOUT = 1,
    PB_SUP_REASON_WHEELS_TIMEOUT = 2,
    PB_SUP_REASON_LINK_TIMEOUT = 3,
    PB_SUP_REASON_OUT_OF_RANGE = 4,
    PB_SUP_REASON_RESET = 5,
    PB_SUP_REASON_SETPOINT_TIMEOUT = 6 /**< reserved, never set (see above) */
} pb_sup_reason_t;

/** What the application saw in one control period. */
typedef struct {
    bool imu_fresh;     /**< an IMU was accepted in this period */
    bool wheels_fresh;  /**< wheel speeds were accepted in this period */
    bool imu_seen;      /**< an IMU was accepted since init or the last reset */
    bool setpoint_seen; /**< a SETPOINT was accepted since init */
    bool link_up;       /**< no link timeout since the last received message */
    uint16_t missed;    /**< lockstep: periods before this one never clocked (0 in realtime) */
} pb_sup_input_t;

/** Supervisor instance; treat as private, read through the accessors. */
typedef struct {
    uint8_t state;          /**< pb_sup_state_t */
    uint8_t reason;         /**< pb_sup_reason_t */
    uint16_t watchdog;      /**< N */
    uint16_t imu_stale;     /**< periods without IMU, saturates at UINT16_MAX */
    uint16_t wheels_stale;  /**< periods without wheel speeds, saturates */
} pb_sup_t;

/**
 * Start in INIT, reason NONE, both streams counted as stale for ever (so
 * nothing is fresh until it arrives).
 *
 * watchdog_periods: N, the periods a stream may miss in RUN; 0 means every
 * period must bring it. Values above UINT16_MAX - 1 are clamped to it.
 * S == NULL does nothing.
 */
void pb_sup_init(pb_sup_t *S, unsigned watchdog_periods);

/**
 * One control period: add in->missed to both stale counters (saturating)
 * and apply the missed-period rows; then update the stale counters from
 * `in` and, unless the state changed already, apply the other period rows.
 * Returns true when the state changed.
 * S == NULL or in == NULL returns false and changes nothing.
 */
bool pb_sup_period(pb_sup_t *S, const pb_sup_input_t *in);

/**
 * The link fell silent (the port's PB_LINK_TIMEOUT_MS): RUN -> SAFE with
 * LINK_TIMEOUT; other states are unchanged. Returns true when the state
 * changed. S == NULL returns false.
 */
bool pb_sup_link_timeout(pb_sup_t *S);

/**
 * An attitude beyond the design range was received: -> FAULT with
 * OUT_OF_RANGE from any state (latched until pb_sup_reset). Returns true
 * when the state changed (false if already in FAULT). S == NULL returns false.
 */
bool pb_sup_out_of_range(pb_sup_t *S);

/**
 * A reset was commanded (SETPOINT MODE=RESET): SAFE or FAULT -> INIT with
 * reason RESET, stale counters back to "never seen"; in INIT or RUN it does
 * nothing. Returns true when the state changed. S == NULL returns false.
 */
bool pb_sup_reset(pb_sup_t *S);

/** Current state (PB_SUP_INIT for S == NULL). */
pb_sup_state_t pb_sup_state(const pb_sup_t *S);

/** Current reason (PB_SUP_REASON_NONE for S == NULL). */
pb_sup_reason_t pb_sup_reason(const pb_sup_t *S);

#endif /* PB_SUPERVISOR_H */
