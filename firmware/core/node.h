/* The rig's I/O node: what the firmware does with frames, sensors and motors, free of mbed.
 *
 * The host runs the 100 Hz control loop; this node only carries its commands out, and on its
 * own protects the patient: a watchdog stops the motors when no valid COMMAND came for the
 * watchdog time; hard limits on pressure and the plunger end stops hold whatever the host
 * says; E-stop latches; RELEASE (or a silent host) retracts the plungers to their touch
 * point. exo_driver/emulated_firmware.py mirrors this file and is cross-tested against it. */
#ifndef EXO_NODE_H
#define EXO_NODE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "wire.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Compiled-in limits: the power-on configuration and the most CONFIGURE may allow. */
#define NODE_FW_MAX_PRESSURE_COUNTS 3450u  /* ~300 kPa at the nominal 90 Pa per count and ~110 counts offset: above the host's 250 kPa reverse-on-load */
#define NODE_FW_PLUNGER_MIN_COUNTS 100u   /* clear of the potentiometer's rails */
#define NODE_FW_PLUNGER_MAX_COUNTS 3995u
#define NODE_FW_WATCHDOG_MS 100u
#define NODE_DEFAULT_TOUCH_THRESHOLD 901u /* 0.22 of full scale, the report's `touch < .22` */
#define NODE_DEFAULT_TELEMETRY_HZ 100u
#define NODE_DEFAULT_LINK_LOSS_RELEASE_MS 1000u
#define NODE_RELEASE_DUTY 500             /* beyond friction: about 1 mm/s of plunger on the report's pump */
/* A.1's friction boost (0.53: the duty that just starts the unloaded pump), made load-aware:
 * pulling back, the syringe pressure already turns the screw, worth about 1.208 duty units
 * per pressure count above zero (90 Pa/count, A.3's screw factor, 0.64 N·m stall torque at
 * full duty), so the reverse boost is reduced by that much. exo_driver/pump.load_aware_duty
 * is the same law in SI units. */
#define NODE_BOOST_DUTY 5300
#define NODE_BOOST_DEADBAND 50            /* |duty| below this is no command: no boost, no chatter */
#define NODE_PRESSURE_ZERO_COUNTS 110     /* the amplifier's nominal zero */
#define NODE_ASSIST_PER_1000_COUNTS 1208
#define NODE_RELEASE_TIMEOUT_MS 20000u
#define NODE_SENSOR_LOW 20u               /* a reading this close to a rail is a broken wire */
#define NODE_SENSOR_HIGH 4075u
#define NODE_TX_CAPACITY 512u

typedef struct {
    uint16_t plunger[WIRE_CHANNELS];
    uint16_t pressure[WIRE_CHANNELS];
    uint16_t touch[WIRE_CHANNELS];
    uint16_t flex[WIRE_JOINTS];
    bool estop_button; /* pressed, or its normally-closed loop broken */
} node_inputs_t;

typedef struct {
    int16_t duty[WIRE_CHANNELS]; /* ±10000; the sign is the direction (+ advances the plunger) */
    bool enable[WIRE_CHANNELS];  /* motor driver enable line */
} node_outputs_t;

/* Non-volatile storage of the factory calibration record, which the glue implements (main.cpp:
 * the LPC1768's reserved IAP flash sector). The node keeps the bytes and never interprets them
 * beyond the record's format and seal; the host does. */
typedef struct {
    /* Copy the kept record into `record`; false when none was ever written. */
    bool (*read)(void *context, uint8_t record[WIRE_FACTORY_RECORD_BYTES]);
    /* Keep `record` through power-off; false when storing failed. Called only with the motors stopped. */
    bool (*write)(void *context, const uint8_t record[WIRE_FACTORY_RECORD_BYTES]);
    void *context;
} node_storage_t;

typedef struct {
    /* identity */
    char firmware_version[WIRE_FIRMWARE_VERSION_BYTES + 1u];
    uint64_t device_id;
    uint32_t capabilities;
    const node_storage_t *storage; /* NULL: none, and no factory calibration */
    /* link */
    wire_rx_t rx;
    uint16_t tx_seq;
    uint8_t tx[NODE_TX_CAPACITY];
    size_t tx_length;
    uint32_t tx_dropped;
    uint32_t last_frame_us;
    bool link_loss_handled;
    /* session */
    bool session_open;
    wire_config_t config;
    bool have_command;
    uint32_t last_command_us;
    uint16_t last_command_seq;
    int16_t command_duty[WIRE_CHANNELS];
    uint8_t command_flags;
    /* safety state */
    bool button_pressed;
    bool estop;
    bool releasing;
    bool released;
    bool release_timeout;
    uint32_t release_started_us;
    uint16_t previous_status;
    uint8_t previous_sensor_faults[WIRE_CHANNELS]; /* bit 0 plunger, bit 1 pressure */
    /* telemetry */
    bool telemetry_started;
    uint32_t last_telemetry_us; /* the grid point of the last frame sent */
} node_t;

void node_init(node_t *node, const char *firmware_version, uint64_t device_id, uint32_t capabilities,
               const node_storage_t *storage);

/* The power-on configuration. */
wire_config_t node_default_config(void);

/* Bytes that arrived from the host at `now_us`. */
void node_receive(node_t *node, const uint8_t *data, size_t length, uint32_t now_us);

/* One control tick: decide the motor outputs that hold from `now_us` for `period_us`. */
void node_tick(node_t *node, uint32_t now_us, uint32_t period_us, const node_inputs_t *inputs, node_outputs_t *outputs);

/* Move up to `capacity` queued bytes (replies, telemetry, faults) into `buffer`. */
size_t node_take_output(node_t *node, uint8_t *buffer, size_t capacity);

/* The drive stage, after the node's decision: add the load-aware friction boost to an
 * output duty for the motor driver. 0 stays 0 (and so does a deadband's worth), the sign never
 * changes, so nothing the node stopped can start again here. */
int16_t node_drive_duty(int16_t duty, uint16_t pressure_counts);

#ifdef __cplusplus
}
#endif

#endif
