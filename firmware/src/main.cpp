// The rig's firmware on the mbed LPC1768: pins, the 1 kHz tick, PWM and the USB serial.
//
// Thin glue only. Everything that decides anything (framing, the watchdog, the hard limits,
// the release, E-stop) is the portable C in ../core, tested on the host by the test suite.
// Not compiled in this repository's CI (no Arm toolchain there): see docs/firmware.md for
// building with Mbed Studio or mbed-cli against mbed OS 6.
#include "mbed.h"

#include "hal/us_ticker_api.h"

#include "../core/node.h"

namespace {

const char FIRMWARE_VERSION[] = "1.1.0";
const uint32_t CAPABILITIES = WIRE_CAP_TWO_CHANNELS | WIRE_CAP_FLEX_SENSORS | WIRE_CAP_TOUCH_SENSORS |
                              WIRE_CAP_ESTOP_BUTTON | WIRE_CAP_LINK_LOSS_RELEASE | WIRE_CAP_FACTORY_CALIBRATION;
const uint32_t TICK_US = 1000;
// The factory calibration lives in the LPC1768's last flash sector (29: 0x78000-0x7FFFF, 32 KB),
// which mbed_app.json keeps out of the program image (target.mbed_app_size).
const uint32_t FACTORY_SECTOR = 0x78000;
const uint32_t FLASH_PAGE_BYTES = 256;  // the LPC1768's IAP programs whole 256-byte pages

// Pinout: docs/firmware.md. mbed's pin objects cannot be copied, so each is named once and
// the channel tables hold pointers; index 0 is the proximal channel, 1 the distal.
PwmOut proximal_pwm(p21), distal_pwm(p22);
DigitalOut proximal_direction(p23, 0), distal_direction(p25, 0);
DigitalOut proximal_enable(p24, 0), distal_enable(p26, 0);
AnalogIn proximal_plunger(p15), distal_plunger(p18);
AnalogIn proximal_pressure(p16), distal_pressure(p19);
AnalogIn proximal_touch(p17), distal_touch(p20);
PwmOut *const motor_pwm[WIRE_CHANNELS] = {&proximal_pwm, &distal_pwm};
DigitalOut *const motor_direction[WIRE_CHANNELS] = {&proximal_direction, &distal_direction};
DigitalOut *const motor_enable[WIRE_CHANNELS] = {&proximal_enable, &distal_enable};
AnalogIn *const plunger_pot[WIRE_CHANNELS] = {&proximal_plunger, &distal_plunger};
AnalogIn *const pressure_sensor[WIRE_CHANNELS] = {&proximal_pressure, &distal_pressure};
AnalogIn *const touch_sensor[WIRE_CHANNELS] = {&proximal_touch, &distal_touch};
SPI flex_adc(p11, p12, p13);  // MCP3208: MOSI, MISO, SCK
DigitalOut flex_adc_select(p14, 1);
DigitalIn estop_loop(p29, PullUp);  // normally-closed button to ground: high = pressed or wire broken

DigitalOut led_session(LED1), led_motor(LED2), led_limit(LED3), led_estop(LED4);
BufferedSerial host(USBTX, USBRX, 115200);
Ticker control_tick;
volatile bool tick_due = false;
FlashIAP flash;
node_t node;

void on_tick()
{
    tick_due = true;
}

// 12-bit counts from the on-chip ADC (read_u16 scales them to 16 bits).
uint16_t counts(AnalogIn *input)
{
    return input->read_u16() >> 4;
}

// One single-ended conversion of the MCP3208: start bit, SGL, D2..D0, then 12 bits back.
uint16_t flex_counts(int channel)
{
    flex_adc_select = 0;
    flex_adc.write(0x06 | (channel >> 2));
    int high = flex_adc.write((channel & 3) << 6) & 0x0F;
    int low = flex_adc.write(0);
    flex_adc_select = 1;
    return (uint16_t)((high << 8) | low);
}

void sample(node_inputs_t *in)
{
    for (unsigned ch = 0; ch < WIRE_CHANNELS; ch++) {
        in->plunger[ch] = counts(plunger_pot[ch]);
        in->pressure[ch] = counts(pressure_sensor[ch]);
        in->touch[ch] = counts(touch_sensor[ch]);
    }
    for (unsigned j = 0; j < WIRE_JOINTS; j++) {
        in->flex[j] = flex_counts((int)j);  // CH0 MCP, CH1 PIP, CH2 DIP
    }
    in->estop_button = estop_loop.read() != 0;
}

// Off first, on last: a driver is never enabled with a stale direction or duty. The drive
// stage adds the load-aware friction boost to what the node decided (node_drive_duty).
void apply(const node_outputs_t *out, const node_inputs_t *in)
{
    for (unsigned ch = 0; ch < WIRE_CHANNELS; ch++) {
        if (!out->enable[ch]) {
            motor_enable[ch]->write(0);
        }
        int16_t drive = node_drive_duty(out->duty[ch], in->pressure[ch]);
        motor_direction[ch]->write(drive > 0);  // 1 advances the plunger (the report's dr = 1)
        int magnitude = drive < 0 ? -drive : drive;
        motor_pwm[ch]->write((float)magnitude / WIRE_DUTY_SCALE);
        if (out->enable[ch]) {
            motor_enable[ch]->write(1);
        }
    }
    led_motor = out->duty[0] != 0 || out->duty[1] != 0;
}

// node_storage_t on the reserved sector. An erased sector (every byte 0xFF) holds no record; a
// record cut short by a reset fails its CRC at the host and is refused there.
bool factory_read(void *, uint8_t record[WIRE_FACTORY_RECORD_BYTES])
{
    if (flash.read(record, FACTORY_SECTOR, WIRE_FACTORY_RECORD_BYTES) != 0) {
        return false;
    }
    for (unsigned i = 0; i < WIRE_FACTORY_RECORD_BYTES; i++) {
        if (record[i] != flash.get_erase_value()) {
            return true;
        }
    }
    return false;
}

// Erasing the sector stops the CPU for about 100 ms: the node calls this only with the motors
// stopped, and the 250 ms hardware watchdog outlasts it.
bool factory_write(void *, const uint8_t record[WIRE_FACTORY_RECORD_BYTES])
{
    static uint8_t page[FLASH_PAGE_BYTES];
    memset(page, flash.get_erase_value(), sizeof page);
    memcpy(page, record, WIRE_FACTORY_RECORD_BYTES);
    return flash.erase(FACTORY_SECTOR, flash.get_sector_size(FACTORY_SECTOR)) == 0 &&
           flash.program(page, FACTORY_SECTOR, sizeof page) == 0;
}

const node_storage_t factory_storage = {factory_read, factory_write, nullptr};

// The LPC1768's 128-bit serial number (IAP command 58), folded to 64 bits.
uint64_t device_id()
{
    typedef void (*iap_entry_t)(unsigned int[], unsigned int[]);
    iap_entry_t iap = reinterpret_cast<iap_entry_t>(0x1FFF1FF1);
    unsigned int command[5] = {58, 0, 0, 0, 0};
    unsigned int result[5] = {0, 0, 0, 0, 0};
    core_util_critical_section_enter();
    iap(command, result);
    core_util_critical_section_exit();
    return ((uint64_t)(result[1] ^ result[3]) << 32) | (uint64_t)(result[2] ^ result[4]);
}

}  // namespace

int main()
{
    for (unsigned ch = 0; ch < WIRE_CHANNELS; ch++) {
        motor_pwm[ch]->period_us(50);  // 20 kHz, the report's st.period(.00005)
        motor_pwm[ch]->write(0.0f);
    }
    flex_adc.format(8, 0);
    flex_adc.frequency(1000000);
    host.set_blocking(false);
    flash.init();
    node_init(&node, FIRMWARE_VERSION, device_id(), CAPABILITIES, &factory_storage);
    Watchdog::get_instance().start(250);  // a hung loop resets the MCU, and a reset drives every pin low
    control_tick.attach(&on_tick, 1ms);

    uint8_t pending[NODE_TX_CAPACITY];
    size_t pending_length = 0, pending_sent = 0;
    while (true) {
        uint8_t received[64];
        ssize_t n = host.read(received, sizeof received);  // non-blocking: -EAGAIN when empty
        if (n > 0) {
            node_receive(&node, received, (size_t)n, us_ticker_read());
        }
        if (tick_due) {
            tick_due = false;
            node_inputs_t in;
            node_outputs_t out;
            sample(&in);
            node_tick(&node, us_ticker_read(), TICK_US, &in, &out);
            apply(&out, &in);
            led_session = node.session_open;
            led_estop = node.estop;
            led_limit = (node.previous_status & (WIRE_STATUS_PRESSURE_LIMIT_PROXIMAL | WIRE_STATUS_PRESSURE_LIMIT_DISTAL |
                                                 WIRE_STATUS_END_STOP_PROXIMAL | WIRE_STATUS_END_STOP_DISTAL)) != 0;
        }
        if (pending_sent == pending_length) {
            pending_length = node_take_output(&node, pending, sizeof pending);
            pending_sent = 0;
        }
        if (pending_sent < pending_length) {
            ssize_t written = host.write(pending + pending_sent, pending_length - pending_sent);
            if (written > 0) {
                pending_sent += (size_t)written;
            }
        }
        Watchdog::get_instance().kick();
    }
}
