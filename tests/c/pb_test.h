/*
 * pb_test.h - a minimal test harness for pipebot's C unit tests.
 *
 * Header-only, for one translation unit per test program (it has file-scope
 * state). Usage:
 *
 *   static void adds_two_numbers(void) { PB_CHECK_EQ(1 + 1, 2); }
 *   int main(void) { PB_RUN(adds_two_numbers); return pb_test_summary(); }
 *
 * Each PB_RUN prints one line, "PASS name" or "FAIL name" (failed checks are
 * printed above it with file, line and values). pb_test_summary() prints
 * "N passed, M failed" and returns the process exit status (0 only if
 * nothing failed and at least one test ran).
 */
#ifndef PB_TEST_H
#define PB_TEST_H

#include <inttypes.h>
#include <stdio.h>

static unsigned pb_test_passed;
static unsigned pb_test_failed;
static unsigned pb_test_checks_failed_in_test;

static void pb_test_report(const char *file, int line, const char *expr)
{
    pb_test_checks_failed_in_test++;
    (void)printf("  %s:%d: check failed: %s\n", file, line, expr);
}

static void pb_test_report_eq(const char *file, int line, const char *a_expr,
                              const char *b_expr, uintmax_t a, uintmax_t b)
{
    pb_test_checks_failed_in_test++;
    (void)printf("  %s:%d: check failed: %s == %s (0x%" PRIXMAX " != 0x%" PRIXMAX ")\n",
                 file, line, a_expr, b_expr, a, b);
}

/** Check a condition; on failure record it and go on (the test keeps running). */
#define PB_CHECK(cond)                                   \
    do {                                                 \
        if (!(cond)) {                                   \
            pb_test_report(__FILE__, __LINE__, #cond);   \
        }                                                \
    } while (0)

/** Check two unsigned integer values are equal, printing both if not. */
#define PB_CHECK_EQ(a, b)                                                    \
    do {                                                                     \
        const uintmax_t pb_a_ = (uintmax_t)(a);                              \
        const uintmax_t pb_b_ = (uintmax_t)(b);                              \
        if (pb_a_ != pb_b_) {                                                \
            pb_test_report_eq(__FILE__, __LINE__, #a, #b, pb_a_, pb_b_);     \
        }                                                                    \
    } while (0)

static void pb_test_run(const char *name, void (*fn)(void))
{
    pb_test_checks_failed_in_test = 0u;
    fn();
    if (pb_test_checks_failed_in_test == 0u) {
        pb_test_passed++;
        (void)printf("PASS %s\n", name);
    } else {
        pb_test_failed++;
        (void)printf("FAIL %s (%u checks failed)\n", name, pb_test_checks_failed_in_test);
    }
    (void)fflush(stdout);
}

/** Run one test function and print its result line. */
#define PB_RUN(fn) pb_test_run(#fn, fn)

/** Print "N passed, M failed"; return the exit status for main(). */
static int pb_test_summary(void)
{
    (void)printf("%u passed, %u failed\n", pb_test_passed, pb_test_failed);
    return (pb_test_failed == 0u && pb_test_passed > 0u) ? 0 : 1;
}

#endif /* PB_TEST_H */
