/*
 * link_echo.c - the floor of a lockstep link: a step's frames in, one fixed frame out, nothing else.
 *
 * benchmarks/bench_transport_floors.py builds it (gcc -O2) and puts it where
 * the host firmware program would be, so that the harness side of the link
 * (pyserial on a pty, python-can through the socketcand hub) is measured with
 * a peer that costs next to nothing: no codec, no controller, no CRC.
 *
 *   link_echo pty PER_STEP REPLYHEX
 *       Opens a pseudo-terminal as firmware/ports/posix/pb_link_serial.c does
 *       (posix_openpt, raw 8N1 slave kept open), prints "PTY <path>", then
 *       writes REPLYHEX once per PER_STEP 0x00 bytes read (a COBS frame ends
 *       in 0x00, so PER_STEP frames).
 *   link_echo socketcand HOST PORT CHANNEL PER_STEP REPLYHEX
 *       Connects to a socketcand server, says "< open CHANNEL >" and
 *       "< rawmode >" as pb_link_socketcand.c does (TCP_NODELAY), prints
 *       "CAN ready", then writes REPLYHEX (a "< send ... >" element) once per
 *       PER_STEP elements read (each ends in '>').
 *
 * Every wait is bounded: no byte for IDLE_MS ends the program (status 0);
 * the benchmark also stops it with SIGTERM when it is done.
 */
#define _XOPEN_SOURCE 700
#define _DEFAULT_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <termios.h>
#include <unistd.h>

#define IDLE_MS 5000
#define REPLY_MAX 256

/* 1: readable, 0: nothing within IDLE_MS, -1: error. */
static int wait_for(int fd, short events)
{
    struct pollfd p = {fd, events, 0};
    int r;
    do {
        r = poll(&p, 1, IDLE_MS);
    } while (r < 0 && errno == EINTR);
    return r;
}

static int write_all(int fd, const unsigned char *b, size_t n)
{
    while (n > 0u) {
        const ssize_t w = write(fd, b, n);
        if (w < 0) {
            if (errno == EINTR || (errno == EAGAIN && wait_for(fd, POLLOUT) > 0)) {
                continue;
            }
            return -1;
        }
        b += w;
        n -= (size_t)w;
    }
    return 0;
}

/* Read until IDLE_MS pass without a byte; after every `per_step` bytes equal to `end`, send the reply. */
static int echo(int fd, unsigned char end, unsigned per_step, const unsigned char *reply, size_t reply_len)
{
    unsigned char buf[4096];
    unsigned seen = 0u;
    for (;;) {
        const int ready = wait_for(fd, POLLIN);
        if (ready <= 0) {
            return ready == 0 ? 0 : 1;
        }
        const ssize_t r = read(fd, buf, sizeof buf);
        if (r < 0 && (errno == EINTR || errno == EAGAIN)) {
            continue;
        }
        if (r <= 0) {
            return r == 0 ? 0 : 1;
        }
        for (ssize_t i = 0; i < r; ++i) {
            if (buf[i] == end && ++seen == per_step) {
                seen = 0u;
                if (write_all(fd, reply, reply_len) != 0) {
                    return 1;
                }
            }
        }
    }
}

static size_t unhex(const char *hex, unsigned char out[REPLY_MAX])
{
    size_t n = 0u;
    unsigned v;
    while (n < REPLY_MAX && hex[2u * n] != '\0' && sscanf(&hex[2u * n], "%2x", &v) == 1) {
        out[n++] = (unsigned char)v;
    }
    return n;
}

static int run_pty(unsigned per_step, const unsigned char *reply, size_t n)
{
    const int fd = posix_openpt(O_RDWR | O_NOCTTY);
    const char *name;
    struct termios t;
    if (fd < 0 || grantpt(fd) != 0 || unlockpt(fd) != 0 || (name = ptsname(fd)) == NULL) {
        perror("link_echo: pty");
        return 1;
    }
    const int slave = open(name, O_RDWR | O_NOCTTY); /* kept open: the master never sees a hang-up */
    if (slave < 0 || tcgetattr(slave, &t) != 0) {
        perror("link_echo: pty slave");
        return 1;
    }
    cfmakeraw(&t);
    t.c_cc[VMIN] = 0;
    t.c_cc[VTIME] = 0;
    if (tcsetattr(slave, TCSANOW, &t) != 0) {
        perror("link_echo: raw mode");
        return 1;
    }
    (void)printf("PTY %s\n", name);
    (void)fflush(stdout);
    return echo(fd, 0x00, per_step, reply, n);
}

/* Read one element ("< ... >") during the handshake; 0 if it holds `word`. */
static int expect(int fd, const char *word)
{
    char el[256];
    size_t n = 0u;
    while (n + 1u < sizeof el) {
        if (wait_for(fd, POLLIN) <= 0 || read(fd, &el[n], 1) != 1) {
            return -1;
        }
        if (el[n++] == '>') {
            el[n] = '\0';
            return strstr(el, word) != NULL ? 0 : -1;
        }
    }
    return -1;
}

static int say(int fd, const char *text)
{
    return write_all(fd, (const unsigned char *)text, strlen(text));
}

static int run_socketcand(const char *host, const char *port, const char *channel, unsigned per_step,
                          const unsigned char *reply, size_t n)
{
    struct addrinfo hints, *ai = NULL;
    char open_cmd[128];
    int fd = -1;
    const int one = 1;
    memset(&hints, 0, sizeof hints);
    hints.ai_socktype = SOCK_STREAM;
    if (getaddrinfo(host, port, &hints, &ai) != 0 || ai == NULL) {
        (void)fprintf(stderr, "link_echo: cannot resolve %s:%s\n", host, port);
        return 1;
    }
    fd = socket(ai->ai_family, ai->ai_socktype, ai->ai_protocol);
    if (fd < 0 || connect(fd, ai->ai_addr, ai->ai_addrlen) != 0) {
        perror("link_echo: connect");
        return 1;
    }
    freeaddrinfo(ai);
    (void)setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    (void)snprintf(open_cmd, sizeof open_cmd, "< open %s >", channel);
    if (expect(fd, "hi") != 0 || say(fd, open_cmd) != 0 || expect(fd, "ok") != 0 || say(fd, "< rawmode >") != 0 ||
        expect(fd, "ok") != 0) {
        (void)fprintf(stderr, "link_echo: socketcand handshake failed\n");
        return 1;
    }
    (void)printf("CAN ready\n");
    (void)fflush(stdout);
    return echo(fd, '>', per_step, reply, n);
}

int main(int argc, char **argv)
{
    unsigned char reply[REPLY_MAX];
    if (argc == 4 && strcmp(argv[1], "pty") == 0) {
        const size_t n = unhex(argv[3], reply);
        return run_pty((unsigned)strtoul(argv[2], NULL, 10), reply, n);
    }
    if (argc == 7 && strcmp(argv[1], "socketcand") == 0) {
        const size_t n = unhex(argv[6], reply);
        return run_socketcand(argv[2], argv[3], argv[4], (unsigned)strtoul(argv[5], NULL, 10), reply, n);
    }
    (void)fprintf(stderr, "usage: link_echo pty PER_STEP REPLYHEX | socketcand HOST PORT CHANNEL PER_STEP REPLYHEX\n");
    return 2;
}
