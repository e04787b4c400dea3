/* Consistent Overhead Byte Stuffing: removes every 0x00 from a frame so that 0x00 can delimit
 * frames on the serial line. Same rules as the `cobs` Python package the host uses. */
#ifndef EXO_COBS_H
#define EXO_COBS_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* The largest encoding of `length` bytes (no delimiter). */
#define COBS_MAX_ENCODED(length) ((length) + (length) / 254u + 1u)

/* Encode `length` bytes into `out` (no delimiter). Returns the encoded length, or 0 when it
 * does not fit in `capacity`. */
size_t cobs_encode(const uint8_t *in, size_t length, uint8_t *out, size_t capacity);

/* Decode `length` encoded bytes (no delimiter) into `out`. Returns false for an invalid
 * encoding (a zero byte, a code that runs past the end) or when the result does not fit. */
bool cobs_decode(const uint8_t *in, size_t length, uint8_t *out, size_t capacity, size_t *decoded_length);

#ifdef __cplusplus
}
#endif

#endif
