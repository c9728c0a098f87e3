/*
 * pb_link_serial.h - the serial link: framed messages (pb_serial_frame.h)
 * over a pseudo-terminal the program creates, or over an existing tty.
 *
 * Receive: bytes feed the frame parser; a good frame becomes a pb_msg_t
 * with can_id = pb_msg_can_id_of_serial(msg_id) (0 for an unknown serial
 * id, which the application counts as UNKNOWN_ID). Every frame the parser
 * drops is reported as a bad frame. The sender's sequence number is
 * checked: a repeat of the last one is dropped and reported as a duplicate
 * (the same frame twice is delivered once); a gap of 1..127 frames is
 * reported as seq_gaps; a larger one (a reordered frame, or a restarted
 * sender) is not counted, and the first frame, and the first after a
 * resync, sets the reference.
 *
 * Send: each message is one frame with msg_id = can_id & 0xFF and this
 * end's own sequence number (+1 per frame, wrapping). Writes are
 * non-blocking with a bounded wait (PB_SERIAL_SEND_WAIT_MS) for room; a
 * frame that cannot be written completely is dropped, and the next frame
 * is preceded by an extra 0x00 so the peer's parser resynchronizes.
 */
#ifndef PB_LINK_SERIAL_H
#define PB_LINK_SERIAL_H

#include <stdbool.h>
#include <stdint.h>

#include "pb_link.h"
#include "pb_serial_frame.h"

/** Longest wait, in total, for room to write one frame; after a failure, none until a write succeeds. */
#define PB_SERIAL_SEND_WAIT_MS 20
/** Longest path of a tty or pty. */
#define PB_SERIAL_PATH_MAX 256

typedef struct {
    int fd;                         /* pty master or tty, non-blocking */
    int slave_fd;                   /* pty: our own slave descriptor (keeps the pty up), else -1 */
    char path[PB_SERIAL_PATH_MAX];  /* what the peer opens */
    pb_frame_parser_t parser;
    uint32_t dropped_seen;          /* parser drops already reported */
    uint8_t rx_buf[256];
    size_t rx_len, rx_pos;
    bool have_rx_seq;
    uint8_t rx_seq;
    uint8_t tx_seq;
    bool tx_need_delim;             /* a frame was cut short: send a 0x00 first */
    bool tx_stalled;                /* the last write found no room: do not wait again */
} pb_serial_t;

/**
 * Create a pseudo-terminal: raw mode (cfmakeraw) on its slave side, a slave
 * descriptor kept open by this program so the master never sees a hang-up
 * when the peer closes and reopens it. S->path is the slave's name.
 * Returns 0, or -1 with errno set (nothing left open).
 */
int pb_serial_open_pty(pb_serial_t *S, pb_link_t *L);

/**
 * Open an existing tty (path shorter than PB_SERIAL_PATH_MAX): raw, 8N1,
 * receiver on, modem lines ignored; the speed is left as configured
 * (stty). Pending input is discarded. Returns 0, or -1 with errno set.
 */
int pb_serial_open_tty(pb_serial_t *S, pb_link_t *L, const char *path);

#endif /* PB_LINK_SERIAL_H */
