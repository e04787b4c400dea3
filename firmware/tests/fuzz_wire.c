/* fuzz_wire FRAMES SEED: random and mutated frames into the firmware's receiver.
 *
 * Every run of bytes up to a delimiter is judged twice: by wire_rx and by an independent
 * reference written here (its own COBS decoder, table CRC, type and length tables, sequence
 * tracking). They must agree on every frame: accepted with identical content, or rejected
 * for the same reason and counted. Prints the counts; exits 1 on the first disagreement. */
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../core/cobs.h"
#include "../core/crc16.h"
#include "../core/wire.h"
#include "sealed_frame.h"

static uint64_t rng_state;

static uint64_t next_random(void)
{
    /* xorshift64*: small, fast, reproducible from the seed */
    rng_state ^= rng_state >> 12;
    rng_state ^= rng_state << 25;
    rng_state ^= rng_state >> 27;
    return rng_state * 0x2545F4914F6CDD1Dull;
}

static uint32_t below(uint32_t n)
{
    return (uint32_t)(next_random() % n);
}

/* ---- the reference -------------------------------------------------------------------- */

static uint16_t crc_table[256];

static void make_crc_table(void)
{
    for (unsigned byte = 0; byte < 256; byte++) {
        uint16_t r = (uint16_t)(byte << 8);
        for (int k = 0; k < 8; k++) {
            r = (uint16_t)((r & 0x8000u) ? ((unsigned)r << 1) ^ 0x1021u : (unsigned)r << 1);
        }
        crc_table[byte] = r;
    }
}

static uint16_t reference_crc(const uint8_t *p, size_t n)
{
    uint16_t crc = 0xFFFF;
    while (n--) {
        crc = (uint16_t)((crc << 8) ^ crc_table[((crc >> 8) ^ *p++) & 0xFFu]);
    }
    return crc;
}

static bool reference_cobs(const uint8_t *in, size_t n, uint8_t *out, size_t *out_n)
{
    size_t i = 0, w = 0;
    while (i < n) {
        uint8_t code = in[i];
        if (code == 0 || i + code > n) {
            return false;
        }
        memcpy(out + w, in + i + 1, (size_t)code - 1u);
        w += (size_t)code - 1u;
        i += code;
        if (i < n && code != 0xFF) {
            out[w++] = 0;
        }
    }
    *out_n = w;
    return true;
}

static int reference_length(uint8_t type, wire_end_t at)
{
    static const uint8_t to_device[][2] = {{0x01, 2}, {0x02, 23}, {0x03, 5}, {0x04, 0}, {0x05, 0}, {0x06, 0},
                                           {0x07, 0}, {0x08, 53}};
    static const uint8_t to_host[][2] = {{0x81, 30}, {0x82, 23}, {0x83, 32}, {0x84, 10}, {0x85, 55}};
    const uint8_t(*table)[2] = at == WIRE_AT_DEVICE ? to_device : to_host;
    int rows = at == WIRE_AT_DEVICE ? 8 : 5;
    for (int i = 0; i < rows; i++) {
        if (table[i][0] == type) {
            return table[i][1];
        }
    }
    return -1;
}

typedef struct {
    bool have_seq;
    uint16_t last_seq;
    uint32_t lost;
} reference_t;

static wire_result_t reference_judge(reference_t *ref, wire_end_t at, const uint8_t *chunk, size_t n,
                                     uint8_t *raw, size_t *raw_n)
{
    if (n > WIRE_MAX_ENCODED) {
        return WIRE_REJECT_OVERSIZE;
    }
    if (n == 0) {
        return WIRE_REJECT_EMPTY;
    }
    if (!reference_cobs(chunk, n, raw, raw_n)) {
        return WIRE_REJECT_COBS;
    }
    if (*raw_n < 5) {
        return WIRE_REJECT_SHORT;
    }
    size_t body = *raw_n - 2;
    if (reference_crc(raw, body) != (uint16_t)(raw[body] | (raw[body + 1] << 8))) {
        return WIRE_REJECT_CRC;
    }
    int expected = reference_length(raw[0], at);
    if (expected < 0) {
        return WIRE_REJECT_TYPE;
    }
    if ((int)body - 3 != expected) {
        return WIRE_REJECT_LENGTH;
    }
    wire_msg_t m;
    wire_result_t fields = wire_parse(raw, *raw_n, at, &m); /* field ranges: the one shared judgement */
    if (fields != WIRE_OK) {
        return fields == WIRE_REJECT_INVALID ? WIRE_REJECT_INVALID : WIRE_REJECT_REASONS; /* impossible */
    }
    uint16_t seq = (uint16_t)(raw[1] | (raw[2] << 8));
    bool restarts = raw[0] == (at == WIRE_AT_DEVICE ? 0x01 : 0x81);
    if (ref->have_seq && !restarts) {
        uint16_t ahead = (uint16_t)(seq - ref->last_seq);
        if (ahead == 0 || ahead >= 0x8000u) {
            return WIRE_REJECT_STALE;
        }
        ref->lost += ahead - 1u;
    }
    ref->have_seq = true;
    ref->last_seq = seq;
    return WIRE_OK;
}

/* ---- generators ----------------------------------------------------------------------- */

static void random_bytes(uint8_t *bytes, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        bytes[i] = (uint8_t)next_random();
    }
}

static void random_config(wire_config_t *c)
{
    c->telemetry_rate_hz = (uint16_t)(1 + below(100));
    c->enabled_channels = (uint8_t)below(4);
    c->watchdog_ms = (uint16_t)(10 + below(91));
    c->link_loss_release_ms = (uint16_t)(500 + below(59501));
    for (int ch = 0; ch < 2; ch++) {
        c->limits[ch].max_pressure_counts = (uint16_t)(1 + below(4095));
        c->limits[ch].plunger_min_counts = (uint16_t)below(4095);
        c->limits[ch].plunger_max_counts = (uint16_t)(c->limits[ch].plunger_min_counts + 1 + below(4095u - c->limits[ch].plunger_min_counts));
        c->limits[ch].touch_threshold_counts = (uint16_t)(1 + below(4094));
    }
}

/* A valid message of a type that arrives at `at`. */
static void random_message(wire_end_t at, wire_msg_t *m)
{
    memset(m, 0, sizeof *m);
    if (at == WIRE_AT_DEVICE) {
        static const uint8_t types[] = {0x01, 0x02, 0x03, 0x03, 0x03, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08};
        m->type = types[below(sizeof types)];
        if (m->type == WIRE_HELLO) {
            m->u.hello.protocol_version = (uint16_t)(below(4) ? 1 : below(65536));
        } else if (m->type == WIRE_CONFIGURE) {
            random_config(&m->u.config);
        } else if (m->type == WIRE_COMMAND) {
            m->u.command.duty[0] = (int16_t)((int)below(20001) - 10000);
            m->u.command.duty[1] = (int16_t)((int)below(20001) - 10000);
            m->u.command.flags = (uint8_t)below(2);
        } else if (m->type == WIRE_WRITE_FACTORY_CALIBRATION) {
            random_bytes(m->u.factory_write.record, WIRE_FACTORY_RECORD_BYTES);
        }
        return;
    }
    static const uint8_t types[] = {0x81, 0x82, 0x83, 0x83, 0x83, 0x83, 0x84, 0x85};
    m->type = types[below(sizeof types)];
    if (m->type == WIRE_HELLO_REPLY) {
        m->u.hello_reply.protocol_version = (uint16_t)below(3);
        m->u.hello_reply.capabilities = (uint32_t)next_random();
        m->u.hello_reply.device_id = next_random();
        size_t n = 1 + below(16);
        for (size_t i = 0; i < n; i++) {
            m->u.hello_reply.firmware_version[i] = (char)(0x20 + below(95));
        }
    } else if (m->type == WIRE_CONFIGURED) {
        random_config(&m->u.config);
    } else if (m->type == WIRE_TELEMETRY) {
        wire_telemetry_t *t = &m->u.telemetry;
        t->device_time_us = (uint32_t)next_random();
        t->last_command_seq = (uint16_t)below(65536);
        for (int ch = 0; ch < 2; ch++) {
            t->plunger[ch] = (uint16_t)below(4096);
            t->pressure[ch] = (uint16_t)below(4096);
            t->touch[ch] = (uint16_t)below(4096);
            t->applied_duty[ch] = (int16_t)((int)below(20001) - 10000);
        }
        for (int j = 0; j < 3; j++) {
            t->flex[j] = (uint16_t)below(4096);
        }
        t->status = (uint16_t)(below(65536) & WIRE_STATUS_KNOWN);
        t->rx_rejected = (uint16_t)below(65536);
    } else if (m->type == WIRE_FACTORY_CALIBRATION) {
        m->u.factory.stored = (uint8_t)below(2);
        m->u.factory.answer = (uint8_t)below(WIRE_FACTORY_LAST + 1);
        if (m->u.factory.stored) {
            random_bytes(m->u.factory.record, WIRE_FACTORY_RECORD_BYTES);
        }
    } else {
        m->u.fault.code = (uint8_t)(1 + below(WIRE_FAULT_LAST));
        m->u.fault.channel = (uint8_t)(below(3) == 2 ? WIRE_FAULT_NO_CHANNEL : below(2));
        m->u.fault.value = (int32_t)next_random();
        m->u.fault.limit = (int32_t)next_random();
    }
}

typedef struct {
    wire_end_t at;
    uint16_t next_seq;
    uint8_t previous[WIRE_MAX_FRAME]; /* an earlier valid frame, for stale re-sends */
    size_t previous_n;
} sender_t;

static size_t valid_frame(sender_t *s, uint8_t *out)
{
    wire_msg_t m;
    random_message(s->at, &m);
    s->next_seq = (uint16_t)(s->next_seq + (below(20) ? 1 : 1 + below(5)));
    size_t n = wire_encode(&m, s->next_seq, out, WIRE_MAX_FRAME);
    if (below(8) == 0) {
        memcpy(s->previous, out, n);
        s->previous_n = n;
    }
    return n;
}

enum { VALID, BIT_FLIP, BYTE_SET, BYTE_DELETE, BYTE_INSERT, TRUNCATE, JUNK, WRONG_LENGTH, WRONG_TYPE, FIELD,
       STALE, OVERSIZE, EMPTY, SHORT, GLUED, KINDS };
static const char *const kind_names[KINDS] = {
    "valid", "bit-flip", "byte-set", "byte-delete", "byte-insert", "truncate", "junk", "wrong-length",
    "wrong-type", "field", "stale", "oversize", "empty", "short", "glued",
};

static size_t generate(sender_t *s, int kind, uint8_t *out)
{
    uint8_t raw[400];
    size_t n;
    switch (kind) {
    case VALID:
        return valid_frame(s, out);
    case BIT_FLIP:
    case BYTE_SET:
    case BYTE_DELETE:
    case BYTE_INSERT:
    case TRUNCATE: {
        n = valid_frame(s, out) - 1; /* mutate the body, keep the delimiter */
        size_t at = below((uint32_t)n);
        if (kind == BIT_FLIP) {
            for (uint32_t k = 0, flips = 1 + below(3); k < flips; k++) {
                out[below((uint32_t)n)] ^= (uint8_t)(1u << below(8));
            }
        } else if (kind == BYTE_SET) {
            out[at] = (uint8_t)next_random();
        } else if (kind == BYTE_DELETE) {
            memmove(out + at, out + at + 1, n - at - 1);
            n--;
        } else if (kind == BYTE_INSERT) {
            memmove(out + at + 1, out + at, n - at);
            out[at] = (uint8_t)next_random();
            n++;
        } else {
            n = at;
        }
        out[n] = 0;
        return n + 1;
    }
    case JUNK:
        n = below(150);
        for (size_t i = 0; i < n; i++) {
            out[i] = (uint8_t)next_random();
        }
        out[n] = 0;
        return n + 1;
    case WRONG_LENGTH:
    case WRONG_TYPE: {
        wire_msg_t m;
        random_message(s->at, &m);
        int length = wire_payload_length(m.type);
        raw[0] = m.type;
        if (kind == WRONG_TYPE) {
            raw[0] = (uint8_t)(below(2) ? next_random() : (m.type ^ 0x80u)); /* unknown, or the other direction's */
        } else {
            while (length == wire_payload_length(m.type)) {
                length = (int)below(40);
            }
        }
        s->next_seq++;
        raw[1] = (uint8_t)s->next_seq;
        raw[2] = (uint8_t)(s->next_seq >> 8);
        for (int i = 0; i < length; i++) {
            raw[3 + i] = (uint8_t)next_random();
        }
        return sealed_frame(raw, 3u + (size_t)length, out);
    }
    case FIELD: {
        /* A valid message with one payload byte changed and the CRC made right again. */
        uint8_t frame[WIRE_MAX_FRAME];
        wire_msg_t m;
        do {
            random_message(s->at, &m);
        } while (wire_payload_length(m.type) == 0);
        s->next_seq++;
        size_t fn = wire_encode(&m, s->next_seq, frame, sizeof frame);
        cobs_decode(frame, fn - 1, raw, sizeof raw, &n);
        n -= 2;
        raw[3 + below((uint32_t)(n - 3))] = (uint8_t)next_random();
        return sealed_frame(raw, n, out);
    }
    case STALE:
        if (s->previous_n == 0) {
            return valid_frame(s, out);
        }
        memcpy(out, s->previous, s->previous_n);
        return s->previous_n;
    case OVERSIZE:
        n = WIRE_MAX_ENCODED + 1 + below(300);
        for (size_t i = 0; i < n; i++) {
            out[i] = (uint8_t)(1 + below(255));
        }
        out[n] = 0;
        return n + 1;
    case EMPTY:
        out[0] = 0;
        return 1;
    case SHORT:
        n = below(5);
        for (size_t i = 0; i < n; i++) {
            raw[i] = (uint8_t)next_random();
        }
        n = cobs_encode(raw, n, out, 400);
        out[n] = 0;
        return n + 1;
    default: { /* GLUED: two valid frames with the delimiter between them lost */
        n = valid_frame(s, out) - 1;
        return n + valid_frame(s, out + n);
    }
    }
}

int main(int argc, char **argv)
{
    long frames = argc > 1 ? atol(argv[1]) : 1000000;
    rng_state = argc > 2 ? strtoull(argv[2], NULL, 10) * 2654435761ull + 1 : 88172645463325252ull;
    make_crc_table();

    wire_rx_t rx[2];
    reference_t ref[2];
    sender_t senders[2];
    memset(ref, 0, sizeof ref);
    memset(senders, 0, sizeof senders);
    wire_rx_init(&rx[0], WIRE_AT_DEVICE);
    wire_rx_init(&rx[1], WIRE_AT_HOST);
    senders[0].at = WIRE_AT_DEVICE;
    senders[1].at = WIRE_AT_HOST;

    uint32_t expected[WIRE_REJECT_REASONS] = {0};
    uint32_t accepted_by_kind[KINDS] = {0}, made_by_kind[KINDS] = {0};
    uint64_t bytes = 0, chunks = 0;
    uint8_t stream[1024], raw[400];

    for (long i = 0; i < frames; i++) {
        int side = (int)(i & 1);
        int kind = below(3) ? VALID : (int)(1 + below(KINDS - 1));
        size_t n = generate(&senders[side], kind, stream);
        made_by_kind[kind]++;
        bytes += n;
        size_t start = 0;
        for (size_t k = 0; k < n; k++) {
            wire_msg_t got;
            bool accepted = wire_rx_push(&rx[side], stream[k], &got);
            if (rx[side].length > WIRE_MAX_ENCODED) {
                fprintf(stderr, "frame %ld: receiver buffer grew to %zu bytes\n", i, rx[side].length);
                return 1;
            }
            if (stream[k] != 0) {
                if (accepted) {
                    fprintf(stderr, "frame %ld: accepted a message without a delimiter\n", i);
                    return 1;
                }
                continue;
            }
            chunks++;
            size_t raw_n = 0;
            wire_result_t verdict = reference_judge(&ref[side], rx[side].end, stream + start, k - start, raw, &raw_n);
            start = k + 1;
            if (verdict == WIRE_REJECT_REASONS) {
                fprintf(stderr, "frame %ld (%s): wire_parse disagrees with the reference framing\n", i, kind_names[kind]);
                return 1;
            }
            expected[verdict]++;
            if (accepted != (verdict == WIRE_OK)) {
                fprintf(stderr, "frame %ld (%s): receiver %s, reference says %s\n", i, kind_names[kind],
                        accepted ? "accepted" : "rejected", wire_reject_names[verdict]);
                return 1;
            }
            if (accepted) {
                accepted_by_kind[kind]++;
                uint8_t again[WIRE_MAX_FRAME], again_raw[WIRE_MAX_FRAME];
                size_t again_n = wire_encode(&got, got.seq, again, sizeof again), again_raw_n = 0;
                cobs_decode(again, again_n - 1, again_raw, sizeof again_raw, &again_raw_n);
                if (again_raw_n != raw_n || memcmp(again_raw, raw, raw_n) != 0) {
                    fprintf(stderr, "frame %ld (%s): accepted content differs from the frame\n", i, kind_names[kind]);
                    return 1;
                }
            }
        }
    }
    uint32_t accepted = rx[0].accepted + rx[1].accepted, lost = rx[0].lost + rx[1].lost;
    printf("frames %ld bytes %" PRIu64 " delimited %" PRIu64 " accepted %" PRIu32 " lost %" PRIu32 "\n", frames, bytes,
           chunks, accepted, lost);
    printf("rejected:");
    uint64_t rejected = 0;
    for (int r = 1; r < WIRE_REJECT_REASONS; r++) {
        uint32_t counted = rx[0].rejected[r] + rx[1].rejected[r];
        rejected += counted;
        printf(" %s %" PRIu32, wire_reject_names[r], counted);
        if (counted != expected[r]) {
            fprintf(stderr, "\n%s: counted %" PRIu32 ", reference %" PRIu32 "\n", wire_reject_names[r], counted, expected[r]);
            return 1;
        }
    }
    printf("\naccepted by kind:");
    for (int k = 0; k < KINDS; k++) {
        printf(" %s %" PRIu32 "/%" PRIu32, kind_names[k], accepted_by_kind[k], made_by_kind[k]);
    }
    printf("\n");
    if (accepted + rejected != chunks || lost != ref[0].lost + ref[1].lost) {
        fprintf(stderr, "counts do not add up: %" PRIu64 " outcomes for %" PRIu64 " delimiters\n", accepted + rejected, chunks);
        return 1;
    }
    printf("every frame judged alike by the receiver and the reference\n");
    return 0;
}
