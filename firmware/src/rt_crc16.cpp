/* rt_crc16.cpp -- CRC-16/CCITT-FALSE, see rt_crc16.h. */
#include "rt_crc16.h"

#if defined(__GNUC__)
#define RT_CRC16_INLINE static inline __attribute__((always_inline))
#else
#define RT_CRC16_INLINE static inline
#endif

/* inlined into the loop of rt_crc16: on AVR a call per byte would double its cost */
RT_CRC16_INLINE uint16_t crc16_step(uint16_t crc, uint8_t byte)
{
    /* Byte-wise form of the MSB-first shift register. With t = (top byte of the register)
     * xor (input), t ^= t >> 4 folds in the feedback of the first four shifts; the
     * polynomial 0x1021 = x^12 + x^5 + 1 then makes the new register
     *     (crc << 8) ^ (t << 12) ^ (t << 5) ^ t,
     * computed here byte by byte so that an 8-bit CPU needs no 16-bit shift loops. */
    uint8_t t = (uint8_t)((uint8_t)(crc >> 8) ^ byte);
    t = (uint8_t)(t ^ (t >> 4));
    const uint8_t hi = (uint8_t)((uint8_t)crc ^ (uint8_t)(t << 4) ^ (uint8_t)(t >> 3));
    const uint8_t lo = (uint8_t)((uint8_t)(t << 5) ^ t);
    return (uint16_t)(((uint16_t)hi << 8) | lo);
}

uint16_t rt_crc16_update(uint16_t crc, uint8_t byte)
{
    return crc16_step(crc, byte);
}

uint16_t rt_crc16(const uint8_t *data, uint16_t len)
{
    uint16_t crc = RT_CRC16_INIT;
    for (uint16_t i = 0; i < len; ++i) {
        crc = crc16_step(crc, data[i]);
    }
    return crc;
}
