/*
 * pb_link_socketcand.h - CAN over TCP: a socketcand client in rawmode.
 *
 * The server is pipebot's user-space hub (hil/links/can_hub/, `pipebot
 * can-hub`) or a real socketcand daemon serving a vcan/can interface; the
 * wire text is the one pinned in hil/links/can_hub/protocol.py's docstring,
 * and pb_socketcand_proto.[ch] scans, parses and writes it. This header is
 * the link: the socket, the deadlines and the pb_link seam, opened by
 * pb_link_socketcand_open.c and run by pb_link_socketcand.c (what the two
 * share: pb_link_socketcand_io.h).
 *
 * Open: TCP connect to HOST:PORT (getaddrinfo, every address tried within
 * one PB_SOCKETCAND_CONNECT_MS deadline), TCP_NODELAY, then the handshake
 *
 *     S: < hi >   C: < open CHANNEL >   S: < ok >   C: < rawmode >   S: < ok >
 *
 * with all replies due within PB_SOCKETCAND_HANDSHAKE_MS. Any failure leaves
 * nothing open and one line of text in S->error. (Resolving a host *name*
 * is the resolver's business and not under these deadlines; an address,
 * or a name in /etc/hosts, never waits on DNS.)
 *
 * Receive: the socket is read with MSG_PEEK first and then only up to the
 * first '>': one receive call takes at most one element out of the kernel,
 * so whatever follows stays visible to the loop's poll(). A frame element
 * (pb_socketcand_element) with a standard id becomes a pb_msg_t with that
 * id; an extended id becomes can_id 0 (no message of this firmware: counted
 * as UNKNOWN_ID). Frames with the ids this firmware sends itself (TORQUE,
 * STATUS, ...: another node speaking as this one; the hub and socketcand
 * echo nothing) reach the application, which counts them as GUARDS.OWN_ID.
 * `< ok >`, `< echo >`
 * and `< hi >` are ignored. Everything else the scanner or the parser drops
 * (see pb_socketcand_proto.h) is reported as one bad frame each.
 *
 * Send: `< send ID DLC B0 .. >` (pb_socketcand_format_send). An
 * element is never cut: what the socket does not take at once is kept (at
 * most PB_SOCKETCAND_TX_MAX bytes) and written first by the next send or
 * receive; a send waits at most PB_SOCKETCAND_SEND_WAIT_MS for room (not
 * at all after a wait that did not help, until a write succeeds again), and
 * a message that does not fit the buffer is dropped.
 *
 * End: when the server closes the connection, receive fails with errno
 * ECONNRESET (the host loop then ends with one line and the program exits
 * 1): the host program does not reconnect.
 */
#ifndef PB_LINK_SOCKETCAND_H
#define PB_LINK_SOCKETCAND_H

#include <stdbool.h>
#include <stddef.h>

#include "pb_link.h"
#include "pb_socketcand_proto.h"

/** Longest wait for the TCP connection (all addresses of HOST together). */
#define PB_SOCKETCAND_CONNECT_MS 2000
/** Longest wait for the whole handshake after the connection is up. */
#define PB_SOCKETCAND_HANDSHAKE_MS 2000
/** Longest wait, in total, for room to write one element. */
#define PB_SOCKETCAND_SEND_WAIT_MS 20
/** Bytes of outgoing elements kept while the socket is full. */
#define PB_SOCKETCAND_TX_MAX 1024

typedef struct {
    int fd;                                 /* the TCP socket, non-blocking; -1 when closed */
    char desc[384];                         /* "socketcand HOST:PORT CHANNEL": the link's name */
    char error[512];                        /* why pb_socketcand_open failed */
    pb_socketcand_scanner_t rx;             /* receive: the element being assembled */
    /* send: bytes the socket did not take yet */
    char tx[PB_SOCKETCAND_TX_MAX];
    size_t tx_len;
    bool tx_stalled;                        /* the last wait for room did not help */
} pb_socketcand_t;

/**
 * Connect to `host_port` ("HOST:PORT", "[IPv6]:PORT"), open `channel` in
 * rawmode and bind `L` to it (L->name = S->desc). Returns 0, or -1 with one
 * line (no newline) in S->error and nothing left open.
 */
int pb_socketcand_open(pb_socketcand_t *S, pb_link_t *L, const char *host_port, const char *channel);

#endif /* PB_LINK_SOCKETCAND_H */
