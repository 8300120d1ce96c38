/* cobs.c: COBS encoder and a strict decoder (see cobs.h). */
#include "cobs.h"

uint8_t cobs_encode(const uint8_t *src, uint8_t len, uint8_t *dst)
{
    uint8_t code_at = 0; /* where the current block's code byte goes */
    uint8_t out = 1;
    uint8_t code = 1;
    for (uint8_t i = 0; i < len; i++) {
        if (src[i] == 0) {
            dst[code_at] = code;
            code_at = out++;
            code = 1;
        } else {
            dst[out++] = src[i];
            if (++code == 0xFF) { /* full block of 254 non-zero bytes: no implied zero after it */
                dst[code_at] = code;
                code_at = out++;
                code = 1;
            }
        }
    }
    dst[code_at] = code;
    return out;
}

int16_t cobs_decode(const uint8_t *src, uint8_t len, uint8_t *dst, uint8_t dst_cap)
{
    uint8_t in = 0;
    uint8_t out = 0;
    while (in < len) {
        uint8_t code = src[in++];
        if (code == 0 || (uint16_t)in + code - 1 > len)
            return -1;
        for (uint8_t k = 1; k < code; k++) {
            uint8_t b = src[in++];
            if (b == 0 || out >= dst_cap)
                return -1;
            dst[out++] = b;
        }
        /* A block shorter than 254 bytes implies a zero, except at the very end of the frame. */
        if (code != 0xFF && in < len) {
            if (out >= dst_cap)
                return -1;
            dst[out++] = 0;
        }
    }
    return out;
}
