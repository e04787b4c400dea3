/* Unit tests of the portable firmware core: CRC, COBS, the wire codec and receiver, the node. */
#include <stdlib.h>
#include <string.h>

#include "../core/cobs.h"
#include "../core/crc16.h"
#include "../core/node.h"
#include "../core/wire.h"
#include "check.h"
#include "sealed_frame.h"

/* ---- helpers ---------------------------------------------------------------------------- */

typedef struct {
    wire_rx_t rx;
    wire_msg_t received[256];
    int count;
} host_t;

static void host_init(host_t *h)
{
    memset(h, 0, sizeof *h);
    wire_rx_init(&h->rx, WIRE_AT_HOST);
}

/* Everything the node queued, decoded as the host would. */
static void host_collect(host_t *h, node_t *n)
{
    uint8_t bytes[NODE_TX_CAPACITY];
    size_t length = node_take_output(n, bytes, sizeof bytes);
    wire_msg_t m;
    for (size_t i = 0; i < length; i++) {
        if (wire_rx_push(&h->rx, bytes[i], &m) && h->count < 256) {
            h->received[h->count++] = m;
        }
    }
}

static int host_faults(const host_t *h, uint8_t code)
{
    int found = 0;
    for (int i = 0; i < h->count; i++) {
        found += h->received[i].type == WIRE_FAULT && h->received[i].u.fault.code == code;
    }
    return found;
}

static const wire_msg_t *host_last(const host_t *h, uint8_t type)
{
    for (int i = h->count - 1; i >= 0; i--) {
        if (h->received[i].type == type) {
            return &h->received[i];
        }
    }
    return NULL;
}

static uint16_t host_seq = 100;

static void deliver(node_t *n, wire_msg_t *m, uint32_t now)
{
    uint8_t frame[WIRE_MAX_FRAME];
    size_t length = wire_encode(m, host_seq++, frame, sizeof frame);
    CHECK(length > 0);
    node_receive(n, frame, length, now);
}

static void send_hello(node_t *n, uint16_t version, uint32_t now)
{
    wire_msg_t m = {.type = WIRE_HELLO};
    m.u.hello.protocol_version = version;
    deliver(n, &m, now);
}

static void send_command(node_t *n, int16_t proximal, int16_t distal, uint8_t flags, uint32_t now)
{
    wire_msg_t m = {.type = WIRE_COMMAND};
    m.u.command.duty[0] = proximal;
    m.u.command.duty[1] = distal;
    m.u.command.flags = flags;
    deliver(n, &m, now);
}

static void send_empty(node_t *n, uint8_t type, uint32_t now)
{
    wire_msg_t m = {.type = type};
    deliver(n, &m, now);
}

static void send_config(node_t *n, const wire_config_t *config, uint32_t now)
{
    wire_msg_t m = {.type = WIRE_CONFIGURE};
    m.u.config = *config;
    deliver(n, &m, now);
}

static node_inputs_t healthy_inputs(void)
{
    node_inputs_t in = {
        .plunger = {1000, 1000}, .pressure = {150, 150}, .touch = {300, 300}, .flex = {1500, 1500, 1500},
        .estop_button = false,
    };
    return in;
}

#define TEST_DEVICE_ID 0x0123456789ABCDEFull

static void open_with_storage(node_t *n, host_t *h, const node_storage_t *storage)
{
    node_init(n, "1.0.0-test", TEST_DEVICE_ID, WIRE_CAP_TWO_CHANNELS, storage);
    host_init(h);
    send_hello(n, WIRE_PROTOCOL_VERSION, 0);
    host_collect(h, n);
}

static void fresh_session(node_t *n, host_t *h)
{
    open_with_storage(n, h, NULL);
}

/* Storage in RAM, as the LPC1768's flash sector would keep it. */
typedef struct {
    bool kept;
    bool failing;
    int writes;
    uint8_t record[WIRE_FACTORY_RECORD_BYTES];
} memory_t;

static bool memory_read(void *context, uint8_t record[WIRE_FACTORY_RECORD_BYTES])
{
    memory_t *m = context;
    if (m->kept) {
        memcpy(record, m->record, WIRE_FACTORY_RECORD_BYTES);
    }
    return m->kept;
}

static bool memory_write(void *context, const uint8_t record[WIRE_FACTORY_RECORD_BYTES])
{
    memory_t *m = context;
    m->writes++;
    if (m->failing) {
        return false;
    }
    memcpy(m->record, record, WIRE_FACTORY_RECORD_BYTES);
    m->kept = true;
    return true;
}

/* A record of format 1 with filler `fill`, its CRC sealed over `device_id`. */
static void sealed_record(uint8_t record[WIRE_FACTORY_RECORD_BYTES], uint8_t fill, uint64_t device_id)
{
    memset(record, fill, WIRE_FACTORY_RECORD_BYTES);
    record[0] = WIRE_FACTORY_RECORD_FORMAT;
    uint16_t crc = wire_factory_record_crc(device_id, record);
    record[WIRE_FACTORY_RECORD_BYTES - 2] = (uint8_t)crc;
    record[WIRE_FACTORY_RECORD_BYTES - 1] = (uint8_t)(crc >> 8);
}

/* ---- CRC and COBS ----------------------------------------------------------------------- */

static void test_crc_check_value(void)
{
    CHECK_EQ(crc16_ccitt_false((const uint8_t *)"123456789", 9), 0x29B1);
    CHECK_EQ(crc16_ccitt_false(NULL, 0), 0xFFFF);
}

static void cobs_vector(const uint8_t *raw, size_t raw_length, const uint8_t *encoded, size_t encoded_length)
{
    uint8_t out[600];
    size_t length = cobs_encode(raw, raw_length, out, sizeof out);
    CHECK_EQ(length, encoded_length);
    CHECK(memcmp(out, encoded, encoded_length) == 0);
    size_t decoded_length = 0;
    CHECK(cobs_decode(encoded, encoded_length, out, sizeof out, &decoded_length));
    CHECK_EQ(decoded_length, raw_length);
    CHECK(memcmp(out, raw, raw_length) == 0);
}

static void test_cobs_vectors(void)
{
    cobs_vector((const uint8_t *)"\x00", 1, (const uint8_t *)"\x01\x01", 2);
    cobs_vector((const uint8_t *)"\x00\x00", 2, (const uint8_t *)"\x01\x01\x01", 3);
    cobs_vector((const uint8_t *)"\x11\x22\x00\x33", 4, (const uint8_t *)"\x03\x11\x22\x02\x33", 5);
    cobs_vector((const uint8_t *)"\x11\x00\x00\x00", 4, (const uint8_t *)"\x02\x11\x01\x01\x01", 5);
    cobs_vector((const uint8_t *)"", 0, (const uint8_t *)"\x01", 1);
    uint8_t run[255], encoded[257];
    for (int i = 0; i < 255; i++) {
        run[i] = (uint8_t)(i + 1);
    }
    encoded[0] = 0xFF;
    memcpy(encoded + 1, run, 254);
    cobs_vector(run, 254, encoded, 255); /* a full block and nothing after it */
    encoded[255] = 0x02;
    encoded[256] = 0xFF;
    cobs_vector(run, 255, encoded, 257);
}

static void test_cobs_rejects_bad_encodings(void)
{
    uint8_t out[64];
    size_t length;
    CHECK(!cobs_decode((const uint8_t *)"\x05\x11\x22", 3, out, sizeof out, &length)); /* runs past the end */
    CHECK(!cobs_decode((const uint8_t *)"\x03\x11\x00", 3, out, sizeof out, &length)); /* a zero inside */
    CHECK(!cobs_decode((const uint8_t *)"\x00", 1, out, sizeof out, &length));
    CHECK(!cobs_decode((const uint8_t *)"\x03\x11\x22", 3, out, 1, &length)); /* does not fit */
    uint8_t small[3];
    CHECK_EQ(cobs_encode((const uint8_t *)"\x11\x22\x33", 3, small, sizeof small), 0);
}

/* ---- codec ------------------------------------------------------------------------------ */

static wire_config_t sample_config(void)
{
    wire_config_t c = node_default_config();
    c.telemetry_rate_hz = 50;
    c.watchdog_ms = 80;
    c.limits[1].max_pressure_counts = 700;
    return c;
}

static void roundtrip(const wire_msg_t *m, wire_end_t at)
{
    uint8_t frame[WIRE_MAX_FRAME];
    size_t length = wire_encode(m, 0xBEEF, frame, sizeof frame);
    CHECK(length > 0 && length <= WIRE_MAX_FRAME);
    CHECK_EQ(frame[length - 1], 0);
    for (size_t i = 0; i + 1 < length; i++) {
        CHECK(frame[i] != 0);
    }
    wire_rx_t rx;
    wire_rx_init(&rx, at);
    wire_msg_t out;
    bool got = false;
    for (size_t i = 0; i < length; i++) {
        got = wire_rx_push(&rx, frame[i], &out);
    }
    CHECK(got);
    CHECK_EQ(out.seq, 0xBEEF);
    uint8_t again[WIRE_MAX_FRAME];
    CHECK_EQ(wire_encode(&out, out.seq, again, sizeof again), length);
    CHECK(memcmp(frame, again, length) == 0);
}

static void test_every_message_round_trips(void)
{
    wire_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = WIRE_HELLO;
    m.u.hello.protocol_version = 1;
    roundtrip(&m, WIRE_AT_DEVICE);
    m.type = WIRE_CONFIGURE;
    m.u.config = sample_config();
    roundtrip(&m, WIRE_AT_DEVICE);
    memset(&m, 0, sizeof m);
    m.type = WIRE_COMMAND;
    m.u.command.duty[0] = -10000;
    m.u.command.duty[1] = 10000;
    m.u.command.flags = WIRE_COMMAND_BRAKE;
    roundtrip(&m, WIRE_AT_DEVICE);
    uint8_t empty_types[] = {WIRE_HEARTBEAT, WIRE_RELEASE, WIRE_EMERGENCY_STOP};
    for (int i = 0; i < 3; i++) {
        memset(&m, 0, sizeof m);
        m.type = empty_types[i];
        roundtrip(&m, WIRE_AT_DEVICE);
    }
    memset(&m, 0, sizeof m);
    m.type = WIRE_HELLO_REPLY;
    m.u.hello_reply.protocol_version = 1;
    m.u.hello_reply.capabilities = 0x9F;
    m.u.hello_reply.device_id = 0xFEDCBA9876543210ull;
    strcpy(m.u.hello_reply.firmware_version, "1.0.0-sixteen-ch");
    roundtrip(&m, WIRE_AT_HOST);
    m.type = WIRE_CONFIGURED;
    m.u.config = sample_config();
    roundtrip(&m, WIRE_AT_HOST);
    memset(&m, 0, sizeof m);
    m.type = WIRE_TELEMETRY;
    m.u.telemetry.device_time_us = 0xFFFFFFF0u;
    m.u.telemetry.plunger[1] = 4095;
    m.u.telemetry.flex[2] = 17;
    m.u.telemetry.status = WIRE_STATUS_KNOWN;
    m.u.telemetry.applied_duty[0] = -7500;
    m.u.telemetry.rx_rejected = 65535;
    roundtrip(&m, WIRE_AT_HOST);
    memset(&m, 0, sizeof m);
    m.type = WIRE_FAULT;
    m.u.fault.code = WIRE_FAULT_PRESSURE_LIMIT;
    m.u.fault.channel = 1;
    m.u.fault.value = -5;
    m.u.fault.limit = 2147483647;
    roundtrip(&m, WIRE_AT_HOST);
}

static void test_the_factory_messages_round_trip(void)
{
    wire_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = WIRE_READ_FACTORY_CALIBRATION;
    roundtrip(&m, WIRE_AT_DEVICE);
    m.type = WIRE_WRITE_FACTORY_CALIBRATION;
    sealed_record(m.u.factory_write.record, 0xA5, TEST_DEVICE_ID);
    roundtrip(&m, WIRE_AT_DEVICE);
    memset(&m, 0, sizeof m);
    m.type = WIRE_FACTORY_CALIBRATION;
    roundtrip(&m, WIRE_AT_HOST); /* none kept: all zeros */
    m.u.factory.stored = 1;
    m.u.factory.answer = WIRE_FACTORY_STORAGE_FAILED;
    memset(m.u.factory.record, 0xFF, sizeof m.u.factory.record); /* the largest frame: 62 bytes on the line */
    uint8_t frame[WIRE_MAX_FRAME];
    CHECK_EQ(wire_encode(&m, 1, frame, sizeof frame), WIRE_MAX_FRAME);
    roundtrip(&m, WIRE_AT_HOST);
}

static void test_a_factory_record_is_sealed_for_one_device(void)
{
    uint8_t record[WIRE_FACTORY_RECORD_BYTES];
    sealed_record(record, 0x11, TEST_DEVICE_ID);
    CHECK(wire_factory_record_sealed(TEST_DEVICE_ID, record));
    CHECK(!wire_factory_record_sealed(TEST_DEVICE_ID ^ 1u, record)); /* copied onto another board */
    record[20] ^= 0x04;
    CHECK(!wire_factory_record_sealed(TEST_DEVICE_ID, record));
    sealed_record(record, 0x11, TEST_DEVICE_ID);
    record[0] = 2; /* a format this firmware does not know, even with a matching CRC */
    uint16_t crc = wire_factory_record_crc(TEST_DEVICE_ID, record);
    record[WIRE_FACTORY_RECORD_BYTES - 2] = (uint8_t)crc;
    record[WIRE_FACTORY_RECORD_BYTES - 1] = (uint8_t)(crc >> 8);
    CHECK(!wire_factory_record_sealed(TEST_DEVICE_ID, record));
}

static void test_encoder_refuses_invalid_messages(void)
{
    uint8_t frame[WIRE_MAX_FRAME];
    wire_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = WIRE_COMMAND;
    m.u.command.duty[0] = 10001;
    CHECK_EQ(wire_encode(&m, 1, frame, sizeof frame), 0);
    m.u.command.duty[0] = 0;
    m.u.command.flags = 0x02;
    CHECK_EQ(wire_encode(&m, 1, frame, sizeof frame), 0);
    m.type = 0x42;
    CHECK_EQ(wire_encode(&m, 1, frame, sizeof frame), 0);
    memset(&m, 0, sizeof m);
    m.type = WIRE_CONFIGURE;
    m.u.config = sample_config();
    m.u.config.limits[0].plunger_min_counts = m.u.config.limits[0].plunger_max_counts;
    CHECK_EQ(wire_encode(&m, 1, frame, sizeof frame), 0);
    m.u.config = sample_config();
    m.u.config.watchdog_ms = 101;
    CHECK_EQ(wire_encode(&m, 1, frame, sizeof frame), 0);
    memset(&m, 0, sizeof m);
    m.type = WIRE_HELLO_REPLY;
    strcpy(m.u.hello_reply.firmware_version, "bad\tversion");
    CHECK_EQ(wire_encode(&m, 1, frame, sizeof frame), 0);
    memset(&m, 0, sizeof m);
    m.type = WIRE_FACTORY_CALIBRATION;
    m.u.factory.record[3] = 1; /* "none kept" with bytes in the record */
    CHECK_EQ(wire_encode(&m, 1, frame, sizeof frame), 0);
    m.u.factory.stored = 2;
    CHECK_EQ(wire_encode(&m, 1, frame, sizeof frame), 0);
    m.u.factory.stored = 1;
    m.u.factory.answer = WIRE_FACTORY_LAST + 1;
    CHECK_EQ(wire_encode(&m, 1, frame, sizeof frame), 0);
}

static void push_all(wire_rx_t *rx, const uint8_t *bytes, size_t length, int *accepted)
{
    wire_msg_t m;
    for (size_t i = 0; i < length; i++) {
        *accepted += wire_rx_push(rx, bytes[i], &m);
    }
}

static void test_receiver_counts_every_reject_reason(void)
{
    wire_rx_t rx;
    wire_rx_init(&rx, WIRE_AT_DEVICE);
    int accepted = 0;
    uint8_t frame[128];

    push_all(&rx, (const uint8_t *)"\x00", 1, &accepted);
    CHECK_EQ(rx.rejected[WIRE_REJECT_EMPTY], 1);

    push_all(&rx, (const uint8_t *)"\x05\x11\x00", 3, &accepted);
    CHECK_EQ(rx.rejected[WIRE_REJECT_COBS], 1);

    size_t n = sealed_frame((const uint8_t *)"\x03\x01", 2, frame); /* 4 bytes decoded */
    push_all(&rx, frame, n, &accepted);
    CHECK_EQ(rx.rejected[WIRE_REJECT_SHORT], 1);

    n = sealed_frame((const uint8_t *)"\x04\x01\x00", 3, frame); /* HEARTBEAT seq 1 */
    frame[2] ^= 0x40;                                          /* corrupt the CRC */
    push_all(&rx, frame, n, &accepted);
    CHECK_EQ(rx.rejected[WIRE_REJECT_CRC], 1);

    n = sealed_frame((const uint8_t *)"\x42\x01\x00", 3, frame); /* unknown type */
    push_all(&rx, frame, n, &accepted);
    n = sealed_frame((const uint8_t *)"\x83\x01\x00", 3, frame); /* TELEMETRY: the device never receives it */
    push_all(&rx, frame, n, &accepted);
    CHECK_EQ(rx.rejected[WIRE_REJECT_TYPE], 2);

    n = sealed_frame((const uint8_t *)"\x04\x01\x00\x99", 4, frame); /* HEARTBEAT with a payload byte */
    push_all(&rx, frame, n, &accepted);
    CHECK_EQ(rx.rejected[WIRE_REJECT_LENGTH], 1);

    n = sealed_frame((const uint8_t *)"\x03\x01\x00\x11\x27\x00\x00\x00", 8, frame); /* duty 10001 */
    push_all(&rx, frame, n, &accepted);
    CHECK_EQ(rx.rejected[WIRE_REJECT_INVALID], 1);

    uint8_t junk[1000];
    memset(junk, 0x55, sizeof junk);
    push_all(&rx, junk, sizeof junk, &accepted);
    CHECK(rx.length <= WIRE_MAX_ENCODED);
    push_all(&rx, (const uint8_t *)"\x00", 1, &accepted);
    CHECK_EQ(rx.rejected[WIRE_REJECT_OVERSIZE], 1);
    CHECK_EQ(accepted, 0);

    n = sealed_frame((const uint8_t *)"\x04\x0A\x00", 3, frame); /* HEARTBEAT seq 10: accepted */
    push_all(&rx, frame, n, &accepted);
    push_all(&rx, frame, n, &accepted); /* the same again: stale */
    CHECK_EQ(rx.rejected[WIRE_REJECT_STALE], 1);
    n = sealed_frame((const uint8_t *)"\x04\x0D\x00", 3, frame); /* seq 13: two lost, accepted */
    push_all(&rx, frame, n, &accepted);
    CHECK_EQ(rx.lost, 2);
    n = sealed_frame((const uint8_t *)"\x01\x05\x00\x01\x00", 5, frame); /* HELLO seq 5 restarts the sequence */
    push_all(&rx, frame, n, &accepted);
    n = sealed_frame((const uint8_t *)"\x04\x06\x00", 3, frame);
    push_all(&rx, frame, n, &accepted);
    CHECK_EQ(accepted, 4);
    CHECK_EQ(rx.accepted, 4);
    CHECK_EQ(wire_rx_rejected_total(&rx), 10);
}

static void test_sequence_wraps(void)
{
    wire_rx_t rx;
    wire_rx_init(&rx, WIRE_AT_DEVICE);
    int accepted = 0;
    uint8_t frame[32];
    size_t n = sealed_frame((const uint8_t *)"\x04\xFF\xFF", 3, frame);
    push_all(&rx, frame, n, &accepted);
    n = sealed_frame((const uint8_t *)"\x04\x00\x00", 3, frame); /* 0xFFFF -> 0 is the next */
    push_all(&rx, frame, n, &accepted);
    CHECK_EQ(accepted, 2);
    CHECK_EQ(rx.lost, 0);
}

/* ---- node ------------------------------------------------------------------------------- */

static void test_nothing_moves_before_a_handshake(void)
{
    node_t n;
    host_t h;
    node_init(&n, "1.0.0-test", 7, 0, NULL);
    host_init(&h);
    send_command(&n, 5000, 5000, 0, 0);
    node_inputs_t in = healthy_inputs();
    node_outputs_t out;
    node_tick(&n, 1000, 1000, &in, &out);
    CHECK_EQ(out.duty[0], 0);
    CHECK(!out.enable[0]);
    host_collect(&h, &n);
    CHECK_EQ(h.count, 0); /* no telemetry without a session */
}

static void test_hello_replies_and_opens_a_session(void)
{
    node_t n;
    host_t h;
    fresh_session(&n, &h);
    const wire_msg_t *reply = host_last(&h, WIRE_HELLO_REPLY);
    CHECK(reply != NULL);
    if (reply) {
        CHECK_EQ(reply->u.hello_reply.protocol_version, WIRE_PROTOCOL_VERSION);
        CHECK(strcmp(reply->u.hello_reply.firmware_version, "1.0.0-test") == 0);
        CHECK(reply->u.hello_reply.device_id == 0x0123456789ABCDEFull);
    }
    node_inputs_t in = healthy_inputs();
    node_outputs_t out;
    node_tick(&n, 1000, 1000, &in, &out);
    host_collect(&h, &n);
    const wire_msg_t *t = host_last(&h, WIRE_TELEMETRY);
    CHECK(t != NULL);
    if (t) {
        CHECK(t->u.telemetry.status & WIRE_STATUS_SESSION);
        CHECK(t->u.telemetry.status & WIRE_STATUS_WATCHDOG); /* no command yet */
        CHECK_EQ(t->u.telemetry.plunger[0], 1000);
    }
}

static void test_wrong_protocol_version_gets_a_reply_but_no_session(void)
{
    node_t n;
    host_t h;
    node_init(&n, "1.0.0-test", 7, 0, NULL);
    host_init(&h);
    send_hello(&n, 2, 0);
    send_command(&n, 5000, 0, 0, 10);
    node_inputs_t in = healthy_inputs();
    node_outputs_t out;
    node_tick(&n, 1000, 1000, &in, &out);
    host_collect(&h, &n);
    CHECK(host_last(&h, WIRE_HELLO_REPLY) != NULL);
    CHECK(host_last(&h, WIRE_TELEMETRY) == NULL);
    CHECK_EQ(out.duty[0], 0);
}

static void test_watchdog_stops_the_motors_within_its_timeout(void)
{
    node_t n;
    host_t h;
    fresh_session(&n, &h);
    node_inputs_t in = healthy_inputs();
    node_outputs_t out;
    send_command(&n, 4000, -3000, 0, 0);
    uint32_t stopped_at = 0;
    for (uint32_t t = 0; t <= 200000; t += 1000) {
        node_tick(&n, t, 1000, &in, &out);
        if (t < 99000) {
            CHECK_EQ(out.duty[0], 4000);
            CHECK_EQ(out.duty[1], -3000);
        }
        if (out.duty[0] == 0 && stopped_at == 0) {
            stopped_at = t;
        }
    }
    /* Decided at 99 ms for [99, 100) ms: still running; decided at 100 ms: off. */
    CHECK_EQ(stopped_at, 100000);
    host_collect(&h, &n);
    CHECK_EQ(host_faults(&h, WIRE_FAULT_WATCHDOG), 1);
    send_command(&n, 2000, 0, 0, 200500); /* the host is back: motors follow again */
    node_tick(&n, 201000, 1000, &in, &out);
    CHECK_EQ(out.duty[0], 2000);
}

static void test_watchdog_with_a_long_tick(void)
{
    node_t n;
    host_t h;
    fresh_session(&n, &h);
    node_inputs_t in = healthy_inputs();
    node_outputs_t out;
    send_command(&n, 4000, 0, 0, 5000); /* between two 10 ms ticks */
    node_tick(&n, 90000, 10000, &in, &out);
    CHECK_EQ(out.duty[0], 4000); /* holds until 100 ms, the command came at 5 ms */
    node_tick(&n, 100000, 10000, &in, &out);
    CHECK_EQ(out.duty[0], 0); /* would hold until 110 ms: past 105 ms */
}

static void test_watchdog_across_the_clock_wrap(void)
{
    node_t n;
    host_t h;
    fresh_session(&n, &h);
    node_inputs_t in = healthy_inputs();
    node_outputs_t out;
    uint32_t start = 0xFFFF0000u; /* 65 ms before the 32-bit microsecond clock wraps */
    send_command(&n, 4000, 0, 0, start);
    node_tick(&n, start + 99000u, 1000, &in, &out);
    CHECK_EQ(out.duty[0], 4000);
    node_tick(&n, start + 100000u, 1000, &in, &out);
    CHECK_EQ(out.duty[0], 0);
    node_tick(&n, start + 200000u, 1000, &in, &out);
    CHECK_EQ(out.duty[0], 0);
}

static void test_pressure_limit_blocks_only_forward_motion(void)
{
    node_t n;
    host_t h;
    fresh_session(&n, &h);
    node_inputs_t in = healthy_inputs();
    node_outputs_t out;
    in.pressure[1] = NODE_FW_MAX_PRESSURE_COUNTS;
    send_command(&n, 5000, 5000, 0, 0);
    node_tick(&n, 1000, 1000, &in, &out);
    CHECK_EQ(out.duty[0], 5000);
    CHECK_EQ(out.duty[1], 0);
    send_command(&n, 5000, -5000, 0, 1500);
    node_tick(&n, 2000, 1000, &in, &out);
    CHECK_EQ(out.duty[1], -5000);
    host_collect(&h, &n);
    CHECK_EQ(host_faults(&h, WIRE_FAULT_PRESSURE_LIMIT), 1); /* once, on entering */
    const wire_msg_t *t = host_last(&h, WIRE_TELEMETRY);
    CHECK(t && (t->u.telemetry.status & WIRE_STATUS_PRESSURE_LIMIT_DISTAL));
    CHECK(t && !(t->u.telemetry.status & WIRE_STATUS_PRESSURE_LIMIT_PROXIMAL));
}

static void test_end_stops_hold_whatever_the_host_says(void)
{
    node_t n;
    host_t h;
    fresh_session(&n, &h);
    node_inputs_t in = healthy_inputs();
    node_outputs_t out;
    in.plunger[0] = NODE_FW_PLUNGER_MAX_COUNTS;
    in.plunger[1] = NODE_FW_PLUNGER_MIN_COUNTS;
    send_command(&n, 10000, -10000, 0, 0);
    node_tick(&n, 1000, 1000, &in, &out);
    CHECK_EQ(out.duty[0], 0);
    CHECK_EQ(out.duty[1], 0);
    send_command(&n, -10000, 10000, 0, 1500);
    node_tick(&n, 2000, 1000, &in, &out);
    CHECK_EQ(out.duty[0], -10000);
    CHECK_EQ(out.duty[1], 10000);
    host_collect(&h, &n);
    CHECK_EQ(host_faults(&h, WIRE_FAULT_END_STOP), 2);
}

static void test_configure_tightens_but_never_loosens(void)
{
    node_t n;
    host_t h;
    fresh_session(&n, &h);
    wire_config_t c = node_default_config();
    c.limits[0].max_pressure_counts = 4000; /* looser than the firmware allows */
    c.limits[0].plunger_min_counts = 0;
    c.limits[1].max_pressure_counts = 500; /* tighter */
    c.limits[1].plunger_max_counts = 2000;
    send_config(&n, &c, 0);
    host_collect(&h, &n);
    const wire_msg_t *applied = host_last(&h, WIRE_CONFIGURED);
    CHECK(applied != NULL);
    if (applied) {
        CHECK_EQ(applied->u.config.limits[0].max_pressure_counts, NODE_FW_MAX_PRESSURE_COUNTS);
        CHECK_EQ(applied->u.config.limits[0].plunger_min_counts, NODE_FW_PLUNGER_MIN_COUNTS);
        CHECK_EQ(applied->u.config.limits[1].max_pressure_counts, 500);
        CHECK_EQ(applied->u.config.limits[1].plunger_max_counts, 2000);
    }
    node_inputs_t in = healthy_inputs();
    node_outputs_t out;
    in.pressure[1] = 500;
    send_command(&n, 3000, 3000, 0, 0);
    node_tick(&n, 1000, 1000, &in, &out);
    CHECK_EQ(out.duty[1], 0);
}

static void test_configure_outside_the_firmware_end_stops_is_refused(void)
{
    node_t n;
    host_t h;
    fresh_session(&n, &h);
    wire_config_t c = node_default_config();
    c.watchdog_ms = 50;
    c.limits[1].plunger_min_counts = 4000; /* both above the firmware's 3995 */
    c.limits[1].plunger_max_counts = 4090;
    send_config(&n, &c, 0);
    host_collect(&h, &n);
    CHECK(host_last(&h, WIRE_CONFIGURED) == NULL);
    CHECK_EQ(host_faults(&h, WIRE_FAULT_CONFIG_REFUSED), 1);
    CHECK_EQ(n.config.watchdog_ms, NODE_FW_WATCHDOG_MS); /* nothing of it applied */
}

static void test_sensor_faults_stop_the_channel(void)
{
    node_t n;
    host_t h;
    fresh_session(&n, &h);
    node_inputs_t in = healthy_inputs();
    node_outputs_t out;
    in.plunger[0] = 3; /* wire broken to ground */
    in.pressure[1] = 4095;
    send_command(&n, -3000, -3000, 0, 0);
    node_tick(&n, 1000, 1000, &in, &out);
    CHECK_EQ(out.duty[0], 0);
    CHECK_EQ(out.duty[1], 0);
    host_collect(&h, &n);
    CHECK_EQ(host_faults(&h, WIRE_FAULT_PLUNGER_SENSOR), 1);
    CHECK_EQ(host_faults(&h, WIRE_FAULT_PRESSURE_SENSOR), 1);
}

static void test_disabled_channel_never_moves(void)
{
    node_t n;
    host_t h;
    fresh_session(&n, &h);
    wire_config_t c = node_default_config();
    c.enabled_channels = 1;
    send_config(&n, &c, 0);
    node_inputs_t in = healthy_inputs();
    node_outputs_t out;
    send_command(&n, 3000, 3000, WIRE_COMMAND_BRAKE, 0);
    node_tick(&n, 1000, 1000, &in, &out);
    CHECK_EQ(out.duty[0], 3000);
    CHECK_EQ(out.duty[1], 0);
    CHECK(!out.enable[1]);
}

static void test_brake_keeps_an_idle_driver_enabled(void)
{
    node_t n;
    host_t h;
    fresh_session(&n, &h);
    node_inputs_t in = healthy_inputs();
    node_outputs_t out;
    send_command(&n, 0, 0, WIRE_COMMAND_BRAKE, 0);
    node_tick(&n, 1000, 1000, &in, &out);
    CHECK(out.enable[0] && out.enable[1]);
    send_command(&n, 0, 2000, 0, 1500);
    node_tick(&n, 2000, 1000, &in, &out);
    CHECK(!out.enable[0] && out.enable[1]);
}

static void test_release_retracts_to_the_touch_point_and_ignores_commands(void)
{
    node_t n;
    host_t h;
    fresh_session(&n, &h);
    node_inputs_t in = healthy_inputs();
    node_outputs_t out;
    in.touch[0] = in.touch[1] = 300; /* loaded */
    send_empty(&n, WIRE_RELEASE, 0);
    send_command(&n, 9000, 9000, 0, 100);
    node_tick(&n, 1000, 1000, &in, &out);
    CHECK_EQ(out.duty[0], -NODE_RELEASE_DUTY);
    CHECK_EQ(out.duty[1], -NODE_RELEASE_DUTY);
    in.touch[0] = NODE_DEFAULT_TOUCH_THRESHOLD; /* proximal reached its touch point */
    node_tick(&n, 2000, 1000, &in, &out);
    CHECK_EQ(out.duty[0], 0);
    CHECK_EQ(out.duty[1], -NODE_RELEASE_DUTY);
    in.touch[1] = 3000;
    node_tick(&n, 3000, 1000, &in, &out);
    CHECK_EQ(out.duty[1], 0);
    node_tick(&n, 4000, 1000, &in, &out); /* the command sent during the release is not carried out */
    CHECK_EQ(out.duty[0], 0);
    CHECK_EQ(out.duty[1], 0);
    node_tick(&n, 11000, 1000, &in, &out); /* the next telemetry, 10 ms after the first */
    host_collect(&h, &n);
    const wire_msg_t *t = host_last(&h, WIRE_TELEMETRY);
    CHECK(t && (t->u.telemetry.status & WIRE_STATUS_RELEASED) && !(t->u.telemetry.status & WIRE_STATUS_RELEASING));
    send_command(&n, 1000, 0, 0, 11500); /* a new command is */
    node_tick(&n, 12000, 1000, &in, &out);
    CHECK_EQ(out.duty[0], 1000);
}

static void test_release_gives_up_after_its_timeout(void)
{
    node_t n;
    host_t h;
    fresh_session(&n, &h);
    node_inputs_t in = healthy_inputs();
    node_outputs_t out;
    send_empty(&n, WIRE_RELEASE, 0);
    for (uint32_t t = 1000; t < NODE_RELEASE_TIMEOUT_MS * 1000u; t += 100000) {
        send_empty(&n, WIRE_HEARTBEAT, t);
        node_tick(&n, t, 1000, &in, &out);
        host_collect(&h, &n);
        CHECK_EQ(out.duty[0], -NODE_RELEASE_DUTY);
    }
    node_tick(&n, NODE_RELEASE_TIMEOUT_MS * 1000u, 1000, &in, &out);
    CHECK_EQ(out.duty[0], 0);
    host_collect(&h, &n);
    CHECK_EQ(host_faults(&h, WIRE_FAULT_RELEASE_TIMEOUT), 1);
    const wire_msg_t *t = host_last(&h, WIRE_TELEMETRY);
    CHECK(t && (t->u.telemetry.status & WIRE_STATUS_RELEASE_TIMEOUT));
}

static void test_emergency_stop_latches_until_a_new_handshake(void)
{
    node_t n;
    host_t h;
    fresh_session(&n, &h);
    node_inputs_t in = healthy_inputs();
    node_outputs_t out;
    send_command(&n, 5000, 5000, WIRE_COMMAND_BRAKE, 0);
    send_empty(&n, WIRE_EMERGENCY_STOP, 10);
    send_command(&n, 5000, 5000, WIRE_COMMAND_BRAKE, 20);
    send_empty(&n, WIRE_RELEASE, 30);
    node_tick(&n, 1000, 1000, &in, &out);
    CHECK_EQ(out.duty[0], 0);
    CHECK(!out.enable[0] && !out.enable[1]);
    host_collect(&h, &n);
    CHECK_EQ(host_faults(&h, WIRE_FAULT_ESTOP), 1);
    send_hello(&n, WIRE_PROTOCOL_VERSION, 1500);
    send_command(&n, 5000, 0, 0, 1600);
    node_tick(&n, 2000, 1000, &in, &out);
    CHECK_EQ(out.duty[0], 5000);
}

static void test_estop_button_wins_over_a_handshake(void)
{
    node_t n;
    host_t h;
    fresh_session(&n, &h);
    node_inputs_t in = healthy_inputs();
    node_outputs_t out;
    in.estop_button = true;
    node_tick(&n, 1000, 1000, &in, &out);
    send_hello(&n, WIRE_PROTOCOL_VERSION, 1500);
    send_command(&n, 5000, 0, 0, 1600);
    node_tick(&n, 2000, 1000, &in, &out);
    CHECK_EQ(out.duty[0], 0);
    in.estop_button = false;
    node_tick(&n, 3000, 1000, &in, &out);
    send_command(&n, 5000, 0, 0, 3100);
    node_tick(&n, 4000, 1000, &in, &out);
    CHECK_EQ(out.duty[0], 0); /* still latched until the next handshake */
    send_hello(&n, WIRE_PROTOCOL_VERSION, 4500);
    send_command(&n, 5000, 0, 0, 4600);
    node_tick(&n, 5000, 1000, &in, &out);
    CHECK_EQ(out.duty[0], 5000);
}

static void test_a_silent_host_gets_a_release(void)
{
    node_t n;
    host_t h;
    fresh_session(&n, &h);
    node_inputs_t in = healthy_inputs();
    node_outputs_t out;
    send_command(&n, 5000, 5000, 0, 0);
    uint32_t release_at = 0;
    for (uint32_t t = 1000; t <= 1500000; t += 1000) {
        node_tick(&n, t, 1000, &in, &out);
        if (out.duty[0] == -NODE_RELEASE_DUTY && release_at == 0) {
            release_at = t;
        }
    }
    CHECK_EQ(release_at, NODE_DEFAULT_LINK_LOSS_RELEASE_MS * 1000u);
    host_collect(&h, &n);
    CHECK_EQ(host_faults(&h, WIRE_FAULT_LINK_LOSS), 1);
    CHECK_EQ(host_faults(&h, WIRE_FAULT_WATCHDOG), 1);
}

static void test_heartbeats_keep_the_link_but_not_the_motors(void)
{
    node_t n;
    host_t h;
    fresh_session(&n, &h);
    node_inputs_t in = healthy_inputs();
    node_outputs_t out;
    send_command(&n, 5000, 5000, 0, 0);
    for (uint32_t t = 1000; t <= 3000000; t += 1000) {
        if (t % 200000 == 0) {
            send_empty(&n, WIRE_HEARTBEAT, t);
        }
        node_tick(&n, t, 1000, &in, &out);
    }
    CHECK_EQ(out.duty[0], 0); /* watchdog */
    host_collect(&h, &n);
    CHECK_EQ(host_faults(&h, WIRE_FAULT_LINK_LOSS), 0);
}

static void test_telemetry_follows_the_configured_rate(void)
{
    node_t n;
    host_t h;
    fresh_session(&n, &h);
    wire_config_t c = node_default_config();
    c.telemetry_rate_hz = 20;
    send_config(&n, &c, 0);
    node_inputs_t in = healthy_inputs();
    node_outputs_t out;
    for (uint32_t t = 0; t < 1000000; t += 1000) {
        send_empty(&n, WIRE_HEARTBEAT, t);
        node_tick(&n, t, 1000, &in, &out);
        host_collect(&h, &n);
    }
    int telemetry = 0;
    for (int i = 0; i < h.count; i++) {
        telemetry += h.received[i].type == WIRE_TELEMETRY;
    }
    CHECK_EQ(telemetry, 20);
    CHECK_EQ(h.rx.lost, 0);
}

static void test_telemetry_keeps_its_rate_when_ticks_are_serviced_late(void)
{
    node_t n;
    host_t h;
    fresh_session(&n, &h);
    node_inputs_t in = healthy_inputs();
    node_outputs_t out;
    /* The 1 ms ticks of main.cpp, each serviced up to 0.4 ms late (the main loop was busy). */
    for (uint32_t k = 0; k < 1000; k++) {
        uint32_t t = k * 1000u + (k * 7919u) % 400u;
        send_empty(&n, WIRE_HEARTBEAT, t);
        node_tick(&n, t, 1000, &in, &out);
        host_collect(&h, &n);
    }
    int telemetry = 0;
    uint32_t first = 0, last = 0;
    for (int i = 0; i < h.count; i++) {
        if (h.received[i].type == WIRE_TELEMETRY) {
            last = h.received[i].u.telemetry.device_time_us;
            first = telemetry++ == 0 ? last : first;
        }
    }
    CHECK_EQ(telemetry, 100); /* 100 Hz over the second: waiting for 10 ms since the last frame gave 92 */
    CHECK(last - first >= 989000u && last - first <= 991000u);
}

static void test_device_counts_what_it_rejects(void)
{
    node_t n;
    host_t h;
    fresh_session(&n, &h);
    node_receive(&n, (const uint8_t *)"\x07\x01\x02\x00\x00", 5, 0);
    node_inputs_t in = healthy_inputs();
    node_outputs_t out;
    node_tick(&n, 1000, 1000, &in, &out);
    host_collect(&h, &n);
    const wire_msg_t *t = host_last(&h, WIRE_TELEMETRY);
    CHECK(t && t->u.telemetry.rx_rejected == 2); /* the bad COBS run, then the empty frame */
}

/* The node's answer to the last factory message, or NULL. */
static const wire_msg_t *factory_answer(host_t *h, node_t *n)
{
    host_collect(h, n);
    return host_last(h, WIRE_FACTORY_CALIBRATION);
}

static void write_record(node_t *n, const uint8_t *record, uint32_t now)
{
    wire_msg_t m = {.type = WIRE_WRITE_FACTORY_CALIBRATION};
    memcpy(m.u.factory_write.record, record, WIRE_FACTORY_RECORD_BYTES);
    deliver(n, &m, now);
}

static void test_the_factory_calibration_is_read_from_storage(void)
{
    node_t n;
    host_t h;
    memory_t memory = {0};
    node_storage_t storage = {memory_read, memory_write, &memory};
    sealed_record(memory.record, 0x42, TEST_DEVICE_ID);
    memory.kept = true;

    node_init(&n, "1.0.0-test", TEST_DEVICE_ID, WIRE_CAP_FACTORY_CALIBRATION, &storage);
    host_init(&h);
    send_empty(&n, WIRE_READ_FACTORY_CALIBRATION, 0);
    CHECK(factory_answer(&h, &n) == NULL); /* no session, no answer */

    send_hello(&n, WIRE_PROTOCOL_VERSION, 10);
    send_empty(&n, WIRE_READ_FACTORY_CALIBRATION, 20);
    const wire_msg_t *a = factory_answer(&h, &n);
    CHECK(a != NULL);
    if (a) {
        CHECK_EQ(a->u.factory.stored, 1);
        CHECK_EQ(a->u.factory.answer, WIRE_FACTORY_READ);
        CHECK(memcmp(a->u.factory.record, memory.record, WIRE_FACTORY_RECORD_BYTES) == 0);
    }

    memory.kept = false; /* a board on which none was ever written */
    send_empty(&n, WIRE_READ_FACTORY_CALIBRATION, 30);
    a = factory_answer(&h, &n);
    CHECK(a && a->u.factory.stored == 0 && a->u.factory.record[0] == 0);

    open_with_storage(&n, &h, NULL); /* no storage at all */
    send_empty(&n, WIRE_READ_FACTORY_CALIBRATION, 40);
    a = factory_answer(&h, &n);
    CHECK(a && a->u.factory.stored == 0);
    CHECK_EQ(memory.writes, 0); /* reading never writes */
}

static void test_a_factory_write_needs_stopped_motors_and_a_record_sealed_for_this_device(void)
{
    node_t n;
    host_t h;
    memory_t memory = {0};
    node_storage_t storage = {memory_read, memory_write, &memory};
    open_with_storage(&n, &h, &storage);
    node_inputs_t in = healthy_inputs();
    node_outputs_t out;
    uint8_t record[WIRE_FACTORY_RECORD_BYTES];
    sealed_record(record, 0x33, TEST_DEVICE_ID);

    send_command(&n, 3000, 0, 0, 1000);
    node_tick(&n, 2000, 1000, &in, &out);
    write_record(&n, record, 2500); /* a command is in force */
    const wire_msg_t *a = factory_answer(&h, &n);
    CHECK(a && a->u.factory.answer == WIRE_FACTORY_REFUSED_MOTORS_ON && a->u.factory.stored == 0);
    CHECK_EQ(memory.writes, 0);

    node_tick(&n, 101000, 1000, &in, &out); /* the watchdog stops the motors */
    CHECK_EQ(out.duty[0], 0);
    uint8_t other[WIRE_FACTORY_RECORD_BYTES];
    sealed_record(other, 0x33, TEST_DEVICE_ID + 1u);
    write_record(&n, other, 102000); /* another board's record */
    a = factory_answer(&h, &n);
    CHECK(a && a->u.factory.answer == WIRE_FACTORY_REFUSED_RECORD);
    CHECK_EQ(memory.writes, 0);

    memory.failing = true;
    write_record(&n, record, 103000);
    a = factory_answer(&h, &n);
    CHECK(a && a->u.factory.answer == WIRE_FACTORY_STORAGE_FAILED && a->u.factory.stored == 0);

    memory.failing = false;
    write_record(&n, record, 104000);
    a = factory_answer(&h, &n);
    CHECK(a && a->u.factory.answer == WIRE_FACTORY_WRITTEN && a->u.factory.stored == 1);
    CHECK(a && memcmp(a->u.factory.record, record, sizeof record) == 0);
    CHECK(memcmp(memory.record, record, sizeof record) == 0);

    in.touch[0] = in.touch[1] = 300;
    send_empty(&n, WIRE_RELEASE, 105000); /* a release moves the plungers */
    sealed_record(other, 0x44, TEST_DEVICE_ID);
    write_record(&n, other, 105500);
    a = factory_answer(&h, &n);
    CHECK(a && a->u.factory.answer == WIRE_FACTORY_REFUSED_MOTORS_ON);
    CHECK(memcmp(memory.record, record, sizeof record) == 0); /* what was kept stays */
}

static void test_the_drive_stage_adds_a_load_aware_friction_boost(void)
{
    CHECK_EQ(node_drive_duty(0, 2000), 0);            /* off stays off */
    CHECK_EQ(node_drive_duty(49, 2000), 0);           /* below the deadband: no kick */
    CHECK_EQ(node_drive_duty(-49, 2000), 0);
    CHECK_EQ(node_drive_duty(1000, 2000), 6300);      /* forward: the full boost */
    CHECK_EQ(node_drive_duty(6000, 0), 10000);        /* capped at full duty */
    CHECK_EQ(node_drive_duty(-1000, 110), -6300);     /* back, unpressured: the full boost */
    /* back at 1110 counts (90 kPa): the pressure is worth 1208 duty units, the boost shrinks */
    CHECK_EQ(node_drive_duty(-1000, 1110), -(1000 + 5300 - 1208));
    CHECK_EQ(node_drive_duty(-1000, 4000), -1601);    /* near full scale the pressure does most of it */
    CHECK_EQ(node_drive_duty(-9000, 110), -10000);
}

int main(void)
{
    test_crc_check_value();
    test_cobs_vectors();
    test_cobs_rejects_bad_encodings();
    test_every_message_round_trips();
    test_the_factory_messages_round_trip();
    test_a_factory_record_is_sealed_for_one_device();
    test_encoder_refuses_invalid_messages();
    test_receiver_counts_every_reject_reason();
    test_sequence_wraps();
    test_nothing_moves_before_a_handshake();
    test_hello_replies_and_opens_a_session();
    test_wrong_protocol_version_gets_a_reply_but_no_session();
    test_watchdog_stops_the_motors_within_its_timeout();
    test_watchdog_with_a_long_tick();
    test_watchdog_across_the_clock_wrap();
    test_pressure_limit_blocks_only_forward_motion();
    test_end_stops_hold_whatever_the_host_says();
    test_configure_tightens_but_never_loosens();
    test_configure_outside_the_firmware_end_stops_is_refused();
    test_sensor_faults_stop_the_channel();
    test_disabled_channel_never_moves();
    test_brake_keeps_an_idle_driver_enabled();
    test_release_retracts_to_the_touch_point_and_ignores_commands();
    test_release_gives_up_after_its_timeout();
    test_emergency_stop_latches_until_a_new_handshake();
    test_estop_button_wins_over_a_handshake();
    test_a_silent_host_gets_a_release();
    test_heartbeats_keep_the_link_but_not_the_motors();
    test_telemetry_follows_the_configured_rate();
    test_telemetry_keeps_its_rate_when_ticks_are_serviced_late();
    test_device_counts_what_it_rejects();
    test_the_drive_stage_adds_a_load_aware_friction_boost();
    test_the_factory_calibration_is_read_from_storage();
    test_a_factory_write_needs_stopped_motors_and_a_record_sealed_for_this_device();
    return check_report("test_core");
}
