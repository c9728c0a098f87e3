/*
 * pb_socketcand_proto.h - the socketcand wire text, without I/O: the element
 * scanner, the reader of `< frame ... >` and the writer of `< send ... >`.
 *
 * The text is the one pinned in hil/links/can_hub/protocol.py's docstring
 * (pipebot's hub; a real socketcand daemon writes the same). Nothing here
 * calls the system, keeps global state or allocates: every function works
 * on the caller's buffers within the bounds stated below, so the protocol
 * is unit-tested on its own (tests/c/test_socketcand_proto.c) and the link
 * driver (pb_link_socketcand.c) holds only the socket.
 *
 * Scanning: the byte stream is cut at '<' ... '>' (elements may come several
 * per read or split across reads). The bytes between '<' and '>' are kept,
 * at most PB_SOCKETCAND_ELEMENT_MAX of them. Each of these is dropped and
 * counted once in bad_pending: an element longer than that (at its '>'), a
 * '<' inside an element (the part before it), a '>' with no '<' before it,
 * and each run of bytes outside '<' ... '>' that is not white space (when
 * the next '<' or '>' comes; a run still open is flagged in `garbage`).
 *
 * Elements from the server:
 *
 *     < frame ID SECS.USECS HEXDATA >   a frame: see pb_socketcand_element()
 *     < ok >  < echo >  < hi >          protocol chatter
 *
 * and anything else (`< error ... >`, `< fdframe ... >`, text that does not
 * parse) is bad.
 */
#ifndef PB_SOCKETCAND_PROTO_H
#define PB_SOCKETCAND_PROTO_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

/** Longest element kept (the bytes between '<' and '>'); a longer one is dropped. */
#define PB_SOCKETCAND_ELEMENT_MAX 128
/** Longest channel name (as the hub: 1..64 printable characters, no space). */
#define PB_SOCKETCAND_CHANNEL_MAX 64
/** Room for the longest `< send ... >`: "< send 1FFFFFFF 8" (17) + 8 x " HH" (24) + " >" (2) = 43. */
#define PB_SOCKETCAND_SEND_MAX 48
/** Most data bytes of a classic CAN frame. */
#define PB_SOCKETCAND_DATA_MAX 8

/** The element scanner's state; zero it (memset or `= {0}`) to start. */
typedef struct {
    char elem[PB_SOCKETCAND_ELEMENT_MAX]; /* bytes after its '<' */
    size_t elem_len;
    bool in_elem;       /* a '<' was seen, its '>' not yet */
    bool elem_overlong; /* ... and it is too long: drop it at its '>' */
    bool elem_ready;    /* elem holds a complete element; the reader clears it */
    bool garbage;       /* non-space bytes outside an element, not yet counted */
    unsigned bad_pending; /* drops found, not yet taken by the reader */
} pb_socketcand_scanner_t;

/** A classic CAN frame as the wire carries it. */
typedef struct {
    uint32_t id;   /* 0..0x7FF, or 0..0x1FFFFFFF when extended */
    bool extended; /* written with exactly 8 hex digits */
    uint8_t len;   /* 0..8 */
    uint8_t data[PB_SOCKETCAND_DATA_MAX];
} pb_socketcand_frame_t;

/** What one element from the server is. */
typedef enum {
    PB_SOCKETCAND_CHATTER = 0, /* `< ok >`, `< echo >`, `< hi >` */
    PB_SOCKETCAND_FRAME = 1,   /* `< frame ... >` that parses: the frame is filled in */
    PB_SOCKETCAND_BAD = 2      /* anything else */
} pb_socketcand_kind_t;

/**
 * Feed n received bytes to the scanner. A complete element sets
 * S->elem_ready (its bytes in S->elem[0 .. elem_len)); the reader handles
 * it and clears the flag before feeding more. Hand in at most one '>', as
 * the last byte (pb_link_socketcand.c reads up to the first '>'): a second
 * complete element would replace the first.
 *
 * Bounds: S->elem_len <= PB_SOCKETCAND_ELEMENT_MAX always; bad_pending
 * grows by at most one per byte fed (unsigned, it wraps only after 2^32
 * drops left untaken).
 */
void pb_socketcand_scan(pb_socketcand_scanner_t *S, const char *p, size_t n);

/**
 * Classify the element elem[0 .. len) (the bytes between '<' and '>') and,
 * for `< frame ID SECS.USECS HEXDATA >`, fill *f:
 *
 *  - ID: 1..8 hex digits, either case; exactly 8 is an extended id
 *    (<= 1FFFFFFF), fewer a standard one (<= 7FF). The digits accumulate
 *    into a uint32_t: 8 of them cannot overflow it.
 *  - SECS.USECS: one or more digits, '.', one or more digits (not converted:
 *    the firmware keeps its own clock).
 *  - HEXDATA: an even number of hex digits, at most 16 (8 bytes); it may be
 *    absent (DLC 0, written with two spaces before '>').
 *
 * Tokens are split at spaces, tabs, CR and LF. *f is written only for
 * PB_SOCKETCAND_FRAME.
 */
pb_socketcand_kind_t pb_socketcand_element(const char *elem, size_t len, pb_socketcand_frame_t *f);

/** Whether elem[0 .. len) is exactly one token, `word` (white space around it allowed). */
bool pb_socketcand_is_word(const char *elem, size_t len, const char *word);

/**
 * Write `< send ID DLC B0 .. >` into out: ID %03X when can_id <= 7FF, else
 * %08X of its low 29 bits; DLC decimal; bytes %02X. len above 8 is cut to 8
 * (the most a classic frame carries). Returns the length written, at most
 * 43 (< PB_SOCKETCAND_SEND_MAX); no NUL is written.
 */
size_t pb_socketcand_format_send(char out[PB_SOCKETCAND_SEND_MAX], uint32_t can_id, const uint8_t *data,
                                 unsigned len);

/** Whether `ch` is a channel name the protocol can carry: 1..PB_SOCKETCAND_CHANNEL_MAX
 *  printable characters, no space, '<' or '>'. */
bool pb_socketcand_channel_ok(const char *ch);

#endif /* PB_SOCKETCAND_PROTO_H */
