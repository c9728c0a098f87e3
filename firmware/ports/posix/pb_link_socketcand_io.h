/*
 * pb_link_socketcand_io.h - what the socketcand link's two halves share
 * (inside the link: pb_link_socketcand.c runs it, pb_link_socketcand_open.c
 * connects it): the monotonic clock of the deadlines, the socket's bounded
 * waits, its byte I/O, and the binding to the pb_link seam.
 */
#ifndef PB_LINK_SOCKETCAND_IO_H
#define PB_LINK_SOCKETCAND_IO_H

#include <stddef.h>
#include <stdint.h>

#include "pb_link.h"
#include "pb_link_socketcand.h"

/** Milliseconds of CLOCK_MONOTONIC: the deadlines' clock (int64: no wrap in any uptime). */
int64_t pb_socketcand_now_ms(void);

/**
 * Wait until fd is ready for `events` (poll) or the deadline (ms of
 * pb_socketcand_now_ms; one already past polls once): >0 ready (or in
 * error: the next call on fd tells), 0 at the deadline, -1 on error. A
 * signal does not end the wait early, and never extends it.
 */
int pb_socketcand_wait_fd(int fd, short events, int64_t deadline);

/**
 * Take bytes out of the socket, up to and including the first '>' that
 * has arrived, into the scanner S->rx (pb_socketcand_scan). Returns how
 * many (> 0; at most the element limit plus 128), 0 when none are waiting,
 * -1 on an error (errno; ECONNRESET when the server closed the connection).
 */
int pb_socketcand_take(pb_socketcand_t *S);

/** Append len bytes to S->tx: 0, or -1 (nothing appended) when they do not fit PB_SOCKETCAND_TX_MAX. */
int pb_socketcand_queue(pb_socketcand_t *S, const char *text, size_t len);

/**
 * Write S->tx, waiting for room until the deadline: 0 when all of it went,
 * 1 when some is left at the deadline (kept, in order), -1 on an error
 * (errno).
 */
int pb_socketcand_flush(pb_socketcand_t *S, int64_t deadline);

/** Bind L to the connected S: its descriptor, name and the link's receive, send and close. */
void pb_socketcand_bind(pb_socketcand_t *S, pb_link_t *L);

#endif /* PB_LINK_SOCKETCAND_IO_H */
