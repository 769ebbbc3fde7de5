/* rt_crc16.cpp -- CRC-16/CCITT-FALSE, see rt_crc16.h. */
#include "rt_crc16.h"

uint16_t rt_crc16_update(uint16_t crc, uint8_t byte)
{
    /* Byte-wise form of the MSB-first shift register: with t the top byte of the
     * register xor the input, t ^= t >> 4 leaves the quotient bits, and poly 0x1021 =
     * x^12 + x^5 + 1 turns into three shifted copies of t. */
    uint8_t t = (uint8_t)((crc >> 8) ^ byte);
    t ^= (uint8_t)(t >> 4);
    return (uint16_t)((uint16_t)(crc << 8) ^ (uint16_t)((uint16_t)t << 12) ^
                      (uint16_t)((uint16_t)t << 5) ^ (uint16_t)t);
}

uint16_t rt_crc16(const uint8_t *data, uint16_t len)
{
    uint16_t crc = RT_CRC16_INIT;
    for (uint16_t i = 0; i < len; ++i) {
        crc = rt_crc16_update(crc, data[i]);
    }
    return crc;
}
