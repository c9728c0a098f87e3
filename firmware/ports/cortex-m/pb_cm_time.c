/*
 * pb_cm_time.c - the SysTick time base; see pb_cm_time.h.
 */
#include "pb_cm_time.h"

static volatile uint32_t ticks;

void pb_cm_time_init(void)
{
    ticks = 0u;
    SYST_CSR = 0u;
    SYST_RVR = PB_CM_SYSTICK_RELOAD;
    SYST_CVR = 0u; /* any write clears it; the count starts at the reload value */
    SCB_SHPR3 = (SCB_SHPR3 & 0x00FFFFFFu) | 0xFF000000u; /* SysTick: lowest priority */
    SYST_CSR = SYST_CSR_CLKSOURCE | SYST_CSR_TICKINT | SYST_CSR_ENABLE;
}

uint32_t pb_cm_ticks(void)
{
    return ticks;
}

void pb_cm_systick_irq(void)
{
    ticks = ticks + 1u;
}
