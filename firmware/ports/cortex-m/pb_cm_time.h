/*
 * pb_cm_time.h - the SysTick time base: one tick per control period.
 *
 * SysTick runs from the CPU clock (CLKSOURCE = 1) with reload
 * PB_CM_SYSTICK_RELOAD, so it interrupts every PB_CONTROL_PERIOD_US; the
 * handler counts ticks. The same counter is the period clock in realtime
 * mode and the clock of the link timeout in both modes. Between two
 * interrupts SYST_CVR counts down from the reload value at the CPU clock:
 * the port reads it around pb_ctrl_step_q (pb_cm_pil.h, PIL_CYCLES).
 */
#ifndef PB_CM_TIME_H
#define PB_CM_TIME_H

#include <stdint.h>

#include "pb_cm_board.h"
#include "pb_design.h"

/** SysTick ticks per control period, minus one. */
#define PB_CM_SYSTICK_RELOAD ((uint32_t)(((uint64_t)PB_CM_CPU_HZ * PB_CONTROL_PERIOD_US) / 1000000u) - 1u)

_Static_assert(((uint64_t)PB_CM_CPU_HZ * PB_CONTROL_PERIOD_US) % 1000000u == 0u,
               "the control period is a whole number of CPU clocks");
_Static_assert(((uint64_t)PB_CM_CPU_HZ * PB_CONTROL_PERIOD_US) / 1000000u - 1u <= SYST_RVR_MAX,
               "the control period fits the 24-bit SysTick");

/** Start SysTick: every PB_CONTROL_PERIOD_US, interrupt at the lowest priority. */
void pb_cm_time_init(void);

/** Periods elapsed since pb_cm_time_init, modulo 2^32. */
uint32_t pb_cm_ticks(void);

/** The SysTick handler (in the vector table). */
void pb_cm_systick_irq(void);

#endif /* PB_CM_TIME_H */
