/* The firmware codec on the command line, for the host's cross-tests (tests/firmware).
 *
 *   wire_tool decode device|host  < bytes    one line per accepted message, then the counters
 *   wire_tool encode              < lines    each line "TYPE SEQ FIELD..." becomes one frame
 *
 * A message line is the type (decimal), the sequence number and the payload fields in wire
 * order, integers in decimal; the firmware version string and factory records are written in hex. */
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../core/wire.h"

static void print_config(const wire_config_t *c)
{
    printf(" %u %u %u %u", c->telemetry_rate_hz, c->enabled_channels, c->watchdog_ms, c->link_loss_release_ms);
    for (int ch = 0; ch < 2; ch++) {
        const wire_channel_limits_t *l = &c->limits[ch];
        printf(" %u %u %u %u", l->max_pressure_counts, l->plunger_min_counts, l->plunger_max_counts, l->touch_threshold_counts);
    }
}

static void print_hex(const uint8_t *bytes, size_t n)
{
    printf(" ");
    for (size_t i = 0; i < n; i++) {
        printf("%02x", bytes[i]);
    }
}

static void print_message(const wire_msg_t *m)
{
    printf("%u %u", m->type, m->seq);
    switch (m->type) {
    case WIRE_HELLO:
        printf(" %u", m->u.hello.protocol_version);
        break;
    case WIRE_HELLO_REPLY:
        printf(" %u %" PRIu32 " %" PRIu64 " ", m->u.hello_reply.protocol_version, m->u.hello_reply.capabilities,
               m->u.hello_reply.device_id);
        for (const char *c = m->u.hello_reply.firmware_version; *c; c++) {
            printf("%02x", (unsigned char)*c);
        }
        break;
    case WIRE_CONFIGURE:
    case WIRE_CONFIGURED:
        print_config(&m->u.config);
        break;
    case WIRE_COMMAND:
        printf(" %d %d %u", m->u.command.duty[0], m->u.command.duty[1], m->u.command.flags);
        break;
    case WIRE_TELEMETRY: {
        const wire_telemetry_t *t = &m->u.telemetry;
        printf(" %" PRIu32 " %u", t->device_time_us, t->last_command_seq);
        for (int ch = 0; ch < 2; ch++) {
            printf(" %u %u %u", t->plunger[ch], t->pressure[ch], t->touch[ch]);
        }
        printf(" %u %u %u %u %d %d %u", t->flex[0], t->flex[1], t->flex[2], t->status, t->applied_duty[0],
               t->applied_duty[1], t->rx_rejected);
        break;
    }
    case WIRE_FAULT:
        printf(" %u %u %" PRId32 " %" PRId32, m->u.fault.code, m->u.fault.channel, m->u.fault.value, m->u.fault.limit);
        break;
    case WIRE_WRITE_FACTORY_CALIBRATION:
        print_hex(m->u.factory_write.record, WIRE_FACTORY_RECORD_BYTES);
        break;
    case WIRE_FACTORY_CALIBRATION:
        printf(" %u %u", m->u.factory.stored, m->u.factory.answer);
        print_hex(m->u.factory.record, WIRE_FACTORY_RECORD_BYTES);
        break;
    default:
        break;
    }
    printf("\n");
}

static int decode(wire_end_t at)
{
    wire_rx_t rx;
    wire_rx_init(&rx, at);
    wire_msg_t m;
    int c;
    while ((c = getchar()) != EOF) {
        if (wire_rx_push(&rx, (uint8_t)c, &m)) {
            print_message(&m);
        }
    }
    printf("counts accepted %" PRIu32 " lost %" PRIu32, rx.accepted, rx.lost);
    for (int r = 1; r < WIRE_REJECT_REASONS; r++) {
        printf(" %s %" PRIu32, wire_reject_names[r], rx.rejected[r]);
    }
    printf("\n");
    return 0;
}

/* The next whitespace-separated field of the line strtok was started on, as an integer. */
static long long field(void)
{
    const char *token = strtok(NULL, " \n");
    return token ? strtoll(token, NULL, 10) : 0;
}

/* The next field as `n` bytes of hex. */
static void read_hex(uint8_t *bytes, size_t n)
{
    const char *hex = strtok(NULL, " \n");
    for (size_t i = 0; hex && i < n && hex[2 * i] && hex[2 * i + 1]; i++) {
        unsigned byte;
        sscanf(hex + 2 * i, "%2x", &byte);
        bytes[i] = (uint8_t)byte;
    }
}

static void read_config(wire_config_t *c)
{
    c->telemetry_rate_hz = (uint16_t)field();
    c->enabled_channels = (uint8_t)field();
    c->watchdog_ms = (uint16_t)field();
    c->link_loss_release_ms = (uint16_t)field();
    for (int ch = 0; ch < 2; ch++) {
        c->limits[ch].max_pressure_counts = (uint16_t)field();
        c->limits[ch].plunger_min_counts = (uint16_t)field();
        c->limits[ch].plunger_max_counts = (uint16_t)field();
        c->limits[ch].touch_threshold_counts = (uint16_t)field();
    }
}

static int encode(void)
{
    char line[512];
    while (fgets(line, sizeof line, stdin)) {
        wire_msg_t m;
        memset(&m, 0, sizeof m);
        const char *type = strtok(line, " \n");
        if (type == NULL) {
            continue;
        }
        m.type = (uint8_t)strtol(type, NULL, 10);
        uint16_t seq = (uint16_t)field();
        switch (m.type) {
        case WIRE_HELLO:
            m.u.hello.protocol_version = (uint16_t)field();
            break;
        case WIRE_HELLO_REPLY: {
            m.u.hello_reply.protocol_version = (uint16_t)field();
            m.u.hello_reply.capabilities = (uint32_t)field();
            const char *id = strtok(NULL, " \n");
            m.u.hello_reply.device_id = id ? strtoull(id, NULL, 10) : 0;
            const char *hex = strtok(NULL, " \n");
            for (size_t i = 0; hex && hex[2 * i] && i < WIRE_FIRMWARE_VERSION_BYTES; i++) {
                unsigned byte;
                sscanf(hex + 2 * i, "%2x", &byte);
                m.u.hello_reply.firmware_version[i] = (char)byte;
            }
            break;
        }
        case WIRE_CONFIGURE:
        case WIRE_CONFIGURED:
            read_config(&m.u.config);
            break;
        case WIRE_COMMAND:
            m.u.command.duty[0] = (int16_t)field();
            m.u.command.duty[1] = (int16_t)field();
            m.u.command.flags = (uint8_t)field();
            break;
        case WIRE_TELEMETRY: {
            wire_telemetry_t *t = &m.u.telemetry;
            t->device_time_us = (uint32_t)field();
            t->last_command_seq = (uint16_t)field();
            for (int ch = 0; ch < 2; ch++) {
                t->plunger[ch] = (uint16_t)field();
                t->pressure[ch] = (uint16_t)field();
                t->touch[ch] = (uint16_t)field();
            }
            for (int j = 0; j < 3; j++) {
                t->flex[j] = (uint16_t)field();
            }
            t->status = (uint16_t)field();
            t->applied_duty[0] = (int16_t)field();
            t->applied_duty[1] = (int16_t)field();
            t->rx_rejected = (uint16_t)field();
            break;
        }
        case WIRE_FAULT:
            m.u.fault.code = (uint8_t)field();
            m.u.fault.channel = (uint8_t)field();
            m.u.fault.value = (int32_t)field();
            m.u.fault.limit = (int32_t)field();
            break;
        case WIRE_WRITE_FACTORY_CALIBRATION:
            read_hex(m.u.factory_write.record, WIRE_FACTORY_RECORD_BYTES);
            break;
        case WIRE_FACTORY_CALIBRATION:
            m.u.factory.stored = (uint8_t)field();
            m.u.factory.answer = (uint8_t)field();
            read_hex(m.u.factory.record, WIRE_FACTORY_RECORD_BYTES);
            break;
        default:
            break;
        }
        uint8_t frame[WIRE_MAX_FRAME];
        size_t n = wire_encode(&m, seq, frame, sizeof frame);
        if (n == 0) {
            fprintf(stderr, "wire_tool: cannot encode: %s", line);
            return 1;
        }
        fwrite(frame, 1, n, stdout);
    }
    return 0;
}

int main(int argc, char **argv)
{
    if (argc == 3 && strcmp(argv[1], "decode") == 0) {
        return decode(strcmp(argv[2], "host") == 0 ? WIRE_AT_HOST : WIRE_AT_DEVICE);
    }
    if (argc == 2 && strcmp(argv[1], "encode") == 0) {
        return encode();
    }
    fprintf(stderr, "usage: wire_tool decode device|host < bytes | wire_tool encode < lines\n");
    return 2;
}
