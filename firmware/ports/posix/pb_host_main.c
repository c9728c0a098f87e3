/*
 * pb_host_main.c - pipebot-fw, the firmware as a Linux (POSIX) host program.
 *
 *   pipebot-fw [--tty PATH | --can-socketcand HOST:PORT [--can-channel NAME]
 *               | --can-socketcan IFACE] [--mode lockstep|realtime]
 *
 * Without a link option it creates a pseudo-terminal and prints exactly one
 * line, "PTY <path>", on stdout (flushed) for the harness to open; with
 * --tty it opens that tty (raw, 8N1; set its speed with stty) and prints
 * nothing. --can-socketcand connects to a socketcand server (pipebot
 * can-hub, or the daemon) and opens channel NAME (default vcan0) in
 * rawmode (pb_link_socketcand.h); --can-socketcan binds a raw CAN socket to
 * a SocketCAN interface (pb_link_socketcan.h). With a CAN link it prints
 * exactly one line, "CAN <link>" (e.g. "CAN socketcand 127.0.0.1:29536
 * vcan0"), on stdout (flushed) once the link is ready. Then it serves the
 * firmware application (pb_app.h) over the link until SIGTERM or SIGINT,
 * and exits 0.
 *
 * Started by the harness (the environment names its pid in
 * PIPEBOT_PARENT_PID), on Linux it dies with the harness: the kernel sends it
 * SIGKILL when the harness ends, even by SIGKILL (PR_SET_PDEATHSIG), and it
 * exits at once (status 3) if the harness was already gone when it asked.
 * Started by hand (no PIPEBOT_PARENT_PID) it lives on its own.
 *
 * Exit status: 0 stopped by a signal; 1 the serial link could not be
 * opened, or a link failed (one line on stderr; the socketcand server
 * closing the connection is such a failure: there is no reconnection);
 * 2 a bad argument, or a CAN link that could not be opened (one line on
 * stderr); 3 the harness named in PIPEBOT_PARENT_PID was gone at start.
 */
#include <errno.h>
#include <signal.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifdef __linux__
#include <sys/prctl.h>
#include <unistd.h>
#endif

#include "pb_app.h"
#include "pb_design.h"
#include "pb_host_loop.h"
#include "pb_link_serial.h"
#include "pb_link_socketcan.h"
#include "pb_link_socketcand.h"

#define USAGE                                                                                              \
    "usage: pipebot-fw [--tty PATH | --can-socketcand HOST:PORT [--can-channel NAME] | --can-socketcan " \
    "IFACE] [--mode lockstep|realtime]"

static volatile sig_atomic_t stop_requested;

static void on_stop_signal(int sig)
{
    (void)sig;
    stop_requested = 1;
}

/* No SA_RESTART: the signal interrupts the loop's poll() at once. */
static int install_handlers(void)
{
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_stop_signal;
    (void)sigemptyset(&sa.sa_mask);
    if (sigaction(SIGTERM, &sa, NULL) != 0 || sigaction(SIGINT, &sa, NULL) != 0) {
        return -1;
    }
    sa.sa_handler = SIG_IGN;
    return sigaction(SIGPIPE, &sa, NULL);
}

/* The exit status when the harness that started this program is already gone. */
#define EXIT_PARENT_GONE 3

/*
 * Tie this program's life to the harness named in PIPEBOT_PARENT_PID (a
 * decimal pid; absent: started by hand, nothing to do). Linux only: the
 * kernel sends SIGKILL when the parent ends (nothing here needs saving: the
 * kernel closes the pty or socket). Returns false when the parent is already
 * gone (it died before the prctl, so no signal would come): getppid() is then
 * no longer the pid given. No arithmetic beyond strtol's range check.
 */
static bool tie_to_parent(void)
{
#ifdef __linux__
    const char *given = getenv("PIPEBOT_PARENT_PID");
    if (given == NULL || given[0] == '\0') {
        return true;
    }
    char *end = NULL;
    errno = 0;
    const long want = strtol(given, &end, 10);
    if (errno != 0 || end == NULL || *end != '\0' || want <= 0) {
        return true; /* not a pid: as if started by hand */
    }
    (void)prctl(PR_SET_PDEATHSIG, (unsigned long)SIGKILL, 0UL, 0UL, 0UL);
    return (long)getppid() == want;
#else
    return true;
#endif
}

static int bad_argument(const char *what, const char *arg)
{
    (void)fprintf(stderr, "pipebot-fw: %s '%s' (" USAGE ")\n", what, arg);
    return 2;
}

typedef struct {
    const char *tty;
    const char *socketcand;  /* HOST:PORT */
    const char *can_channel; /* NULL: vcan0 */
    const char *socketcan;   /* interface */
    pb_run_mode_t mode;
} args_t;

static bool is_option(const char *arg)
{
    static const char *const options[] = {"--tty", "--mode", "--can-socketcand", "--can-channel", "--can-socketcan"};
    for (size_t i = 0u; i < sizeof options / sizeof options[0]; ++i) {
        if (strcmp(arg, options[i]) == 0) {
            return true;
        }
    }
    return false;
}

/* 0 to run, -1 after --help, else the exit status (2). */
static int parse_args(int argc, char **argv, args_t *a)
{
    a->tty = NULL;
    a->socketcand = NULL;
    a->can_channel = NULL;
    a->socketcan = NULL;
    a->mode = PB_RUN_LOCKSTEP;
    for (int i = 1; i < argc; ++i) {
        const char *arg = argv[i];
        if (strcmp(arg, "--help") == 0 || strcmp(arg, "-h") == 0) {
            (void)printf("%s\n", USAGE);
            return -1;
        }
        if (!is_option(arg)) {
            return bad_argument("unknown argument", arg);
        }
        if (i + 1 >= argc || argv[i + 1][0] == '\0') {
            return bad_argument("missing value after", arg);
        }
        ++i;
        if (strcmp(arg, "--tty") == 0) {
            a->tty = argv[i];
        } else if (strcmp(arg, "--can-socketcand") == 0) {
            a->socketcand = argv[i];
        } else if (strcmp(arg, "--can-channel") == 0) {
            a->can_channel = argv[i];
        } else if (strcmp(arg, "--can-socketcan") == 0) {
            a->socketcan = argv[i];
        } else if (strcmp(argv[i], "lockstep") == 0) {
            a->mode = PB_RUN_LOCKSTEP;
        } else if (strcmp(argv[i], "realtime") == 0) {
            a->mode = PB_RUN_REALTIME;
        } else {
            return bad_argument("--mode must be lockstep or realtime, not", argv[i]);
        }
    }
    if ((a->tty != NULL) + (a->socketcand != NULL) + (a->socketcan != NULL) > 1) {
        (void)fprintf(stderr, "pipebot-fw: more than one link; choose one of --tty, --can-socketcand, "
                              "--can-socketcan (" USAGE ")\n");
        return 2;
    }
    if (a->can_channel != NULL && a->socketcand == NULL) {
        return bad_argument("--can-channel goes with --can-socketcand; got", a->can_channel);
    }
    return 0;
}

int main(int argc, char **argv)
{
    args_t args;
    pb_serial_t serial;
    pb_socketcand_t socketcand;
    pb_socketcan_t socketcan;
    pb_link_t link;
    pb_app_t app;
    pb_host_config_t cfg;
    int rc = parse_args(argc, argv, &args);

    if (rc != 0) {
        return (rc < 0) ? 0 : rc;
    }
    /* cppcheck-suppress knownConditionTrueFalse ; always true off Linux, where there is no PR_SET_PDEATHSIG */
    if (!tie_to_parent()) {
        (void)fprintf(stderr, "pipebot-fw: the harness that started it (PIPEBOT_PARENT_PID) is gone\n");
        return EXIT_PARENT_GONE;
    }
    if (install_handlers() != 0) {
        (void)fprintf(stderr, "pipebot-fw: cannot install signal handlers: %s\n", strerror(errno));
        return 1;
    }
    if (args.socketcand != NULL || args.socketcan != NULL) {
        const int r = (args.socketcand != NULL)
                          ? pb_socketcand_open(&socketcand, &link, args.socketcand,
                                               (args.can_channel != NULL) ? args.can_channel : "vcan0")
                          : pb_socketcan_open(&socketcan, &link, args.socketcan);
        if (r != 0) {
            (void)fprintf(stderr, "pipebot-fw: %s\n", (args.socketcand != NULL) ? socketcand.error : socketcan.error);
            return 2;
        }
        (void)printf("CAN %s\n", link.name);
        (void)fflush(stdout);
    } else if (args.tty != NULL) {
        if (pb_serial_open_tty(&serial, &link, args.tty) != 0) {
            (void)fprintf(stderr, "pipebot-fw: %s: cannot open as a raw tty: %s\n", args.tty, strerror(errno));
            return 1;
        }
    } else {
        if (pb_serial_open_pty(&serial, &link) != 0) {
            (void)fprintf(stderr, "pipebot-fw: cannot create a pseudo-terminal: %s\n", strerror(errno));
            return 1;
        }
        (void)printf("PTY %s\n", serial.path);
        (void)fflush(stdout);
    }

    pb_app_init(&app, args.mode);
    cfg.mode = args.mode;
    cfg.period_us = PB_CONTROL_PERIOD_US;
    cfg.link_timeout_ms = PB_LINK_TIMEOUT_MS;
    rc = pb_host_run(&link, &app, &cfg, &stop_requested);
    link.close(&link);
    return rc;
}
