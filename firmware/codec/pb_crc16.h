/*
 * pb_crc16.h - CRC-16/CCITT-FALSE for the pipebot serial link.
 *
 * Parameters (Rocksoft model, as in the CRC catalogue):
 *   width 16, poly 0x1021, init 0xFFFF, refin false, refout false,
 *   xorout 0x0000, check 0x29B1 (CRC of ASCII "123456789").
 * This is what Python's binascii.crc_hqx(data, 0xFFFF) computes, which is
 * how the harness side (hil/links/framing.py) checks the same frames.
 *
 * Portable C11, integer-only, no state outside the caller's variables.
 */
#ifndef PB_CRC16_H
#define PB_CRC16_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/** Initial register value of CRC-16/CCITT-FALSE. */
#define PB_CRC16_CCITT_FALSE_INIT ((uint16_t)0xFFFFu)

/**
 * Continue a CRC-16/CCITT-FALSE over `len` more bytes.
 *
 * Start with `crc = PB_CRC16_CCITT_FALSE_INIT`, call once per chunk, and the
 * final value is the CRC (xorout is 0, so there is no finishing step).
 * Splitting the data into chunks at any points gives the same result as one
 * call over all of it.
 *
 * Bounds: reads exactly data[0 .. len-1]; writes nothing.
 * Bad input: `data == NULL` is treated as an empty chunk (returns `crc`
 * unchanged), whatever `len` says.
 */
uint16_t pb_crc16_ccitt_false_update(uint16_t crc, const uint8_t *data,
                                     size_t len);

/**
 * CRC-16/CCITT-FALSE of data[0 .. len-1] (one shot).
 *
 * Equal to pb_crc16_ccitt_false_update(PB_CRC16_CCITT_FALSE_INIT, data, len).
 * The CRC of zero bytes is 0xFFFF.
 *
 * Bounds: reads exactly data[0 .. len-1]; writes nothing.
 * Bad input: `data == NULL` gives 0xFFFF (the CRC of no bytes).
 */
uint16_t pb_crc16_ccitt_false(const uint8_t *data, size_t len);

#ifdef __cplusplus
}
#endif

#endif /* PB_CRC16_H */
