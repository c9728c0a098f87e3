/*
 * cl_bench_main.c - the CMSIS-DSP comparison image: the CMSIS-style step
 * (cl_ctrl.h), pipebot's generic step and its step specialised to the
 * design, on the same inputs, each timed, on the emulated Cortex-M3/M4.
 *
 * Built and run by benchmarks/bench_cmsis_compare.py (QEMU mps2-an385 /
 * mps2-an386, -icount shift=7, UART0 on pipes), on the product port's
 * start-up code, linker script, UART and SysTick and the self-test's line
 * console (firmware/ports/cortex-m-selftest/pb_cmst_console.h).
 *
 * Lines (decimal numbers):
 *   boot                    -> "CLB READY core=<3|4> design=<8 hex>"
 *   Z <prime>               -> "Z": all three controllers reset (the
 *                              CMSIS-style one zeroed, as arm_pid_init_q31;
 *                              prime 1: primed on the next step's inputs,
 *                              cl_ctrl_prime); pipebot's as pb_ctrl_reset_q
 *   B <n>, then n x 16 raw bytes: per step x0 x1 x2 x3 w0 w1 w2 v_ref,
 *                              int16 little-endian (binary: QEMU's UART
 *                              model moves a received byte at a time, so
 *                              fewer bytes are a faster run)
 *                           -> per step "S c0 c1 c2 g0 g1 g2 d0 d1 d2 tc tg td":
 *                              the torques of the CMSIS-style (c), generic
 *                              (g) and design (d) steps, then the SysTick
 *                              ticks of each call
 *   N                       -> "N <ticks>": the ticks of a call to an empty
 *                              function of the same signature (what the
 *                              timing itself costs)
 *   D                       -> "D <dropped>": received bytes the UART's RX
 *                              ring had no room for, since boot (the host
 *                              keeps fewer bytes in flight than the ring
 *                              holds, so this stays 0; a silent image is
 *                              asked it to tell a lost byte from a stop)
 *   anything else           -> "ERR ..."
 * Each call is timed as the product image's PIL_CYCLES (pb_cmst_timing.h):
 * under -icount shift=7 instructions = round(ticks * 40 / 128).
 */
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "cl_ctrl.h"
#include "pb_cmst_console.h"
#include "pb_cmst_timing.h"
#include "pb_cm_uart.h"
#include "pb_control.h"
#include "pb_design.h"

static cl_ctrl_t cmsis;
static pb_ctrl_q_t generic, design;
static bool prime_next;

/* The same signature as the steps, doing nothing (noipa: not inlined, not removed). */
__attribute__((noipa)) static void empty_step(pb_ctrl_q_t *S, const int16_t x[PB_STATES],
                                              const int16_t omega[PB_WHEELS], int16_t v_ref,
                                              int16_t tau[PB_WHEELS])
{
    (void)S, (void)x, (void)omega, (void)v_ref, (void)tau;
}

static void reset(bool prime)
{
    const pb_ctrl_coeffs_q_t c = PB_CTRL_COEFFS_INIT;
    cl_ctrl_init(&cmsis);
    pb_ctrl_init_q(&generic, &c);
    pb_ctrl_init_q(&design, &c);
    prime_next = prime;
}

static void step(const int16_t x[4], const int16_t omega[3], int16_t v_ref)
{
    int16_t tau[3][3];
    uint32_t ticks[3];

    if (prime_next) {
        cl_ctrl_prime(&cmsis, omega, v_ref);
        prime_next = false;
    }
    PB_CMST_TIMED(ticks[0], cl_ctrl_step_q31(&cmsis, x, omega, v_ref, tau[0]));
    PB_CMST_TIMED(ticks[1], pb_ctrl_step_q(&generic, x, omega, v_ref, tau[1]));
    PB_CMST_TIMED(ticks[2], pb_ctrl_step_design_q(&design, x, omega, v_ref, tau[2]));
    pb_cmst_put_str("S");
    for (unsigned v = 0u; v < 3u; ++v) {
        for (unsigned i = 0u; i < 3u; ++i) {
            pb_cmst_put_str(" ");
            pb_cmst_put_int(tau[v][i]);
        }
    }
    for (unsigned v = 0u; v < 3u; ++v) {
        pb_cmst_put_str(" ");
        pb_cmst_put_dec(ticks[v]);
    }
    pb_cmst_put_str("\n");
}

static int16_t le16(const uint8_t *b)
{
    return (int16_t)(uint16_t)((uint16_t)b[0] | (uint16_t)((uint16_t)b[1] << 8));
}

static void command(const char *line)
{
    const char *s = &line[1];
    uint32_t n;
    if (line[0] == 'B' && pb_cmst_parse_u32(&s, &n) && pb_cmst_at_end(s)) {
        for (uint32_t k = 0u; k < n; ++k) {
            uint8_t b[16];
            pb_cmst_read_bytes(b, sizeof b);
            const int16_t x[4] = {le16(&b[0]), le16(&b[2]), le16(&b[4]), le16(&b[6])};
            const int16_t omega[3] = {le16(&b[8]), le16(&b[10]), le16(&b[12])};
            step(x, omega, le16(&b[14]));
        }
        return;
    }
    if (line[0] == 'Z') {
        int32_t prime;
        if (pb_cmst_parse_i32(&s, 0, 1, &prime) && pb_cmst_at_end(s)) {
            reset(prime != 0);
            pb_cmst_put_str("Z\n");
            return;
        }
    } else if (line[0] == 'N' && pb_cmst_at_end(s)) {
        const int16_t x[4] = {0, 0, 0, 0}, omega[3] = {0, 0, 0};
        int16_t tau[3];
        uint32_t ticks;
        PB_CMST_TIMED(ticks, empty_step(&generic, x, omega, 0, tau));
        pb_cmst_put_str("N ");
        pb_cmst_put_dec(ticks);
        pb_cmst_put_str("\n");
        return;
    } else if (line[0] == 'D' && pb_cmst_at_end(s)) {
        pb_cmst_put_str("D ");
        pb_cmst_put_dec(pb_cm_uart_rx_dropped());
        pb_cmst_put_str("\n");
        return;
    }
    pb_cmst_put_str("ERR expected `Z <0|1>`, `B <n>` and n steps, `N` or `D`\n");
}

int main(void)
{
    reset(false);
    pb_cmst_serve("CLB", command);
}
