/* Wire protocol 1 between the host and the finger rig (docs/wire-protocol.md).
 *
 * A frame on the line is COBS(type | seq | payload | CRC-16) followed by one 0x00. All
 * integers are little-endian; every message type has exactly one payload length. The host
 * implementation is exo_driver/wire.py; the two are cross-tested byte for byte. */
#ifndef EXO_WIRE_H
#define EXO_WIRE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define WIRE_PROTOCOL_VERSION 1u
#define WIRE_HEADER_BYTES 3u /* type u8, seq u16 */
#define WIRE_CRC_BYTES 2u
#define WIRE_MAX_PAYLOAD 55u /* FACTORY_CALIBRATION, the largest */
#define WIRE_MAX_DECODED (WIRE_HEADER_BYTES + WIRE_MAX_PAYLOAD + WIRE_CRC_BYTES)
/* Longest run of bytes a receiver buffers before a delimiter; longer runs are "oversize". */
#define WIRE_MAX_ENCODED 64u
/* Longest frame on the line, delimiter included. */
#define WIRE_MAX_FRAME (WIRE_MAX_DECODED + 2u)

#define WIRE_DUTY_SCALE 10000 /* COMMAND duty: ±10000 is ±1.0 */
#define WIRE_ADC_MAX 4095u    /* raw counts are 12-bit */
#define WIRE_FIRMWARE_VERSION_BYTES 16u
#define WIRE_CHANNELS 2u
#define WIRE_JOINTS 3u
/* The factory calibration record the device keeps for the host: a format byte first, its own
 * CRC (over the device id and the rest of the record) in the last two bytes. */
#define WIRE_FACTORY_RECORD_BYTES 53u
#define WIRE_FACTORY_RECORD_FORMAT 1u

/* Message types: host to device below 0x80, device to host from 0x80. */
enum {
    WIRE_HELLO = 0x01,
    WIRE_CONFIGURE = 0x02,
    WIRE_COMMAND = 0x03,
    WIRE_HEARTBEAT = 0x04,
    WIRE_RELEASE = 0x05,
    WIRE_EMERGENCY_STOP = 0x06,
    WIRE_READ_FACTORY_CALIBRATION = 0x07,
    WIRE_WRITE_FACTORY_CALIBRATION = 0x08,
    WIRE_HELLO_REPLY = 0x81,
    WIRE_CONFIGURED = 0x82,
    WIRE_TELEMETRY = 0x83,
    WIRE_FAULT = 0x84,
    WIRE_FACTORY_CALIBRATION = 0x85,
};

/* COMMAND flags. */
#define WIRE_COMMAND_BRAKE 0x01u /* hold an idle channel with its driver enabled */
#define WIRE_COMMAND_FLAGS_KNOWN 0x01u

/* TELEMETRY status bits. */
enum {
    WIRE_STATUS_SESSION = 1u << 0,
    WIRE_STATUS_WATCHDOG = 1u << 1,
    WIRE_STATUS_ESTOP = 1u << 2,
    WIRE_STATUS_RELEASING = 1u << 3,
    WIRE_STATUS_RELEASED = 1u << 4,
    WIRE_STATUS_PRESSURE_LIMIT_PROXIMAL = 1u << 5,
    WIRE_STATUS_PRESSURE_LIMIT_DISTAL = 1u << 6,
    WIRE_STATUS_END_STOP_PROXIMAL = 1u << 7,
    WIRE_STATUS_END_STOP_DISTAL = 1u << 8,
    WIRE_STATUS_SENSOR_FAULT_PROXIMAL = 1u << 9,
    WIRE_STATUS_SENSOR_FAULT_DISTAL = 1u << 10,
    WIRE_STATUS_RELEASE_TIMEOUT = 1u << 11,
    WIRE_STATUS_ESTOP_BUTTON = 1u << 12,
    WIRE_STATUS_KNOWN = (1u << 13) - 1u,
};

/* HELLO_REPLY capability bits. */
enum {
    WIRE_CAP_TWO_CHANNELS = 1u << 0,
    WIRE_CAP_FLEX_SENSORS = 1u << 1,
    WIRE_CAP_TOUCH_SENSORS = 1u << 2,
    WIRE_CAP_ESTOP_BUTTON = 1u << 3,
    WIRE_CAP_LINK_LOSS_RELEASE = 1u << 4,
    WIRE_CAP_FACTORY_CALIBRATION = 1u << 5, /* answers READ_ and WRITE_FACTORY_CALIBRATION */
    WIRE_CAP_EMULATOR = 1u << 7,
};

/* FAULT codes. */
enum {
    WIRE_FAULT_WATCHDOG = 1,
    WIRE_FAULT_PRESSURE_LIMIT = 2,
    WIRE_FAULT_END_STOP = 3,
    WIRE_FAULT_PLUNGER_SENSOR = 4,
    WIRE_FAULT_PRESSURE_SENSOR = 5,
    WIRE_FAULT_ESTOP = 6,
    WIRE_FAULT_RELEASE_TIMEOUT = 7,
    WIRE_FAULT_LINK_LOSS = 8,
    WIRE_FAULT_CONFIG_REFUSED = 9,
    WIRE_FAULT_LAST = 9,
};
#define WIRE_FAULT_NO_CHANNEL 0xFFu
#define WIRE_ESTOP_BY_BUTTON 1
#define WIRE_ESTOP_BY_COMMAND 2

/* What a FACTORY_CALIBRATION answers: a READ, or how a WRITE went. */
enum {
    WIRE_FACTORY_READ = 0,
    WIRE_FACTORY_WRITTEN = 1,           /* stored and read back equal */
    WIRE_FACTORY_REFUSED_MOTORS_ON = 2, /* a command or a release was in force */
    WIRE_FACTORY_REFUSED_RECORD = 3,    /* an unknown format, or a CRC not over this device's id */
    WIRE_FACTORY_STORAGE_FAILED = 4,    /* no storage, the write failed, or it read back different */
    WIRE_FACTORY_LAST = 4,
};

/* Why a run of bytes was not accepted as a message. */
typedef enum {
    WIRE_OK = 0,
    WIRE_REJECT_EMPTY,    /* a delimiter with nothing before it */
    WIRE_REJECT_OVERSIZE, /* more than WIRE_MAX_ENCODED bytes before a delimiter */
    WIRE_REJECT_COBS,     /* not a valid COBS encoding */
    WIRE_REJECT_SHORT,    /* decoded to fewer bytes than header + CRC */
    WIRE_REJECT_CRC,      /* CRC-16 mismatch */
    WIRE_REJECT_TYPE,     /* unknown type, or one this end never receives */
    WIRE_REJECT_LENGTH,   /* payload length wrong for the type */
    WIRE_REJECT_INVALID,  /* a field outside its range */
    WIRE_REJECT_STALE,    /* sequence number not newer than the last accepted */
    WIRE_REJECT_REASONS
} wire_result_t;

extern const char *const wire_reject_names[WIRE_REJECT_REASONS];

typedef struct {
    uint16_t max_pressure_counts;
    uint16_t plunger_min_counts;
    uint16_t plunger_max_counts;
    uint16_t touch_threshold_counts; /* at or above: the plunger is unloaded (touch point) */
} wire_channel_limits_t;

typedef struct {
    uint16_t telemetry_rate_hz;   /* 1..100 */
    uint8_t enabled_channels;     /* bit 0 proximal, bit 1 distal */
    uint16_t watchdog_ms;         /* 10..100 */
    uint16_t link_loss_release_ms; /* 500..60000: silence before the device releases by itself */
    wire_channel_limits_t limits[WIRE_CHANNELS];
} wire_config_t;

typedef struct {
    uint32_t device_time_us;
    uint16_t last_command_seq;
    uint16_t plunger[WIRE_CHANNELS];
    uint16_t pressure[WIRE_CHANNELS];
    uint16_t touch[WIRE_CHANNELS];
    uint16_t flex[WIRE_JOINTS];
    uint16_t status;
    int16_t applied_duty[WIRE_CHANNELS];
    uint16_t rx_rejected;
} wire_telemetry_t;

typedef struct {
    uint8_t type;
    uint16_t seq;
    union {
        struct {
            uint16_t protocol_version;
        } hello;
        struct {
            uint16_t protocol_version;
            uint32_t capabilities;
            uint64_t device_id;
            char firmware_version[WIRE_FIRMWARE_VERSION_BYTES + 1u]; /* NUL-terminated */
        } hello_reply;
        wire_config_t config; /* CONFIGURE and CONFIGURED */
        struct {
            int16_t duty[WIRE_CHANNELS];
            uint8_t flags;
        } command;
        wire_telemetry_t telemetry;
        struct {
            uint8_t code;
            uint8_t channel;
            int32_t value;
            int32_t limit;
        } fault;
        struct {
            uint8_t record[WIRE_FACTORY_RECORD_BYTES];
        } factory_write; /* WRITE_FACTORY_CALIBRATION */
        struct {
            uint8_t stored; /* 0: none kept, and the record is all zeros */
            uint8_t answer; /* WIRE_FACTORY_READ ... */
            uint8_t record[WIRE_FACTORY_RECORD_BYTES];
        } factory; /* FACTORY_CALIBRATION */
    } u;
} wire_msg_t;

/* Payload length of a type, or -1 for an unknown type. */
int wire_payload_length(uint8_t type);

/* WIRE_OK when every field of `msg` is inside its range. */
wire_result_t wire_validate(const wire_msg_t *msg);

/* Encode `msg` with sequence number `seq` as one frame including its 0x00 delimiter.
 * Returns the frame length, or 0 when the message is invalid or does not fit. */
size_t wire_encode(const wire_msg_t *msg, uint16_t seq, uint8_t *out, size_t capacity);

/* The factory record's own check: CRC-16/CCITT-FALSE over the device id (u64, little-endian)
 * and the record before its CRC, so a record copied onto another board fails it. */
uint16_t wire_factory_record_crc(uint64_t device_id, const uint8_t record[WIRE_FACTORY_RECORD_BYTES]);

/* Whether `record` is of a known format and carries the right CRC for `device_id`. */
bool wire_factory_record_sealed(uint64_t device_id, const uint8_t record[WIRE_FACTORY_RECORD_BYTES]);

/* Which end a receiver sits at: it accepts only the other end's message types. */
typedef enum { WIRE_AT_DEVICE, WIRE_AT_HOST } wire_end_t;

/* Parse one COBS-decoded frame (type | seq | payload | CRC) arriving at `end`. */
wire_result_t wire_parse(const uint8_t *frame, size_t length, wire_end_t end, wire_msg_t *out);

/* A streaming receiver with bounded memory: feed it any bytes, it yields valid messages. */
typedef struct {
    wire_end_t end;
    uint8_t buffer[WIRE_MAX_ENCODED];
    size_t length;
    bool overflowed;
    bool have_seq;
    uint16_t last_seq;
    uint32_t accepted;
    uint32_t lost; /* frames missing from sequence gaps (the frame after a gap is accepted) */
    uint32_t rejected[WIRE_REJECT_REASONS];
} wire_rx_t;

void wire_rx_init(wire_rx_t *rx, wire_end_t end);

/* Push one byte. Returns true when it completed a valid message, now in `*out`. */
bool wire_rx_push(wire_rx_t *rx, uint8_t byte, wire_msg_t *out);

/* Total rejected frames, all reasons. */
uint32_t wire_rx_rejected_total(const wire_rx_t *rx);

#ifdef __cplusplus
}
#endif

#endif
