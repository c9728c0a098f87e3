/*
 * pb_cmst_crc32.h - CRC-32 (IEEE 802.3, reflected polynomial 0xEDB88320,
 * initial value and final xor 0xFFFFFFFF): the digest the self-test reports.
 *
 * The same function as zlib's crc32() and Python's zlib.crc32(), so the test
 * computes the digest of the bit-true model's outputs with the standard
 * library. Check value: CRC-32("123456789") = 0xCBF43926.
 *
 * Incremental, as zlib: crc = pb_cmst_crc32(crc, p, n) over consecutive
 * pieces gives the CRC of their concatenation, starting from crc = 0.
 */
#ifndef PB_CMST_CRC32_H
#define PB_CMST_CRC32_H

#include <stddef.h>
#include <stdint.h>

/** Fill the 256-entry table (1 KiB of RAM); once, before pb_cmst_crc32. */
void pb_cmst_crc32_init(void);

/** The CRC-32 of the bytes so far (crc) continued over p[0 .. n-1]. */
uint32_t pb_cmst_crc32(uint32_t crc, const uint8_t *p, size_t n);

#endif /* PB_CMST_CRC32_H */
