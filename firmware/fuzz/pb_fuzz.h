/*
 * pb_fuzz.h - what every libFuzzer harness in firmware/fuzz shares: a cursor
 * that takes bytes off the fuzzer's input, the check that turns a broken
 * property into a crash libFuzzer reports, and the bugs a test plants on
 * purpose (tests/test_fuzz_c.py) to show the harnesses catch them.
 *
 * Not firmware: built only with clang -fsanitize=fuzzer,address,undefined
 * (firmware/Makefile, `make fuzz`).
 */
#ifndef PB_FUZZ_H
#define PB_FUZZ_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

/* The libFuzzer entry point (no header declares it). */
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

/** Bytes still to be taken from the fuzzer's input. */
typedef struct {
    const uint8_t *p;
    size_t n;
} pb_fuzz_in_t;

/** The next byte, or 0 when the input is used up (so every input is a valid one). */
static inline uint8_t pb_fuzz_u8(pb_fuzz_in_t *in)
{
    if (in->n == 0u) {
        return 0u;
    }
    in->n--;
    return *in->p++;
}

/** Take up to `want` bytes: where they start; *got is how many there were. */
static inline const uint8_t *pb_fuzz_take(pb_fuzz_in_t *in, size_t want, size_t *got)
{
    const uint8_t *p = in->p;
    *got = (want < in->n) ? want : in->n;
    in->p += *got;
    in->n -= *got;
    return p;
}

/** A property of the code under test: when it does not hold, say which and abort (libFuzzer keeps the input). */
#define PB_FUZZ_CHECK(cond)                                                                   \
    do {                                                                                      \
        if (!(cond)) {                                                                        \
            (void)fprintf(stderr, "%s:%d: property does not hold: %s\n", __FILE__, __LINE__, #cond); \
            abort();                                                                          \
        }                                                                                     \
    } while (0)

/** A property that cannot hold where this is reached: say which and abort. */
#define PB_FUZZ_FAIL(why)                                                                     \
    do {                                                                                      \
        (void)fprintf(stderr, "%s:%d: property does not hold: %s\n", __FILE__, __LINE__, why); \
        abort();                                                                              \
    } while (0)

/*
 * Planted bugs, for the test that shows a harness run fails on each kind of
 * finding (build with -DPB_FUZZ_PLANT=N; never set otherwise):
 *   1  a heap read one byte past a block (AddressSanitizer)
 *   2  a signed int overflow (UndefinedBehaviorSanitizer)
 *   3  a block never freed (LeakSanitizer)
 * pb_fuzz_plant(k) runs the bug when the harness reaches a good input.
 */
#ifdef PB_FUZZ_PLANT
static inline void pb_fuzz_plant(int k)
{
#if PB_FUZZ_PLANT == 1
    volatile size_t n = 4u; /* not a constant: UBSan's object-size check would see it first */
    uint8_t *b = malloc(n);
    if (b != NULL) {
        b[0] = (uint8_t)k;
        volatile uint8_t v = b[n]; /* one past the end */
        (void)v;
        free(b);
    }
#elif PB_FUZZ_PLANT == 2
    volatile int big = 2147483600;
    volatile int sum = big + 100 + k; /* beyond INT_MAX */
    (void)sum;
#elif PB_FUZZ_PLANT == 3
    volatile uint8_t *b = malloc(16u); /* never freed */
    if (b != NULL) {
        b[0] = (uint8_t)k;
    }
#else
#error "PB_FUZZ_PLANT: 1 (out of bounds), 2 (signed overflow) or 3 (leak)"
#endif
}
#else
static inline void pb_fuzz_plant(int k)
{
    (void)k;
}
#endif

#endif /* PB_FUZZ_H */
