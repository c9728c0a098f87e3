/*
 * pb_cm_main.c - the firmware on a Cortex-M3/M4: serial frames on UART0
 * into the application (pb_app.h), its answers back, on the SysTick clock.
 *
 * The same loop as the host port (ports/posix/pb_host_loop.h), on bare
 * metal; the core and the codec are the same files:
 *
 *   - every received byte feeds the frame parser (pb_serial_frame.h); a
 *     good frame becomes a pb_msg_t with can_id =
 *     pb_msg_can_id_of_serial(msg_id) (0 for an unknown id: the app counts
 *     UNKNOWN_ID); every frame the parser drops is pb_app_count_bad_frame;
 *     the sender's sequence number is checked as on the host: a repeat of
 *     the last one is dropped (pb_app_count_duplicate: a link that delivers
 *     a frame twice), a gap of 1..127 is pb_app_count_seq_gap, a larger one
 *     (a reorder, a restarted sender) is not counted, and the first frame
 *     after boot, a HELLO or a link timeout sets the reference;
 *   - what the app answers is sent at once, in order, one frame per
 *     message (msg_id = can_id & 0xFF, this end's own sequence number);
 *     a frame that cannot be written within PB_CM_TX_WAIT_TICKS periods is
 *     dropped, and the next one starts with an extra 0x00;
 *   - lockstep: a SYNC message runs the period inside pb_app_on_message;
 *     realtime: every SysTick interrupt (PB_CONTROL_PERIOD_US) is a period;
 *     the input that has arrived is handled first, then pb_app_on_tick; a
 *     period found late by one or more whole periods counts one overrun
 *     per period missed, and those are skipped, not run in a burst;
 *   - link timeout: PB_LINK_TIMEOUT_MS without a received byte (rounded up
 *     to whole periods; armed by the first byte) calls
 *     pb_app_on_link_timeout once per silence;
 *   - nothing is sent before the first byte is received.
 *
 * The run mode is chosen at boot: PB_CM_DEFAULT_MODE (lockstep unless
 * compiled otherwise), or the MODE of a PIL_HELLO (pb_cm_pil.h), which
 * starts a new session.
 *
 * Instructions per control step: calls from app/pb_app_period.c to the step
 * PB_CTRL_STEP (pb_control.h: pb_ctrl_step_design_q, or pb_ctrl_step_q with
 * PB_CTRL_GENERIC) are redirected by the linker (-Wl,--wrap=<that name>, the
 * Makefile's CTRL_STEP) to __wrap_<that name> below, which reads SYST_CVR
 * before and after the real call with interrupts masked and sends the
 * difference as PIL_CYCLES right before that period's TORQUE. The core and
 * the app are not touched. The two reads are the instructions at the global
 * labels pb_cm_cvr_read_before and pb_cm_cvr_read_after (tests/test_pil.py
 * finds them in an instruction trace).
 *
 * Idle: WFI until the next received byte or SysTick interrupt.
 */
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "pb_app.h"
#include "pb_cm_board.h"
#include "pb_cm_pil.h"
#include "pb_cm_port.h"
#include "pb_cm_time.h"
#include "pb_cm_uart.h"
#include "pb_control.h"
#include "pb_design.h"
#include "pb_messages.h"
#include "pb_serial_frame.h"

/** Periods of silence before pb_app_on_link_timeout (PB_LINK_TIMEOUT_MS, rounded up). */
#define PB_CM_LINK_TIMEOUT_TICKS ((PB_LINK_TIMEOUT_MS * 1000u + PB_CONTROL_PERIOD_US - 1u) / PB_CONTROL_PERIOD_US)
/** Longest wait for room to send one frame, in periods (the host port waits 20 ms). */
#define PB_CM_TX_WAIT_TICKS ((20000u + PB_CONTROL_PERIOD_US - 1u) / PB_CONTROL_PERIOD_US)
/** UART polls per byte before looking at the clock again. */
#define PB_CM_TX_SPINS 64u
/** UART polls per byte in the fault handler (no clock there). */
#define PB_CM_FAULT_TX_SPINS 1000000u
/** Bytes handled per loop turn before the clock is looked at again. */
#define PB_CM_RX_PER_TURN 64u
#define PB_CM_OVERRUNS_AT_ONCE 65535u

#if defined(__ARM_ARCH_7EM__)
#define PB_CM_CORE 4u
#else
#define PB_CM_CORE 3u
#endif

typedef struct {
    pb_app_t app;
    uint8_t mode; /* pb_run_mode_t */
    pb_frame_parser_t parser;
    uint32_t dropped_seen; /* parser drops already reported */
    bool have_rx_seq;
    uint8_t rx_seq;
    uint8_t tx_seq;
    bool tx_need_delim; /* a frame was cut short: send a 0x00 first */
    bool tx_stalled;    /* the last frame found no room: do not wait again */
    bool contact;       /* a byte has been received */
    bool silent;        /* the link timeout fired; no byte since */
    uint32_t last_rx_tick;
    uint32_t ticks_done; /* realtime: the SysTick count of the last period run */
    bool pil_ids_free;   /* the DBC maps none of the PIL ids */
} pb_cm_port_t;

static pb_cm_port_t port;

/* The last controller step, measured by the wrapper. */
static uint32_t step_cycles;
static bool step_measured;

/* ---- instructions per control step ---------------------------------------- */

/* __wrap_ and __real_ of the selected step's name (the linker's --wrap convention). */
#define PB_CM_PASTE(a, b) a##b
#define PB_CM_JOIN(a, b) PB_CM_PASTE(a, b)
#define PB_CM_WRAP_STEP PB_CM_JOIN(__wrap_, PB_CTRL_STEP)
#define PB_CM_REAL_STEP PB_CM_JOIN(__real_, PB_CTRL_STEP)

void PB_CM_REAL_STEP(pb_ctrl_q_t *S, const int16_t x[PB_STATES], const int16_t omega[PB_WHEELS], int16_t v_ref,
                     int16_t tau[PB_WHEELS]);
void PB_CM_WRAP_STEP(pb_ctrl_q_t *S, const int16_t x[PB_STATES], const int16_t omega[PB_WHEELS], int16_t v_ref,
                     int16_t tau[PB_WHEELS]);

/* One instance each (a second copy would not assemble: the labels are global). */
static inline uint32_t cvr_read_before(void)
{
    uint32_t v;
    __asm__ volatile(".global pb_cm_cvr_read_before\n"
                     "pb_cm_cvr_read_before:\n\t"
                     "ldr %0, [%1]"
                     : "=r"(v)
                     : "r"(SYST_CVR_ADDR)
                     : "memory");
    return v;
}

static inline uint32_t cvr_read_after(void)
{
    uint32_t v;
    __asm__ volatile(".global pb_cm_cvr_read_after\n"
                     "pb_cm_cvr_read_after:\n\t"
                     "ldr %0, [%1]"
                     : "=r"(v)
                     : "r"(SYST_CVR_ADDR)
                     : "memory");
    return v;
}

void PB_CM_WRAP_STEP(pb_ctrl_q_t *S, const int16_t x[PB_STATES], const int16_t omega[PB_WHEELS], int16_t v_ref,
                     int16_t tau[PB_WHEELS])
{
    const uint32_t primask = pb_cm_irq_save();
    const uint32_t before = cvr_read_before();
    PB_CM_REAL_STEP(S, x, omega, v_ref, tau);
    const uint32_t after = cvr_read_after();
    pb_cm_irq_restore(primask);
    /* SYST_CVR counts down from PB_CM_SYSTICK_RELOAD to 0 and reloads: the
     * elapsed ticks are the difference modulo RELOAD + 1 (a step is far
     * shorter than a period). */
    step_cycles = (before >= after) ? before - after : before + (PB_CM_SYSTICK_RELOAD + 1u) - after;
    step_measured = true;
}

/* ---- transmit ------------------------------------------------------------------ */

static bool tx_byte(uint8_t byte)
{
    const uint32_t start = pb_cm_ticks();
    while (pb_cm_uart_putc(byte, PB_CM_TX_SPINS) != 0) {
        if (port.tx_stalled || pb_cm_ticks() - start > PB_CM_TX_WAIT_TICKS) {
            return false;
        }
    }
    return true;
}

static void send_frame(uint8_t msg_id, const uint8_t *data, size_t len)
{
    uint8_t buf[1u + PB_FRAME_MAX_WIRE];
    size_t off = 0u, n, i;

    if (port.tx_need_delim) {
        buf[off++] = 0x00u; /* the last frame was cut short: end it, as an empty frame */
    }
    n = pb_frame_encode(msg_id, port.tx_seq, data, (len <= PB_FRAME_MAX_DATA) ? len : PB_FRAME_MAX_DATA,
                        &buf[off], sizeof buf - off);
    port.tx_seq = (uint8_t)(port.tx_seq + 1u);
    if (n == 0u) {
        return;
    }
    for (i = 0u; i < off + n; ++i) {
        if (!tx_byte(buf[i])) {
            port.tx_stalled = true;
            port.tx_need_delim = port.tx_need_delim || (i > off);
            return;
        }
    }
    port.tx_stalled = false;
    port.tx_need_delim = false;
}

static void put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}

static void send_outbox(const pb_outbox_t *out)
{
    if (port.contact) {
        for (unsigned i = 0u; i < out->n; ++i) {
            const pb_msg_t *m = &out->msg[i];
            if (i + 1u == out->n && m->can_id == PB_MSG_TORQUE_ID && step_measured && port.pil_ids_free) {
                uint8_t d[4];
                put_u32(d, step_cycles);
                send_frame(PB_PIL_CYCLES_ID, d, sizeof d);
            }
            send_frame((uint8_t)(m->can_id & 0xFFu), m->data, m->len);
        }
    }
    step_measured = false;
}

/* ---- receive ------------------------------------------------------------------- */

static void start_session(uint8_t mode)
{
    port.mode = (mode == (uint8_t)PB_RUN_REALTIME) ? (uint8_t)PB_RUN_REALTIME : (uint8_t)PB_RUN_LOCKSTEP;
    pb_app_init(&port.app, (pb_run_mode_t)port.mode);
    port.have_rx_seq = false;
    port.ticks_done = pb_cm_ticks();
    step_measured = false;
}

static void on_hello(const pb_frame_t *f)
{
    uint8_t d[8];
    const uint32_t stack = pb_cm_stack_used();
#ifdef PB_CM_FAULT_INJECT
    /* Test builds only (tests/test_pil.py): MODE 0xFA executes an undefined
     * instruction, so the fault report can be checked end to end. */
    if (f->len == 1u && f->data[0] == 0xFAu) {
        __asm__ volatile(".global pb_cm_fault_inject\npb_cm_fault_inject:\n\tudf #0");
    }
#endif
    if (f->len == 1u) {
        start_session(f->data[0]);
    }
    put_u32(d, PB_DESIGN_HASH32);
    d[4] = port.mode;
    d[5] = (uint8_t)PB_CM_CORE;
    d[6] = (uint8_t)stack;
    d[7] = (uint8_t)(stack >> 8);
    send_frame(PB_PIL_HELLO_ID, d, sizeof d);
}

static void on_frame(const pb_frame_t *f)
{
    pb_msg_t msg;
    pb_outbox_t out;

    if (f->msg_id == PB_PIL_HELLO_ID && port.pil_ids_free) {
        on_hello(f);
        return;
    }
    if (port.have_rx_seq && f->seq == port.rx_seq) {
        pb_app_count_duplicate(&port.app); /* the same frame twice: delivered once */
        return;
    }
    if (port.have_rx_seq) {
        const uint8_t gap = pb_seq_gap(port.rx_seq, f->seq);
        if (gap > 0u && gap < 128u) { /* >= 128: reordered or a restarted sender, not lost */
            pb_app_count_seq_gap(&port.app, gap);
        }
    }
    port.rx_seq = f->seq;
    port.have_rx_seq = true;
    msg.can_id = pb_msg_can_id_of_serial(f->msg_id);
    msg.len = f->len;
    memcpy(msg.data, f->data, sizeof msg.data);
    out.n = 0u;
    pb_app_on_message(&port.app, &msg, &out);
    send_outbox(&out);
}

static uint32_t parser_drops(void)
{
    const pb_frame_counters_t *c = &port.parser.counters;
    return c->oversized + c->cobs_error + c->too_short + c->bad_crc;
}

static void on_byte(uint8_t byte)
{
    pb_frame_t f;
    const bool got = pb_frame_parser_feed(&port.parser, byte, &f);
    const uint32_t drops = parser_drops();
    while (port.dropped_seen != drops) {
        pb_app_count_bad_frame(&port.app);
        ++port.dropped_seen;
    }
    if (got) {
        on_frame(&f);
    }
}

/* ---- the loop ----------------------------------------------------------------- */

static bool pil_ids_free(void)
{
    static const uint8_t ids[] = {PB_PIL_UNEXPECTED_ID, PB_PIL_FAULT_ID, PB_PIL_CYCLES_ID, PB_PIL_HELLO_ID};
    for (size_t i = 0u; i < sizeof ids; ++i) {
        if (pb_msg_can_id_of_serial(ids[i]) != 0u) {
            return false;
        }
    }
    return true;
}

int main(void)
{
    memset(&port, 0, sizeof port);
    pb_frame_parser_init(&port.parser);
    port.pil_ids_free = pil_ids_free();
    pb_cm_uart_init();
    pb_cm_time_init();
    start_session((uint8_t)PB_CM_DEFAULT_MODE);

    for (;;) {
        uint8_t byte;
        unsigned got = 0u;
        uint32_t now, primask;

        while (got < PB_CM_RX_PER_TURN && pb_cm_uart_getc(&byte)) {
            ++got;
            port.contact = true;
            port.silent = false;
            port.last_rx_tick = pb_cm_ticks();
            on_byte(byte);
        }
        now = pb_cm_ticks();
        if (port.mode == (uint8_t)PB_RUN_REALTIME && now != port.ticks_done) {
            pb_outbox_t out;
            const uint32_t late = now - port.ticks_done - 1u; /* whole periods missed */
            for (uint32_t i = 0u; i < late && i < PB_CM_OVERRUNS_AT_ONCE; ++i) {
                pb_app_count_overrun(&port.app);
            }
            port.ticks_done = now;
            out.n = 0u;
            pb_app_on_tick(&port.app, &out);
            send_outbox(&out);
            continue;
        }
        if (port.contact && !port.silent && now - port.last_rx_tick > PB_CM_LINK_TIMEOUT_TICKS) {
            pb_outbox_t out;
            out.n = 0u;
            pb_app_on_link_timeout(&port.app, &out);
            send_outbox(&out);
            port.have_rx_seq = false; /* the peer may have restarted */
            port.silent = true;
            continue;
        }
        if (got > 0u) {
            continue;
        }
        primask = pb_cm_irq_save();
        if (!pb_cm_uart_rx_pending() && pb_cm_ticks() == now) {
            pb_cm_wfi(); /* a pending interrupt wakes it even with PRIMASK set */
        }
        pb_cm_irq_restore(primask);
    }
}

/* ---- faults ------------------------------------------------------------------- */

void pb_cm_fault_report(const uint32_t *frame, uint32_t kind)
{
    uint8_t d[8];
    uint8_t buf[1u + PB_FRAME_MAX_WIRE];
    size_t n;
    const uint32_t pc = (frame != NULL) ? frame[6] : 0xFFFFFFFFu;

    (void)pb_cm_irq_save();
    SYST_CSR = 0u;            /* no more ticks */
    NVIC_ICER0 = 0xFFFFFFFFu; /* nor any interrupt: the WFI below then sleeps for good */
    if (kind == 0u) {
        put_u32(d, pc);
        put_u32(&d[4], SCB_CFSR);
    } else {
        uint32_t ipsr;
        __asm__ volatile("mrs %0, ipsr" : "=r"(ipsr));
        put_u32(d, ipsr);
        put_u32(&d[4], pc);
    }
    buf[0] = 0x00u; /* end whatever frame was being sent */
    n = pb_frame_encode((kind == 0u) ? (uint8_t)PB_PIL_FAULT_ID : (uint8_t)PB_PIL_UNEXPECTED_ID, port.tx_seq, d,
                        sizeof d, &buf[1], sizeof buf - 1u);
    for (size_t i = 0u; i < 1u + n; ++i) {
        if (pb_cm_uart_putc(buf[i], PB_CM_FAULT_TX_SPINS) != 0) {
            break;
        }
    }
    for (;;) {
        pb_cm_wfi(); /* PRIMASK is set: nothing runs again until reset */
    }
}
