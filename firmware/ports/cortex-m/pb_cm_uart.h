/*
 * pb_cm_uart.h - CMSDK APB UART0 driver: interrupt-driven receive into a
 * ring buffer, polled transmit with a bounded wait.
 *
 * Receive: the RX interrupt (IRQ 0) moves each byte from DATA into a ring
 * of PB_CM_UART_RX_RING bytes; the main loop pops them. A byte that finds
 * the ring full is dropped and counted (the frame it belonged to then fails
 * its CRC or COBS check and is counted by the frame parser as well).
 * Why an interrupt and not polling: the CMSDK UART holds one received byte;
 * with an interrupt the CPU can sleep (WFI) between bytes, which under QEMU
 * -icount also lets the virtual clock follow the real one while idle.
 *
 * Transmit: write DATA when STATE.TXFULL is clear. pb_cm_uart_putc() waits
 * for room at most `spins` polls and then gives up (the caller drops the
 * frame, as the host port does when its link is full).
 */
#ifndef PB_CM_UART_H
#define PB_CM_UART_H

#include <stdbool.h>
#include <stdint.h>

/** Receive ring size, a power of two. */
#define PB_CM_UART_RX_RING 256u

/** BAUDDIV from PB_CM_CPU_HZ / PB_CM_BAUD; TX, RX and the RX interrupt on. */
void pb_cm_uart_init(void);

/** Pop one received byte; false when none is waiting. Main loop only. */
bool pb_cm_uart_getc(uint8_t *byte);

/** Whether a received byte is waiting (callable with interrupts masked). */
bool pb_cm_uart_rx_pending(void);

/** Bytes dropped because the ring was full, since reset. */
uint32_t pb_cm_uart_rx_dropped(void);

/** Send one byte, polling TXFULL at most `spins` times; 0 sent, -1 not. */
int pb_cm_uart_putc(uint8_t byte, uint32_t spins);

/** The UART0 RX interrupt handler (in the vector table). */
void pb_cm_uart0_rx_irq(void);

#endif /* PB_CM_UART_H */
