#include "node.h"

#include <string.h>

static const uint16_t end_stop_bit[WIRE_CHANNELS] = {WIRE_STATUS_END_STOP_PROXIMAL, WIRE_STATUS_END_STOP_DISTAL};
static const uint16_t pressure_bit[WIRE_CHANNELS] = {WIRE_STATUS_PRESSURE_LIMIT_PROXIMAL, WIRE_STATUS_PRESSURE_LIMIT_DISTAL};
static const uint16_t sensor_bit[WIRE_CHANNELS] = {WIRE_STATUS_SENSOR_FAULT_PROXIMAL, WIRE_STATUS_SENSOR_FAULT_DISTAL};

/* Microseconds from `then` to `now` on the wrapping 32-bit clock; 0 if `then` is later. */
static uint32_t since(uint32_t now, uint32_t then)
{
    uint32_t elapsed = now - then;
    return elapsed >= 0x80000000u ? 0u : elapsed;
}

wire_config_t node_default_config(void)
{
    wire_config_t c;
    memset(&c, 0, sizeof c);
    c.telemetry_rate_hz = NODE_DEFAULT_TELEMETRY_HZ;
    c.enabled_channels = 3;
    c.watchdog_ms = NODE_FW_WATCHDOG_MS;
    c.link_loss_release_ms = NODE_DEFAULT_LINK_LOSS_RELEASE_MS;
    for (unsigned ch = 0; ch < WIRE_CHANNELS; ch++) {
        c.limits[ch].max_pressure_counts = NODE_FW_MAX_PRESSURE_COUNTS;
        c.limits[ch].plunger_min_counts = NODE_FW_PLUNGER_MIN_COUNTS;
        c.limits[ch].plunger_max_counts = NODE_FW_PLUNGER_MAX_COUNTS;
        c.limits[ch].touch_threshold_counts = NODE_DEFAULT_TOUCH_THRESHOLD;
    }
    return c;
}

void node_init(node_t *n, const char *firmware_version, uint64_t device_id, uint32_t capabilities,
               const node_storage_t *storage)
{
    memset(n, 0, sizeof *n);
    strncpy(n->firmware_version, firmware_version, WIRE_FIRMWARE_VERSION_BYTES);
    n->device_id = device_id;
    n->capabilities = capabilities;
    n->storage = storage;
    wire_rx_init(&n->rx, WIRE_AT_DEVICE);
    n->config = node_default_config();
}

static void send(node_t *n, wire_msg_t *msg)
{
    uint8_t frame[WIRE_MAX_FRAME];
    size_t length = wire_encode(msg, n->tx_seq++, frame, sizeof frame);
    if (length == 0 || length > NODE_TX_CAPACITY - n->tx_length) {
        n->tx_dropped++; /* the host sees the gap in the sequence numbers */
        return;
    }
    memcpy(n->tx + n->tx_length, frame, length);
    n->tx_length += length;
}

static void fault(node_t *n, uint8_t code, uint8_t channel, uint32_t value, uint32_t limit)
{
    if (!n->session_open) {
        return;
    }
    wire_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = WIRE_FAULT;
    m.u.fault.code = code;
    m.u.fault.channel = channel;
    m.u.fault.value = (int32_t)value;
    m.u.fault.limit = (int32_t)limit;
    send(n, &m);
}

static void start_release(node_t *n, uint32_t now)
{
    n->have_command = false; /* after the release, motors wait for a new command */
    n->releasing = true;
    n->released = false;
    n->release_timeout = false;
    n->release_started_us = now;
}

static void emergency_stop(node_t *n, uint32_t cause)
{
    if (!n->estop) {
        n->estop = true;
        fault(n, WIRE_FAULT_ESTOP, WIRE_FAULT_NO_CHANNEL, cause, 0);
    }
    n->releasing = false;
    n->have_command = false;
}

static void reply_hello(node_t *n)
{
    wire_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = WIRE_HELLO_REPLY;
    m.u.hello_reply.protocol_version = WIRE_PROTOCOL_VERSION;
    m.u.hello_reply.capabilities = n->capabilities;
    m.u.hello_reply.device_id = n->device_id;
    memcpy(m.u.hello_reply.firmware_version, n->firmware_version, sizeof n->firmware_version);
    send(n, &m);
}

/* FACTORY_CALIBRATION: the record kept now (zeros when none), answering a READ or a WRITE. */
static void reply_factory(node_t *n, uint8_t answer)
{
    wire_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = WIRE_FACTORY_CALIBRATION;
    m.u.factory.answer = answer;
    if (n->storage != NULL && n->storage->read(n->storage->context, m.u.factory.record)) {
        m.u.factory.stored = 1;
    } else {
        memset(m.u.factory.record, 0, sizeof m.u.factory.record);
    }
    send(n, &m);
}

/* Keep a factory record: only with the motors stopped (storing may stall the MCU, as the
 * LPC1768's flash erase does for about 100 ms), only a record sealed for this device, and
 * only once it reads back as sent. */
static void write_factory(node_t *n, const uint8_t *record)
{
    uint8_t kept[WIRE_FACTORY_RECORD_BYTES];
    uint8_t answer = WIRE_FACTORY_WRITTEN;
    if (n->have_command || n->releasing) {
        answer = WIRE_FACTORY_REFUSED_MOTORS_ON;
    } else if (!wire_factory_record_sealed(n->device_id, record)) {
        answer = WIRE_FACTORY_REFUSED_RECORD;
    } else if (n->storage == NULL || !n->storage->write(n->storage->context, record) ||
               !n->storage->read(n->storage->context, kept) || memcmp(kept, record, sizeof kept) != 0) {
        answer = WIRE_FACTORY_STORAGE_FAILED;
    }
    reply_factory(n, answer);
}

static void open_session(node_t *n)
{
    n->session_open = true;
    n->config = node_default_config();
    n->have_command = false;
    n->last_command_seq = 0;
    n->estop = n->button_pressed; /* a new handshake clears the latch unless the button is held */
    n->release_timeout = false;
    n->telemetry_started = false;
    n->previous_status = 0; /* conditions present at the start are reported as faults */
    memset(n->previous_sensor_faults, 0, sizeof n->previous_sensor_faults);
}

static void configure(node_t *n, const wire_config_t *requested)
{
    /* The host may tighten the compiled-in limits, never loosen them. A configuration whose
     * end stops lie wholly outside the firmware's is refused and the old one kept. */
    wire_config_t c = *requested;
    if (c.watchdog_ms > NODE_FW_WATCHDOG_MS) {
        c.watchdog_ms = NODE_FW_WATCHDOG_MS;
    }
    for (unsigned ch = 0; ch < WIRE_CHANNELS; ch++) {
        wire_channel_limits_t *l = &c.limits[ch];
        if (l->max_pressure_counts > NODE_FW_MAX_PRESSURE_COUNTS) {
            l->max_pressure_counts = NODE_FW_MAX_PRESSURE_COUNTS;
        }
        if (l->plunger_min_counts < NODE_FW_PLUNGER_MIN_COUNTS) {
            l->plunger_min_counts = NODE_FW_PLUNGER_MIN_COUNTS;
        }
        if (l->plunger_max_counts > NODE_FW_PLUNGER_MAX_COUNTS) {
            l->plunger_max_counts = NODE_FW_PLUNGER_MAX_COUNTS;
        }
        if (l->plunger_min_counts >= l->plunger_max_counts) {
            fault(n, WIRE_FAULT_CONFIG_REFUSED, (uint8_t)ch, l->plunger_min_counts, l->plunger_max_counts);
            return;
        }
    }
    n->config = c;
    wire_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = WIRE_CONFIGURED;
    m.u.config = c;
    send(n, &m);
}

static void handle(node_t *n, const wire_msg_t *m, uint32_t now)
{
    n->last_frame_us = now;
    n->link_loss_handled = false;
    switch (m->type) {
    case WIRE_HELLO:
        reply_hello(n);
        if (m->u.hello.protocol_version == WIRE_PROTOCOL_VERSION) {
            open_session(n);
        } else {
            n->session_open = false; /* a host we do not understand drives nothing */
            n->have_command = false;
        }
        break;
    case WIRE_CONFIGURE:
        if (n->session_open) {
            configure(n, &m->u.config);
        }
        break;
    case WIRE_COMMAND:
        if (n->session_open) {
            n->last_command_seq = m->seq;
        }
        if (n->session_open && !n->releasing) {
            n->have_command = true;
            n->last_command_us = now;
            n->command_duty[0] = m->u.command.duty[0];
            n->command_duty[1] = m->u.command.duty[1];
            n->command_flags = m->u.command.flags;
            n->released = false;
        }
        break;
    case WIRE_RELEASE:
        if (n->session_open && !n->estop && !n->releasing) {
            start_release(n, now);
        }
        break;
    case WIRE_EMERGENCY_STOP:
        emergency_stop(n, WIRE_ESTOP_BY_COMMAND);
        break;
    case WIRE_READ_FACTORY_CALIBRATION:
        if (n->session_open) {
            reply_factory(n, WIRE_FACTORY_READ);
        }
        break;
    case WIRE_WRITE_FACTORY_CALIBRATION:
        if (n->session_open) {
            write_factory(n, m->u.factory_write.record);
        }
        break;
    default: /* HEARTBEAT: only proves the host is alive */
        break;
    }
}

void node_receive(node_t *n, const uint8_t *data, size_t length, uint32_t now_us)
{
    wire_msg_t m;
    for (size_t i = 0; i < length; i++) {
        if (wire_rx_push(&n->rx, data[i], &m)) {
            handle(n, &m, now_us);
        }
    }
}

static bool channel_enabled(const node_t *n, unsigned ch)
{
    return (n->config.enabled_channels >> ch) & 1u;
}

static uint8_t sensor_faults(const node_inputs_t *in, unsigned ch)
{
    uint8_t faults = 0;
    if (in->plunger[ch] < NODE_SENSOR_LOW || in->plunger[ch] > NODE_SENSOR_HIGH) {
        faults |= 1u;
    }
    if (in->pressure[ch] < NODE_SENSOR_LOW || in->pressure[ch] > NODE_SENSOR_HIGH) {
        faults |= 2u;
    }
    return faults;
}

static bool watchdog_fed(node_t *n, uint32_t now, uint32_t period)
{
    if (!n->have_command) {
        return false;
    }
    /* The outputs decided now hold until now + period: they must be off by the deadline. */
    uint32_t elapsed = since(now, n->last_command_us);
    uint32_t limit = (uint32_t)n->config.watchdog_ms * 1000u;
    if (elapsed <= limit && period <= limit - elapsed) {
        return true;
    }
    n->have_command = false;
    fault(n, WIRE_FAULT_WATCHDOG, WIRE_FAULT_NO_CHANNEL, elapsed / 1000u, n->config.watchdog_ms);
    return false;
}

static void watch_link(node_t *n, uint32_t now)
{
    if (!n->session_open || n->link_loss_handled) {
        return;
    }
    uint32_t silent = since(now, n->last_frame_us);
    if (silent >= (uint32_t)n->config.link_loss_release_ms * 1000u) {
        n->link_loss_handled = true;
        fault(n, WIRE_FAULT_LINK_LOSS, WIRE_FAULT_NO_CHANNEL, silent / 1000u, n->config.link_loss_release_ms);
        if (!n->estop && !n->releasing) {
            start_release(n, now);
        }
    }
}

/* Which channels have reached their touch point; ends the release when all have. */
static void follow_release(node_t *n, uint32_t now, const node_inputs_t *in, const uint8_t *faults, bool *done)
{
    int pending = -1;
    for (unsigned ch = 0; ch < WIRE_CHANNELS; ch++) {
        const wire_channel_limits_t *l = &n->config.limits[ch];
        done[ch] = !channel_enabled(n, ch) || faults[ch] != 0 || in->touch[ch] >= l->touch_threshold_counts ||
                   in->plunger[ch] <= l->plunger_min_counts;
        if (!done[ch] && pending < 0) {
            pending = (int)ch;
        }
    }
    if (!n->releasing) {
        return;
    }
    if (pending < 0) {
        n->releasing = false;
        n->released = true;
        return;
    }
    uint32_t elapsed = since(now, n->release_started_us);
    if (elapsed >= NODE_RELEASE_TIMEOUT_MS * 1000u) {
        n->releasing = false;
        n->release_timeout = true;
        fault(n, WIRE_FAULT_RELEASE_TIMEOUT, (uint8_t)pending, in->plunger[pending], elapsed / 1000u);
    }
}

static void send_telemetry(node_t *n, uint32_t now, const node_inputs_t *in, const node_outputs_t *out, uint16_t status)
{
    wire_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = WIRE_TELEMETRY;
    wire_telemetry_t *t = &m.u.telemetry;
    t->device_time_us = now;
    t->last_command_seq = n->last_command_seq;
    for (unsigned ch = 0; ch < WIRE_CHANNELS; ch++) {
        t->plunger[ch] = in->plunger[ch];
        t->pressure[ch] = in->pressure[ch];
        t->touch[ch] = in->touch[ch];
        t->applied_duty[ch] = out->duty[ch];
    }
    for (unsigned j = 0; j < WIRE_JOINTS; j++) {
        t->flex[j] = in->flex[j];
    }
    t->status = status;
    uint32_t rejected = wire_rx_rejected_total(&n->rx);
    t->rx_rejected = (uint16_t)(rejected > 0xFFFFu ? 0xFFFFu : rejected);
    send(n, &m);
    n->telemetry_started = true;
}

int16_t node_drive_duty(int16_t duty, uint16_t pressure_counts)
{
    if (duty > -NODE_BOOST_DEADBAND && duty < NODE_BOOST_DEADBAND) {
        return 0;
    }
    int32_t boost = NODE_BOOST_DUTY;
    if (duty < 0) {
        int32_t above_zero = (int32_t)pressure_counts - (int32_t)NODE_PRESSURE_ZERO_COUNTS;
        int32_t assist = above_zero > 0 ? above_zero * NODE_ASSIST_PER_1000_COUNTS / 1000 : 0;
        boost = boost > assist ? boost - assist : 0;
        int32_t reverse = (int32_t)duty - boost;
        return (int16_t)(reverse < -10000 ? -10000 : reverse);
    }
    int32_t forward = (int32_t)duty + boost;
    return (int16_t)(forward > 10000 ? 10000 : forward);
}

void node_tick(node_t *n, uint32_t now, uint32_t period, const node_inputs_t *in, node_outputs_t *out)
{
    uint16_t status = 0;
    n->button_pressed = in->estop_button;
    if (in->estop_button) {
        status |= WIRE_STATUS_ESTOP_BUTTON;
        emergency_stop(n, WIRE_ESTOP_BY_BUTTON);
    }
    bool commanded = watchdog_fed(n, now, period);
    watch_link(n, now);

    uint8_t faults[WIRE_CHANNELS] = {0, 0};
    for (unsigned ch = 0; ch < WIRE_CHANNELS; ch++) {
        if (!channel_enabled(n, ch)) {
            continue;
        }
        const wire_channel_limits_t *l = &n->config.limits[ch];
        faults[ch] = sensor_faults(in, ch);
        if (faults[ch]) {
            status |= sensor_bit[ch];
        }
        if (in->pressure[ch] >= l->max_pressure_counts) {
            status |= pressure_bit[ch];
        }
        if (in->plunger[ch] >= l->plunger_max_counts || in->plunger[ch] <= l->plunger_min_counts) {
            status |= end_stop_bit[ch];
        }
    }
    bool release_done[WIRE_CHANNELS];
    follow_release(n, now, in, faults, release_done);

    for (unsigned ch = 0; ch < WIRE_CHANNELS; ch++) {
        const wire_channel_limits_t *l = &n->config.limits[ch];
        bool allowed = n->session_open && !n->estop && channel_enabled(n, ch);
        int16_t duty = 0;
        if (allowed && n->releasing) {
            duty = release_done[ch] ? 0 : (int16_t)-NODE_RELEASE_DUTY;
        } else if (allowed && commanded) {
            duty = n->command_duty[ch];
        }
        if (faults[ch]) {
            duty = 0;
        }
        if (duty > 0 && ((status & pressure_bit[ch]) || in->plunger[ch] >= l->plunger_max_counts)) {
            duty = 0;
        }
        if (duty < 0 && in->plunger[ch] <= l->plunger_min_counts) {
            duty = 0;
        }
        bool braking = commanded && !n->releasing && (n->command_flags & WIRE_COMMAND_BRAKE);
        out->duty[ch] = duty;
        out->enable[ch] = allowed && (duty != 0 || braking);
    }

    if (n->session_open) {
        status |= WIRE_STATUS_SESSION;
        if (!commanded) {
            status |= WIRE_STATUS_WATCHDOG;
        }
    }
    if (n->estop) {
        status |= WIRE_STATUS_ESTOP;
    }
    if (n->releasing) {
        status |= WIRE_STATUS_RELEASING;
    }
    if (n->released) {
        status |= WIRE_STATUS_RELEASED;
    }
    if (n->release_timeout) {
        status |= WIRE_STATUS_RELEASE_TIMEOUT;
    }

    uint16_t rising = (uint16_t)(status & ~n->previous_status);
    for (unsigned ch = 0; ch < WIRE_CHANNELS; ch++) {
        const wire_channel_limits_t *l = &n->config.limits[ch];
        if (rising & pressure_bit[ch]) {
            fault(n, WIRE_FAULT_PRESSURE_LIMIT, (uint8_t)ch, in->pressure[ch], l->max_pressure_counts);
        }
        if (rising & end_stop_bit[ch]) {
            uint16_t stop = in->plunger[ch] >= l->plunger_max_counts ? l->plunger_max_counts : l->plunger_min_counts;
            fault(n, WIRE_FAULT_END_STOP, (uint8_t)ch, in->plunger[ch], stop);
        }
        uint8_t new_faults = (uint8_t)(faults[ch] & ~n->previous_sensor_faults[ch]);
        if (new_faults & 1u) {
            fault(n, WIRE_FAULT_PLUNGER_SENSOR, (uint8_t)ch, in->plunger[ch], 0);
        }
        if (new_faults & 2u) {
            fault(n, WIRE_FAULT_PRESSURE_SENSOR, (uint8_t)ch, in->pressure[ch], 0);
        }
        n->previous_sensor_faults[ch] = faults[ch];
    }
    n->previous_status = status;

    /* Telemetry on a fixed grid of the configured rate, sent at the tick nearest each grid point.
     * "Since the last frame >= interval" waits for the first tick past it every time: on 1 ms
     * ticks serviced up to 0.4 ms late that ran at 92 Hz, and with jittery ticks it drops frames. */
    uint32_t interval = 1000000u / n->config.telemetry_rate_hz;
    if (n->session_open &&
        (!n->telemetry_started || since(now, n->last_telemetry_us) + period / 2u >= interval)) {
        bool resync = !n->telemetry_started || since(now, n->last_telemetry_us) >= 2u * interval;
        send_telemetry(n, now, in, out, status);
        n->last_telemetry_us = resync ? now : n->last_telemetry_us + interval;
    }
}

size_t node_take_output(node_t *n, uint8_t *buffer, size_t capacity)
{
    size_t count = n->tx_length < capacity ? n->tx_length : capacity;
    memcpy(buffer, n->tx, count);
    memmove(n->tx, n->tx + count, n->tx_length - count);
    n->tx_length -= count;
    return count;
}
