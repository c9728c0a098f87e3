/*
 * pb_link_socketcand.c - the socketcand client (rawmode); see pb_link_socketcand.h.
 */
#include "pb_link_socketcand.h"

#include <errno.h>
#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/types.h>
#include <time.h>
#include <unistd.h>

#include "pb_messages.h"

/* Bytes looked at per receive call; more than the longest element, so one
 * read always reaches the '>' of a complete element. */
#define PEEK_MAX (PB_SOCKETCAND_ELEMENT_MAX + 128)
#define SHOWN_MAX 60 /* characters of a bad reply quoted in an error */

#if defined(__GNUC__)
static void fail(pb_socketcand_t *S, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
#endif

/* Put one line into S->error (nothing left open is the caller's part). */
static void fail(pb_socketcand_t *S, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    (void)vsnprintf(S->error, sizeof S->error, fmt, ap);
    va_end(ap);
}

static int64_t now_ms(void)
{
    struct timespec ts;
    (void)clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000 + (int64_t)(ts.tv_nsec / 1000000L);
}

/* Wait until fd is ready for `events` or the deadline: >0 ready (or in
 * error: the next call on fd tells), 0 at the deadline, -1 on error. */
static int wait_fd(int fd, short events, int64_t deadline)
{
    for (;;) {
        struct pollfd p;
        int64_t left = deadline - now_ms();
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

static int set_nonblocking(int fd)
{
    const int flags = fcntl(fd, F_GETFL);
    return (flags < 0 || fcntl(fd, F_SETFL, flags | O_NONBLOCK) < 0) ? -1 : 0;
}

/* ---- receive ---------------------------------------------------------------- */

/* Take bytes out of the socket, up to and including the first '>' that
 * has arrived. Returns how many (> 0), 0 when none are waiting, -1 on an
 * error (errno; ECONNRESET when the server closed the connection). */
static int take(pb_socketcand_t *S)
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

static bool own_id(uint32_t id)
{
    return id == PB_MSG_TORQUE_ID || id == PB_MSG_STATUS_ID || id == PB_MSG_COUNTERS_ID ||
           id == PB_MSG_REJECTS_ID;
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
    if (kind == PB_SOCKETCAND_CHATTER || (!f.extended && own_id(f.id))) {
        return; /* protocol chatter, or what this firmware sends (another node, or an echo): not for us */
    }
    rx->got_msg = true;
    rx->msg.can_id = f.extended ? 0u : f.id; /* no message of this firmware has an extended id */
    rx->msg.len = f.len;
    memcpy(rx->msg.data, f.data, f.len);
}

/* ---- send ------------------------------------------------------------------- */

/* Write S->tx: 0 when all of it went, 1 when some is left at the deadline,
 * -1 on an error (errno). */
static int flush_tx(pb_socketcand_t *S, int64_t deadline)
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
        r = wait_fd(S->fd, POLLOUT, deadline);
        if (r < 0) {
            return -1;
        }
        if (r == 0) {
            return 1;
        }
    }
    return 0;
}

static int queue_text(pb_socketcand_t *S, const char *text, size_t len)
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
    const int64_t deadline = now_ms() + (S->tx_stalled ? 0 : PB_SOCKETCAND_SEND_WAIT_MS);
    int r;

    if (S->tx_len + len > sizeof S->tx && flush_tx(S, deadline) < 0) {
        return -1;
    }
    if (queue_text(S, text, len) != 0) {
        S->tx_stalled = true;
        return -1; /* dropped whole: the stream stays made of whole elements */
    }
    r = flush_tx(S, deadline);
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
    if (S->tx_len > 0u && flush_tx(S, now_ms()) == 0) {
        S->tx_stalled = false; /* an error shows on the receive side */
    }
    n = take(S);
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

/* ---- open ------------------------------------------------------------------- */

/* "HOST:PORT" or "[HOST]:PORT" into host and port; 0, or -1 when it is not that. */
static int split_host_port(const char *hp, char *host, size_t host_size, char port[6])
{
    const char *colon, *h = hp, *h_end;
    size_t plen;
    if (hp[0] == '[') {
        h = hp + 1;
        h_end = strchr(h, ']');
        if (h_end == NULL || h_end[1] != ':') {
            return -1;
        }
        colon = h_end + 1;
    } else {
        colon = strrchr(hp, ':');
        if (colon == NULL) {
            return -1;
        }
        h_end = colon;
        if (memchr(hp, ':', (size_t)(colon - hp)) != NULL) {
            return -1; /* an IPv6 address needs its brackets */
        }
    }
    plen = strlen(colon + 1);
    if (h_end == h || (size_t)(h_end - h) >= host_size || plen < 1u || plen > 5u) {
        return -1;
    }
    {
        unsigned long v = 0u;
        for (size_t i = 0u; i < plen; ++i) {
            const char c = colon[1 + i];
            if (c < '0' || c > '9') {
                return -1;
            }
            v = v * 10u + (unsigned long)(c - '0');
        }
        if (v < 1u || v > 65535u) {
            return -1;
        }
    }
    memcpy(host, h, (size_t)(h_end - h));
    host[h_end - h] = '\0';
    memcpy(port, colon + 1, plen + 1u);
    return 0;
}

/* One address: a connected non-blocking socket, or -1 with *err set. */
static int connect_one(const struct addrinfo *ai, int64_t deadline, int *err)
{
    int soerr = 0;
    socklen_t len = (socklen_t)sizeof soerr;
    const int fd = socket(ai->ai_family, ai->ai_socktype, ai->ai_protocol);
    if (fd < 0) {
        *err = errno;
        return -1;
    }
    if (set_nonblocking(fd) != 0) {
        *err = errno;
        (void)close(fd);
        return -1;
    }
    if (connect(fd, ai->ai_addr, ai->ai_addrlen) != 0) {
        int r;
        if (errno != EINPROGRESS && errno != EINTR) {
            *err = errno;
            (void)close(fd);
            return -1;
        }
        r = wait_fd(fd, POLLOUT, deadline);
        if (r <= 0) {
            *err = (r == 0) ? ETIMEDOUT : errno;
            (void)close(fd);
            return -1;
        }
        if (getsockopt(fd, SOL_SOCKET, SO_ERROR, &soerr, &len) != 0 || soerr != 0) {
            *err = (soerr != 0) ? soerr : errno;
            (void)close(fd);
            return -1;
        }
    }
    return fd;
}

static int connect_to(pb_socketcand_t *S, const char *host, const char *port)
{
    struct addrinfo hints, *res = NULL;
    const int64_t deadline = now_ms() + PB_SOCKETCAND_CONNECT_MS;
    int err = 0, r;
    memset(&hints, 0, sizeof hints);
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    hints.ai_flags = AI_NUMERICSERV;
    r = getaddrinfo(host, port, &hints, &res);
    if (r != 0) {
        fail(S, "%s: cannot resolve '%s': %s", S->desc, host, gai_strerror(r));
        return -1;
    }
    for (const struct addrinfo *ai = res; ai != NULL && S->fd < 0; ai = ai->ai_next) {
        S->fd = connect_one(ai, deadline, &err);
    }
    freeaddrinfo(res);
    if (S->fd < 0) {
        if (err == ETIMEDOUT) {
            fail(S, "%s: cannot connect within %d ms", S->desc, PB_SOCKETCAND_CONNECT_MS);
        } else {
            fail(S, "%s: cannot connect: %s", S->desc, strerror(err));
        }
        return -1;
    }
    {
        const int one = 1;
        if (setsockopt(S->fd, IPPROTO_TCP, TCP_NODELAY, &one, (socklen_t)sizeof one) != 0) {
            fail(S, "%s: cannot set TCP_NODELAY: %s", S->desc, strerror(errno));
            return -1;
        }
    }
    return 0;
}

/* The element S->rx.elem, printable, at most SHOWN_MAX characters. */
static const char *shown(const pb_socketcand_t *S, char out[SHOWN_MAX + 1])
{
    size_t n = S->rx.elem_len;
    if (n > SHOWN_MAX) {
        n = SHOWN_MAX;
    }
    for (size_t i = 0u; i < n; ++i) {
        const char c = S->rx.elem[i];
        out[i] = (c >= ' ' && c <= '~') ? c : '?';
    }
    out[n] = '\0';
    return out;
}

/* Wait for the element `< word >` (nothing before it but white space);
 * `after` says what it answers, for the error line. */
static int expect(pb_socketcand_t *S, const char *word, const char *after, int64_t deadline)
{
    for (;;) {
        const int n = take(S);
        if (n < 0) {
            if (errno == ECONNRESET) {
                fail(S, "%s: the server closed the connection before '< %s >' (%s)", S->desc, word, after);
            } else {
                fail(S, "%s: receive failed: %s", S->desc, strerror(errno));
            }
            return -1;
        }
        if (n == 0) {
            const int r = wait_fd(S->fd, POLLIN, deadline);
            if (r == 0) {
                fail(S, "%s: no '< %s >' (%s) from the server within %d ms (is it a socketcand server?)",
                     S->desc, word, after, PB_SOCKETCAND_HANDSHAKE_MS);
                return -1;
            }
            if (r < 0) {
                fail(S, "%s: poll failed: %s", S->desc, strerror(errno));
                return -1;
            }
            continue;
        }
        if (S->rx.bad_pending > 0u || S->rx.garbage) {
            fail(S, "%s: expected '< %s >' (%s), got text that is not a socketcand element", S->desc, word,
                 after);
            return -1;
        }
        if (S->rx.elem_ready) {
            char text[SHOWN_MAX + 1];
            S->rx.elem_ready = false;
            if (pb_socketcand_is_word(S->rx.elem, S->rx.elem_len, word)) {
                return 0;
            }
            fail(S, "%s: expected '< %s >' (%s), got '<%s>'", S->desc, word, after, shown(S, text));
            return -1;
        }
    }
}

static int say(pb_socketcand_t *S, const char *text, int64_t deadline)
{
    const int r = (queue_text(S, text, strlen(text)) == 0) ? flush_tx(S, deadline) : -1;
    if (r != 0) {
        fail(S, "%s: cannot send '%s': %s", S->desc, text, (r > 0) ? "timed out" : strerror(errno));
        return -1;
    }
    return 0;
}

static int handshake(pb_socketcand_t *S, const char *channel)
{
    char open_cmd[PB_SOCKETCAND_CHANNEL_MAX + 16];
    char answering[PB_SOCKETCAND_CHANNEL_MAX + 32];
    const int64_t deadline = now_ms() + PB_SOCKETCAND_HANDSHAKE_MS;
    (void)snprintf(open_cmd, sizeof open_cmd, "< open %s >", channel);
    (void)snprintf(answering, sizeof answering, "answering '%s'", open_cmd);
    if (expect(S, "hi", "on connect", deadline) != 0 || say(S, open_cmd, deadline) != 0 ||
        expect(S, "ok", answering, deadline) != 0 || say(S, "< rawmode >", deadline) != 0 ||
        expect(S, "ok", "answering '< rawmode >'", deadline) != 0) {
        return -1;
    }
    return 0;
}

int pb_socketcand_open(pb_socketcand_t *S, pb_link_t *L, const char *host_port, const char *channel)
{
    char host[256], port[6];
    memset(S, 0, sizeof *S);
    S->fd = -1;
    if (split_host_port(host_port, host, sizeof host, port) != 0) {
        fail(S, "--can-socketcand '%.300s': expected HOST:PORT (a port 1..65535; [ADDRESS]:PORT for IPv6)",
             host_port);
        return -1;
    }
    if (!pb_socketcand_channel_ok(channel)) {
        fail(S, "--can-channel '%.100s': expected 1..%d printable characters, no space, '<' or '>'", channel,
             PB_SOCKETCAND_CHANNEL_MAX);
        return -1;
    }
    (void)snprintf(S->desc, sizeof S->desc, "socketcand %s %s", host_port, channel);
    if (connect_to(S, host, port) != 0 || handshake(S, channel) != 0) {
        if (S->fd >= 0) {
            (void)close(S->fd);
            S->fd = -1;
        }
        return -1;
    }
    S->tx_stalled = false;
    L->ctx = S;
    L->fd = S->fd;
    L->name = S->desc;
    L->recv = socketcand_recv;
    L->send = socketcand_send;
    L->resync = NULL;
    L->close = socketcand_close;
    return 0;
}
