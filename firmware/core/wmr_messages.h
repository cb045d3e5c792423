/* Message layer (docs/protocol.md §3-§5): codes, one struct per message, little-endian packing.
 * Packing never validates (the board sends what it has); unpacking checks the exact payload
 * length and the enumerated values (HEARTBEAT arm, CONFIGURE mode), nothing else. */
#ifndef WMR_MESSAGES_H
#define WMR_MESSAGES_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

enum wmr_type {
    WMR_HEARTBEAT = 0x01, WMR_WHEEL_TORQUE = 0x02, WMR_WHEEL_DUTY = 0x03, WMR_ESTOP = 0x04,
    WMR_ESTOP_RESET = 0x05, WMR_CONFIGURE = 0x06, WMR_PING = 0x07,
    WMR_HELLO = 0x80, WMR_TELEMETRY = 0x81, WMR_STATUS = 0x82, WMR_ACK = 0x83,
};

enum wmr_flag {   /* §5.1 */
    WMR_FLAG_ESTOP_BUTTON = 1u << 0, WMR_FLAG_ESTOP_LATCHED = 1u << 1, WMR_FLAG_ARMED = 1u << 2,
    WMR_FLAG_WATCHDOG_TRIPPED = 1u << 3, WMR_FLAG_DUTY_MODE = 1u << 4,
};

enum wmr_fault {   /* §5.2 */
    WMR_FAULT_OVERCURRENT_LEFT = 1u << 0, WMR_FAULT_OVERCURRENT_RIGHT = 1u << 1,
    WMR_FAULT_DRIVER_LEFT = 1u << 2, WMR_FAULT_DRIVER_RIGHT = 1u << 3,
    WMR_FAULT_UNDERVOLTAGE = 1u << 4, WMR_FAULT_OVERVOLTAGE = 1u << 5,
    WMR_FAULT_ENCODER_LEFT = 1u << 6, WMR_FAULT_ENCODER_RIGHT = 1u << 7, WMR_FAULT_RX_OVERFLOW = 1u << 8,
    WMR_FAULTS_SELF_CLEARING = WMR_FAULT_UNDERVOLTAGE | WMR_FAULT_OVERVOLTAGE,
};

enum wmr_result {   /* §5.3 */
    WMR_OK = 0, WMR_UNKNOWN_TYPE = 1, WMR_BAD_LENGTH = 2, WMR_BAD_VALUE = 3, WMR_VERSION_MISMATCH = 4,
    WMR_REFUSED_WHILE_ARMED = 5, WMR_ESTOP_BUTTON_PRESSED = 6, WMR_WRONG_MODE = 7,
    WMR_UNSUPPORTED_MODE = 8, WMR_FAULT_ACTIVE = 9,
};

enum wmr_control_mode { WMR_MODE_TORQUE = 0, WMR_MODE_DUTY = 1 };
enum wmr_capability { WMR_CAP_TORQUE = 1u << 0, WMR_CAP_DUTY = 1u << 1 };

enum {
    WMR_WATCHDOG_MS_MIN = 10, WMR_WATCHDOG_MS_MAX = 1000,
    WMR_TELEMETRY_HZ_MIN = 1, WMR_TELEMETRY_HZ_MAX = 1000,
};

typedef struct { uint8_t arm; } wmr_heartbeat;
typedef struct { float left, right; } wmr_wheel_pair;   /* WHEEL_TORQUE (N·m) and WHEEL_DUTY */
typedef struct { uint8_t control_mode; uint16_t watchdog_ms, telemetry_hz; } wmr_configure;
typedef struct {
    uint8_t protocol_version, fw_major, fw_minor, fw_patch;
    uint32_t board_id;
    uint8_t capabilities;
} wmr_hello;
typedef struct {
    uint32_t timestamp_us;
    int32_t left_count, right_count;
    float left_rate_rad_s, right_rate_rad_s, left_current_a, right_current_a, bus_voltage_v;
    uint16_t flags, faults;
} wmr_telemetry;
typedef struct {
    uint32_t timestamp_us;
    uint8_t control_mode;
    uint16_t watchdog_ms, telemetry_hz, flags, faults;
    uint32_t rx_frames, rx_crc_errors, rx_framing_errors, rx_sequence_gaps, rx_unknown_types, rx_rejected,
        watchdog_trips;
} wmr_status;
typedef struct { uint16_t acked_seq; uint8_t acked_type, result; } wmr_ack;

enum {   /* payload lengths (§4) */
    WMR_HEARTBEAT_LEN = 1, WMR_WHEEL_PAIR_LEN = 8, WMR_CONFIGURE_LEN = 5, WMR_HELLO_LEN = 9,
    WMR_TELEMETRY_LEN = 36, WMR_STATUS_LEN = 41, WMR_ACK_LEN = 4,
};

/* The payload length of a known type, or -1 for a type this firmware does not know. */
int wmr_payload_len(uint8_t type);

/* pack: writes the payload into out (at least the type's length) and returns its length. */
size_t wmr_pack_heartbeat(const wmr_heartbeat *m, uint8_t *out);
size_t wmr_pack_wheel_pair(const wmr_wheel_pair *m, uint8_t *out);
size_t wmr_pack_configure(const wmr_configure *m, uint8_t *out);
size_t wmr_pack_hello(const wmr_hello *m, uint8_t *out);
size_t wmr_pack_telemetry(const wmr_telemetry *m, uint8_t *out);
size_t wmr_pack_status(const wmr_status *m, uint8_t *out);
size_t wmr_pack_ack(const wmr_ack *m, uint8_t *out);

/* unpack: WMR_OK, WMR_BAD_LENGTH (not exactly the type's length) or WMR_BAD_VALUE (an enumerated
 * field out of its set); *m is written only on WMR_OK. */
enum wmr_result wmr_unpack_heartbeat(const uint8_t *p, size_t len, wmr_heartbeat *m);
enum wmr_result wmr_unpack_wheel_pair(const uint8_t *p, size_t len, wmr_wheel_pair *m);
enum wmr_result wmr_unpack_configure(const uint8_t *p, size_t len, wmr_configure *m);
enum wmr_result wmr_unpack_hello(const uint8_t *p, size_t len, wmr_hello *m);
enum wmr_result wmr_unpack_telemetry(const uint8_t *p, size_t len, wmr_telemetry *m);
enum wmr_result wmr_unpack_status(const uint8_t *p, size_t len, wmr_status *m);
enum wmr_result wmr_unpack_ack(const uint8_t *p, size_t len, wmr_ack *m);

#endif
