/*
 * pb_crc16.c - CRC-16/CCITT-FALSE, bitwise.
 *
 * Why bitwise and not a 256-entry table: a serial frame carries at most 10
 * CRC'd bytes (msg_id, seq, 8 data bytes), so one frame costs 80 shift/xor
 * steps, a few hundred cycles on a Cortex-M0 and nothing at the control
 * rates pipebot runs. A table would cost 512 bytes of flash and one more
 * thing to verify, to save time we do not need. If a faster link ever needs
 * it, a table version must still pass the same catalogue test.
 */
#include "pb_crc16.h"

#define PB_CRC16_CCITT_FALSE_POLY 0x1021u

uint16_t pb_crc16_ccitt_false_update(uint16_t crc, const uint8_t *data,
                                     size_t len)
{
    if (data == NULL) {
        return crc;
    }
    for (size_t i = 0u; i < len; i++) {
        /* MSB-first (no reflection): the byte enters the top of the register. */
        crc = (uint16_t)(crc ^ (uint16_t)((uint16_t)data[i] << 8));
        for (unsigned bit = 0u; bit < 8u; bit++) {
            if ((crc & 0x8000u) != 0u) {
                crc = (uint16_t)((uint16_t)(crc << 1) ^ PB_CRC16_CCITT_FALSE_POLY);
            } else {
                crc = (uint16_t)(crc << 1);
            }
        }
    }
    return crc;
}

uint16_t pb_crc16_ccitt_false(const uint8_t *data, size_t len)
{
    return pb_crc16_ccitt_false_update(PB_CRC16_CCITT_FALSE_INIT, data, len);
}
