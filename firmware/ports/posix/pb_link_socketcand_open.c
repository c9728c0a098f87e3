/*
 * pb_link_socketcand_open.c - the socketcand client's connection: HOST:PORT,
 * the TCP connect and the handshake, each under its deadline, and the
 * error line of every failure; see pb_link_socketcand.h ("Open").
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
#include <unistd.h>

#include "pb_link_socketcand_io.h"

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

static int set_nonblocking(int fd)
{
    const int flags = fcntl(fd, F_GETFL);
    return (flags < 0 || fcntl(fd, F_SETFL, flags | O_NONBLOCK) < 0) ? -1 : 0;
}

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
        r = pb_socketcand_wait_fd(fd, POLLOUT, deadline);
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
    const int64_t deadline = pb_socketcand_now_ms() + PB_SOCKETCAND_CONNECT_MS;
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
        const int n = pb_socketcand_take(S);
        if (n < 0) {
            if (errno == ECONNRESET) {
                fail(S, "%s: the server closed the connection before '< %s >' (%s)", S->desc, word, after);
            } else {
                fail(S, "%s: receive failed: %s", S->desc, strerror(errno));
            }
            return -1;
        }
        if (n == 0) {
            const int r = pb_socketcand_wait_fd(S->fd, POLLIN, deadline);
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
    const int r = (pb_socketcand_queue(S, text, strlen(text)) == 0) ? pb_socketcand_flush(S, deadline) : -1;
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
    const int64_t deadline = pb_socketcand_now_ms() + PB_SOCKETCAND_HANDSHAKE_MS;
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
    pb_socketcand_bind(S, L);
    return 0;
}
