#include "cobs.h"

size_t cobs_encode(const uint8_t *in, size_t length, uint8_t *out, size_t capacity)
{
    /* Byte-identical to the Python `cobs` package, so that both ends produce the same frames. */
    if (capacity < COBS_MAX_ENCODED(length)) {
        return 0;
    }
    size_t code_at = 0;
    size_t written = 1;
    uint8_t code = 1;
    for (size_t i = 0; i < length; i++) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = written++;
            code = 1;
        } else {
            out[written++] = in[i];
            if (++code == 0xFF && i + 1 < length) { /* a full block: start the next only if more follows */
                out[code_at] = code;
                code_at = written++;
                code = 1;
            }
        }
    }
    out[code_at] = code;
    return written;
}

bool cobs_decode(const uint8_t *in, size_t length, uint8_t *out, size_t capacity, size_t *decoded_length)
{
    size_t read = 0;
    size_t written = 0;
    while (read < length) {
        uint8_t code = in[read++];
        if (code == 0) {
            return false;
        }
        size_t run = (size_t)code - 1u;
        if (run > length - read) {
            return false;
        }
        for (size_t k = 0; k < run; k++) {
            if (in[read] == 0 || written >= capacity) {
                return false;
            }
            out[written++] = in[read++];
        }
        if (read < length && code < 0xFF) {
            if (written >= capacity) {
                return false;
            }
            out[written++] = 0;
        }
    }
    *decoded_length = written;
    return true;
}
