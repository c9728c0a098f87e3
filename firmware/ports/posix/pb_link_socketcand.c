/*
 * pb_link_socketcand.c - the socketcand client (rawmode) while it runs:
 * receive, send, close; see pb_link_socketcand.h. Connecting and the
 * handshake are pb_link_socketcand_open.c.
 */
#include "pb_link_socketcand.h"

#include <errno.h>
#include <poll.h>
#include <stdint.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/types.h>
#include <time.h>
#include <unistd.h>

#include "pb_link_socketcand_io.h"
#include "pb_messages.h"

/* Bytes looked at per receive call; more than the longest element, so one
 * read always reaches the '>' of a complete element. */
#define PEEK_MAX (PB_SOCKETCAND_ELEMENT_MAX + 128)

int64_t pb_socketcand_now_ms(void)
{
    struct timespec ts;
    (void)clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000 + (int64_t)(ts.tv_nsec / 1000000L);
}

/* Wait until fd is ready for `events` or the deadline: >0 ready (or in
 * error: the next call on fd tells), 0 at the deadline, -1 on error. */
int pb_socketcand_wait_fd(int fd, short events, int64_t deadline)
{
    for (;;) {
        struct pollfd p;
        int64_t left = deadline - pb_socketcand_now_ms();
        int r;
        if (left < 0) {
            left = 0;
        }
        p.fd = fd;
        p.events = events;
        p.revents = 0;
        r = poll(&p, 1, (int)left);
        if (r < 0 && errno == EINTR) {
            if (left == 0) {
                return 0;
            }
            continue; /* a stop signal: main sees it once open returns; the wait stays bounded */
        }
        return r;
    }
}

/* ---- receive ---------------------------------------------------------------- */

/* Take bytes out of the socket, up to and including the first '>' that
 * has arrived. Returns how many (> 0), 0 when none are waiting, -1 on an
 * error (errno; ECONNRESET when the server closed the connection). */
int pb_socketcand_take(pb_socketcand_t *S)
{
    char buf[PEEK_MAX];
    const char *gt;
    size_t want;
    ssize_t n = recv(S->fd, buf, sizeof buf, MSG_PEEK);
    if (n < 0) {
        return (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) ? 0 : -1;
    }
    if (n == 0) {
        errno = ECONNRESET;
        return -1;
    }
    gt = memchr(buf, '>', (size_t)n);
    want = (gt != NULL) ? (size_t)(gt - buf) + 1u : (size_t)n;
    n = recv(S->fd, buf, want, 0);
    if (n < 0) {
        return (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) ? 0 : -1;
    }
    if (n == 0) {
        errno = ECONNRESET;
        return -1;
    }
    pb_socketcand_scan(&S->rx, buf, (size_t)n);
    return (int)n;
}

/* A complete element from the server in rawmode. */
static void handle_element(pb_socketcand_t *S, pb_link_rx_t *rx)
{
    pb_socketcand_frame_t f;
    const pb_socketcand_kind_t kind = pb_socketcand_element(S->rx.elem, S->rx.elem_len, &f);
    S->rx.elem_ready = false;
    if (kind == PB_SOCKETCAND_BAD) {
        S->rx.bad_pending++;
        return;
    }
    if (kind == PB_SOCKETCAND_CHATTER) {
        return; /* protocol chatter */
    }
    rx->got_msg = true;
    rx->msg.can_id = f.extended ? 0u : f.id; /* no message of this firmware has an extended id */
    rx->msg.len = f.len;
    memcpy(rx->msg.data, f.data, f.len);
}

/* ---- send ------------------------------------------------------------------- */

/* Write S->tx: 0 when all of it went, 1 when some is left at the deadline,
 * -1 on an error (errno). */
int pb_socketcand_flush(pb_socketcand_t *S, int64_t deadline)
{
    while (S->tx_len > 0u) {
        int r;
        const ssize_t n = send(S->fd, S->tx, S->tx_len, MSG_NOSIGNAL);
        if (n > 0) {
            S->tx_len -= (size_t)n;
            memmove(S->tx, &S->tx[n], S->tx_len);
            continue;
        }
        if (n < 0 && errno == EINTR) {
            continue;
        }
        if (n < 0 && errno != EAGAIN && errno != EWOULDBLOCK) {
            return -1;
        }
        r = pb_socketcand_wait_fd(S->fd, POLLOUT, deadline);
        if (r < 0) {
            return -1;
        }
        if (r == 0) {
            return 1;
        }
    }
    return 0;
}

int pb_socketcand_queue(pb_socketcand_t *S, const char *text, size_t len)
{
    if (len > sizeof S->tx - S->tx_len) {
        return -1;
    }
    memcpy(&S->tx[S->tx_len], text, len);
    S->tx_len += len;
    return 0;
}

static int socketcand_send(pb_link_t *L, const pb_msg_t *msg)
{
    pb_socketcand_t *S = (pb_socketcand_t *)L->ctx;
    char text[PB_SOCKETCAND_SEND_MAX];
    const size_t len = pb_socketcand_format_send(text, msg->can_id, msg->data, msg->len);
    const int64_t deadline = pb_socketcand_now_ms() + (S->tx_stalled ? 0 : PB_SOCKETCAND_SEND_WAIT_MS);
    int r;

    if (S->tx_len + len > sizeof S->tx && pb_socketcand_flush(S, deadline) < 0) {
        return -1;
    }
    if (pb_socketcand_queue(S, text, len) != 0) {
        S->tx_stalled = true;
        return -1; /* dropped whole: the stream stays made of whole elements */
    }
    r = pb_socketcand_flush(S, deadline);
    if (r < 0) {
        return -1; /* broken: the receive side sees the end and the loop stops */
    }
    S->tx_stalled = (r > 0); /* what is left goes first with the next send or receive */
    return 0;
}

static int socketcand_recv(pb_link_t *L, pb_link_rx_t *rx)
{
    pb_socketcand_t *S = (pb_socketcand_t *)L->ctx;
    int n;

    memset(rx, 0, sizeof *rx);
    if (S->tx_len > 0u && pb_socketcand_flush(S, pb_socketcand_now_ms()) == 0) {
        S->tx_stalled = false; /* an error shows on the receive side */
    }
    n = pb_socketcand_take(S);
    if (n <= 0) {
        return n;
    }
    rx->bytes = (size_t)n;
    if (S->rx.elem_ready) {
        handle_element(S, rx);
    }
    rx->bad_frames = S->rx.bad_pending;
    S->rx.bad_pending = 0u;
    return 1;
}

static void socketcand_close(pb_link_t *L)
{
    pb_socketcand_t *S = (pb_socketcand_t *)L->ctx;
    if (S->fd >= 0) {
        (void)close(S->fd);
        S->fd = -1;
    }
    L->fd = -1;
}

void pb_socketcand_bind(pb_socketcand_t *S, pb_link_t *L)
{
    L->ctx = S;
    L->fd = S->fd;
    L->name = S->desc;
    L->recv = socketcand_recv;
    L->send = socketcand_send;
    L->resync = NULL;
    L->close = socketcand_close;
}
