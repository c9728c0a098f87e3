/*
 * pb_app.h - the firmware application: wire messages in, wire messages out.
 *
 * Link-agnostic and portable (the core's rules: no I/O, no clock, no heap,
 * no globals); it joins the core (firmware/core: control step, supervisor)
 * and the generated codec (pb_messages.h), which is why it has its own
 * folder: the core includes no codec. pb_app.c handles each message,
 * pb_app_period.c runs the control period. A port (ports/posix for the
 * host, ports/sil for the shared library, ports/cortex-m for the
 * microcontroller) owns the link and the clock and calls:
 *
 *   pb_app_on_message()       for every message received (CAN id + data)
 *   pb_app_on_tick()          every control period, in realtime mode
 *   pb_app_on_link_timeout()  once per PB_LINK_TIMEOUT_MS of silence
 *   pb_app_count_*()          for what the link layer dropped or missed
 *
 * and sends every message the call put in its outbox, in order.
 *
 * Messages (pb_messages.h, the DBC's): the harness sends IMU, WHEELS,
 * SETPOINT and, in lockstep, SYNC; the firmware sends TORQUE, STATUS,
 * COUNTERS, REJECTS, SEQUENCE and GUARDS.
 *
 * Control period. In lockstep (PX4 SITL style, with a clock message as
 * CANopen's SYNC) a valid SYNC for step k is the period: the supervisor runs
 * (pb_supervisor.h) and, in RUN, one PB_CTRL_STEP (pb_control.h: the step
 * specialised to the design, or pb_ctrl_step_q with CTRL=generic) with the
 * latest IMU x_s, the latest wheel speeds and the latest set-point. IMU and
 * WHEELS are data streams in both modes, both watched by the supervisor; the
 * harness sends, per step, IMU, WHEELS(STEP = k), SYNC(STEP = k). In
 * realtime pb_app_on_tick is the period, k is the firmware's own tick
 * counter (0, 1, 2, ... modulo 2^16), and a SYNC is counted (SYNC_IGNORED)
 * and ignored. A period answers, in this order:
 *   STATUS              when k % 10 == 0 or the state changed since the
 *                       last STATUS,
 *   COUNTERS, REJECTS   when k % 100 == 0,
 *   SEQUENCE, GUARDS    when k % 100 == 50,
 *   TORQUE (STEP = k)   always, and always last, so the harness knows the
 *                       step's answer is complete. Zero in every state but RUN.
 *
 * Stamps (STEP of WHEELS and of SYNC, each its own sequence, modulo 2^16),
 * with W = PB_STAMP_WINDOW (256) and R = PB_STAMP_RESYNC (3), pb_design.h:
 * let d = (STEP - last accepted STEP) mod 2^16.
 *   d == 0            a repeat (DUPLICATES): dropped;
 *   2^16 - W <= d     1..W behind, older than the last (LATE): dropped;
 *   1 <= d <= W       new: taken, and d - 1 is added to SEQ_GAPS; for SYNC
 *                     also to MISSED_PERIODS, and the supervisor counts those
 *                     d - 1 periods as periods without fresh data for both
 *                     streams;
 *   any other d       far (more than W ahead or behind): no lost-frames gap
 *                     but a stranger's stamp (another harness, a stale or
 *                     forged frame). Rejected: FAR_STEP and RX_REJECTED, the
 *                     reference kept, so the next real stamp is taken as if
 *                     the far one never came (a single stranger frame costs
 *                     no period). Unless it is the R-th far stamp in a row
 *                     of its sequence with each 1..W ahead of the far one
 *                     before (no stamp taken in between): then the sender
 *                     truly jumped (it restarted its count) and that stamp
 *                     is adopted as a new reference (RESYNCS, no gap
 *                     counted); an adopted SYNC runs its period as after an
 *                     unknown gap (missed = UINT16_MAX: the supervisor's
 *                     missed-period row, SAFE for one period, then RUN).
 *                     So a real jump is answered again at its R-th stamp
 *                     (R - 1 periods unanswered in lockstep).
 * Dropped or rejected: the data not taken, no period run, nothing answered.
 * The first stamp after init, a RESET or a link timeout sets the reference
 * (a new run may start anywhere). So SEQ_GAPS never goes down. W is above
 * the gaps of lost frames a run leaves (the longest cut a shipped fault
 * scenario makes is 100 periods; a longer real gap costs R - 1 periods
 * more, then goes on as above); a count restarted less than W behind the
 * last is taken as late until it passes it (at most W periods). R >= 2
 * means one frame never moves the reference. The state is four small
 * fields per sequence (pb_stamps_t), the code two functions without a loop.
 *
 * SETPOINT is answered with STATUS (the harness reads the design hash
 * first). Nothing else is answered; a rejected message never is, so a
 * rejected SYNC in lockstep leaves its step unanswered (and the next good
 * one counts the gap).
 *
 * Counters are uint32_t inside, saturating at UINT32_MAX; on the wire
 * (uint16 signals) they wrap: COUNTERS, REJECTS, SEQUENCE and GUARDS carry v mod
 * 2^16, as the DBC says, so a reader takes differences modulo 2^16.
 */
#ifndef PB_APP_H
#define PB_APP_H

#include <stdbool.h>
#include <stdint.h>

#include "pb_control.h"
#include "pb_supervisor.h"

/** One message as on CAN: 11-bit id, data length and up to 8 data bytes. */
typedef struct {
    uint32_t can_id; /**< CAN id (pb_messages.h PB_MSG_*_ID); 0 = no known message */
    uint8_t len;     /**< data length; more than 8 is allowed and rejected as BAD_LENGTH */
    uint8_t data[8]; /**< data[0 .. min(len, 8) - 1] */
} pb_msg_t;

/** Most messages one call can send: STATUS, COUNTERS and REJECTS (or SEQUENCE and GUARDS), TORQUE. */
#define PB_APP_MAX_OUT 4

/** What one call sends, in order: msg[0 .. n-1]. */
typedef struct {
    pb_msg_t msg[PB_APP_MAX_OUT];
    unsigned n;
} pb_outbox_t;

/** What drives the control period. */
typedef enum {
    PB_RUN_LOCKSTEP = 0, /**< each SYNC message is one period */
    PB_RUN_REALTIME = 1  /**< pb_app_on_tick is one period */
} pb_run_mode_t;

/** Counters, uint32_t, saturating; sent mod 2^16 in COUNTERS, REJECTS, SEQUENCE and GUARDS. */
typedef struct {
    uint32_t rx_ok;        /**< messages accepted */
    uint32_t rx_rejected;  /**< messages and frames rejected, every reason */
    uint32_t seq_gaps;     /**< serial sequence gaps (port) plus STEP gaps */
    uint32_t overruns;     /**< periods that missed their deadline (port) */
    uint32_t bad_frame;    /**< frames the link layer dropped */
    uint32_t unknown_id;   /**< ids no message of this firmware has */
    uint32_t own_id;       /**< this firmware's own transmit ids: another node speaks as this one */
    uint32_t bad_length;   /**< length not the message's DLC */
    uint32_t out_of_range; /**< a signal outside its range */
    uint32_t duplicates;   /**< dropped repeats: serial sequence number (port), WHEELS or SYNC STEP */
    uint32_t late;         /**< dropped: a WHEELS or SYNC STEP 1..PB_STAMP_WINDOW behind the last */
    uint32_t missed_periods; /**< lockstep: periods never clocked (SYNC STEP gaps) */
    uint32_t sync_ignored; /**< realtime: SYNC received and ignored */
    uint32_t far_step;     /**< rejected: a WHEELS or SYNC STEP more than PB_STAMP_WINDOW off ("Stamps") */
    uint32_t resyncs;      /**< stamp sequences adopted after PB_STAMP_RESYNC far stamps in a row */
} pb_app_counters_t;

/** One stamp sequence (the STEP of WHEELS, or of SYNC): see "Stamps". */
typedef struct {
    bool have;         /**< last holds an accepted STEP */
    uint16_t last;     /**< STEP of the last accepted message */
    uint8_t far_run;   /**< far stamps in a row that agree (0 .. PB_STAMP_RESYNC - 1); 0 after a taken one */
    uint16_t far_last; /**< STEP of the last far one (meaningful while far_run > 0) */
} pb_stamps_t;

/** Application instance (passed first as S); fields private to pb_app.c, pb_app_period.c (tests may read them). */
typedef struct {
    pb_ctrl_q_t ctrl;
    pb_sup_t sup;
    uint8_t mode;                 /**< pb_run_mode_t */
    /* latest inputs, raw, and whether each arrived in the current period */
    int16_t x[PB_STATES];         /**< [phi, phidot, psi, psidot] of the latest IMU */
    int16_t omega[PB_WHEELS];     /**< latest wheel speeds */
    int16_t v_ref;                /**< latest set-point */
    bool imu_fresh, wheels_fresh; /**< arrived since the last period */
    bool imu_seen, setpoint_seen; /**< arrived since init (IMU: since the last reset) */
    bool link_lost;               /**< a link timeout and no message since */
    pb_stamps_t wheels_steps;     /**< STEPs of WHEELS */
    pb_stamps_t sync_steps;       /**< STEPs of SYNC (lockstep): the last one ran a period */
    uint16_t tick;                /**< realtime: the next period's k */
    uint16_t last_step;           /**< k of the last period run */
    int16_t tau[PB_WHEELS];       /**< torques of the last period */
    uint8_t heartbeat;            /**< STATUS messages sent, mod 256 */
    bool status_due;              /**< the state changed since the last STATUS */
    pb_app_counters_t count;
} pb_app_t;

/**
 * Initialise S: the controller with PB_CTRL_COEFFS_INIT (pb_design.h), the
 * supervisor in INIT with PB_WATCHDOG_PERIODS (IMU and wheel speeds both
 * watched), no inputs seen, every counter zero.
 * A mode other than PB_RUN_REALTIME is taken as lockstep. S == NULL does
 * nothing.
 */
void pb_app_init(pb_app_t *S, pb_run_mode_t mode);

/**
 * Handle one received message; out receives what to send (out->n is set,
 * 0..PB_APP_MAX_OUT).
 *
 * Checks, in order, each rejection counted once under its reason and in
 * RX_REJECTED: one of the firmware's own transmit ids (TORQUE, STATUS,
 * COUNTERS, REJECTS, SEQUENCE, GUARDS: another node speaks as this one)
 * -> OWN_ID; any other id this firmware does not receive (anything but IMU,
 * WHEELS, SETPOINT, SYNC) -> UNKNOWN_ID;
 * a length other than the DLC (len may exceed 8; only data[0..7] is ever
 * read) -> BAD_LENGTH; a signal outside its range -> OUT_OF_RANGE. An IMU
 * whose |phi| or |psi| exceeds PB_ANGLE_RAW_LIMIT (the design range: the
 * linear design no longer holds; the wire carries the whole word, so such a
 * reading arrives) also puts the supervisor in FAULT; a rate beyond its
 * range is only rejected (the IMU watchdog covers a stream of them); a far
 * STEP (see "Stamps") -> FAR_STEP. A repeated or older STEP is dropped
 * under DUPLICATES or LATE, neither accepted nor rejected. Accepted ->
 * RX_OK, and:
 *   IMU       the inputs are updated and marked fresh; nothing sent;
 *   WHEELS    the same, and a STEP gap is counted (see "Stamps");
 *   SYNC      lockstep: runs the period for k = STEP, after counting a gap
 *             (see "Control period"); realtime: SYNC_IGNORED, nothing else;
 *   SETPOINT  MODE=RESET takes SAFE or FAULT back to INIT (reason RESET),
 *             resets the controller and forgets the IMU (a new one is
 *             needed before RUN); RESET in INIT or RUN only sets V_REF.
 *             Answered with STATUS.
 * Any message, even a rejected one, clears a link timeout.
 * S == NULL or in == NULL: nothing happens; out == NULL: nothing is sent.
 */
void pb_app_on_message(pb_app_t *S, const pb_msg_t *in, pb_outbox_t *out);

/**
 * Realtime: one control period elapsed; runs the period with the freshest
 * inputs, k = the tick counter (then incremented, mod 2^16). In lockstep
 * it does nothing (out->n = 0). NULL arguments as pb_app_on_message.
 */
void pb_app_on_tick(pb_app_t *S, pb_outbox_t *out);

/**
 * The port saw no byte for PB_LINK_TIMEOUT_MS (call once per silence):
 * RUN -> SAFE (LINK_TIMEOUT), answered with a STATUS when the state
 * changed. Until the next received message the link counts as down (no
 * return to RUN), and the next WHEELS and SYNC start new STEP sequences.
 * NULL arguments as pb_app_on_message.
 */
void pb_app_on_link_timeout(pb_app_t *S, pb_outbox_t *out);

/** The port's framer dropped a frame: BAD_FRAME and RX_REJECTED + 1. NULL: nothing. */
void pb_app_count_bad_frame(pb_app_t *S);

/** The port saw `missing` frames skipped by sequence number: SEQ_GAPS + missing (saturating). */
void pb_app_count_seq_gap(pb_app_t *S, unsigned missing);

/** The port dropped a frame whose sequence number repeated the last one: DUPLICATES + 1. NULL: nothing. */
void pb_app_count_duplicate(pb_app_t *S);

/** The port saw a period miss its deadline: OVERRUNS + 1. NULL: nothing. */
void pb_app_count_overrun(pb_app_t *S);

#endif /* PB_APP_H */
