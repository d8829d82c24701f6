/* Golden-vector check of the generated codec, generated from vectors.json by
 * firmware_proto/codegen.py. Prints one line per vector: name and packed bytes.
 * Exit status: the number of failed checks (0 = all agree). */

#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "dmadrive_can.h"
#include "dmadrive_protocol.h"

#define CHECK(cond, what) do { if (!(cond)) { fprintf(stderr, "FAIL %s\n", what); failures++; } } while (0)

static void print_frame(const char *name, const uint8_t *data, int size)
{
    int i;
    printf("%s ", name);
    for (i = 0; i < size; i++) {
        printf("%02x", data[i]);
    }
    printf("\n");
}

/* sync_zero */
static int check_0(void)
{
    static const uint8_t expected[1] = {0x00u};
    uint8_t packed[8];
    struct dmadrive_can_sync_t msg;
    struct dmadrive_can_sync_t back;
    int failures = 0;
    int size;
    dmadrive_can_sync_init(&msg);
    msg.cycle = 0;
    CHECK(dmadrive_can_sync_cycle_encode(0) == msg.cycle, "sync_zero: Cycle encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_sync_pack(packed, &msg, sizeof(packed));
    CHECK(size == 1, "sync_zero: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "sync_zero: packed bytes");
    print_frame("sync_zero", packed, size);
    CHECK(dmadrive_can_sync_unpack(&back, expected, sizeof(expected)) == 0, "sync_zero: unpack");
    CHECK(back.cycle == msg.cycle, "sync_zero: Cycle unpack");
    return failures;
}

/* sync_max */
static int check_1(void)
{
    static const uint8_t expected[1] = {0xFFu};
    uint8_t packed[8];
    struct dmadrive_can_sync_t msg;
    struct dmadrive_can_sync_t back;
    int failures = 0;
    int size;
    dmadrive_can_sync_init(&msg);
    msg.cycle = 255;
    CHECK(dmadrive_can_sync_cycle_encode(255) == msg.cycle, "sync_max: Cycle encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_sync_pack(packed, &msg, sizeof(packed));
    CHECK(size == 1, "sync_max: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "sync_max: packed bytes");
    print_frame("sync_max", packed, size);
    CHECK(dmadrive_can_sync_unpack(&back, expected, sizeof(expected)) == 0, "sync_max: unpack");
    CHECK(back.cycle == msg.cycle, "sync_max: Cycle unpack");
    return failures;
}

/* command_zero */
static int check_2(void)
{
    static const uint8_t expected[5] = {0x00u, 0x00u, 0x00u, 0x00u, 0x00u};
    uint8_t packed[8];
    struct dmadrive_can_command_t msg;
    struct dmadrive_can_command_t back;
    int failures = 0;
    int size;
    dmadrive_can_command_init(&msg);
    msg.cycle = 0;
    msg.tau_sun = 0;
    msg.tau_ring = 0;
    CHECK(dmadrive_can_command_cycle_encode(0) == msg.cycle, "command_zero: Cycle encode");
    CHECK(dmadrive_can_command_tau_sun_encode(0.0) == msg.tau_sun, "command_zero: TauSun encode");
    CHECK(dmadrive_can_command_tau_ring_encode(0.0) == msg.tau_ring, "command_zero: TauRing encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_command_pack(packed, &msg, sizeof(packed));
    CHECK(size == 5, "command_zero: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "command_zero: packed bytes");
    print_frame("command_zero", packed, size);
    CHECK(dmadrive_can_command_unpack(&back, expected, sizeof(expected)) == 0, "command_zero: unpack");
    CHECK(back.cycle == msg.cycle, "command_zero: Cycle unpack");
    CHECK(back.tau_sun == msg.tau_sun, "command_zero: TauSun unpack");
    CHECK(back.tau_ring == msg.tau_ring, "command_zero: TauRing unpack");
    return failures;
}

/* command_max_min */
static int check_3(void)
{
    static const uint8_t expected[5] = {0x11u, 0xA8u, 0x61u, 0x58u, 0x9Eu};
    uint8_t packed[8];
    struct dmadrive_can_command_t msg;
    struct dmadrive_can_command_t back;
    int failures = 0;
    int size;
    dmadrive_can_command_init(&msg);
    msg.cycle = 17;
    msg.tau_sun = 25000;
    msg.tau_ring = -25000;
    CHECK(dmadrive_can_command_cycle_encode(17) == msg.cycle, "command_max_min: Cycle encode");
    CHECK(dmadrive_can_command_tau_sun_encode(0.5) == msg.tau_sun, "command_max_min: TauSun encode");
    CHECK(dmadrive_can_command_tau_ring_encode(-0.5) == msg.tau_ring, "command_max_min: TauRing encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_command_pack(packed, &msg, sizeof(packed));
    CHECK(size == 5, "command_max_min: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "command_max_min: packed bytes");
    print_frame("command_max_min", packed, size);
    CHECK(dmadrive_can_command_unpack(&back, expected, sizeof(expected)) == 0, "command_max_min: unpack");
    CHECK(back.cycle == msg.cycle, "command_max_min: Cycle unpack");
    CHECK(back.tau_sun == msg.tau_sun, "command_max_min: TauSun unpack");
    CHECK(back.tau_ring == msg.tau_ring, "command_max_min: TauRing unpack");
    return failures;
}

/* command_resolution */
static int check_4(void)
{
    static const uint8_t expected[5] = {0xFFu, 0x01u, 0x00u, 0xFFu, 0xFFu};
    uint8_t packed[8];
    struct dmadrive_can_command_t msg;
    struct dmadrive_can_command_t back;
    int failures = 0;
    int size;
    dmadrive_can_command_init(&msg);
    msg.cycle = 255;
    msg.tau_sun = 1;
    msg.tau_ring = -1;
    CHECK(dmadrive_can_command_cycle_encode(255) == msg.cycle, "command_resolution: Cycle encode");
    CHECK(dmadrive_can_command_tau_sun_encode(2e-05) == msg.tau_sun, "command_resolution: TauSun encode");
    CHECK(dmadrive_can_command_tau_ring_encode(-2e-05) == msg.tau_ring, "command_resolution: TauRing encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_command_pack(packed, &msg, sizeof(packed));
    CHECK(size == 5, "command_resolution: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "command_resolution: packed bytes");
    print_frame("command_resolution", packed, size);
    CHECK(dmadrive_can_command_unpack(&back, expected, sizeof(expected)) == 0, "command_resolution: unpack");
    CHECK(back.cycle == msg.cycle, "command_resolution: Cycle unpack");
    CHECK(back.tau_sun == msg.tau_sun, "command_resolution: TauSun unpack");
    CHECK(back.tau_ring == msg.tau_ring, "command_resolution: TauRing unpack");
    return failures;
}

/* command_typical */
static int check_5(void)
{
    static const uint8_t expected[5] = {0x80u, 0x1Au, 0x18u, 0x14u, 0xF7u};
    uint8_t packed[8];
    struct dmadrive_can_command_t msg;
    struct dmadrive_can_command_t back;
    int failures = 0;
    int size;
    dmadrive_can_command_init(&msg);
    msg.cycle = 128;
    msg.tau_sun = 6170;
    msg.tau_ring = -2284;
    CHECK(dmadrive_can_command_cycle_encode(128) == msg.cycle, "command_typical: Cycle encode");
    CHECK(dmadrive_can_command_tau_sun_encode(0.1234) == msg.tau_sun, "command_typical: TauSun encode");
    CHECK(dmadrive_can_command_tau_ring_encode(-0.04568) == msg.tau_ring, "command_typical: TauRing encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_command_pack(packed, &msg, sizeof(packed));
    CHECK(size == 5, "command_typical: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "command_typical: packed bytes");
    print_frame("command_typical", packed, size);
    CHECK(dmadrive_can_command_unpack(&back, expected, sizeof(expected)) == 0, "command_typical: unpack");
    CHECK(back.cycle == msg.cycle, "command_typical: Cycle unpack");
    CHECK(back.tau_sun == msg.tau_sun, "command_typical: TauSun unpack");
    CHECK(back.tau_ring == msg.tau_ring, "command_typical: TauRing unpack");
    return failures;
}

/* feedback_zero */
static int check_6(void)
{
    static const uint8_t expected[8] = {0x00u, 0x00u, 0x00u, 0x00u, 0x00u, 0x00u, 0x00u, 0x00u};
    uint8_t packed[8];
    struct dmadrive_can_feedback_t msg;
    struct dmadrive_can_feedback_t back;
    int failures = 0;
    int size;
    dmadrive_can_feedback_init(&msg);
    msg.cycle = 0;
    msg.status_enabled = 0;
    msg.status_fault = 0;
    msg.status_current_limited = 0;
    msg.status_command_missed = 0;
    msg.position = 0;
    msg.velocity = 0;
    msg.current = 0;
    CHECK(dmadrive_can_feedback_cycle_encode(0) == msg.cycle, "feedback_zero: Cycle encode");
    CHECK(dmadrive_can_feedback_status_enabled_encode(0) == msg.status_enabled, "feedback_zero: StatusEnabled encode");
    CHECK(dmadrive_can_feedback_status_fault_encode(0) == msg.status_fault, "feedback_zero: StatusFault encode");
    CHECK(dmadrive_can_feedback_status_current_limited_encode(0) == msg.status_current_limited, "feedback_zero: StatusCurrentLimited encode");
    CHECK(dmadrive_can_feedback_status_command_missed_encode(0) == msg.status_command_missed, "feedback_zero: StatusCommandMissed encode");
    CHECK(dmadrive_can_feedback_position_encode(0.0) == msg.position, "feedback_zero: Position encode");
    CHECK(dmadrive_can_feedback_velocity_encode(0.0) == msg.velocity, "feedback_zero: Velocity encode");
    CHECK(dmadrive_can_feedback_current_encode(0.0) == msg.current, "feedback_zero: Current encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_feedback_pack(packed, &msg, sizeof(packed));
    CHECK(size == 8, "feedback_zero: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "feedback_zero: packed bytes");
    print_frame("feedback_zero", packed, size);
    CHECK(dmadrive_can_feedback_unpack(&back, expected, sizeof(expected)) == 0, "feedback_zero: unpack");
    CHECK(back.cycle == msg.cycle, "feedback_zero: Cycle unpack");
    CHECK(back.status_enabled == msg.status_enabled, "feedback_zero: StatusEnabled unpack");
    CHECK(back.status_fault == msg.status_fault, "feedback_zero: StatusFault unpack");
    CHECK(back.status_current_limited == msg.status_current_limited, "feedback_zero: StatusCurrentLimited unpack");
    CHECK(back.status_command_missed == msg.status_command_missed, "feedback_zero: StatusCommandMissed unpack");
    CHECK(back.position == msg.position, "feedback_zero: Position unpack");
    CHECK(back.velocity == msg.velocity, "feedback_zero: Velocity unpack");
    CHECK(back.current == msg.current, "feedback_zero: Current unpack");
    return failures;
}

/* feedback_max */
static int check_7(void)
{
    static const uint8_t expected[8] = {0xFFu, 0xF5u, 0xFFu, 0x7Fu, 0xFFu, 0xFFu, 0xFDu, 0x7Fu};
    uint8_t packed[8];
    struct dmadrive_can_feedback_t msg;
    struct dmadrive_can_feedback_t back;
    int failures = 0;
    int size;
    dmadrive_can_feedback_init(&msg);
    msg.cycle = 255;
    msg.status_enabled = 1;
    msg.status_fault = 0;
    msg.status_current_limited = 1;
    msg.status_command_missed = 0;
    msg.position = 524287;
    msg.velocity = 131071;
    msg.current = 8191;
    CHECK(dmadrive_can_feedback_cycle_encode(255) == msg.cycle, "feedback_max: Cycle encode");
    CHECK(dmadrive_can_feedback_status_enabled_encode(1) == msg.status_enabled, "feedback_max: StatusEnabled encode");
    CHECK(dmadrive_can_feedback_status_fault_encode(0) == msg.status_fault, "feedback_max: StatusFault encode");
    CHECK(dmadrive_can_feedback_status_current_limited_encode(1) == msg.status_current_limited, "feedback_max: StatusCurrentLimited encode");
    CHECK(dmadrive_can_feedback_status_command_missed_encode(0) == msg.status_command_missed, "feedback_max: StatusCommandMissed encode");
    CHECK(dmadrive_can_feedback_position_encode(131.07175) == msg.position, "feedback_max: Position encode");
    CHECK(dmadrive_can_feedback_velocity_encode(1310.71) == msg.velocity, "feedback_max: Velocity encode");
    CHECK(dmadrive_can_feedback_current_encode(16.382) == msg.current, "feedback_max: Current encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_feedback_pack(packed, &msg, sizeof(packed));
    CHECK(size == 8, "feedback_max: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "feedback_max: packed bytes");
    print_frame("feedback_max", packed, size);
    CHECK(dmadrive_can_feedback_unpack(&back, expected, sizeof(expected)) == 0, "feedback_max: unpack");
    CHECK(back.cycle == msg.cycle, "feedback_max: Cycle unpack");
    CHECK(back.status_enabled == msg.status_enabled, "feedback_max: StatusEnabled unpack");
    CHECK(back.status_fault == msg.status_fault, "feedback_max: StatusFault unpack");
    CHECK(back.status_current_limited == msg.status_current_limited, "feedback_max: StatusCurrentLimited unpack");
    CHECK(back.status_command_missed == msg.status_command_missed, "feedback_max: StatusCommandMissed unpack");
    CHECK(back.position == msg.position, "feedback_max: Position unpack");
    CHECK(back.velocity == msg.velocity, "feedback_max: Velocity unpack");
    CHECK(back.current == msg.current, "feedback_max: Current unpack");
    return failures;
}

/* feedback_min */
static int check_8(void)
{
    static const uint8_t expected[8] = {0x01u, 0x0Au, 0x00u, 0x80u, 0x00u, 0x00u, 0x02u, 0x80u};
    uint8_t packed[8];
    struct dmadrive_can_feedback_t msg;
    struct dmadrive_can_feedback_t back;
    int failures = 0;
    int size;
    dmadrive_can_feedback_init(&msg);
    msg.cycle = 1;
    msg.status_enabled = 0;
    msg.status_fault = 1;
    msg.status_current_limited = 0;
    msg.status_command_missed = 1;
    msg.position = -524288;
    msg.velocity = -131072;
    msg.current = -8192;
    CHECK(dmadrive_can_feedback_cycle_encode(1) == msg.cycle, "feedback_min: Cycle encode");
    CHECK(dmadrive_can_feedback_status_enabled_encode(0) == msg.status_enabled, "feedback_min: StatusEnabled encode");
    CHECK(dmadrive_can_feedback_status_fault_encode(1) == msg.status_fault, "feedback_min: StatusFault encode");
    CHECK(dmadrive_can_feedback_status_current_limited_encode(0) == msg.status_current_limited, "feedback_min: StatusCurrentLimited encode");
    CHECK(dmadrive_can_feedback_status_command_missed_encode(1) == msg.status_command_missed, "feedback_min: StatusCommandMissed encode");
    CHECK(dmadrive_can_feedback_position_encode(-131.072) == msg.position, "feedback_min: Position encode");
    CHECK(dmadrive_can_feedback_velocity_encode(-1310.72) == msg.velocity, "feedback_min: Velocity encode");
    CHECK(dmadrive_can_feedback_current_encode(-16.384) == msg.current, "feedback_min: Current encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_feedback_pack(packed, &msg, sizeof(packed));
    CHECK(size == 8, "feedback_min: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "feedback_min: packed bytes");
    print_frame("feedback_min", packed, size);
    CHECK(dmadrive_can_feedback_unpack(&back, expected, sizeof(expected)) == 0, "feedback_min: unpack");
    CHECK(back.cycle == msg.cycle, "feedback_min: Cycle unpack");
    CHECK(back.status_enabled == msg.status_enabled, "feedback_min: StatusEnabled unpack");
    CHECK(back.status_fault == msg.status_fault, "feedback_min: StatusFault unpack");
    CHECK(back.status_current_limited == msg.status_current_limited, "feedback_min: StatusCurrentLimited unpack");
    CHECK(back.status_command_missed == msg.status_command_missed, "feedback_min: StatusCommandMissed unpack");
    CHECK(back.position == msg.position, "feedback_min: Position unpack");
    CHECK(back.velocity == msg.velocity, "feedback_min: Velocity unpack");
    CHECK(back.current == msg.current, "feedback_min: Current unpack");
    return failures;
}

/* feedback_typical */
static int check_9(void)
{
    static const uint8_t expected[8] = {0x2Au, 0x91u, 0xEEu, 0xFCu, 0x88u, 0xCCu, 0x64u, 0x13u};
    uint8_t packed[8];
    struct dmadrive_can_feedback_t msg;
    struct dmadrive_can_feedback_t back;
    int failures = 0;
    int size;
    dmadrive_can_feedback_init(&msg);
    msg.cycle = 42;
    msg.status_enabled = 1;
    msg.status_fault = 0;
    msg.status_current_limited = 0;
    msg.status_command_missed = 0;
    msg.position = -12567;
    msg.velocity = 52360;
    msg.current = 1241;
    CHECK(dmadrive_can_feedback_cycle_encode(42) == msg.cycle, "feedback_typical: Cycle encode");
    CHECK(dmadrive_can_feedback_status_enabled_encode(1) == msg.status_enabled, "feedback_typical: StatusEnabled encode");
    CHECK(dmadrive_can_feedback_status_fault_encode(0) == msg.status_fault, "feedback_typical: StatusFault encode");
    CHECK(dmadrive_can_feedback_status_current_limited_encode(0) == msg.status_current_limited, "feedback_typical: StatusCurrentLimited encode");
    CHECK(dmadrive_can_feedback_status_command_missed_encode(0) == msg.status_command_missed, "feedback_typical: StatusCommandMissed encode");
    CHECK(dmadrive_can_feedback_position_encode(-3.14175) == msg.position, "feedback_typical: Position encode");
    CHECK(dmadrive_can_feedback_velocity_encode(523.6) == msg.velocity, "feedback_typical: Velocity encode");
    CHECK(dmadrive_can_feedback_current_encode(2.482) == msg.current, "feedback_typical: Current encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_feedback_pack(packed, &msg, sizeof(packed));
    CHECK(size == 8, "feedback_typical: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "feedback_typical: packed bytes");
    print_frame("feedback_typical", packed, size);
    CHECK(dmadrive_can_feedback_unpack(&back, expected, sizeof(expected)) == 0, "feedback_typical: unpack");
    CHECK(back.cycle == msg.cycle, "feedback_typical: Cycle unpack");
    CHECK(back.status_enabled == msg.status_enabled, "feedback_typical: StatusEnabled unpack");
    CHECK(back.status_fault == msg.status_fault, "feedback_typical: StatusFault unpack");
    CHECK(back.status_current_limited == msg.status_current_limited, "feedback_typical: StatusCurrentLimited unpack");
    CHECK(back.status_command_missed == msg.status_command_missed, "feedback_typical: StatusCommandMissed unpack");
    CHECK(back.position == msg.position, "feedback_typical: Position unpack");
    CHECK(back.velocity == msg.velocity, "feedback_typical: Velocity unpack");
    CHECK(back.current == msg.current, "feedback_typical: Current unpack");
    return failures;
}

/* state_request_enable */
static int check_10(void)
{
    static const uint8_t expected[1] = {0x01u};
    uint8_t packed[8];
    struct dmadrive_can_state_request_t msg;
    struct dmadrive_can_state_request_t back;
    int failures = 0;
    int size;
    dmadrive_can_state_request_init(&msg);
    msg.request = 1;
    CHECK(dmadrive_can_state_request_request_encode(1) == msg.request, "state_request_enable: Request encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_state_request_pack(packed, &msg, sizeof(packed));
    CHECK(size == 1, "state_request_enable: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "state_request_enable: packed bytes");
    print_frame("state_request_enable", packed, size);
    CHECK(dmadrive_can_state_request_unpack(&back, expected, sizeof(expected)) == 0, "state_request_enable: unpack");
    CHECK(back.request == msg.request, "state_request_enable: Request unpack");
    return failures;
}

/* state_request_disable */
static int check_11(void)
{
    static const uint8_t expected[1] = {0x02u};
    uint8_t packed[8];
    struct dmadrive_can_state_request_t msg;
    struct dmadrive_can_state_request_t back;
    int failures = 0;
    int size;
    dmadrive_can_state_request_init(&msg);
    msg.request = 2;
    CHECK(dmadrive_can_state_request_request_encode(2) == msg.request, "state_request_disable: Request encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_state_request_pack(packed, &msg, sizeof(packed));
    CHECK(size == 1, "state_request_disable: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "state_request_disable: packed bytes");
    print_frame("state_request_disable", packed, size);
    CHECK(dmadrive_can_state_request_unpack(&back, expected, sizeof(expected)) == 0, "state_request_disable: unpack");
    CHECK(back.request == msg.request, "state_request_disable: Request unpack");
    return failures;
}

/* state_request_clear_faults */
static int check_12(void)
{
    static const uint8_t expected[1] = {0x03u};
    uint8_t packed[8];
    struct dmadrive_can_state_request_t msg;
    struct dmadrive_can_state_request_t back;
    int failures = 0;
    int size;
    dmadrive_can_state_request_init(&msg);
    msg.request = 3;
    CHECK(dmadrive_can_state_request_request_encode(3) == msg.request, "state_request_clear_faults: Request encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_state_request_pack(packed, &msg, sizeof(packed));
    CHECK(size == 1, "state_request_clear_faults: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "state_request_clear_faults: packed bytes");
    print_frame("state_request_clear_faults", packed, size);
    CHECK(dmadrive_can_state_request_unpack(&back, expected, sizeof(expected)) == 0, "state_request_clear_faults: unpack");
    CHECK(back.request == msg.request, "state_request_clear_faults: Request unpack");
    return failures;
}

/* heartbeat_idle */
static int check_13(void)
{
    static const uint8_t expected[4] = {0x01u, 0x00u, 0x00u, 0x02u};
    uint8_t packed[8];
    struct dmadrive_can_heartbeat_t msg;
    struct dmadrive_can_heartbeat_t back;
    int failures = 0;
    int size;
    dmadrive_can_heartbeat_init(&msg);
    msg.state = 1;
    msg.fault_watchdog = 0;
    msg.fault_over_current = 0;
    msg.fault_over_temperature = 0;
    msg.fault_under_voltage = 0;
    msg.fault_encoder = 0;
    msg.fault_velocity_limit = 0;
    msg.fault_command_invalid = 0;
    msg.fault_sync_lost = 0;
    msg.fault_speed_envelope = 0;
    msg.fault_reserved = 0;
    msg.protocol_version = 2;
    CHECK(dmadrive_can_heartbeat_state_encode(1) == msg.state, "heartbeat_idle: State encode");
    CHECK(dmadrive_can_heartbeat_fault_watchdog_encode(0) == msg.fault_watchdog, "heartbeat_idle: FaultWatchdog encode");
    CHECK(dmadrive_can_heartbeat_fault_over_current_encode(0) == msg.fault_over_current, "heartbeat_idle: FaultOverCurrent encode");
    CHECK(dmadrive_can_heartbeat_fault_over_temperature_encode(0) == msg.fault_over_temperature, "heartbeat_idle: FaultOverTemperature encode");
    CHECK(dmadrive_can_heartbeat_fault_under_voltage_encode(0) == msg.fault_under_voltage, "heartbeat_idle: FaultUnderVoltage encode");
    CHECK(dmadrive_can_heartbeat_fault_encoder_encode(0) == msg.fault_encoder, "heartbeat_idle: FaultEncoder encode");
    CHECK(dmadrive_can_heartbeat_fault_velocity_limit_encode(0) == msg.fault_velocity_limit, "heartbeat_idle: FaultVelocityLimit encode");
    CHECK(dmadrive_can_heartbeat_fault_command_invalid_encode(0) == msg.fault_command_invalid, "heartbeat_idle: FaultCommandInvalid encode");
    CHECK(dmadrive_can_heartbeat_fault_sync_lost_encode(0) == msg.fault_sync_lost, "heartbeat_idle: FaultSyncLost encode");
    CHECK(dmadrive_can_heartbeat_fault_speed_envelope_encode(0) == msg.fault_speed_envelope, "heartbeat_idle: FaultSpeedEnvelope encode");
    CHECK(dmadrive_can_heartbeat_fault_reserved_encode(0) == msg.fault_reserved, "heartbeat_idle: FaultReserved encode");
    CHECK(dmadrive_can_heartbeat_protocol_version_encode(2) == msg.protocol_version, "heartbeat_idle: ProtocolVersion encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_heartbeat_pack(packed, &msg, sizeof(packed));
    CHECK(size == 4, "heartbeat_idle: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "heartbeat_idle: packed bytes");
    print_frame("heartbeat_idle", packed, size);
    CHECK(dmadrive_can_heartbeat_unpack(&back, expected, sizeof(expected)) == 0, "heartbeat_idle: unpack");
    CHECK(back.state == msg.state, "heartbeat_idle: State unpack");
    CHECK(back.fault_watchdog == msg.fault_watchdog, "heartbeat_idle: FaultWatchdog unpack");
    CHECK(back.fault_over_current == msg.fault_over_current, "heartbeat_idle: FaultOverCurrent unpack");
    CHECK(back.fault_over_temperature == msg.fault_over_temperature, "heartbeat_idle: FaultOverTemperature unpack");
    CHECK(back.fault_under_voltage == msg.fault_under_voltage, "heartbeat_idle: FaultUnderVoltage unpack");
    CHECK(back.fault_encoder == msg.fault_encoder, "heartbeat_idle: FaultEncoder unpack");
    CHECK(back.fault_velocity_limit == msg.fault_velocity_limit, "heartbeat_idle: FaultVelocityLimit unpack");
    CHECK(back.fault_command_invalid == msg.fault_command_invalid, "heartbeat_idle: FaultCommandInvalid unpack");
    CHECK(back.fault_sync_lost == msg.fault_sync_lost, "heartbeat_idle: FaultSyncLost unpack");
    CHECK(back.fault_speed_envelope == msg.fault_speed_envelope, "heartbeat_idle: FaultSpeedEnvelope unpack");
    CHECK(back.fault_reserved == msg.fault_reserved, "heartbeat_idle: FaultReserved unpack");
    CHECK(back.protocol_version == msg.protocol_version, "heartbeat_idle: ProtocolVersion unpack");
    return failures;
}

/* heartbeat_fault_watchdog_sync_lost */
static int check_14(void)
{
    static const uint8_t expected[4] = {0x03u, 0x81u, 0x01u, 0x02u};
    uint8_t packed[8];
    struct dmadrive_can_heartbeat_t msg;
    struct dmadrive_can_heartbeat_t back;
    int failures = 0;
    int size;
    dmadrive_can_heartbeat_init(&msg);
    msg.state = 3;
    msg.fault_watchdog = 1;
    msg.fault_over_current = 0;
    msg.fault_over_temperature = 0;
    msg.fault_under_voltage = 0;
    msg.fault_encoder = 0;
    msg.fault_velocity_limit = 0;
    msg.fault_command_invalid = 0;
    msg.fault_sync_lost = 1;
    msg.fault_speed_envelope = 1;
    msg.fault_reserved = 0;
    msg.protocol_version = 2;
    CHECK(dmadrive_can_heartbeat_state_encode(3) == msg.state, "heartbeat_fault_watchdog_sync_lost: State encode");
    CHECK(dmadrive_can_heartbeat_fault_watchdog_encode(1) == msg.fault_watchdog, "heartbeat_fault_watchdog_sync_lost: FaultWatchdog encode");
    CHECK(dmadrive_can_heartbeat_fault_over_current_encode(0) == msg.fault_over_current, "heartbeat_fault_watchdog_sync_lost: FaultOverCurrent encode");
    CHECK(dmadrive_can_heartbeat_fault_over_temperature_encode(0) == msg.fault_over_temperature, "heartbeat_fault_watchdog_sync_lost: FaultOverTemperature encode");
    CHECK(dmadrive_can_heartbeat_fault_under_voltage_encode(0) == msg.fault_under_voltage, "heartbeat_fault_watchdog_sync_lost: FaultUnderVoltage encode");
    CHECK(dmadrive_can_heartbeat_fault_encoder_encode(0) == msg.fault_encoder, "heartbeat_fault_watchdog_sync_lost: FaultEncoder encode");
    CHECK(dmadrive_can_heartbeat_fault_velocity_limit_encode(0) == msg.fault_velocity_limit, "heartbeat_fault_watchdog_sync_lost: FaultVelocityLimit encode");
    CHECK(dmadrive_can_heartbeat_fault_command_invalid_encode(0) == msg.fault_command_invalid, "heartbeat_fault_watchdog_sync_lost: FaultCommandInvalid encode");
    CHECK(dmadrive_can_heartbeat_fault_sync_lost_encode(1) == msg.fault_sync_lost, "heartbeat_fault_watchdog_sync_lost: FaultSyncLost encode");
    CHECK(dmadrive_can_heartbeat_fault_speed_envelope_encode(1) == msg.fault_speed_envelope, "heartbeat_fault_watchdog_sync_lost: FaultSpeedEnvelope encode");
    CHECK(dmadrive_can_heartbeat_fault_reserved_encode(0) == msg.fault_reserved, "heartbeat_fault_watchdog_sync_lost: FaultReserved encode");
    CHECK(dmadrive_can_heartbeat_protocol_version_encode(2) == msg.protocol_version, "heartbeat_fault_watchdog_sync_lost: ProtocolVersion encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_heartbeat_pack(packed, &msg, sizeof(packed));
    CHECK(size == 4, "heartbeat_fault_watchdog_sync_lost: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "heartbeat_fault_watchdog_sync_lost: packed bytes");
    print_frame("heartbeat_fault_watchdog_sync_lost", packed, size);
    CHECK(dmadrive_can_heartbeat_unpack(&back, expected, sizeof(expected)) == 0, "heartbeat_fault_watchdog_sync_lost: unpack");
    CHECK(back.state == msg.state, "heartbeat_fault_watchdog_sync_lost: State unpack");
    CHECK(back.fault_watchdog == msg.fault_watchdog, "heartbeat_fault_watchdog_sync_lost: FaultWatchdog unpack");
    CHECK(back.fault_over_current == msg.fault_over_current, "heartbeat_fault_watchdog_sync_lost: FaultOverCurrent unpack");
    CHECK(back.fault_over_temperature == msg.fault_over_temperature, "heartbeat_fault_watchdog_sync_lost: FaultOverTemperature unpack");
    CHECK(back.fault_under_voltage == msg.fault_under_voltage, "heartbeat_fault_watchdog_sync_lost: FaultUnderVoltage unpack");
    CHECK(back.fault_encoder == msg.fault_encoder, "heartbeat_fault_watchdog_sync_lost: FaultEncoder unpack");
    CHECK(back.fault_velocity_limit == msg.fault_velocity_limit, "heartbeat_fault_watchdog_sync_lost: FaultVelocityLimit unpack");
    CHECK(back.fault_command_invalid == msg.fault_command_invalid, "heartbeat_fault_watchdog_sync_lost: FaultCommandInvalid unpack");
    CHECK(back.fault_sync_lost == msg.fault_sync_lost, "heartbeat_fault_watchdog_sync_lost: FaultSyncLost unpack");
    CHECK(back.fault_speed_envelope == msg.fault_speed_envelope, "heartbeat_fault_watchdog_sync_lost: FaultSpeedEnvelope unpack");
    CHECK(back.fault_reserved == msg.fault_reserved, "heartbeat_fault_watchdog_sync_lost: FaultReserved unpack");
    CHECK(back.protocol_version == msg.protocol_version, "heartbeat_fault_watchdog_sync_lost: ProtocolVersion unpack");
    return failures;
}

/* heartbeat_all_faults */
static int check_15(void)
{
    static const uint8_t expected[4] = {0x03u, 0xFFu, 0x01u, 0x02u};
    uint8_t packed[8];
    struct dmadrive_can_heartbeat_t msg;
    struct dmadrive_can_heartbeat_t back;
    int failures = 0;
    int size;
    dmadrive_can_heartbeat_init(&msg);
    msg.state = 3;
    msg.fault_watchdog = 1;
    msg.fault_over_current = 1;
    msg.fault_over_temperature = 1;
    msg.fault_under_voltage = 1;
    msg.fault_encoder = 1;
    msg.fault_velocity_limit = 1;
    msg.fault_command_invalid = 1;
    msg.fault_sync_lost = 1;
    msg.fault_speed_envelope = 1;
    msg.fault_reserved = 0;
    msg.protocol_version = 2;
    CHECK(dmadrive_can_heartbeat_state_encode(3) == msg.state, "heartbeat_all_faults: State encode");
    CHECK(dmadrive_can_heartbeat_fault_watchdog_encode(1) == msg.fault_watchdog, "heartbeat_all_faults: FaultWatchdog encode");
    CHECK(dmadrive_can_heartbeat_fault_over_current_encode(1) == msg.fault_over_current, "heartbeat_all_faults: FaultOverCurrent encode");
    CHECK(dmadrive_can_heartbeat_fault_over_temperature_encode(1) == msg.fault_over_temperature, "heartbeat_all_faults: FaultOverTemperature encode");
    CHECK(dmadrive_can_heartbeat_fault_under_voltage_encode(1) == msg.fault_under_voltage, "heartbeat_all_faults: FaultUnderVoltage encode");
    CHECK(dmadrive_can_heartbeat_fault_encoder_encode(1) == msg.fault_encoder, "heartbeat_all_faults: FaultEncoder encode");
    CHECK(dmadrive_can_heartbeat_fault_velocity_limit_encode(1) == msg.fault_velocity_limit, "heartbeat_all_faults: FaultVelocityLimit encode");
    CHECK(dmadrive_can_heartbeat_fault_command_invalid_encode(1) == msg.fault_command_invalid, "heartbeat_all_faults: FaultCommandInvalid encode");
    CHECK(dmadrive_can_heartbeat_fault_sync_lost_encode(1) == msg.fault_sync_lost, "heartbeat_all_faults: FaultSyncLost encode");
    CHECK(dmadrive_can_heartbeat_fault_speed_envelope_encode(1) == msg.fault_speed_envelope, "heartbeat_all_faults: FaultSpeedEnvelope encode");
    CHECK(dmadrive_can_heartbeat_fault_reserved_encode(0) == msg.fault_reserved, "heartbeat_all_faults: FaultReserved encode");
    CHECK(dmadrive_can_heartbeat_protocol_version_encode(2) == msg.protocol_version, "heartbeat_all_faults: ProtocolVersion encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_heartbeat_pack(packed, &msg, sizeof(packed));
    CHECK(size == 4, "heartbeat_all_faults: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "heartbeat_all_faults: packed bytes");
    print_frame("heartbeat_all_faults", packed, size);
    CHECK(dmadrive_can_heartbeat_unpack(&back, expected, sizeof(expected)) == 0, "heartbeat_all_faults: unpack");
    CHECK(back.state == msg.state, "heartbeat_all_faults: State unpack");
    CHECK(back.fault_watchdog == msg.fault_watchdog, "heartbeat_all_faults: FaultWatchdog unpack");
    CHECK(back.fault_over_current == msg.fault_over_current, "heartbeat_all_faults: FaultOverCurrent unpack");
    CHECK(back.fault_over_temperature == msg.fault_over_temperature, "heartbeat_all_faults: FaultOverTemperature unpack");
    CHECK(back.fault_under_voltage == msg.fault_under_voltage, "heartbeat_all_faults: FaultUnderVoltage unpack");
    CHECK(back.fault_encoder == msg.fault_encoder, "heartbeat_all_faults: FaultEncoder unpack");
    CHECK(back.fault_velocity_limit == msg.fault_velocity_limit, "heartbeat_all_faults: FaultVelocityLimit unpack");
    CHECK(back.fault_command_invalid == msg.fault_command_invalid, "heartbeat_all_faults: FaultCommandInvalid unpack");
    CHECK(back.fault_sync_lost == msg.fault_sync_lost, "heartbeat_all_faults: FaultSyncLost unpack");
    CHECK(back.fault_speed_envelope == msg.fault_speed_envelope, "heartbeat_all_faults: FaultSpeedEnvelope unpack");
    CHECK(back.fault_reserved == msg.fault_reserved, "heartbeat_all_faults: FaultReserved unpack");
    CHECK(back.protocol_version == msg.protocol_version, "heartbeat_all_faults: ProtocolVersion unpack");
    return failures;
}

/* param_set_watchdog_3 */
static int check_16(void)
{
    static const uint8_t expected[4] = {0x01u, 0x03u, 0x00u, 0x00u};
    uint8_t packed[8];
    struct dmadrive_can_param_set_t msg;
    struct dmadrive_can_param_set_t back;
    int failures = 0;
    int size;
    dmadrive_can_param_set_init(&msg);
    msg.param = 1;
    msg.watchdog_cycles = 3;
    CHECK(dmadrive_can_param_set_param_encode(1) == msg.param, "param_set_watchdog_3: Param encode");
    CHECK(dmadrive_can_param_set_watchdog_cycles_encode(3) == msg.watchdog_cycles, "param_set_watchdog_3: WatchdogCycles encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_param_set_pack(packed, &msg, sizeof(packed));
    CHECK(size == 4, "param_set_watchdog_3: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "param_set_watchdog_3: packed bytes");
    print_frame("param_set_watchdog_3", packed, size);
    CHECK(dmadrive_can_param_set_unpack(&back, expected, sizeof(expected)) == 0, "param_set_watchdog_3: unpack");
    CHECK(back.param == msg.param, "param_set_watchdog_3: Param unpack");
    CHECK(back.watchdog_cycles == msg.watchdog_cycles, "param_set_watchdog_3: WatchdogCycles unpack");
    return failures;
}

/* param_set_current_limit */
static int check_17(void)
{
    static const uint8_t expected[4] = {0x02u, 0x40u, 0x1Fu, 0x00u};
    uint8_t packed[8];
    struct dmadrive_can_param_set_t msg;
    struct dmadrive_can_param_set_t back;
    int failures = 0;
    int size;
    dmadrive_can_param_set_init(&msg);
    msg.param = 2;
    msg.current_limit = 8000;
    CHECK(dmadrive_can_param_set_param_encode(2) == msg.param, "param_set_current_limit: Param encode");
    CHECK(dmadrive_can_param_set_current_limit_encode(8.0) == msg.current_limit, "param_set_current_limit: CurrentLimit encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_param_set_pack(packed, &msg, sizeof(packed));
    CHECK(size == 4, "param_set_current_limit: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "param_set_current_limit: packed bytes");
    print_frame("param_set_current_limit", packed, size);
    CHECK(dmadrive_can_param_set_unpack(&back, expected, sizeof(expected)) == 0, "param_set_current_limit: unpack");
    CHECK(back.param == msg.param, "param_set_current_limit: Param unpack");
    CHECK(back.current_limit == msg.current_limit, "param_set_current_limit: CurrentLimit unpack");
    return failures;
}

/* param_set_torque_constant */
static int check_18(void)
{
    static const uint8_t expected[4] = {0x03u, 0xCCu, 0x0Bu, 0x00u};
    uint8_t packed[8];
    struct dmadrive_can_param_set_t msg;
    struct dmadrive_can_param_set_t back;
    int failures = 0;
    int size;
    dmadrive_can_param_set_init(&msg);
    msg.param = 3;
    msg.torque_constant = 3020;
    CHECK(dmadrive_can_param_set_param_encode(3) == msg.param, "param_set_torque_constant: Param encode");
    CHECK(dmadrive_can_param_set_torque_constant_encode(0.0302) == msg.torque_constant, "param_set_torque_constant: TorqueConstant encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_param_set_pack(packed, &msg, sizeof(packed));
    CHECK(size == 4, "param_set_torque_constant: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "param_set_torque_constant: packed bytes");
    print_frame("param_set_torque_constant", packed, size);
    CHECK(dmadrive_can_param_set_unpack(&back, expected, sizeof(expected)) == 0, "param_set_torque_constant: unpack");
    CHECK(back.param == msg.param, "param_set_torque_constant: Param unpack");
    CHECK(back.torque_constant == msg.torque_constant, "param_set_torque_constant: TorqueConstant unpack");
    return failures;
}

/* param_set_velocity_limit */
static int check_19(void)
{
    static const uint8_t expected[4] = {0x04u, 0xE0u, 0x2Eu, 0x00u};
    uint8_t packed[8];
    struct dmadrive_can_param_set_t msg;
    struct dmadrive_can_param_set_t back;
    int failures = 0;
    int size;
    dmadrive_can_param_set_init(&msg);
    msg.param = 4;
    msg.velocity_limit = 12000;
    CHECK(dmadrive_can_param_set_param_encode(4) == msg.param, "param_set_velocity_limit: Param encode");
    CHECK(dmadrive_can_param_set_velocity_limit_encode(1200.0) == msg.velocity_limit, "param_set_velocity_limit: VelocityLimit encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_param_set_pack(packed, &msg, sizeof(packed));
    CHECK(size == 4, "param_set_velocity_limit: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "param_set_velocity_limit: packed bytes");
    print_frame("param_set_velocity_limit", packed, size);
    CHECK(dmadrive_can_param_set_unpack(&back, expected, sizeof(expected)) == 0, "param_set_velocity_limit: unpack");
    CHECK(back.param == msg.param, "param_set_velocity_limit: Param unpack");
    CHECK(back.velocity_limit == msg.velocity_limit, "param_set_velocity_limit: VelocityLimit unpack");
    return failures;
}

/* param_set_heartbeat_period */
static int check_20(void)
{
    static const uint8_t expected[4] = {0x05u, 0x64u, 0x00u, 0x00u};
    uint8_t packed[8];
    struct dmadrive_can_param_set_t msg;
    struct dmadrive_can_param_set_t back;
    int failures = 0;
    int size;
    dmadrive_can_param_set_init(&msg);
    msg.param = 5;
    msg.heartbeat_period = 100;
    CHECK(dmadrive_can_param_set_param_encode(5) == msg.param, "param_set_heartbeat_period: Param encode");
    CHECK(dmadrive_can_param_set_heartbeat_period_encode(100) == msg.heartbeat_period, "param_set_heartbeat_period: HeartbeatPeriod encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_param_set_pack(packed, &msg, sizeof(packed));
    CHECK(size == 4, "param_set_heartbeat_period: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "param_set_heartbeat_period: packed bytes");
    print_frame("param_set_heartbeat_period", packed, size);
    CHECK(dmadrive_can_param_set_unpack(&back, expected, sizeof(expected)) == 0, "param_set_heartbeat_period: unpack");
    CHECK(back.param == msg.param, "param_set_heartbeat_period: Param unpack");
    CHECK(back.heartbeat_period == msg.heartbeat_period, "param_set_heartbeat_period: HeartbeatPeriod unpack");
    return failures;
}

/* param_get_watchdog */
static int check_21(void)
{
    static const uint8_t expected[1] = {0x01u};
    uint8_t packed[8];
    struct dmadrive_can_param_get_t msg;
    struct dmadrive_can_param_get_t back;
    int failures = 0;
    int size;
    dmadrive_can_param_get_init(&msg);
    msg.param = 1;
    CHECK(dmadrive_can_param_get_param_encode(1) == msg.param, "param_get_watchdog: Param encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_param_get_pack(packed, &msg, sizeof(packed));
    CHECK(size == 1, "param_get_watchdog: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "param_get_watchdog: packed bytes");
    print_frame("param_get_watchdog", packed, size);
    CHECK(dmadrive_can_param_get_unpack(&back, expected, sizeof(expected)) == 0, "param_get_watchdog: unpack");
    CHECK(back.param == msg.param, "param_get_watchdog: Param unpack");
    return failures;
}

/* param_get_heartbeat_period */
static int check_22(void)
{
    static const uint8_t expected[1] = {0x05u};
    uint8_t packed[8];
    struct dmadrive_can_param_get_t msg;
    struct dmadrive_can_param_get_t back;
    int failures = 0;
    int size;
    dmadrive_can_param_get_init(&msg);
    msg.param = 5;
    CHECK(dmadrive_can_param_get_param_encode(5) == msg.param, "param_get_heartbeat_period: Param encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_param_get_pack(packed, &msg, sizeof(packed));
    CHECK(size == 1, "param_get_heartbeat_period: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "param_get_heartbeat_period: packed bytes");
    print_frame("param_get_heartbeat_period", packed, size);
    CHECK(dmadrive_can_param_get_unpack(&back, expected, sizeof(expected)) == 0, "param_get_heartbeat_period: unpack");
    CHECK(back.param == msg.param, "param_get_heartbeat_period: Param unpack");
    return failures;
}

/* param_reply_watchdog_ok */
static int check_23(void)
{
    static const uint8_t expected[4] = {0x01u, 0x01u, 0x14u, 0x00u};
    uint8_t packed[8];
    struct dmadrive_can_param_reply_t msg;
    struct dmadrive_can_param_reply_t back;
    int failures = 0;
    int size;
    dmadrive_can_param_reply_init(&msg);
    msg.param = 1;
    msg.ok = 1;
    msg.reply_reserved = 0;
    msg.watchdog_cycles = 20;
    CHECK(dmadrive_can_param_reply_param_encode(1) == msg.param, "param_reply_watchdog_ok: Param encode");
    CHECK(dmadrive_can_param_reply_ok_encode(1) == msg.ok, "param_reply_watchdog_ok: Ok encode");
    CHECK(dmadrive_can_param_reply_reply_reserved_encode(0) == msg.reply_reserved, "param_reply_watchdog_ok: ReplyReserved encode");
    CHECK(dmadrive_can_param_reply_watchdog_cycles_encode(20) == msg.watchdog_cycles, "param_reply_watchdog_ok: WatchdogCycles encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_param_reply_pack(packed, &msg, sizeof(packed));
    CHECK(size == 4, "param_reply_watchdog_ok: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "param_reply_watchdog_ok: packed bytes");
    print_frame("param_reply_watchdog_ok", packed, size);
    CHECK(dmadrive_can_param_reply_unpack(&back, expected, sizeof(expected)) == 0, "param_reply_watchdog_ok: unpack");
    CHECK(back.param == msg.param, "param_reply_watchdog_ok: Param unpack");
    CHECK(back.ok == msg.ok, "param_reply_watchdog_ok: Ok unpack");
    CHECK(back.reply_reserved == msg.reply_reserved, "param_reply_watchdog_ok: ReplyReserved unpack");
    CHECK(back.watchdog_cycles == msg.watchdog_cycles, "param_reply_watchdog_ok: WatchdogCycles unpack");
    return failures;
}

/* param_reply_current_limit_error */
static int check_24(void)
{
    static const uint8_t expected[4] = {0x02u, 0x00u, 0x80u, 0x3Eu};
    uint8_t packed[8];
    struct dmadrive_can_param_reply_t msg;
    struct dmadrive_can_param_reply_t back;
    int failures = 0;
    int size;
    dmadrive_can_param_reply_init(&msg);
    msg.param = 2;
    msg.ok = 0;
    msg.reply_reserved = 0;
    msg.current_limit = 16000;
    CHECK(dmadrive_can_param_reply_param_encode(2) == msg.param, "param_reply_current_limit_error: Param encode");
    CHECK(dmadrive_can_param_reply_ok_encode(0) == msg.ok, "param_reply_current_limit_error: Ok encode");
    CHECK(dmadrive_can_param_reply_reply_reserved_encode(0) == msg.reply_reserved, "param_reply_current_limit_error: ReplyReserved encode");
    CHECK(dmadrive_can_param_reply_current_limit_encode(16.0) == msg.current_limit, "param_reply_current_limit_error: CurrentLimit encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_param_reply_pack(packed, &msg, sizeof(packed));
    CHECK(size == 4, "param_reply_current_limit_error: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "param_reply_current_limit_error: packed bytes");
    print_frame("param_reply_current_limit_error", packed, size);
    CHECK(dmadrive_can_param_reply_unpack(&back, expected, sizeof(expected)) == 0, "param_reply_current_limit_error: unpack");
    CHECK(back.param == msg.param, "param_reply_current_limit_error: Param unpack");
    CHECK(back.ok == msg.ok, "param_reply_current_limit_error: Ok unpack");
    CHECK(back.reply_reserved == msg.reply_reserved, "param_reply_current_limit_error: ReplyReserved unpack");
    CHECK(back.current_limit == msg.current_limit, "param_reply_current_limit_error: CurrentLimit unpack");
    return failures;
}

/* param_reply_velocity_limit */
static int check_25(void)
{
    static const uint8_t expected[4] = {0x04u, 0x01u, 0xC8u, 0x32u};
    uint8_t packed[8];
    struct dmadrive_can_param_reply_t msg;
    struct dmadrive_can_param_reply_t back;
    int failures = 0;
    int size;
    dmadrive_can_param_reply_init(&msg);
    msg.param = 4;
    msg.ok = 1;
    msg.reply_reserved = 0;
    msg.velocity_limit = 13000;
    CHECK(dmadrive_can_param_reply_param_encode(4) == msg.param, "param_reply_velocity_limit: Param encode");
    CHECK(dmadrive_can_param_reply_ok_encode(1) == msg.ok, "param_reply_velocity_limit: Ok encode");
    CHECK(dmadrive_can_param_reply_reply_reserved_encode(0) == msg.reply_reserved, "param_reply_velocity_limit: ReplyReserved encode");
    CHECK(dmadrive_can_param_reply_velocity_limit_encode(1300.0) == msg.velocity_limit, "param_reply_velocity_limit: VelocityLimit encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_param_reply_pack(packed, &msg, sizeof(packed));
    CHECK(size == 4, "param_reply_velocity_limit: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "param_reply_velocity_limit: packed bytes");
    print_frame("param_reply_velocity_limit", packed, size);
    CHECK(dmadrive_can_param_reply_unpack(&back, expected, sizeof(expected)) == 0, "param_reply_velocity_limit: unpack");
    CHECK(back.param == msg.param, "param_reply_velocity_limit: Param unpack");
    CHECK(back.ok == msg.ok, "param_reply_velocity_limit: Ok unpack");
    CHECK(back.reply_reserved == msg.reply_reserved, "param_reply_velocity_limit: ReplyReserved unpack");
    CHECK(back.velocity_limit == msg.velocity_limit, "param_reply_velocity_limit: VelocityLimit unpack");
    return failures;
}

/* param_set_hold_cycles */
static int check_26(void)
{
    static const uint8_t expected[4] = {0x06u, 0x02u, 0x00u, 0x00u};
    uint8_t packed[8];
    struct dmadrive_can_param_set_t msg;
    struct dmadrive_can_param_set_t back;
    int failures = 0;
    int size;
    dmadrive_can_param_set_init(&msg);
    msg.param = 6;
    msg.hold_cycles = 2;
    CHECK(dmadrive_can_param_set_param_encode(6) == msg.param, "param_set_hold_cycles: Param encode");
    CHECK(dmadrive_can_param_set_hold_cycles_encode(2) == msg.hold_cycles, "param_set_hold_cycles: HoldCycles encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_param_set_pack(packed, &msg, sizeof(packed));
    CHECK(size == 4, "param_set_hold_cycles: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "param_set_hold_cycles: packed bytes");
    print_frame("param_set_hold_cycles", packed, size);
    CHECK(dmadrive_can_param_set_unpack(&back, expected, sizeof(expected)) == 0, "param_set_hold_cycles: unpack");
    CHECK(back.param == msg.param, "param_set_hold_cycles: Param unpack");
    CHECK(back.hold_cycles == msg.hold_cycles, "param_set_hold_cycles: HoldCycles unpack");
    return failures;
}

/* param_set_trial_speed_limit */
static int check_27(void)
{
    static const uint8_t expected[4] = {0x07u, 0x5Du, 0x10u, 0x00u};
    uint8_t packed[8];
    struct dmadrive_can_param_set_t msg;
    struct dmadrive_can_param_set_t back;
    int failures = 0;
    int size;
    dmadrive_can_param_set_init(&msg);
    msg.param = 7;
    msg.trial_speed_limit = 4189;
    CHECK(dmadrive_can_param_set_param_encode(7) == msg.param, "param_set_trial_speed_limit: Param encode");
    CHECK(dmadrive_can_param_set_trial_speed_limit_encode(418.9) == msg.trial_speed_limit, "param_set_trial_speed_limit: TrialSpeedLimit encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_param_set_pack(packed, &msg, sizeof(packed));
    CHECK(size == 4, "param_set_trial_speed_limit: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "param_set_trial_speed_limit: packed bytes");
    print_frame("param_set_trial_speed_limit", packed, size);
    CHECK(dmadrive_can_param_set_unpack(&back, expected, sizeof(expected)) == 0, "param_set_trial_speed_limit: unpack");
    CHECK(back.param == msg.param, "param_set_trial_speed_limit: Param unpack");
    CHECK(back.trial_speed_limit == msg.trial_speed_limit, "param_set_trial_speed_limit: TrialSpeedLimit unpack");
    return failures;
}

/* param_get_trial_speed_limit */
static int check_28(void)
{
    static const uint8_t expected[1] = {0x07u};
    uint8_t packed[8];
    struct dmadrive_can_param_get_t msg;
    struct dmadrive_can_param_get_t back;
    int failures = 0;
    int size;
    dmadrive_can_param_get_init(&msg);
    msg.param = 7;
    CHECK(dmadrive_can_param_get_param_encode(7) == msg.param, "param_get_trial_speed_limit: Param encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_param_get_pack(packed, &msg, sizeof(packed));
    CHECK(size == 1, "param_get_trial_speed_limit: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "param_get_trial_speed_limit: packed bytes");
    print_frame("param_get_trial_speed_limit", packed, size);
    CHECK(dmadrive_can_param_get_unpack(&back, expected, sizeof(expected)) == 0, "param_get_trial_speed_limit: unpack");
    CHECK(back.param == msg.param, "param_get_trial_speed_limit: Param unpack");
    return failures;
}

/* param_reply_hold_cycles_max */
static int check_29(void)
{
    static const uint8_t expected[4] = {0x06u, 0x01u, 0xFEu, 0x00u};
    uint8_t packed[8];
    struct dmadrive_can_param_reply_t msg;
    struct dmadrive_can_param_reply_t back;
    int failures = 0;
    int size;
    dmadrive_can_param_reply_init(&msg);
    msg.param = 6;
    msg.ok = 1;
    msg.reply_reserved = 0;
    msg.hold_cycles = 254;
    CHECK(dmadrive_can_param_reply_param_encode(6) == msg.param, "param_reply_hold_cycles_max: Param encode");
    CHECK(dmadrive_can_param_reply_ok_encode(1) == msg.ok, "param_reply_hold_cycles_max: Ok encode");
    CHECK(dmadrive_can_param_reply_reply_reserved_encode(0) == msg.reply_reserved, "param_reply_hold_cycles_max: ReplyReserved encode");
    CHECK(dmadrive_can_param_reply_hold_cycles_encode(254) == msg.hold_cycles, "param_reply_hold_cycles_max: HoldCycles encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_param_reply_pack(packed, &msg, sizeof(packed));
    CHECK(size == 4, "param_reply_hold_cycles_max: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "param_reply_hold_cycles_max: packed bytes");
    print_frame("param_reply_hold_cycles_max", packed, size);
    CHECK(dmadrive_can_param_reply_unpack(&back, expected, sizeof(expected)) == 0, "param_reply_hold_cycles_max: unpack");
    CHECK(back.param == msg.param, "param_reply_hold_cycles_max: Param unpack");
    CHECK(back.ok == msg.ok, "param_reply_hold_cycles_max: Ok unpack");
    CHECK(back.reply_reserved == msg.reply_reserved, "param_reply_hold_cycles_max: ReplyReserved unpack");
    CHECK(back.hold_cycles == msg.hold_cycles, "param_reply_hold_cycles_max: HoldCycles unpack");
    return failures;
}

/* param_reply_trial_speed_limit_error */
static int check_30(void)
{
    static const uint8_t expected[4] = {0x07u, 0x00u, 0xC8u, 0x32u};
    uint8_t packed[8];
    struct dmadrive_can_param_reply_t msg;
    struct dmadrive_can_param_reply_t back;
    int failures = 0;
    int size;
    dmadrive_can_param_reply_init(&msg);
    msg.param = 7;
    msg.ok = 0;
    msg.reply_reserved = 0;
    msg.trial_speed_limit = 13000;
    CHECK(dmadrive_can_param_reply_param_encode(7) == msg.param, "param_reply_trial_speed_limit_error: Param encode");
    CHECK(dmadrive_can_param_reply_ok_encode(0) == msg.ok, "param_reply_trial_speed_limit_error: Ok encode");
    CHECK(dmadrive_can_param_reply_reply_reserved_encode(0) == msg.reply_reserved, "param_reply_trial_speed_limit_error: ReplyReserved encode");
    CHECK(dmadrive_can_param_reply_trial_speed_limit_encode(1300.0) == msg.trial_speed_limit, "param_reply_trial_speed_limit_error: TrialSpeedLimit encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_param_reply_pack(packed, &msg, sizeof(packed));
    CHECK(size == 4, "param_reply_trial_speed_limit_error: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "param_reply_trial_speed_limit_error: packed bytes");
    print_frame("param_reply_trial_speed_limit_error", packed, size);
    CHECK(dmadrive_can_param_reply_unpack(&back, expected, sizeof(expected)) == 0, "param_reply_trial_speed_limit_error: unpack");
    CHECK(back.param == msg.param, "param_reply_trial_speed_limit_error: Param unpack");
    CHECK(back.ok == msg.ok, "param_reply_trial_speed_limit_error: Ok unpack");
    CHECK(back.reply_reserved == msg.reply_reserved, "param_reply_trial_speed_limit_error: ReplyReserved unpack");
    CHECK(back.trial_speed_limit == msg.trial_speed_limit, "param_reply_trial_speed_limit_error: TrialSpeedLimit unpack");
    return failures;
}

/* arm_typical */
static int check_31(void)
{
    static const uint8_t expected[4] = {0xC8u, 0x7Du, 0x03u, 0x00u};
    uint8_t packed[8];
    struct dmadrive_can_arm_t msg;
    struct dmadrive_can_arm_t back;
    int failures = 0;
    int size;
    dmadrive_can_arm_init(&msg);
    msg.cycle = 200;
    msg.cutoff_after = 893;
    msg.arm_reserved = 0;
    CHECK(dmadrive_can_arm_cycle_encode(200) == msg.cycle, "arm_typical: Cycle encode");
    CHECK(dmadrive_can_arm_cutoff_after_encode(893) == msg.cutoff_after, "arm_typical: CutoffAfter encode");
    CHECK(dmadrive_can_arm_arm_reserved_encode(0) == msg.arm_reserved, "arm_typical: ArmReserved encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_arm_pack(packed, &msg, sizeof(packed));
    CHECK(size == 4, "arm_typical: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "arm_typical: packed bytes");
    print_frame("arm_typical", packed, size);
    CHECK(dmadrive_can_arm_unpack(&back, expected, sizeof(expected)) == 0, "arm_typical: unpack");
    CHECK(back.cycle == msg.cycle, "arm_typical: Cycle unpack");
    CHECK(back.cutoff_after == msg.cutoff_after, "arm_typical: CutoffAfter unpack");
    CHECK(back.arm_reserved == msg.arm_reserved, "arm_typical: ArmReserved unpack");
    return failures;
}

/* arm_disarm */
static int check_32(void)
{
    static const uint8_t expected[4] = {0x00u, 0x00u, 0x00u, 0x00u};
    uint8_t packed[8];
    struct dmadrive_can_arm_t msg;
    struct dmadrive_can_arm_t back;
    int failures = 0;
    int size;
    dmadrive_can_arm_init(&msg);
    msg.cycle = 0;
    msg.cutoff_after = 0;
    msg.arm_reserved = 0;
    CHECK(dmadrive_can_arm_cycle_encode(0) == msg.cycle, "arm_disarm: Cycle encode");
    CHECK(dmadrive_can_arm_cutoff_after_encode(0) == msg.cutoff_after, "arm_disarm: CutoffAfter encode");
    CHECK(dmadrive_can_arm_arm_reserved_encode(0) == msg.arm_reserved, "arm_disarm: ArmReserved encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_arm_pack(packed, &msg, sizeof(packed));
    CHECK(size == 4, "arm_disarm: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "arm_disarm: packed bytes");
    print_frame("arm_disarm", packed, size);
    CHECK(dmadrive_can_arm_unpack(&back, expected, sizeof(expected)) == 0, "arm_disarm: unpack");
    CHECK(back.cycle == msg.cycle, "arm_disarm: Cycle unpack");
    CHECK(back.cutoff_after == msg.cutoff_after, "arm_disarm: CutoffAfter unpack");
    CHECK(back.arm_reserved == msg.arm_reserved, "arm_disarm: ArmReserved unpack");
    return failures;
}

/* arm_max */
static int check_33(void)
{
    static const uint8_t expected[4] = {0xFFu, 0xFFu, 0xFFu, 0x00u};
    uint8_t packed[8];
    struct dmadrive_can_arm_t msg;
    struct dmadrive_can_arm_t back;
    int failures = 0;
    int size;
    dmadrive_can_arm_init(&msg);
    msg.cycle = 255;
    msg.cutoff_after = 65535;
    msg.arm_reserved = 0;
    CHECK(dmadrive_can_arm_cycle_encode(255) == msg.cycle, "arm_max: Cycle encode");
    CHECK(dmadrive_can_arm_cutoff_after_encode(65535) == msg.cutoff_after, "arm_max: CutoffAfter encode");
    CHECK(dmadrive_can_arm_arm_reserved_encode(0) == msg.arm_reserved, "arm_max: ArmReserved encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_arm_pack(packed, &msg, sizeof(packed));
    CHECK(size == 4, "arm_max: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "arm_max: packed bytes");
    print_frame("arm_max", packed, size);
    CHECK(dmadrive_can_arm_unpack(&back, expected, sizeof(expected)) == 0, "arm_max: unpack");
    CHECK(back.cycle == msg.cycle, "arm_max: Cycle unpack");
    CHECK(back.cutoff_after == msg.cutoff_after, "arm_max: CutoffAfter unpack");
    CHECK(back.arm_reserved == msg.arm_reserved, "arm_max: ArmReserved unpack");
    return failures;
}

/* arm_reply_ok */
static int check_34(void)
{
    static const uint8_t expected[4] = {0xC8u, 0x7Du, 0x03u, 0x03u};
    uint8_t packed[8];
    struct dmadrive_can_arm_reply_t msg;
    struct dmadrive_can_arm_reply_t back;
    int failures = 0;
    int size;
    dmadrive_can_arm_reply_init(&msg);
    msg.cycle = 200;
    msg.cutoff_after = 893;
    msg.ok = 1;
    msg.armed = 1;
    msg.arm_reply_reserved = 0;
    CHECK(dmadrive_can_arm_reply_cycle_encode(200) == msg.cycle, "arm_reply_ok: Cycle encode");
    CHECK(dmadrive_can_arm_reply_cutoff_after_encode(893) == msg.cutoff_after, "arm_reply_ok: CutoffAfter encode");
    CHECK(dmadrive_can_arm_reply_ok_encode(1) == msg.ok, "arm_reply_ok: Ok encode");
    CHECK(dmadrive_can_arm_reply_armed_encode(1) == msg.armed, "arm_reply_ok: Armed encode");
    CHECK(dmadrive_can_arm_reply_arm_reply_reserved_encode(0) == msg.arm_reply_reserved, "arm_reply_ok: ArmReplyReserved encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_arm_reply_pack(packed, &msg, sizeof(packed));
    CHECK(size == 4, "arm_reply_ok: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "arm_reply_ok: packed bytes");
    print_frame("arm_reply_ok", packed, size);
    CHECK(dmadrive_can_arm_reply_unpack(&back, expected, sizeof(expected)) == 0, "arm_reply_ok: unpack");
    CHECK(back.cycle == msg.cycle, "arm_reply_ok: Cycle unpack");
    CHECK(back.cutoff_after == msg.cutoff_after, "arm_reply_ok: CutoffAfter unpack");
    CHECK(back.ok == msg.ok, "arm_reply_ok: Ok unpack");
    CHECK(back.armed == msg.armed, "arm_reply_ok: Armed unpack");
    CHECK(back.arm_reply_reserved == msg.arm_reply_reserved, "arm_reply_ok: ArmReplyReserved unpack");
    return failures;
}

/* arm_reply_refused */
static int check_35(void)
{
    static const uint8_t expected[4] = {0x11u, 0x28u, 0x00u, 0x00u};
    uint8_t packed[8];
    struct dmadrive_can_arm_reply_t msg;
    struct dmadrive_can_arm_reply_t back;
    int failures = 0;
    int size;
    dmadrive_can_arm_reply_init(&msg);
    msg.cycle = 17;
    msg.cutoff_after = 40;
    msg.ok = 0;
    msg.armed = 0;
    msg.arm_reply_reserved = 0;
    CHECK(dmadrive_can_arm_reply_cycle_encode(17) == msg.cycle, "arm_reply_refused: Cycle encode");
    CHECK(dmadrive_can_arm_reply_cutoff_after_encode(40) == msg.cutoff_after, "arm_reply_refused: CutoffAfter encode");
    CHECK(dmadrive_can_arm_reply_ok_encode(0) == msg.ok, "arm_reply_refused: Ok encode");
    CHECK(dmadrive_can_arm_reply_armed_encode(0) == msg.armed, "arm_reply_refused: Armed encode");
    CHECK(dmadrive_can_arm_reply_arm_reply_reserved_encode(0) == msg.arm_reply_reserved, "arm_reply_refused: ArmReplyReserved encode");
    memset(packed, 0xAA, sizeof(packed));
    size = dmadrive_can_arm_reply_pack(packed, &msg, sizeof(packed));
    CHECK(size == 4, "arm_reply_refused: packed size");
    CHECK(size < 0 || memcmp(packed, expected, (size_t)size) == 0, "arm_reply_refused: packed bytes");
    print_frame("arm_reply_refused", packed, size);
    CHECK(dmadrive_can_arm_reply_unpack(&back, expected, sizeof(expected)) == 0, "arm_reply_refused: unpack");
    CHECK(back.cycle == msg.cycle, "arm_reply_refused: Cycle unpack");
    CHECK(back.cutoff_after == msg.cutoff_after, "arm_reply_refused: CutoffAfter unpack");
    CHECK(back.ok == msg.ok, "arm_reply_refused: Ok unpack");
    CHECK(back.armed == msg.armed, "arm_reply_refused: Armed unpack");
    CHECK(back.arm_reply_reserved == msg.arm_reply_reserved, "arm_reply_refused: ArmReplyReserved unpack");
    return failures;
}

int main(void)
{
    int failures = 0;
    if (DMADRIVE_PROTOCOL_VERSION != 2u) {
        fprintf(stderr, "FAIL protocol version\n");
        failures++;
    }
    failures += check_0();
    failures += check_1();
    failures += check_2();
    failures += check_3();
    failures += check_4();
    failures += check_5();
    failures += check_6();
    failures += check_7();
    failures += check_8();
    failures += check_9();
    failures += check_10();
    failures += check_11();
    failures += check_12();
    failures += check_13();
    failures += check_14();
    failures += check_15();
    failures += check_16();
    failures += check_17();
    failures += check_18();
    failures += check_19();
    failures += check_20();
    failures += check_21();
    failures += check_22();
    failures += check_23();
    failures += check_24();
    failures += check_25();
    failures += check_26();
    failures += check_27();
    failures += check_28();
    failures += check_29();
    failures += check_30();
    failures += check_31();
    failures += check_32();
    failures += check_33();
    failures += check_34();
    failures += check_35();
    printf("%d failures\n", failures);
    return failures;
}
