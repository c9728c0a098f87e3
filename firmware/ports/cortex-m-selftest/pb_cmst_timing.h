/*
 * pb_cmst_timing.h - SysTick ticks of one call, for the test images.
 *
 * The product image's PIL_CYCLES method (ports/cortex-m/pb_cm_main.c):
 * SYST_CVR read just before and just after the call, interrupts masked in
 * between, the difference taken modulo the reload (SYST_CVR counts down from
 * PB_CM_SYSTICK_RELOAD and reloads; a call is far shorter than a period).
 * SysTick counts the CPU clock, so under QEMU -icount shift=7 instructions =
 * round(ticks * 40 / 128) (hil/links/pil/frames.py: ticks_to_instructions). What is
 * counted: the call statement (its argument set-up and the call), the
 * callee, and one of the two reads.
 */
#ifndef PB_CMST_TIMING_H
#define PB_CMST_TIMING_H

#include <stdint.h>

#include "pb_cm_board.h"
#include "pb_cm_time.h"

/** Ticks from a SYST_CVR read `before` to a later read `after` (at most one reload between). */
static inline uint32_t pb_cmst_elapsed(uint32_t before, uint32_t after)
{
    return (before >= after) ? before - after : before + (PB_CM_SYSTICK_RELOAD + 1u) - after;
}

/** Run the statement `call` with interrupts masked; its SysTick ticks into `ticks`. */
#define PB_CMST_TIMED(ticks, call)                  \
    do {                                            \
        const uint32_t pb_primask_ = pb_cm_irq_save(); \
        const uint32_t pb_before_ = SYST_CVR;       \
        call;                                       \
        const uint32_t pb_after_ = SYST_CVR;        \
        pb_cm_irq_restore(pb_primask_);             \
        (ticks) = pb_cmst_elapsed(pb_before_, pb_after_); \
    } while (0)

#endif /* PB_CMST_TIMING_H */
