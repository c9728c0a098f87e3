/*
 * pb_cmst_main.c - the Cortex-M self-test image: both control steps,
 * bit-exact, on the target (issue #8).
 *
 * Not the product image: it has no application, no frames and no link
 * timeout. It reuses the product port's start-up code, linker script
 * (16 KiB flash, 4 KiB RAM), UART and SysTick (ports/cortex-m) with its own
 * main, so firmware/ports/cortex-m is untouched. Built by
 * `make cortex-m3-selftest cortex-m4-selftest` (firmware/Makefile), run by
 * tests/test_cortex_m_selftest.py in QEMU (mps2-an385 / mps2-an386) with
 * UART0 on the test's pipes.
 *
 * Protocol: ASCII lines on UART0 (pb_cmst_console.h). At boot the image says
 *
 *     PBST READY core=<3|4> design=<PB_DESIGN_HASH32, 8 hex digits>
 *
 * and then answers each command with one line:
 *
 *     R <seed> <n>                 n random states     (pb_cmst_cases.h)
 *     E                            every extreme combination
 *     T <seed> <runs> <steps>      random-walk trajectories
 *   ->
 *     <R|E|T> steps=<n> mismatches=<m> first=<index|-> crc_generic=<8 hex>
 *         crc_design=<8 hex> ticks_generic=<min>/<sum>/<max>
 *         ticks_design=<min>/<sum>/<max> stack=<bytes>
 *
 * (one line): mismatches are the steps where the two steps' torques,
 * memory or flags differ on the target; the CRCs are over each step's
 * records (pb_cmst_pair.h); ticks are SysTick (CPU clock) ticks per call,
 * including the call through a function pointer: under QEMU
 * -icount shift=7, instructions = round(ticks * 40 / 128); stack is the
 * high-water mark of the painted stack since reset. Anything else, or seed
 * 0, is answered "ERR <why>". Between commands the core sleeps (WFI).
 */
#include <stddef.h>
#include <stdint.h>

#include "pb_cm_port.h"
#include "pb_cmst_cases.h"
#include "pb_cmst_console.h"
#include "pb_cmst_crc32.h"
#include "pb_cmst_pair.h"
#include "pb_design.h"

#define MAX_ARGS 3u

static pb_cmst_pair_t pair;

static void put_ticks(const char *name, const pb_cmst_result_t *r, unsigned v)
{
    pb_cmst_put_str(name);
    pb_cmst_put_dec((r->steps > 0u) ? r->ticks_min[v] : 0u);
    pb_cmst_put_str("/");
    pb_cmst_put_dec(r->ticks_sum[v]);
    pb_cmst_put_str("/");
    pb_cmst_put_dec(r->ticks_max[v]);
}

static void report(char kind, const pb_cmst_result_t *r)
{
    const char head[2] = {kind, '\0'};
    pb_cmst_put_str(head);
    pb_cmst_put_str(" steps=");
    pb_cmst_put_dec(r->steps);
    pb_cmst_put_str(" mismatches=");
    pb_cmst_put_dec(r->mismatches);
    pb_cmst_put_str(" first=");
    if (r->first_mismatch == PB_CMST_NO_MISMATCH) {
        pb_cmst_put_str("-");
    } else {
        pb_cmst_put_dec(r->first_mismatch);
    }
    pb_cmst_put_str(" crc_generic=");
    pb_cmst_put_hex32(r->crc[PB_CMST_GENERIC]);
    pb_cmst_put_str(" crc_design=");
    pb_cmst_put_hex32(r->crc[PB_CMST_DESIGN]);
    put_ticks(" ticks_generic=", r, PB_CMST_GENERIC);
    put_ticks(" ticks_design=", r, PB_CMST_DESIGN);
    pb_cmst_put_str(" stack=");
    pb_cmst_put_dec(pb_cm_stack_used());
    pb_cmst_put_str("\n");
}

/* Exactly `want` decimal numbers after the command letter, then the end. */
static bool parse_args(const char *s, uint32_t *args, unsigned want)
{
    for (unsigned i = 0u; i < want; ++i) {
        if (!pb_cmst_parse_u32(&s, &args[i])) {
            return false;
        }
    }
    return pb_cmst_at_end(s);
}

static void command(const char *line)
{
    uint32_t a[MAX_ARGS];
    const char kind = line[0];
    const char *rest = (kind != '\0') ? &line[1] : line;

    pb_cmst_pair_init(&pair);
    if (kind == 'R' && parse_args(rest, a, 2u) && a[0] != 0u) {
        pb_cmst_random(&pair, a[0], a[1]);
    } else if (kind == 'E' && parse_args(rest, a, 0u)) {
        pb_cmst_extremes(&pair);
    } else if (kind == 'T' && parse_args(rest, a, 3u) && a[0] != 0u) {
        pb_cmst_trajectories(&pair, a[0], a[1], a[2]);
    } else {
        pb_cmst_put_str("ERR expected `R <seed> <n>`, `E` or `T <seed> <runs> <steps>`, seed non-zero\n");
        return;
    }
    report(kind, &pair.r);
}

int main(void)
{
    pb_cmst_crc32_init();
    pb_cmst_serve("PBST", command);
}
