/*
 * pb_host_loop.c - the link-agnostic event loop; see pb_host_loop.h.
 */
#include "pb_host_loop.h"

#include <errno.h>
#include <poll.h>
#include <stdbool.h>
#include <stdio.h>
#include <string.h>
#include <time.h>

#define NS_PER_MS 1000000LL
#define NS_PER_US 1000LL
/* Receive calls per wake-up before the loop checks its deadlines again. */
#define RECV_PER_WAKE 256
#define OVERRUNS_AT_ONCE 65535LL

typedef struct {
    pb_link_t *link;
    pb_app_t *app;
    bool contact;    /* a byte has been received */
    bool silent;     /* the link timeout fired; no byte since */
    int64_t last_rx; /* when the last byte came, ns */
} loop_t;

static int64_t now_ns(void)
{
    struct timespec ts;
    (void)clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000LL + (int64_t)ts.tv_nsec;
}

static void send_all(const loop_t *S, const pb_outbox_t *out)
{
    if (!S->contact) {
        return;
    }
    for (unsigned i = 0u; i < out->n; ++i) {
        (void)S->link->send(S->link, &out->msg[i]); /* a dropped frame shows as a gap at the peer */
    }
}

/* Handle what has arrived (at most RECV_PER_WAKE receive calls); returns
 * how many calls brought something in, or -1 on a link error. */
static int drain(loop_t *S)
{
    int i;
    for (i = 0; i < RECV_PER_WAKE; ++i) {
        pb_link_rx_t rx;
        pb_outbox_t out;
        const int r = S->link->recv(S->link, &rx);
        if (r < 0) {
            return -1;
        }
        if (r == 0) {
            break;
        }
        if (rx.bytes > 0u) {
            S->contact = true;
            S->silent = false;
            S->last_rx = now_ns();
        }
        for (unsigned j = 0u; j < rx.bad_frames; ++j) {
            pb_app_count_bad_frame(S->app);
        }
        if (rx.seq_gaps > 0u) {
            pb_app_count_seq_gap(S->app, rx.seq_gaps);
        }
        for (unsigned j = 0u; j < rx.duplicates; ++j) {
            pb_app_count_duplicate(S->app);
        }
        if (rx.got_msg) {
            pb_app_on_message(S->app, &rx.msg, &out);
            send_all(S, &out);
        }
    }
    return i;
}

static void sleep_ns(int64_t ns)
{
    struct timespec ts;
    ts.tv_sec = (time_t)(ns / 1000000000LL);
    ts.tv_nsec = (long)(ns % 1000000000LL);
    (void)nanosleep(&ts, NULL); /* EINTR: the loop looks at its clock and flags again */
}

static int link_error(const pb_link_t *L, const char *what)
{
    (void)fprintf(stderr, "pipebot-fw: %s: %s\n", L->name, what);
    return 1;
}

int pb_host_run(pb_link_t *L, pb_app_t *app, const pb_host_config_t *cfg, const volatile sig_atomic_t *stop)
{
    const bool realtime = (cfg->mode == PB_RUN_REALTIME);
    const int64_t period = (int64_t)cfg->period_us * NS_PER_US;
    const int64_t link_timeout = (int64_t)cfg->link_timeout_ms * NS_PER_MS;
    loop_t S;
    int64_t next_tick;

    memset(&S, 0, sizeof S);
    S.link = L;
    S.app = app;
    next_tick = now_ns() + period;

    while (!*stop) {
        const int64_t now = now_ns();
        int64_t wait = (int64_t)PB_HOST_POLL_MAX_MS * NS_PER_MS;
        struct pollfd p;
        int r;

        if (realtime && now >= next_tick) {
            pb_outbox_t out;
            const int64_t missed = (now - next_tick) / period;
            if (drain(&S) < 0) {
                return link_error(L, strerror(errno));
            }
            for (int64_t i = 0; i < missed && i < OVERRUNS_AT_ONCE; ++i) {
                pb_app_count_overrun(app);
            }
            next_tick += (missed + 1) * period;
            pb_app_on_tick(app, &out);
            send_all(&S, &out);
            continue;
        }
        if (S.contact && !S.silent && now - S.last_rx >= link_timeout) {
            pb_outbox_t out;
            pb_app_on_link_timeout(app, &out);
            send_all(&S, &out);
            if (L->resync != NULL) {
                L->resync(L);
            }
            S.silent = true;
            continue;
        }

        if (S.contact && !S.silent && S.last_rx + link_timeout - now < wait) {
            wait = S.last_rx + link_timeout - now;
        }
        if (realtime && next_tick - now < wait) {
            wait = next_tick - now;
        }
        p.fd = L->fd;
        p.events = POLLIN;
        p.revents = 0;
        r = poll(&p, 1, (int)(wait / NS_PER_MS));
        if (r < 0) {
            if (errno == EINTR) {
                continue;
            }
            return link_error(L, strerror(errno));
        }
        if (r == 0) {
            if (wait < NS_PER_MS) {
                sleep_ns(wait); /* the sub-millisecond rest poll() cannot express */
            }
            continue;
        }
        {
            const int got = (p.revents & POLLIN) ? drain(&S) : 0;
            if (got < 0) {
                return link_error(L, strerror(errno));
            }
            /* An error or hang-up with nothing left to read ends the link. */
            if (got == 0 && (p.revents & (POLLERR | POLLHUP | POLLNVAL))) {
                return link_error(L, (p.revents & POLLHUP) ? "hung up" : "poll error");
            }
        }
    }
    return 0;
}
