/*
 * pb_cm_startup.c - vector table, reset, and the fault handlers.
 *
 * Reset: copy .data from its load address in flash, zero .bss, paint the
 * stack below the current stack pointer (pb_cm_stack_used() reads the
 * high-water mark back), then main(). The symbols come from pb_cm.ld.
 *
 * Faults: HardFault (and MemManage, BusFault, UsageFault, which escalate
 * to it unless enabled) sends PIL_FAULT with the stacked PC and CFSR; every
 * other exception without a handler (NMI, SVC, PendSV, unused IRQs) sends
 * PIL_UNEXPECTED. Both then stop (pb_cm_pil.h). The handlers are naked so
 * that the stack pointer they pass on is the exception frame itself.
 */
#include <stdint.h>

#include "pb_cm_board.h"
#include "pb_cm_port.h"
#include "pb_cm_time.h"
#include "pb_cm_uart.h"

/* Linker script symbols (pb_cm.ld): addresses only, never read as objects. */
extern uint32_t _sidata[], _sdata[], _edata[], _sbss[], _ebss[], _sstack[], _estack[];

#define STACK_PAINT 0xA5A5A5A5u

void pb_cm_reset(void) __attribute__((noreturn));
void pb_cm_hardfault(void) __attribute__((naked));
void pb_cm_unexpected(void) __attribute__((naked));

/** One vector: the initial stack pointer or a handler. */
typedef union {
    void (*handler)(void);
    const void *stack_top;
} pb_cm_vector_t;

#define UNEXPECTED {.handler = pb_cm_unexpected}
#define RESERVED {.handler = 0}
#define IRQ_UNUSED_4 UNEXPECTED, UNEXPECTED, UNEXPECTED, UNEXPECTED

__attribute__((section(".isr_vector"), used)) const pb_cm_vector_t pb_cm_vectors[16u + PB_CM_NUM_IRQ] = {
    {.stack_top = _estack},
    {.handler = pb_cm_reset},
    UNEXPECTED,                  /* NMI */
    {.handler = pb_cm_hardfault}, /* HardFault */
    {.handler = pb_cm_hardfault}, /* MemManage */
    {.handler = pb_cm_hardfault}, /* BusFault */
    {.handler = pb_cm_hardfault}, /* UsageFault */
    RESERVED, RESERVED, RESERVED, RESERVED,
    UNEXPECTED, /* SVCall */
    UNEXPECTED, /* DebugMonitor */
    RESERVED,
    UNEXPECTED,                     /* PendSV */
    {.handler = pb_cm_systick_irq}, /* SysTick */
    /* IRQ 0: UART0 RX; IRQ 1..31 unused */
    {.handler = pb_cm_uart0_rx_irq}, UNEXPECTED, UNEXPECTED, UNEXPECTED,
    IRQ_UNUSED_4, IRQ_UNUSED_4, IRQ_UNUSED_4, IRQ_UNUSED_4, IRQ_UNUSED_4, IRQ_UNUSED_4, IRQ_UNUSED_4,
};

void pb_cm_reset(void)
{
    const uint32_t *src = _sidata;
    uint32_t *dst = _sdata;
    uintptr_t sp;

    while ((uintptr_t)dst < (uintptr_t)_edata) {
        *dst++ = *src++;
    }
    for (dst = _sbss; (uintptr_t)dst < (uintptr_t)_ebss; ++dst) {
        *dst = 0u;
    }
    __asm__ volatile("mov %0, sp" : "=r"(sp));
    for (dst = _sstack; (uintptr_t)dst + 64u < sp; ++dst) {
        *dst = STACK_PAINT;
    }
    (void)main();
    for (;;) {
        pb_cm_wfi();
    }
}

uint32_t pb_cm_stack_used(void)
{
    const volatile uint32_t *p = _sstack;
    while ((uintptr_t)p < (uintptr_t)_estack && *p == STACK_PAINT) {
        ++p;
    }
    return (uint32_t)((uintptr_t)_estack - (uintptr_t)p);
}

int pb_cm_in_stack(const uint32_t *p)
{
    const uintptr_t a = (uintptr_t)p;
    return a >= (uintptr_t)_sstack && a + 32u <= (uintptr_t)_estack && (a & 3u) == 0u;
}

/* r0 = the exception frame (MSP or PSP, from EXC_RETURN bit 2), r1 = kind. */
void pb_cm_hardfault(void)
{
    __asm__ volatile("tst lr, #4\n\t"
                     "ite eq\n\t"
                     "mrseq r0, msp\n\t"
                     "mrsne r0, psp\n\t"
                     "movs r1, #0\n\t"
                     "b pb_cm_fault_entry\n\t");
}

void pb_cm_unexpected(void)
{
    __asm__ volatile("tst lr, #4\n\t"
                     "ite eq\n\t"
                     "mrseq r0, msp\n\t"
                     "mrsne r0, psp\n\t"
                     "movs r1, #1\n\t"
                     "b pb_cm_fault_entry\n\t");
}

/* Reached from the naked handlers only (hence `used`): check the frame
 * pointer before anything reads through it. */
void pb_cm_fault_entry(const uint32_t *frame, uint32_t kind) __attribute__((used, noreturn));
void pb_cm_fault_entry(const uint32_t *frame, uint32_t kind)
{
    pb_cm_fault_report(pb_cm_in_stack(frame) ? frame : (const uint32_t *)0, kind);
}
