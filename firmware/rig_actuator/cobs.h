/* cobs.h: consistent overhead byte stuffing (removes every 0x00 so 0x00 can delimit frames). */
#ifndef RIG_COBS_H
#define RIG_COBS_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Worst-case encoded size of n input bytes (without the 0x00 delimiter). */
#define RIG_COBS_MAX_ENCODED(n) ((n) + ((n) / 254) + 1)

/* Encode len bytes of src into dst (room for RIG_COBS_MAX_ENCODED(len)); returns the encoded length. */
uint8_t cobs_encode(const uint8_t *src, uint8_t len, uint8_t *dst);

/* Decode len encoded bytes (no delimiter) into dst (room for dst_cap bytes).
 * Returns the decoded length, or -1 when the encoding is invalid (a zero byte, a code pointing past the
 * end) or the result does not fit. */
int16_t cobs_decode(const uint8_t *src, uint8_t len, uint8_t *dst, uint8_t dst_cap);

#ifdef __cplusplus
}
#endif

#endif
