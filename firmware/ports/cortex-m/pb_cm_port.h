/*
 * pb_cm_port.h - what the port's files share: the start-up code
 * (pb_cm_startup.c) and the main loop (pb_cm_main.c).
 */
#ifndef PB_CM_PORT_H
#define PB_CM_PORT_H

#include <stdint.h>

/** The main loop; never returns. Called by the reset handler. */
int main(void);

/**
 * Report a fault on the UART (pb_cm_pil.h: PIL_FAULT for kind 0, else
 * PIL_UNEXPECTED) and stop. `frame` is the exception stack frame (r0-r3,
 * r12, lr, pc, xpsr) or NULL when it is not in the stack. Runs with
 * interrupts masked and polls the UART, a bounded number of times per byte.
 */
void pb_cm_fault_report(const uint32_t *frame, uint32_t kind) __attribute__((noreturn));

/** Stack bytes used since reset: the high-water mark of the painted stack. */
uint32_t pb_cm_stack_used(void);

/** Whether [p, p + 32) lies in the stack (an exception frame can be read). */
int pb_cm_in_stack(const uint32_t *p);

#endif /* PB_CM_PORT_H */
