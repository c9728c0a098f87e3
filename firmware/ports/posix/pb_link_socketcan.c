/*
 * pb_link_socketcan.c - the raw SocketCAN link; see pb_link_socketcan.h.
 *
 * The driver is compiled only where the compiler finds <linux/can.h> and
 * <linux/can/raw.h>; elsewhere pb_socketcan_open is a stub that fails.
 */
#include "pb_link_socketcan.h"

#include <errno.h>
#include <stdio.h>
#include <string.h>

#if defined(__CPPCHECK__)
#define PB_HAVE_SOCKETCAN 1 /* cppcheck: check the driver (it cannot evaluate __has_include in C) */
#elif defined(__has_include)
/* cppcheck-suppress preprocessorErrorDirective */
#if __has_include(<linux/can.h>) && __has_include(<linux/can/raw.h>)
#define PB_HAVE_SOCKETCAN 1
#endif
#endif

#define NO_SOCKETCAN_HINT "use --can-socketcand HOST:PORT with pipebot can-hub"

#ifdef PB_HAVE_SOCKETCAN

#include <fcntl.h>
#include <linux/can.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <poll.h>
#include <stdint.h>
#include <sys/socket.h>
#include <sys/types.h>
#include <time.h>
#include <unistd.h>

#include "pb_messages.h"

#define SEND_WAITS 4

static int socketcan_recv(pb_link_t *L, pb_link_rx_t *rx)
{
    const pb_socketcan_t *S = (const pb_socketcan_t *)L->ctx;
    struct can_frame f;
    ssize_t n;

    memset(rx, 0, sizeof *rx);
    n = read(S->fd, &f, sizeof f);
    if (n < 0) {
        return (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) ? 0 : -1;
    }
    if (n == 0) {
        return 0;
    }
    rx->bytes = (size_t)n;
    if ((size_t)n != sizeof f || f.can_dlc > 8u || (f.can_id & (CAN_RTR_FLAG | CAN_ERR_FLAG)) != 0u) {
        rx->bad_frames = 1u;
        return 1;
    }
    rx->got_msg = true;
    rx->msg.can_id = ((f.can_id & CAN_EFF_FLAG) != 0u) ? 0u : (uint32_t)(f.can_id & CAN_SFF_MASK);
    rx->msg.len = f.can_dlc;
    memcpy(rx->msg.data, f.data, f.can_dlc);
    return 1;
}

static void sleep_ms(long ms)
{
    struct timespec ts;
    ts.tv_sec = 0;
    ts.tv_nsec = ms * 1000000L;
    (void)nanosleep(&ts, NULL);
}

static int socketcan_send(pb_link_t *L, const pb_msg_t *msg)
{
    pb_socketcan_t *S = (pb_socketcan_t *)L->ctx;
    struct can_frame f;
    const uint8_t len = (msg->len <= 8u) ? msg->len : 8u;
    int waits = S->tx_stalled ? 0 : SEND_WAITS;

    memset(&f, 0, sizeof f);
    f.can_id = (msg->can_id > CAN_SFF_MASK) ? ((msg->can_id & CAN_EFF_MASK) | CAN_EFF_FLAG) : msg->can_id;
    f.can_dlc = len;
    memcpy(f.data, msg->data, len);
    for (;;) {
        const ssize_t n = write(S->fd, &f, sizeof f);
        if (n == (ssize_t)sizeof f) {
            S->tx_stalled = false;
            return 0;
        }
        if (n < 0 && errno == EINTR) {
            continue;
        }
        if (n >= 0 || (errno != EAGAIN && errno != EWOULDBLOCK && errno != ENOBUFS) || waits-- <= 0) {
            S->tx_stalled = (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK || errno == ENOBUFS));
            return -1;
        }
        if (errno == ENOBUFS) {
            sleep_ms(PB_SOCKETCAN_SEND_WAIT_MS / SEND_WAITS); /* the interface queue: poll() does not tell */
        } else {
            struct pollfd p;
            p.fd = S->fd;
            p.events = POLLOUT;
            p.revents = 0;
            (void)poll(&p, 1, PB_SOCKETCAN_SEND_WAIT_MS / SEND_WAITS);
        }
    }
}

static void socketcan_close(pb_link_t *L)
{
    pb_socketcan_t *S = (pb_socketcan_t *)L->ctx;
    if (S->fd >= 0) {
        (void)close(S->fd);
        S->fd = -1;
    }
    L->fd = -1;
}

static int fail_close(pb_socketcan_t *S)
{
    if (S->fd >= 0) {
        (void)close(S->fd);
        S->fd = -1;
    }
    return -1;
}

int pb_socketcan_open(pb_socketcan_t *S, pb_link_t *L, const char *ifname)
{
    struct sockaddr_can addr;
    unsigned idx;
    int flags;

    memset(S, 0, sizeof *S);
    S->fd = -1;
    if (ifname[0] == '\0' || strlen(ifname) > PB_SOCKETCAN_IFNAME_MAX) {
        (void)snprintf(S->error, sizeof S->error, "--can-socketcan '%.64s': an interface name is 1..%d characters",
                       ifname, PB_SOCKETCAN_IFNAME_MAX);
        return -1;
    }
    (void)snprintf(S->desc, sizeof S->desc, "socketcan %s", ifname);
    S->fd = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    if (S->fd < 0) {
        if (errno == EAFNOSUPPORT) {
            (void)snprintf(S->error, sizeof S->error,
                           "no SocketCAN in this kernel (socket(AF_CAN) failed: Address family not supported); "
                           NO_SOCKETCAN_HINT);
        } else {
            (void)snprintf(S->error, sizeof S->error, "%s: socket(AF_CAN) failed: %s", S->desc, strerror(errno));
        }
        return -1;
    }
    idx = if_nametoindex(ifname);
    if (idx == 0u) {
        (void)snprintf(S->error, sizeof S->error, "%s: no such interface (%s); create it, e.g. `ip link add dev %s "
                       "type vcan && ip link set up %s`", S->desc, strerror(errno), ifname, ifname);
        return fail_close(S);
    }
    memset(&addr, 0, sizeof addr);
    addr.can_family = AF_CAN;
    addr.can_ifindex = (int)idx;
    if (bind(S->fd, (const struct sockaddr *)&addr, (socklen_t)sizeof addr) != 0) {
        (void)snprintf(S->error, sizeof S->error, "%s: cannot bind a CAN socket to it: %s", S->desc,
                       strerror(errno));
        return fail_close(S);
    }
    flags = fcntl(S->fd, F_GETFL);
    if (flags < 0 || fcntl(S->fd, F_SETFL, flags | O_NONBLOCK) < 0) {
        (void)snprintf(S->error, sizeof S->error, "%s: cannot make the socket non-blocking: %s", S->desc,
                       strerror(errno));
        return fail_close(S);
    }
    L->ctx = S;
    L->fd = S->fd;
    L->name = S->desc;
    L->recv = socketcan_recv;
    L->send = socketcan_send;
    L->resync = NULL;
    L->close = socketcan_close;
    return 0;
}

#else /* no <linux/can.h>: the option exists, the driver does not */

int pb_socketcan_open(pb_socketcan_t *S, pb_link_t *L, const char *ifname)
{
    (void)L;
    memset(S, 0, sizeof *S);
    S->fd = -1;
    (void)snprintf(S->error, sizeof S->error,
                   "--can-socketcan %.32s: this program was built without SocketCAN (no <linux/can.h>); "
                   NO_SOCKETCAN_HINT, ifname);
    errno = ENOSYS;
    return -1;
}

#endif /* PB_HAVE_SOCKETCAN */
