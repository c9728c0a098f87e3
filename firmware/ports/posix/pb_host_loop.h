/*
 * pb_host_loop.h - the host program's event loop, independent of the link.
 *
 * One thread, one poll() on the link's descriptor. Every wait is bounded:
 * by the next control deadline (realtime), by the link timeout, and by
 * PB_HOST_POLL_MAX_MS so that a stop request is seen promptly even if its
 * signal arrived just before the wait. poll() counts in milliseconds; a
 * wait shorter than 1 ms is a non-blocking poll() followed by a nanosleep()
 * of the remainder (below 1 ms), so a 1 kHz deadline is kept without
 * spinning.
 *
 * Received: every message goes to pb_app_on_message, every dropped frame to
 * pb_app_count_bad_frame, every sequence gap to pb_app_count_seq_gap, and
 * what the application answers is sent at once, in order.
 *
 * Realtime: a period every period_us, on absolute CLOCK_MONOTONIC
 * deadlines (no drift). At each deadline the input that has arrived is
 * handled first, then pb_app_on_tick. A deadline reached a whole period
 * late or more counts one overrun per period missed (at most 65535 at
 * once), and the missed periods are skipped, not run in a burst.
 *
 * Link timeout: link_timeout_ms without a received byte calls
 * pb_app_on_link_timeout once per silence and resyncs the link; it is armed
 * by the first byte received. Nothing is sent before that first byte: until
 * the harness speaks there is no one to talk to (and a pty would keep stale
 * frames for whoever opens it next).
 */
#ifndef PB_HOST_LOOP_H
#define PB_HOST_LOOP_H

#include <signal.h>
#include <stdint.h>

#include "pb_app.h"
#include "pb_link.h"

/** Longest single wait of the loop. */
#define PB_HOST_POLL_MAX_MS 100

typedef struct {
    pb_run_mode_t mode;       /**< lockstep: SYNC drives the period; realtime: the clock does */
    uint32_t period_us;       /**< realtime control period, > 0 (PB_CONTROL_PERIOD_US) */
    uint32_t link_timeout_ms; /**< silence before pb_app_on_link_timeout, > 0 (PB_LINK_TIMEOUT_MS) */
} pb_host_config_t;

/**
 * Serve `app` over `L` until *stop becomes non-zero (a signal handler sets
 * it) or the link fails. The app must be initialised in cfg->mode.
 * Returns 0 when stopped, 1 after a link error (reported as one line on
 * stderr).
 */
int pb_host_run(pb_link_t *L, pb_app_t *app, const pb_host_config_t *cfg, const volatile sig_atomic_t *stop);

#endif /* PB_HOST_LOOP_H */
