/*
 * pb_link_serial.c - the serial link over a pty or a tty; see pb_link_serial.h.
 */
/* posix_openpt, grantpt, unlockpt and ptsname are XSI (POSIX.1-2008 + XSI). */
#ifndef _XOPEN_SOURCE
#define _XOPEN_SOURCE 700
#endif

#include "pb_link_serial.h"

#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <unistd.h>

#include "pb_messages.h"

static uint32_t parser_drops(const pb_frame_parser_t *P)
{
    const pb_frame_counters_t *c = &P->counters;
    return c->oversized + c->cobs_error + c->too_short + c->bad_crc;
}

static int serial_recv(pb_link_t *L, pb_link_rx_t *rx)
{
    pb_serial_t *S = (pb_serial_t *)L->ctx;
    pb_frame_t frame;
    bool got = false;
    uint32_t drops;

    memset(rx, 0, sizeof *rx);
    if (S->rx_pos >= S->rx_len) {
        const ssize_t n = read(S->fd, S->rx_buf, sizeof S->rx_buf);
        if (n < 0) {
            return (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) ? 0 : -1;
        }
        if (n == 0) {
            return 0; /* no data (a hang-up shows as POLLHUP in the loop) */
        }
        S->rx_len = (size_t)n;
        S->rx_pos = 0u;
        rx->bytes = (size_t)n;
    }
    S->rx_pos += pb_frame_parser_feed_buf(&S->parser, &S->rx_buf[S->rx_pos], S->rx_len - S->rx_pos,
                                          &frame, &got);
    drops = parser_drops(&S->parser);
    rx->bad_frames = (unsigned)(drops - S->dropped_seen);
    S->dropped_seen = drops;
    if (got && S->have_rx_seq && frame.seq == S->rx_seq) {
        rx->duplicates = 1u; /* the same frame twice (a link that repeats): delivered once */
        return 1;
    }
    if (got) {
        if (S->have_rx_seq) {
            const uint8_t gap = pb_seq_gap(S->rx_seq, frame.seq);
            rx->seq_gaps = (gap < 128u) ? gap : 0u; /* >= 128: reordered or a restarted sender, not lost */
        }
        S->rx_seq = frame.seq;
        S->have_rx_seq = true;
        rx->got_msg = true;
        rx->msg.can_id = pb_msg_can_id_of_serial(frame.msg_id);
        rx->msg.len = frame.len;
        memcpy(rx->msg.data, frame.data, sizeof rx->msg.data);
    }
    return 1;
}

/* Write all of buf; when the link is full, wait for room at most
 * PB_SERIAL_SEND_WAITS times PB_SERIAL_SEND_WAIT_MS / PB_SERIAL_SEND_WAITS ms
 * (not at all when the last frame already found no room). */
#define PB_SERIAL_SEND_WAITS 4
static int write_bounded(pb_serial_t *S, const uint8_t *buf, size_t len, size_t *written)
{
    int waits = S->tx_stalled ? 0 : PB_SERIAL_SEND_WAITS;
    *written = 0u;
    while (*written < len) {
        struct pollfd p;
        const ssize_t n = write(S->fd, buf + *written, len - *written);
        if (n > 0) {
            *written += (size_t)n;
            continue;
        }
        if (n < 0 && errno == EINTR) {
            continue;
        }
        if ((n < 0 && errno != EAGAIN && errno != EWOULDBLOCK) || waits-- <= 0) {
            return -1;
        }
        p.fd = S->fd;
        p.events = POLLOUT;
        p.revents = 0;
        if (poll(&p, 1, PB_SERIAL_SEND_WAIT_MS / PB_SERIAL_SEND_WAITS) < 0 && errno != EINTR) {
            return -1;
        }
    }
    return 0;
}

static int serial_send(pb_link_t *L, const pb_msg_t *msg)
{
    pb_serial_t *S = (pb_serial_t *)L->ctx;
    uint8_t buf[1u + PB_FRAME_MAX_WIRE];
    size_t off = 0u, n, written;
    const size_t len = (msg->len <= PB_FRAME_MAX_DATA) ? msg->len : PB_FRAME_MAX_DATA;

    if (S->tx_need_delim) {
        buf[off++] = 0x00u; /* the last frame was cut short: end it, as an empty frame */
    }
    n = pb_frame_encode((uint8_t)(msg->can_id & 0xFFu), S->tx_seq, msg->data, len, &buf[off],
                        sizeof buf - off);
    S->tx_seq = (uint8_t)(S->tx_seq + 1u);
    if (n == 0u) {
        return -1;
    }
    if (write_bounded(S, buf, off + n, &written) != 0) {
        S->tx_stalled = true;
        S->tx_need_delim = S->tx_need_delim || (written > off);
        return -1;
    }
    S->tx_stalled = false;
    S->tx_need_delim = false;
    return 0;
}

static void serial_resync(pb_link_t *L)
{
    ((pb_serial_t *)L->ctx)->have_rx_seq = false;
}

static void serial_close(pb_link_t *L)
{
    pb_serial_t *S = (pb_serial_t *)L->ctx;
    if (S->fd >= 0) {
        (void)close(S->fd);
        S->fd = -1;
    }
    if (S->slave_fd >= 0) {
        (void)close(S->slave_fd);
        S->slave_fd = -1;
    }
    L->fd = -1;
}

static void bind_link(pb_serial_t *S, pb_link_t *L)
{
    pb_frame_parser_init(&S->parser);
    L->ctx = S;
    L->fd = S->fd;
    L->name = S->path;
    L->recv = serial_recv;
    L->send = serial_send;
    L->resync = serial_resync;
    L->close = serial_close;
}

static int set_nonblocking(int fd)
{
    const int flags = fcntl(fd, F_GETFL);
    return (flags < 0 || fcntl(fd, F_SETFL, flags | O_NONBLOCK) < 0) ? -1 : 0;
}

/* Raw 8N1: no line discipline, no echo, no translation; reads never wait. */
static int make_raw(int fd)
{
    struct termios t;
    if (tcgetattr(fd, &t) != 0) {
        return -1;
    }
    cfmakeraw(&t);
    t.c_cflag &= (tcflag_t)~(tcflag_t)(CSIZE | PARENB | CSTOPB);
    t.c_cflag |= (tcflag_t)(CS8 | CLOCAL | CREAD);
    t.c_cc[VMIN] = 0;
    t.c_cc[VTIME] = 0;
    return tcsetattr(fd, TCSANOW, &t);
}

static void fail_close(pb_serial_t *S)
{
    const int saved = errno;
    if (S->fd >= 0) {
        (void)close(S->fd);
    }
    if (S->slave_fd >= 0) {
        (void)close(S->slave_fd);
    }
    S->fd = -1;
    S->slave_fd = -1;
    errno = saved;
}

int pb_serial_open_pty(pb_serial_t *S, pb_link_t *L)
{
    const char *name;
    memset(S, 0, sizeof *S);
    S->slave_fd = -1;
    S->fd = posix_openpt(O_RDWR | O_NOCTTY);
    if (S->fd < 0) {
        return -1;
    }
    if (grantpt(S->fd) != 0 || unlockpt(S->fd) != 0 || (name = ptsname(S->fd)) == NULL) {
        fail_close(S);
        return -1;
    }
    if (strlen(name) >= sizeof S->path) {
        fail_close(S);
        errno = ENAMETOOLONG;
        return -1;
    }
    (void)memcpy(S->path, name, strlen(name) + 1u);
    S->slave_fd = open(S->path, O_RDWR | O_NOCTTY);
    if (S->slave_fd < 0 || make_raw(S->slave_fd) != 0 || set_nonblocking(S->fd) != 0) {
        fail_close(S);
        return -1;
    }
    bind_link(S, L);
    return 0;
}

int pb_serial_open_tty(pb_serial_t *S, pb_link_t *L, const char *path)
{
    memset(S, 0, sizeof *S);
    S->slave_fd = -1;
    if (strlen(path) >= sizeof S->path) {
        S->fd = -1;
        errno = ENAMETOOLONG;
        return -1;
    }
    (void)memcpy(S->path, path, strlen(path) + 1u);
    S->fd = open(path, O_RDWR | O_NOCTTY | O_NONBLOCK);
    if (S->fd < 0) {
        return -1;
    }
    if (make_raw(S->fd) != 0) {
        fail_close(S);
        return -1;
    }
    (void)tcflush(S->fd, TCIFLUSH);
    bind_link(S, L);
    return 0;
}
