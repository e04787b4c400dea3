/* The firmware node driven by a script, for the cross-test against the Python emulator.
 *
 *   node_tool FIRMWARE_VERSION DEVICE_ID CAPABILITIES < script
 *
 * Script lines:
 *   r T HEX                                   bytes HEX arrive from the host at T µs
 *   t T PERIOD P0 PR0 TO0 P1 PR1 TO1 F0 F1 F2 BUTTON
 *                                             one tick with those raw inputs
 *   w FAILING                                 from now, storage writes fail (1) or succeed (0)
 * After each tick it prints "o DUTY0 EN0 DUTY1 EN1" and, when the node queued bytes,
 * "x HEX". The Python twin (exo_driver.emulated_firmware) must print the same. The node's
 * storage is in memory and starts empty, as the twin's MemoryStorage. */
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../core/node.h"

static struct {
    bool kept;
    bool failing;
    uint8_t record[WIRE_FACTORY_RECORD_BYTES];
} memory;

static bool memory_read(void *context, uint8_t record[WIRE_FACTORY_RECORD_BYTES])
{
    (void)context;
    if (memory.kept) {
        memcpy(record, memory.record, WIRE_FACTORY_RECORD_BYTES);
    }
    return memory.kept;
}

static bool memory_write(void *context, const uint8_t record[WIRE_FACTORY_RECORD_BYTES])
{
    (void)context;
    if (memory.failing) {
        return false;
    }
    memcpy(memory.record, record, WIRE_FACTORY_RECORD_BYTES);
    memory.kept = true;
    return true;
}

int main(int argc, char **argv)
{
    if (argc != 4) {
        fprintf(stderr, "usage: node_tool FIRMWARE_VERSION DEVICE_ID CAPABILITIES < script\n");
        return 2;
    }
    static node_t node;
    static const node_storage_t storage = {memory_read, memory_write, NULL};
    node_init(&node, argv[1], strtoull(argv[2], NULL, 10), (uint32_t)strtoul(argv[3], NULL, 10), &storage);
    char line[4096];
    while (fgets(line, sizeof line, stdin)) {
        if (line[0] == 'w') {
            memory.failing = line[2] == '1';
        } else if (line[0] == 'r') {
            unsigned long long t;
            char hex[4000];
            if (sscanf(line, "r %llu %3999s", &t, hex) != 2) {
                continue;
            }
            uint8_t bytes[2000];
            size_t n = strlen(hex) / 2;
            for (size_t i = 0; i < n; i++) {
                unsigned byte;
                sscanf(hex + 2 * i, "%2x", &byte);
                bytes[i] = (uint8_t)byte;
            }
            node_receive(&node, bytes, n, (uint32_t)t);
        } else if (line[0] == 't') {
            unsigned long long t, period;
            unsigned v[10];
            if (sscanf(line, "t %llu %llu %u %u %u %u %u %u %u %u %u %u", &t, &period, &v[0], &v[1], &v[2], &v[3],
                       &v[4], &v[5], &v[6], &v[7], &v[8], &v[9]) != 12) {
                fprintf(stderr, "node_tool: bad tick line: %s", line);
                return 2;
            }
            node_inputs_t in = {
                .plunger = {(uint16_t)v[0], (uint16_t)v[3]},
                .pressure = {(uint16_t)v[1], (uint16_t)v[4]},
                .touch = {(uint16_t)v[2], (uint16_t)v[5]},
                .flex = {(uint16_t)v[6], (uint16_t)v[7], (uint16_t)v[8]},
                .estop_button = v[9] != 0,
            };
            node_outputs_t out;
            node_tick(&node, (uint32_t)t, (uint32_t)period, &in, &out);
            printf("o %d %d %d %d\n", out.duty[0], out.enable[0], out.duty[1], out.enable[1]);
            uint8_t bytes[NODE_TX_CAPACITY];
            size_t n = node_take_output(&node, bytes, sizeof bytes);
            if (n) {
                printf("x ");
                for (size_t i = 0; i < n; i++) {
                    printf("%02x", bytes[i]);
                }
                printf("\n");
            }
        }
    }
    return 0;
}
