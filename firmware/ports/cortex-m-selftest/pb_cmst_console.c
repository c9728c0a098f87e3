/*
 * pb_cmst_console.c - the test images' line console; see pb_cmst_console.h.
 */
#include "pb_cmst_console.h"

#include "pb_cm_board.h"
#include "pb_cm_port.h"
#include "pb_cm_time.h"
#include "pb_cm_uart.h"
#include "pb_design.h"

/** UART polls per byte before the rest of the output is given up. */
#define TX_SPINS 1000000u

static bool tx_dead;

void pb_cmst_console_init(void)
{
    pb_cm_uart_init();
    pb_cm_time_init();
    tx_dead = false;
}

static uint8_t next_byte(void)
{
    uint8_t byte;
    while (!pb_cm_uart_getc(&byte)) {
        const uint32_t primask = pb_cm_irq_save();
        if (!pb_cm_uart_rx_pending()) {
            pb_cm_wfi(); /* a pending interrupt wakes it even with PRIMASK set */
        }
        pb_cm_irq_restore(primask);
    }
    return byte;
}

void pb_cmst_read_bytes(uint8_t *buf, size_t n)
{
    for (size_t i = 0u; i < n; ++i) {
        buf[i] = next_byte();
    }
}

bool pb_cmst_read_line(char *line)
{
    size_t len = 0u;
    bool overlong = false;

    tx_dead = false;
    for (;;) {
        const uint8_t byte = next_byte();
        if (byte == '\r') {
            continue;
        }
        if (byte == '\n') {
            line[len] = '\0';
            return !overlong;
        }
        if (len < PB_CMST_LINE_MAX) {
            line[len++] = (char)byte;
        } else {
            overlong = true;
        }
    }
}

void pb_cmst_put_str(const char *s)
{
    while (!tx_dead && *s != '\0') {
        tx_dead = pb_cm_uart_putc((uint8_t)*s++, TX_SPINS) != 0;
    }
}

void pb_cmst_put_dec(uint64_t v)
{
    char buf[21];
    size_t i = sizeof buf - 1u;
    buf[i] = '\0';
    do {
        buf[--i] = (char)('0' + (char)(v % 10u));
        v /= 10u;
    } while (v != 0u);
    pb_cmst_put_str(&buf[i]);
}

void pb_cmst_put_int(int64_t v)
{
    if (v < 0) {
        pb_cmst_put_str("-");
        pb_cmst_put_dec((uint64_t)(-(v + 1)) + 1u);
    } else {
        pb_cmst_put_dec((uint64_t)v);
    }
}

void pb_cmst_put_hex32(uint32_t v)
{
    char buf[9];
    for (unsigned i = 0u; i < 8u; ++i) {
        const uint32_t d = (v >> (28u - 4u * i)) & 0xFu;
        buf[i] = (char)((d < 10u) ? ('0' + (char)d) : ('a' + (char)(d - 10u)));
    }
    buf[8] = '\0';
    pb_cmst_put_str(buf);
}

static const char *skip_spaces(const char *s)
{
    while (*s == ' ') {
        ++s;
    }
    return s;
}

static bool parse_mag(const char **p, uint64_t max, uint64_t *out)
{
    const char *s = *p;
    uint64_t v = 0u;
    if (*s < '0' || *s > '9') {
        return false;
    }
    while (*s >= '0' && *s <= '9') {
        v = v * 10u + (uint64_t)(*s++ - '0');
        if (v > max) {
            return false;
        }
    }
    *p = s;
    *out = v;
    return true;
}

bool pb_cmst_parse_u32(const char **p, uint32_t *out)
{
    const char *s = skip_spaces(*p);
    uint64_t v;
    if (!parse_mag(&s, UINT32_MAX, &v)) {
        return false;
    }
    *p = s;
    *out = (uint32_t)v;
    return true;
}

bool pb_cmst_parse_i32(const char **p, int32_t lo, int32_t hi, int32_t *out)
{
    const char *s = skip_spaces(*p);
    const bool neg = (*s == '-');
    uint64_t mag;
    if (neg) {
        ++s;
    }
    if (!parse_mag(&s, (uint64_t)INT32_MAX + 1u, &mag)) {
        return false;
    }
    const int64_t v = neg ? -(int64_t)mag : (int64_t)mag;
    if (v < lo || v > hi) {
        return false;
    }
    *p = s;
    *out = (int32_t)v;
    return true;
}

bool pb_cmst_at_end(const char *p)
{
    return *skip_spaces(p) == '\0';
}

#if defined(__ARM_ARCH_7EM__)
#define CORE_NUMBER 4u
#else
#define CORE_NUMBER 3u
#endif

_Noreturn void pb_cmst_serve(const char *banner, pb_cmst_command_fn command)
{
    char line[PB_CMST_LINE_MAX + 1u];

    pb_cmst_console_init();
    pb_cmst_put_str(banner);
    pb_cmst_put_str(" READY core=");
    pb_cmst_put_dec(CORE_NUMBER);
    pb_cmst_put_str(" design=");
    pb_cmst_put_hex32(PB_DESIGN_HASH32);
    pb_cmst_put_str("\n");
    for (;;) {
        if (!pb_cmst_read_line(line)) {
            pb_cmst_put_str("ERR line too long\n");
        } else if (line[0] != '\0') {
            command(line);
        }
    }
}

/* ---- faults (pb_cm_port.h): one line, then stop ---------------------------- */

void pb_cm_fault_report(const uint32_t *frame, uint32_t kind)
{
    (void)pb_cm_irq_save();
    SYST_CSR = 0u;
    NVIC_ICER0 = 0xFFFFFFFFu;
    pb_cmst_put_str((kind == 0u) ? "FAULT hardfault pc=" : "FAULT unexpected pc=");
    pb_cmst_put_hex32((frame != NULL) ? frame[6] : 0xFFFFFFFFu);
    pb_cmst_put_str("\n");
    for (;;) {
        pb_cm_wfi(); /* PRIMASK is set: nothing runs again until reset */
    }
}
