/*
 * pb_link_socketcan.h - CAN on a Linux SocketCAN interface (vcan0, can0):
 * a raw CAN socket (PF_CAN, SOCK_RAW, CAN_RAW) bound to one interface.
 *
 * Built where <linux/can.h> exists (Linux; Debian's linux-libc-dev); on
 * other systems pb_socketcan_open only fails, with a line that says so.
 * Many kernels have no SocketCAN at all: socket() fails with EAFNOSUPPORT
 * (errno 97), and the error line points to the socketcand link
 * (pb_link_socketcand.h) and `pipebot can-hub`.
 *
 * Receive: one struct can_frame per read. A standard data frame becomes a
 * pb_msg_t with its id; an extended one can_id 0 (no message of this
 * firmware: counted as UNKNOWN_ID). Frames with the ids this firmware sends
 * itself (TORQUE, STATUS, ...: another node speaking as this one) reach the
 * application too, which counts them as GUARDS.OWN_ID, as on every link. No
 * CAN_RAW_FILTER, so that every id reaches the application and is counted
 * there the same way on every link. A remote
 * (RTR) frame, an error frame, a read of the wrong size or a DLC above 8 is
 * reported as a bad frame. Own frames are not received (CAN_RAW_RECV_OWN_MSGS
 * stays off, the kernel's default).
 *
 * Send: one write of a struct can_frame; when the socket or the interface
 * queue is full (EAGAIN, ENOBUFS), up to PB_SOCKETCAN_SEND_WAIT_MS in total
 * of waiting for room (none after a failed wait until a write succeeds),
 * then the frame is dropped.
 */
#ifndef PB_LINK_SOCKETCAN_H
#define PB_LINK_SOCKETCAN_H

#include <stdbool.h>

#include "pb_link.h"

/** Longest wait, in total, for room to write one frame. */
#define PB_SOCKETCAN_SEND_WAIT_MS 20
/** Longest interface name (IFNAMSIZ - 1). */
#define PB_SOCKETCAN_IFNAME_MAX 15

typedef struct {
    int fd;             /* the CAN_RAW socket, non-blocking; -1 when closed */
    char desc[48];      /* "socketcan IFACE": the link's name */
    char error[256];    /* why pb_socketcan_open failed */
    bool tx_stalled;    /* the last wait for room did not help */
} pb_socketcan_t;

/**
 * Open a raw CAN socket on interface `ifname` and bind `L` to it
 * (L->name = S->desc). Returns 0, or -1 with one line (no newline) in
 * S->error and nothing left open.
 */
int pb_socketcan_open(pb_socketcan_t *S, pb_link_t *L, const char *ifname);

#endif /* PB_LINK_SOCKETCAN_H */
