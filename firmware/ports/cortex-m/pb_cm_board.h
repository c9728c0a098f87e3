/*
 * pb_cm_board.h - the registers the cortex-m port touches, and the board.
 *
 * Boards: the Arm MPS2 FPGA images AN385 (Cortex-M3) and AN386
 * (Cortex-M4), as QEMU models them (`qemu-system-arm -M mps2-an385` /
 * `mps2-an386`, hw/arm/mps2.c):
 *
 *   0x00000000 .. 0x003fffff  ZBT SSRAM1, 4 MiB: code (the "flash")
 *   0x20000000 .. 0x203fffff  ZBT SSRAM2&3, 4 MiB: data
 *   0x40004000                CMSDK APB UART0, RX IRQ 0, TX IRQ 1
 *   SYSCLK                    25 MHz (CPU, APB and the SysTick CPU clock)
 *
 * The linker script (pb_cm.ld) gives the image only the product budget of
 * those memories: 16 KiB of code and 4 KiB of RAM.
 *
 * Only architectural (ARMv7-M) and CMSDK registers are used, so the port
 * runs on any Cortex-M3/M4 with a CMSDK UART; another UART is another
 * pb_cm_uart.c.
 */
#ifndef PB_CM_BOARD_H
#define PB_CM_BOARD_H

#include <stdint.h>

/** CPU clock in Hz: the MPS2 SYSCLK. -DPB_CM_CPU_HZ=... for another board. */
#ifndef PB_CM_CPU_HZ
#define PB_CM_CPU_HZ 25000000u
#endif

/** UART speed (the QEMU model ignores it; a real CMSDK UART does not). */
#ifndef PB_CM_BAUD
#define PB_CM_BAUD 115200u
#endif

#define PB_REG32(addr) (*(volatile uint32_t *)(uintptr_t)(addr))

/* ---- SysTick (ARMv7-M B3.3) ---------------------------------------------- */
#define SYST_CSR PB_REG32(0xE000E010u)
#define SYST_RVR PB_REG32(0xE000E014u)
#define SYST_CVR_ADDR 0xE000E018u
#define SYST_CVR PB_REG32(SYST_CVR_ADDR)
#define SYST_CSR_ENABLE (1u << 0)
#define SYST_CSR_TICKINT (1u << 1)
#define SYST_CSR_CLKSOURCE (1u << 2) /* 1: the CPU clock */
#define SYST_RVR_MAX 0x00FFFFFFu

/* ---- NVIC and SCB -------------------------------------------------------- */
#define NVIC_ISER0 PB_REG32(0xE000E100u)
#define NVIC_ICER0 PB_REG32(0xE000E180u)
#define NVIC_ICPR0 PB_REG32(0xE000E280u)
#define SCB_ICSR PB_REG32(0xE000ED04u)
#define SCB_SHPR3 PB_REG32(0xE000ED20u)
#define SCB_CFSR PB_REG32(0xE000ED28u)
#define SCB_HFSR PB_REG32(0xE000ED2Cu)

/* ---- CMSDK APB UART0 (Cortex-M System Design Kit TRM, DDI0479) ---------- */
#define UART0_BASE 0x40004000u
#define UART0_DATA PB_REG32(UART0_BASE + 0x00u)
#define UART0_STATE PB_REG32(UART0_BASE + 0x04u)
#define UART0_CTRL PB_REG32(UART0_BASE + 0x08u)
#define UART0_INTSTATUS PB_REG32(UART0_BASE + 0x0Cu) /* write 1 to clear */
#define UART0_BAUDDIV PB_REG32(UART0_BASE + 0x10u)
#define UART_STATE_TXFULL (1u << 0)
#define UART_STATE_RXFULL (1u << 1)
#define UART_STATE_TXOVR (1u << 2)
#define UART_STATE_RXOVR (1u << 3)
#define UART_CTRL_TX_EN (1u << 0)
#define UART_CTRL_RX_EN (1u << 1)
#define UART_CTRL_RX_INTEN (1u << 3)
#define UART_INT_RX (1u << 1)
#define UART0_RX_IRQ 0u
#define PB_CM_NUM_IRQ 32u /* the AN385/AN386 NVIC */

/* ---- interrupt masking --------------------------------------------------- */
static inline uint32_t pb_cm_irq_save(void)
{
    uint32_t primask;
    __asm__ volatile("mrs %0, primask\n\tcpsid i" : "=r"(primask) : : "memory");
    return primask;
}

static inline void pb_cm_irq_restore(uint32_t primask)
{
    __asm__ volatile("msr primask, %0" : : "r"(primask) : "memory");
}

/* Wait for an interrupt; with PRIMASK set a pending interrupt still wakes it. */
static inline void pb_cm_wfi(void)
{
    __asm__ volatile("dsb\n\twfi" : : : "memory");
}

#endif /* PB_CM_BOARD_H */
