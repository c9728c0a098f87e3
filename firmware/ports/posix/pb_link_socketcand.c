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
#define MAX_TOKENS 5
#define SFF_MASK 0x7FFu
#define EFF_MASK 0x1FFFFFFFu
#define SHOWN_MAX 60 /* characters of a bad reply quoted in an error */

typedef struct {
    const char *p;
    size_t n;
} tok_t;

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

static bool is_space(char c)
{
    return c == ' ' || c == '\t' || c == '\r' || c == '\n';
}

static int hex_value(char c)
{
    if (c >= '0' && c <= '9') {
        return c - '0';
    }
    if (c >= 'A' && c <= 'F') {
        return c - 'A' + 10;
    }
    if (c >= 'a' && c <= 'f') {
        return c - 'a' + 10;
    }
    return -1;
}

static bool tok_is(const tok_t *t, const char *word)
{
    const size_t n = strlen(word);
    return t->n == n && memcmp(t->p, word, n) == 0;
}

/* Split elem[0..len) at white space; returns the number of tokens, or
 * MAX_TOKENS + 1 when there are more than MAX_TOKENS. */
static unsigned tokenize(const char *s, size_t len, tok_t tok[MAX_TOKENS])
{
    unsigned n = 0u;
    size_t i = 0u;
    while (i < len) {
        size_t start;
        if (is_space(s[i])) {
            ++i;
            continue;
        }
        if (n == MAX_TOKENS) {
            return MAX_TOKENS + 1u;
        }
        start = i;
        while (i < len && !is_space(s[i])) {
            ++i;
        }
        tok[n].p = &s[start];
        tok[n].n = i - start;
        ++n;
    }
    return n;
}

/* ---- receive ---------------------------------------------------------------- */

/* Feed received bytes to the element scanner (see the header for what is
 * a drop). A complete element sets elem_ready; the callers hand in at most
 * one '>', as the last byte. */
static void feed(pb_socketcand_t *S, const char *p, size_t n)
{
    for (size_t i = 0u; i < n; ++i) {
        const char c = p[i];
        if (!S->in_elem) {
            if (c == '<') {
                if (S->garbage) {
                    S->bad_pending++;
                    S->garbage = false;
                }
                S->in_elem = true;
                S->elem_overlong = false;
                S->elem_len = 0u;
            } else if (c == '>') {
                S->bad_pending++; /* a '>' without its '<' ends a run of garbage */
                S->garbage = false;
            } else if (!is_space(c)) {
                S->garbage = true;
            }
        } else if (c == '>') {
            S->in_elem = false;
            if (S->elem_overlong) {
                S->bad_pending++;
            } else {
                S->elem_ready = true;
            }
        } else if (c == '<') {
            S->bad_pending++; /* the element so far is broken: start again here */
            S->elem_overlong = false;
            S->elem_len = 0u;
        } else if (S->elem_len < sizeof S->elem) {
            S->elem[S->elem_len++] = c;
        } else {
            S->elem_overlong = true;
        }
    }
}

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
    feed(S, buf, (size_t)n);
    return (int)n;
}

static bool own_id(uint32_t id)
{
    return id == PB_MSG_TORQUE_ID || id == PB_MSG_STATUS_ID || id == PB_MSG_COUNTERS_ID ||
           id == PB_MSG_REJECTS_ID;
}

/* SECONDS.USECONDS: digits, one '.', digits. */
static bool timestamp_ok(const tok_t *t)
{
    size_t i = 0u, before = 0u, after = 0u;
    while (i < t->n && t->p[i] >= '0' && t->p[i] <= '9') {
        ++i;
        ++before;
    }
    if (i >= t->n || t->p[i] != '.') {
        return false;
    }
    for (++i; i < t->n; ++i, ++after) {
        if (t->p[i] < '0' || t->p[i] > '9') {
            return false;
        }
    }
    return before > 0u && after > 0u;
}

/* `< frame ID SECS.USECS HEXDATA >` into rx; false if it does not parse. */
static bool parse_frame(const tok_t *tok, unsigned n, pb_link_rx_t *rx)
{
    uint32_t id = 0u;
    bool extended;
    size_t len = 0u;
    uint8_t data[8];
    if (n < 3u || n > 4u || tok[1].n < 1u || tok[1].n > 8u || !timestamp_ok(&tok[2])) {
        return false;
    }
    for (size_t i = 0u; i < tok[1].n; ++i) {
        const int v = hex_value(tok[1].p[i]);
        if (v < 0) {
            return false;
        }
        id = (id << 4) | (uint32_t)v;
    }
    extended = (tok[1].n == 8u);
    if (id > (extended ? EFF_MASK : SFF_MASK)) {
        return false;
    }
    if (n == 4u) {
        if (tok[3].n % 2u != 0u || tok[3].n > 2u * sizeof data) {
            return false;
        }
        len = tok[3].n / 2u;
        for (size_t i = 0u; i < len; ++i) {
            const int hi = hex_value(tok[3].p[2u * i]);
            const int lo = hex_value(tok[3].p[2u * i + 1u]);
            if (hi < 0 || lo < 0) {
                return false;
            }
            data[i] = (uint8_t)((hi << 4) | lo);
        }
    }
    if (!extended && own_id(id)) {
        return true; /* what this firmware sends (another node, or an echo): not for us */
    }
    rx->got_msg = true;
    rx->msg.can_id = extended ? 0u : id; /* no message of this firmware has an extended id */
    rx->msg.len = (uint8_t)len;
    memcpy(rx->msg.data, data, len);
    return true;
}

/* A complete element from the server in rawmode. */
static void handle_element(pb_socketcand_t *S, pb_link_rx_t *rx)
{
    tok_t tok[MAX_TOKENS];
    const unsigned n = tokenize(S->elem, S->elem_len, tok);
    S->elem_ready = false;
    if (n == 1u && (tok_is(&tok[0], "ok") || tok_is(&tok[0], "echo") || tok_is(&tok[0], "hi"))) {
        return; /* protocol chatter, not a frame */
    }
    if (n >= 1u && n <= MAX_TOKENS && tok_is(&tok[0], "frame") && parse_frame(tok, n, rx)) {
        return;
    }
    S->bad_pending++;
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

/* `< send ID DLC B0 .. >`; returns its length. */
static size_t format_send(char out[48], const pb_msg_t *msg)
{
    static const char hex[] = "0123456789ABCDEF";
    const uint32_t id = msg->can_id & EFF_MASK;
    unsigned len = msg->len;
    int w;
    size_t n;
    if (len > 8u) {
        len = 8u; /* the most a classic frame carries; the application never sends more */
    }
    w = (id > SFF_MASK) ? snprintf(out, 48, "< send %08X %u", (unsigned)id, len)
                        : snprintf(out, 48, "< send %03X %u", (unsigned)id, len);
    n = (w > 0) ? (size_t)w : 0u;
    for (unsigned i = 0u; i < len; ++i) {
        out[n++] = ' ';
        out[n++] = hex[msg->data[i] >> 4];
        out[n++] = hex[msg->data[i] & 0x0Fu];
    }
    out[n++] = ' ';
    out[n++] = '>';
    return n;
}

static int socketcand_send(pb_link_t *L, const pb_msg_t *msg)
{
    pb_socketcand_t *S = (pb_socketcand_t *)L->ctx;
    char text[48];
    const size_t len = format_send(text, msg);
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
    if (S->elem_ready) {
        handle_element(S, rx);
    }
    rx->bad_frames = S->bad_pending;
    S->bad_pending = 0u;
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

static bool channel_ok(const char *ch)
{
    const size_t n = strlen(ch);
    if (n < 1u || n > PB_SOCKETCAND_CHANNEL_MAX) {
        return false;
    }
    for (size_t i = 0u; i < n; ++i) {
        if (ch[i] <= ' ' || ch[i] > '~' || ch[i] == '<' || ch[i] == '>') {
            return false;
        }
    }
    return true;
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

/* The element S->elem, printable, at most SHOWN_MAX characters. */
static const char *shown(const pb_socketcand_t *S, char out[SHOWN_MAX + 1])
{
    size_t n = S->elem_len;
    if (n > SHOWN_MAX) {
        n = SHOWN_MAX;
    }
    for (size_t i = 0u; i < n; ++i) {
        const char c = S->elem[i];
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
        if (S->bad_pending > 0u || S->garbage) {
            fail(S, "%s: expected '< %s >' (%s), got text that is not a socketcand element", S->desc, word,
                 after);
            return -1;
        }
        if (S->elem_ready) {
            tok_t tok[MAX_TOKENS];
            char text[SHOWN_MAX + 1];
            S->elem_ready = false;
            if (tokenize(S->elem, S->elem_len, tok) == 1u && tok_is(&tok[0], word)) {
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
    if (!channel_ok(channel)) {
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
