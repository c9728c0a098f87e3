/*
 * pb_cmst_crc32.c - CRC-32; see pb_cmst_crc32.h.
 */
#include "pb_cmst_crc32.h"

static uint32_t table[256];

void pb_cmst_crc32_init(void)
{
    for (uint32_t i = 0u; i < 256u; ++i) {
        uint32_t c = i;
        for (unsigned k = 0u; k < 8u; ++k) {
            c = (c & 1u) ? (0xEDB88320u ^ (c >> 1)) : (c >> 1);
        }
        table[i] = c;
    }
}

uint32_t pb_cmst_crc32(uint32_t crc, const uint8_t *p, size_t n)
{
    crc = ~crc;
    for (size_t i = 0u; i < n; ++i) {
        crc = table[(crc ^ p[i]) & 0xFFu] ^ (crc >> 8);
    }
    return ~crc;
}
