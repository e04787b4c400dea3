/* A test frame from raw bytes (type | seq | payload): CRC appended, COBS-encoded, delimited.
 * Lets a test build frames the encoder would refuse (wrong lengths, types, fields). */
#ifndef EXO_SEALED_FRAME_H
#define EXO_SEALED_FRAME_H

#include <string.h>

#include "../core/cobs.h"
#include "../core/crc16.h"

/* `out` needs room for COBS_MAX_ENCODED(length + 2) + 1 bytes; length is at most 300. */
static size_t sealed_frame(const uint8_t *body, size_t length, uint8_t *out)
{
    uint8_t raw[302];
    memcpy(raw, body, length);
    uint16_t crc = crc16_ccitt_false(raw, length);
    raw[length] = (uint8_t)crc;
    raw[length + 1] = (uint8_t)(crc >> 8);
    size_t encoded = cobs_encode(raw, length + 2, out, COBS_MAX_ENCODED(length + 2));
    out[encoded] = 0;
    return encoded + 1;
}

#endif
