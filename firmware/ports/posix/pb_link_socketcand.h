/*
 * pb_link_socketcand.h - CAN over TCP: a socketcand client in rawmode.
 *
 * The server is pipebot's user-space hub (hil/links/can_hub.py, `pipebot
 * can-hub`) or a real socketcand daemon serving a vcan/can interface; the
 * wire text is the one pinned in hil/links/can_hub.py's docstring.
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
 * Receive: the byte stream is scanned for '<' ... '>' (elements may come
 * several per read or split across reads). The socket is read with MSG_PEEK
 * first and then only up to the first '>': one receive call takes at most
 * one element out of the kernel, so whatever follows stays visible to the
 * loop's poll(). An element
 *
 *     < frame ID SECS.USECS HEXDATA >
 *
 * with a standard id (1..7 hex digits, <= 7FF) becomes a pb_msg_t with that
 * id; an extended id (exactly 8 hex digits) becomes can_id 0 (no message
 * of this firmware: counted as UNKNOWN_ID). Frames with the ids this
 * firmware sends itself (TORQUE, STATUS, COUNTERS, REJECTS) are ignored,
 * not counted. `< ok >`, `< echo >` and `< hi >` are ignored. Everything
 * else is dropped and reported as one bad frame: an element that does not
 * parse, an unknown element (`< error ... >`, `< fdframe ... >`), an
 * element longer than PB_SOCKETCAND_ELEMENT_MAX, a '<' inside an element
 * (the part before it), and each run of bytes outside '<' ... '>' that is
 * not white space.
 *
 * Send: `< send ID DLC B0 .. >` (%03X id, decimal DLC, %02X bytes). An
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

/** Longest wait for the TCP connection (all addresses of HOST together). */
#define PB_SOCKETCAND_CONNECT_MS 2000
/** Longest wait for the whole handshake after the connection is up. */
#define PB_SOCKETCAND_HANDSHAKE_MS 2000
/** Longest wait, in total, for room to write one element. */
#define PB_SOCKETCAND_SEND_WAIT_MS 20
/** Longest element kept (the bytes between '<' and '>'); a longer one is dropped. */
#define PB_SOCKETCAND_ELEMENT_MAX 128
/** Longest channel name (as the hub: 1..64 printable characters, no space). */
#define PB_SOCKETCAND_CHANNEL_MAX 64
/** Bytes of outgoing elements kept while the socket is full. */
#define PB_SOCKETCAND_TX_MAX 1024

typedef struct {
    int fd;                                 /* the TCP socket, non-blocking; -1 when closed */
    char desc[384];                         /* "socketcand HOST:PORT CHANNEL": the link's name */
    char error[512];                        /* why pb_socketcand_open failed */
    /* receive: the element being assembled */
    char elem[PB_SOCKETCAND_ELEMENT_MAX];   /* bytes after its '<' */
    size_t elem_len;
    bool in_elem;                           /* a '<' was seen, its '>' not yet */
    bool elem_overlong;                     /* ... and it is too long: drop it at its '>' */
    bool elem_ready;                        /* elem holds a complete element */
    bool garbage;                           /* non-space bytes outside an element, not yet counted */
    unsigned bad_pending;                   /* drops found, not yet reported */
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
