/*
 * rt_crc16.h -- CRC-16/CCITT-FALSE.
 *
 * Polynomial 0x1021, initial value 0xFFFF, no reflection, no final xor: the CRC of the
 * ASCII bytes "123456789" is 0x29B1. Identical to Python's binascii.crc_hqx(data, 0xFFFF).
 * A 512-byte lookup table in flash (PROGMEM on the AVR, no RAM): about 17 cycles per byte.
 *
 * Usage (whole buffer):      uint16_t crc = rt_crc16(buf, len);
 * Usage (byte by byte):      uint16_t crc = RT_CRC16_INIT;
 *                            crc = rt_crc16_update(crc, byte);   // for each byte
 */
#ifndef RT_CRC16_H
#define RT_CRC16_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define RT_CRC16_INIT 0xFFFFu

/* T[t] for t = 0..255: the high bytes at [t], the low bytes at [256 + t]; on the AVR in flash
 * (PROGMEM, read with lpm) and 256-aligned. For code that fuses the CRC into another loop
 * (rt_link_send on the AVR). */
extern const uint8_t rt_crc16_table[512];

/* Fold one byte into a running CRC (start from RT_CRC16_INIT). */
uint16_t rt_crc16_update(uint16_t crc, uint8_t byte);

/* CRC of len bytes at data, starting from RT_CRC16_INIT. data may be NULL when len == 0. */
uint16_t rt_crc16(const uint8_t *data, uint16_t len);

#ifdef __cplusplus
}
#endif

#endif /* RT_CRC16_H */
