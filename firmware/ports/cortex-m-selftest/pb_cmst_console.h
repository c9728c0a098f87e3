/*
 * pb_cmst_console.h - a line console on UART0 for test images (not the product).
 *
 * ASCII lines, '\n'-terminated, '\r' ignored; numbers in decimal, fields
 * separated by spaces. Used by the self-test (pb_cmst_main.c) and by the
 * CMSIS-DSP comparison image (benchmarks/cmsis_dsp/cl_bench_main.c). Output
 * polls the UART a bounded number of times per byte and drops the rest of
 * a line if the transmitter stays full (QEMU's never does).
 */
#ifndef PB_CMST_CONSOLE_H
#define PB_CMST_CONSOLE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

/** Longest command line; a longer one is reported as too long. */
#define PB_CMST_LINE_MAX 96u

/** UART0 and SysTick on (pb_cm_uart_init, pb_cm_time_init). */
void pb_cmst_console_init(void);

/**
 * The next line (without '\n') into line[PB_CMST_LINE_MAX + 1], NUL
 * terminated; sleeps (WFI) while nothing arrives. False for a line that was
 * too long (its characters are dropped up to its '\n').
 */
bool pb_cmst_read_line(char *line);

/** Exactly n raw bytes (after a command that announced them); sleeps while none arrive. */
void pb_cmst_read_bytes(uint8_t *buf, size_t n);

void pb_cmst_put_str(const char *s);
void pb_cmst_put_dec(uint64_t v);
void pb_cmst_put_int(int64_t v);
/** 8 lower-case hex digits. */
void pb_cmst_put_hex32(uint32_t v);

/** A decimal uint32 at *p after spaces; *p moves past it. False if none or too large. */
bool pb_cmst_parse_u32(const char **p, uint32_t *out);

/** A decimal int32 with an optional '-' at *p after spaces, within [lo, hi]. */
bool pb_cmst_parse_i32(const char **p, int32_t lo, int32_t hi, int32_t *out);

/** Only spaces left at p. */
bool pb_cmst_at_end(const char *p);

/** A handler of one non-empty command line. */
typedef void (*pb_cmst_command_fn)(const char *line);

/**
 * The whole life of a test image: console on, "<banner> READY core=N
 * design=HASH32" sent, then every non-empty line handed to command, forever
 * (a line too long answers "ERR line too long").
 */
_Noreturn void pb_cmst_serve(const char *banner, pb_cmst_command_fn command);

#endif /* PB_CMST_CONSOLE_H */
