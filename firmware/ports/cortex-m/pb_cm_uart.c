/*
 * pb_cm_uart.c - CMSDK APB UART0; see pb_cm_uart.h.
 */
#include "pb_cm_uart.h"

#include "pb_cm_board.h"

#define BAUDDIV (PB_CM_CPU_HZ / PB_CM_BAUD)
_Static_assert(BAUDDIV >= 16u, "the CMSDK UART needs BAUDDIV >= 16");
_Static_assert((PB_CM_UART_RX_RING & (PB_CM_UART_RX_RING - 1u)) == 0u, "the ring size is a power of two");

/* Single producer (the RX interrupt), single consumer (the main loop):
 * head is written only by the interrupt, tail only by the main loop. */
static volatile uint8_t rx_ring[PB_CM_UART_RX_RING];
static volatile uint32_t rx_head, rx_tail, rx_dropped;

void pb_cm_uart_init(void)
{
    UART0_CTRL = 0u;
    UART0_BAUDDIV = BAUDDIV;
    UART0_STATE = UART_STATE_TXOVR | UART_STATE_RXOVR; /* W1C */
    UART0_INTSTATUS = 0xFu;                            /* W1C */
    rx_head = rx_tail = rx_dropped = 0u;
    UART0_CTRL = UART_CTRL_TX_EN | UART_CTRL_RX_EN | UART_CTRL_RX_INTEN;
    NVIC_ICPR0 = 1u << UART0_RX_IRQ;
    NVIC_ISER0 = 1u << UART0_RX_IRQ;
}

void pb_cm_uart0_rx_irq(void)
{
    /* Clear first, then drain: a byte that lands after the last look at
     * RXFULL raises the interrupt again instead of being cleared unseen. */
    UART0_INTSTATUS = UART_INT_RX;
    while (UART0_STATE & UART_STATE_RXFULL) {
        const uint8_t byte = (uint8_t)UART0_DATA;
        const uint32_t head = rx_head;
        if (head - rx_tail < PB_CM_UART_RX_RING) {
            rx_ring[head & (PB_CM_UART_RX_RING - 1u)] = byte;
            rx_head = head + 1u;
        } else {
            rx_dropped = rx_dropped + 1u;
        }
    }
}

bool pb_cm_uart_rx_pending(void)
{
    return rx_head != rx_tail;
}

bool pb_cm_uart_getc(uint8_t *byte)
{
    const uint32_t tail = rx_tail;
    if (rx_head == tail) {
        return false;
    }
    *byte = rx_ring[tail & (PB_CM_UART_RX_RING - 1u)];
    rx_tail = tail + 1u;
    return true;
}

uint32_t pb_cm_uart_rx_dropped(void)
{
    return rx_dropped;
}

int pb_cm_uart_putc(uint8_t byte, uint32_t spins)
{
    while (UART0_STATE & UART_STATE_TXFULL) {
        if (spins-- == 0u) {
            return -1;
        }
    }
    UART0_DATA = byte;
    return 0;
}
