#include "wire.h"

#include <string.h>

#include "cobs.h"
#include "crc16.h"

const char *const wire_reject_names[WIRE_REJECT_REASONS] = {
    "ok", "empty", "oversize", "cobs", "short", "crc", "type", "length", "invalid", "stale",
};

static void put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}

static void put_u32(uint8_t *p, uint32_t v)
{
    for (int i = 0; i < 4; i++) {
        p[i] = (uint8_t)(v >> (8 * i));
    }
}

static void put_u64(uint8_t *p, uint64_t v)
{
    for (int i = 0; i < 8; i++) {
        p[i] = (uint8_t)(v >> (8 * i));
    }
}

static uint16_t get_u16(const uint8_t *p)
{
    return (uint16_t)(p[0] | (p[1] << 8));
}

static uint32_t get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

static uint64_t get_u64(const uint8_t *p)
{
    return (uint64_t)get_u32(p) | ((uint64_t)get_u32(p + 4) << 32);
}

int wire_payload_length(uint8_t type)
{
    switch (type) {
    case WIRE_HELLO: return 2;
    case WIRE_CONFIGURE: return 23;
    case WIRE_COMMAND: return 5;
    case WIRE_HEARTBEAT: return 0;
    case WIRE_RELEASE: return 0;
    case WIRE_EMERGENCY_STOP: return 0;
    case WIRE_READ_FACTORY_CALIBRATION: return 0;
    case WIRE_WRITE_FACTORY_CALIBRATION: return (int)WIRE_FACTORY_RECORD_BYTES;
    case WIRE_HELLO_REPLY: return 30;
    case WIRE_CONFIGURED: return 23;
    case WIRE_TELEMETRY: return 32;
    case WIRE_FAULT: return 10;
    case WIRE_FACTORY_CALIBRATION: return 2 + (int)WIRE_FACTORY_RECORD_BYTES;
    default: return -1;
    }
}

static bool duty_ok(int16_t duty)
{
    return duty >= -WIRE_DUTY_SCALE && duty <= WIRE_DUTY_SCALE;
}

static bool config_ok(const wire_config_t *c)
{
    if (c->telemetry_rate_hz < 1 || c->telemetry_rate_hz > 100 || c->enabled_channels > 3 ||
        c->watchdog_ms < 10 || c->watchdog_ms > 100 ||
        c->link_loss_release_ms < 500 || c->link_loss_release_ms > 60000) {
        return false;
    }
    for (unsigned ch = 0; ch < WIRE_CHANNELS; ch++) {
        const wire_channel_limits_t *l = &c->limits[ch];
        if (l->max_pressure_counts < 1 || l->max_pressure_counts > WIRE_ADC_MAX ||
            l->plunger_min_counts >= l->plunger_max_counts || l->plunger_max_counts > WIRE_ADC_MAX ||
            l->touch_threshold_counts < 1 || l->touch_threshold_counts >= WIRE_ADC_MAX) {
            return false;
        }
    }
    return true;
}

static bool firmware_version_ok(const char *text)
{
    /* Printable ASCII, at least one character; the rest of the 16 bytes NUL. */
    size_t n = strlen(text);
    if (n < 1 || n > WIRE_FIRMWARE_VERSION_BYTES) {
        return false;
    }
    for (size_t i = 0; i < n; i++) {
        unsigned char c = (unsigned char)text[i];
        if (c < 0x20 || c > 0x7E) {
            return false;
        }
    }
    return true;
}

static bool padding_ok(const uint8_t *field, size_t size)
{
    /* After the text, only NUL bytes: one spelling per version string. */
    size_t i = 0;
    while (i < size && field[i] != 0) {
        i++;
    }
    for (; i < size; i++) {
        if (field[i] != 0) {
            return false;
        }
    }
    return true;
}

static bool telemetry_ok(const wire_telemetry_t *t)
{
    for (unsigned ch = 0; ch < WIRE_CHANNELS; ch++) {
        if (t->plunger[ch] > WIRE_ADC_MAX || t->pressure[ch] > WIRE_ADC_MAX || t->touch[ch] > WIRE_ADC_MAX ||
            !duty_ok(t->applied_duty[ch])) {
            return false;
        }
    }
    for (unsigned j = 0; j < WIRE_JOINTS; j++) {
        if (t->flex[j] > WIRE_ADC_MAX) {
            return false;
        }
    }
    return (t->status & ~(uint16_t)WIRE_STATUS_KNOWN) == 0;
}

static bool factory_answer_ok(uint8_t stored, uint8_t answer, const uint8_t *record)
{
    if (stored > 1 || answer > WIRE_FACTORY_LAST) {
        return false;
    }
    for (unsigned i = 0; !stored && i < WIRE_FACTORY_RECORD_BYTES; i++) {
        if (record[i] != 0) {
            return false; /* one spelling of "none kept" */
        }
    }
    return true;
}

wire_result_t wire_validate(const wire_msg_t *m)
{
    bool ok = true;
    switch (m->type) {
    case WIRE_HELLO:
    case WIRE_HEARTBEAT:
    case WIRE_RELEASE:
    case WIRE_EMERGENCY_STOP:
    case WIRE_READ_FACTORY_CALIBRATION:
    case WIRE_WRITE_FACTORY_CALIBRATION: /* the record is the host's to judge; the node checks its seal */
        break;
    case WIRE_CONFIGURE:
    case WIRE_CONFIGURED:
        ok = config_ok(&m->u.config);
        break;
    case WIRE_COMMAND:
        ok = duty_ok(m->u.command.duty[0]) && duty_ok(m->u.command.duty[1]) &&
             (m->u.command.flags & ~WIRE_COMMAND_FLAGS_KNOWN) == 0;
        break;
    case WIRE_HELLO_REPLY:
        ok = firmware_version_ok(m->u.hello_reply.firmware_version);
        break;
    case WIRE_TELEMETRY:
        ok = telemetry_ok(&m->u.telemetry);
        break;
    case WIRE_FAULT:
        ok = m->u.fault.code >= 1 && m->u.fault.code <= WIRE_FAULT_LAST &&
             (m->u.fault.channel < WIRE_CHANNELS || m->u.fault.channel == WIRE_FAULT_NO_CHANNEL);
        break;
    case WIRE_FACTORY_CALIBRATION:
        ok = factory_answer_ok(m->u.factory.stored, m->u.factory.answer, m->u.factory.record);
        break;
    default:
        return WIRE_REJECT_TYPE;
    }
    return ok ? WIRE_OK : WIRE_REJECT_INVALID;
}

static void put_config(uint8_t *p, const wire_config_t *c)
{
    put_u16(p, c->telemetry_rate_hz);
    p[2] = c->enabled_channels;
    put_u16(p + 3, c->watchdog_ms);
    put_u16(p + 5, c->link_loss_release_ms);
    for (unsigned ch = 0; ch < WIRE_CHANNELS; ch++) {
        uint8_t *q = p + 7 + 8 * ch;
        put_u16(q, c->limits[ch].max_pressure_counts);
        put_u16(q + 2, c->limits[ch].plunger_min_counts);
        put_u16(q + 4, c->limits[ch].plunger_max_counts);
        put_u16(q + 6, c->limits[ch].touch_threshold_counts);
    }
}

static void get_config(const uint8_t *p, wire_config_t *c)
{
    c->telemetry_rate_hz = get_u16(p);
    c->enabled_channels = p[2];
    c->watchdog_ms = get_u16(p + 3);
    c->link_loss_release_ms = get_u16(p + 5);
    for (unsigned ch = 0; ch < WIRE_CHANNELS; ch++) {
        const uint8_t *q = p + 7 + 8 * ch;
        c->limits[ch].max_pressure_counts = get_u16(q);
        c->limits[ch].plunger_min_counts = get_u16(q + 2);
        c->limits[ch].plunger_max_counts = get_u16(q + 4);
        c->limits[ch].touch_threshold_counts = get_u16(q + 6);
    }
}

static void put_payload(const wire_msg_t *m, uint8_t *p)
{
    switch (m->type) {
    case WIRE_HELLO:
        put_u16(p, m->u.hello.protocol_version);
        break;
    case WIRE_HELLO_REPLY:
        put_u16(p, m->u.hello_reply.protocol_version);
        put_u32(p + 2, m->u.hello_reply.capabilities);
        put_u64(p + 6, m->u.hello_reply.device_id);
        memset(p + 14, 0, WIRE_FIRMWARE_VERSION_BYTES);
        memcpy(p + 14, m->u.hello_reply.firmware_version, strlen(m->u.hello_reply.firmware_version));
        break;
    case WIRE_CONFIGURE:
    case WIRE_CONFIGURED:
        put_config(p, &m->u.config);
        break;
    case WIRE_COMMAND:
        put_u16(p, (uint16_t)m->u.command.duty[0]);
        put_u16(p + 2, (uint16_t)m->u.command.duty[1]);
        p[4] = m->u.command.flags;
        break;
    case WIRE_TELEMETRY: {
        const wire_telemetry_t *t = &m->u.telemetry;
        put_u32(p, t->device_time_us);
        put_u16(p + 4, t->last_command_seq);
        for (unsigned ch = 0; ch < WIRE_CHANNELS; ch++) {
            put_u16(p + 6 + 6 * ch, t->plunger[ch]);
            put_u16(p + 8 + 6 * ch, t->pressure[ch]);
            put_u16(p + 10 + 6 * ch, t->touch[ch]);
        }
        for (unsigned j = 0; j < WIRE_JOINTS; j++) {
            put_u16(p + 18 + 2 * j, t->flex[j]);
        }
        put_u16(p + 24, t->status);
        put_u16(p + 26, (uint16_t)t->applied_duty[0]);
        put_u16(p + 28, (uint16_t)t->applied_duty[1]);
        put_u16(p + 30, t->rx_rejected);
        break;
    }
    case WIRE_FAULT:
        p[0] = m->u.fault.code;
        p[1] = m->u.fault.channel;
        put_u32(p + 2, (uint32_t)m->u.fault.value);
        put_u32(p + 6, (uint32_t)m->u.fault.limit);
        break;
    case WIRE_WRITE_FACTORY_CALIBRATION:
        memcpy(p, m->u.factory_write.record, WIRE_FACTORY_RECORD_BYTES);
        break;
    case WIRE_FACTORY_CALIBRATION:
        p[0] = m->u.factory.stored;
        p[1] = m->u.factory.answer;
        memcpy(p + 2, m->u.factory.record, WIRE_FACTORY_RECORD_BYTES);
        break;
    default: /* HEARTBEAT, RELEASE, EMERGENCY_STOP, READ_FACTORY_CALIBRATION: no payload */
        break;
    }
}

static void get_payload(const uint8_t *p, wire_msg_t *m)
{
    switch (m->type) {
    case WIRE_HELLO:
        m->u.hello.protocol_version = get_u16(p);
        break;
    case WIRE_HELLO_REPLY:
        m->u.hello_reply.protocol_version = get_u16(p);
        m->u.hello_reply.capabilities = get_u32(p + 2);
        m->u.hello_reply.device_id = get_u64(p + 6);
        memcpy(m->u.hello_reply.firmware_version, p + 14, WIRE_FIRMWARE_VERSION_BYTES);
        m->u.hello_reply.firmware_version[WIRE_FIRMWARE_VERSION_BYTES] = '\0';
        break;
    case WIRE_CONFIGURE:
    case WIRE_CONFIGURED:
        get_config(p, &m->u.config);
        break;
    case WIRE_COMMAND:
        m->u.command.duty[0] = (int16_t)get_u16(p);
        m->u.command.duty[1] = (int16_t)get_u16(p + 2);
        m->u.command.flags = p[4];
        break;
    case WIRE_TELEMETRY: {
        wire_telemetry_t *t = &m->u.telemetry;
        t->device_time_us = get_u32(p);
        t->last_command_seq = get_u16(p + 4);
        for (unsigned ch = 0; ch < WIRE_CHANNELS; ch++) {
            t->plunger[ch] = get_u16(p + 6 + 6 * ch);
            t->pressure[ch] = get_u16(p + 8 + 6 * ch);
            t->touch[ch] = get_u16(p + 10 + 6 * ch);
        }
        for (unsigned j = 0; j < WIRE_JOINTS; j++) {
            t->flex[j] = get_u16(p + 18 + 2 * j);
        }
        t->status = get_u16(p + 24);
        t->applied_duty[0] = (int16_t)get_u16(p + 26);
        t->applied_duty[1] = (int16_t)get_u16(p + 28);
        t->rx_rejected = get_u16(p + 30);
        break;
    }
    case WIRE_FAULT:
        m->u.fault.code = p[0];
        m->u.fault.channel = p[1];
        m->u.fault.value = (int32_t)get_u32(p + 2);
        m->u.fault.limit = (int32_t)get_u32(p + 6);
        break;
    case WIRE_WRITE_FACTORY_CALIBRATION:
        memcpy(m->u.factory_write.record, p, WIRE_FACTORY_RECORD_BYTES);
        break;
    case WIRE_FACTORY_CALIBRATION:
        m->u.factory.stored = p[0];
        m->u.factory.answer = p[1];
        memcpy(m->u.factory.record, p + 2, WIRE_FACTORY_RECORD_BYTES);
        break;
    default:
        break;
    }
}

uint16_t wire_factory_record_crc(uint64_t device_id, const uint8_t record[WIRE_FACTORY_RECORD_BYTES])
{
    uint8_t covered[8 + WIRE_FACTORY_RECORD_BYTES - WIRE_CRC_BYTES];
    put_u64(covered, device_id);
    memcpy(covered + 8, record, WIRE_FACTORY_RECORD_BYTES - WIRE_CRC_BYTES);
    return crc16_ccitt_false(covered, sizeof covered);
}

bool wire_factory_record_sealed(uint64_t device_id, const uint8_t record[WIRE_FACTORY_RECORD_BYTES])
{
    return record[0] == WIRE_FACTORY_RECORD_FORMAT &&
           get_u16(record + WIRE_FACTORY_RECORD_BYTES - WIRE_CRC_BYTES) == wire_factory_record_crc(device_id, record);
}

size_t wire_encode(const wire_msg_t *m, uint16_t seq, uint8_t *out, size_t capacity)
{
    int payload = wire_payload_length(m->type);
    if (payload < 0 || wire_validate(m) != WIRE_OK) {
        return 0;
    }
    uint8_t raw[WIRE_MAX_DECODED];
    size_t length = WIRE_HEADER_BYTES + (size_t)payload;
    raw[0] = m->type;
    put_u16(raw + 1, seq);
    put_payload(m, raw + WIRE_HEADER_BYTES);
    put_u16(raw + length, crc16_ccitt_false(raw, length));
    length += WIRE_CRC_BYTES;
    if (capacity < 1) {
        return 0;
    }
    size_t encoded = cobs_encode(raw, length, out, capacity - 1);
    if (encoded == 0) {
        return 0;
    }
    out[encoded] = 0;
    return encoded + 1;
}

static bool sent_by_other_end(wire_end_t end, uint8_t type)
{
    return end == WIRE_AT_DEVICE ? type < 0x80 : type >= 0x80;
}

wire_result_t wire_parse(const uint8_t *frame, size_t length, wire_end_t end, wire_msg_t *out)
{
    if (length < WIRE_HEADER_BYTES + WIRE_CRC_BYTES) {
        return WIRE_REJECT_SHORT;
    }
    size_t body = length - WIRE_CRC_BYTES;
    if (crc16_ccitt_false(frame, body) != get_u16(frame + body)) {
        return WIRE_REJECT_CRC;
    }
    int payload = wire_payload_length(frame[0]);
    if (payload < 0 || !sent_by_other_end(end, frame[0])) {
        return WIRE_REJECT_TYPE;
    }
    if (body - WIRE_HEADER_BYTES != (size_t)payload) {
        return WIRE_REJECT_LENGTH;
    }
    memset(out, 0, sizeof *out);
    out->type = frame[0];
    out->seq = get_u16(frame + 1);
    get_payload(frame + WIRE_HEADER_BYTES, out);
    if (out->type == WIRE_HELLO_REPLY && !padding_ok(frame + WIRE_HEADER_BYTES + 14, WIRE_FIRMWARE_VERSION_BYTES)) {
        return WIRE_REJECT_INVALID;
    }
    return wire_validate(out);
}

void wire_rx_init(wire_rx_t *rx, wire_end_t end)
{
    memset(rx, 0, sizeof *rx);
    rx->end = end;
}

static wire_result_t finish_frame(wire_rx_t *rx, wire_msg_t *out)
{
    if (rx->overflowed) {
        return WIRE_REJECT_OVERSIZE;
    }
    if (rx->length == 0) {
        return WIRE_REJECT_EMPTY;
    }
    uint8_t decoded[WIRE_MAX_ENCODED];
    size_t decoded_length = 0;
    if (!cobs_decode(rx->buffer, rx->length, decoded, sizeof decoded, &decoded_length)) {
        return WIRE_REJECT_COBS;
    }
    wire_result_t result = wire_parse(decoded, decoded_length, rx->end, out);
    if (result != WIRE_OK) {
        return result;
    }
    bool restarts = out->type == (rx->end == WIRE_AT_DEVICE ? WIRE_HELLO : WIRE_HELLO_REPLY);
    if (rx->have_seq && !restarts) {
        uint16_t ahead = (uint16_t)(out->seq - rx->last_seq);
        if (ahead == 0 || ahead >= 0x8000u) {
            return WIRE_REJECT_STALE;
        }
        rx->lost += (uint32_t)ahead - 1u;
    }
    rx->have_seq = true;
    rx->last_seq = out->seq;
    return WIRE_OK;
}

bool wire_rx_push(wire_rx_t *rx, uint8_t byte, wire_msg_t *out)
{
    if (byte != 0) {
        if (rx->length < WIRE_MAX_ENCODED) {
            rx->buffer[rx->length++] = byte;
        } else {
            rx->overflowed = true;
        }
        return false;
    }
    wire_result_t result = finish_frame(rx, out);
    rx->length = 0;
    rx->overflowed = false;
    if (result == WIRE_OK) {
        rx->accepted++;
        return true;
    }
    rx->rejected[result]++;
    return false;
}

uint32_t wire_rx_rejected_total(const wire_rx_t *rx)
{
    uint32_t total = 0;
    for (int r = 1; r < WIRE_REJECT_REASONS; r++) {
        total += rx->rejected[r];
    }
    return total;
}
