/*
 * pb_link.h - what the host loop needs from a link: a descriptor to poll,
 * a non-blocking receive and a bounded send of pb_msg_t messages.
 *
 * Three links implement the same four functions, and the loop
 * (pb_host_loop.c) is the same over each: the serial link
 * (pb_link_serial.c: a pseudo-terminal or a tty, COBS frames), and two CAN
 * drivers, a socketcand client over TCP (pb_link_socketcand.c) and
 * SocketCAN (pb_link_socketcan.c: a vcan or can interface). pb_host_main.c
 * opens the one its options name.
 */
#ifndef PB_LINK_H
#define PB_LINK_H

#include <stdbool.h>
#include <stddef.h>

#include "pb_app.h"

/** What one receive call brought in. */
typedef struct {
    bool got_msg;        /**< msg holds one received message */
    pb_msg_t msg;        /**< can_id 0 when the link's id maps to no message */
    unsigned bad_frames; /**< frames the link dropped in this call */
    unsigned seq_gaps;   /**< frames missed by sequence number, found in this call */
    unsigned duplicates; /**< frames dropped because their sequence number repeated the last */
    size_t bytes;        /**< bytes read in this call: any of them is link activity */
} pb_link_rx_t;

typedef struct pb_link pb_link_t;

struct pb_link {
    void *ctx;        /**< the implementation's state */
    int fd;           /**< poll() this for POLLIN */
    const char *name; /**< for messages: the path or interface */
    /**
     * Non-blocking: read what has arrived, up to one complete message.
     * Fills *rx (zeroed first). Returns 1 when something came in (bytes,
     * a drop or a message: call again), 0 when nothing is waiting, -1 on a
     * fatal link error (errno set).
     */
    int (*recv)(pb_link_t *L, pb_link_rx_t *rx);
    /**
     * Send one message, waiting a bounded time for room. Returns 0 when
     * sent, -1 when it was dropped (the link is full or broken).
     */
    int (*send)(pb_link_t *L, const pb_msg_t *msg);
    /** The link was silent for PB_LINK_TIMEOUT_MS: forget sequence state (the
     *  peer may have restarted). May be NULL. */
    void (*resync)(pb_link_t *L);
    /** Release everything; L->fd is -1 afterwards. */
    void (*close)(pb_link_t *L);
};

#endif /* PB_LINK_H */
