/* Message layer (docs/protocol.md §4); see wmr_messages.h. */
#include "wmr_messages.h"

static uint8_t *put_u8(uint8_t *p, uint8_t v) { *p = v; return p + 1; }
static uint8_t *put_u16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); return p + 2; }
static uint8_t *put_u32(uint8_t *p, uint32_t v)
{
    for (int i = 0; i < 4; i++)
        p[i] = (uint8_t)(v >> (8 * i));
    return p + 4;
}
static uint8_t *put_f32(uint8_t *p, float v)
{
    uint32_t bits;
    __builtin_memcpy(&bits, &v, sizeof bits);
    return put_u32(p, bits);
}
static uint8_t get_u8(const uint8_t **p) { return *(*p)++; }
static uint16_t get_u16(const uint8_t **p)
{
    uint16_t v = (uint16_t)((*p)[0] | (*p)[1] << 8);
    *p += 2;
    return v;
}
static uint32_t get_u32(const uint8_t **p)
{
    uint32_t v = 0;
    for (int i = 0; i < 4; i++)
        v |= (uint32_t)(*p)[i] << (8 * i);
    *p += 4;
    return v;
}
static float get_f32(const uint8_t **p)
{
    uint32_t bits = get_u32(p);
    float v;
    __builtin_memcpy(&v, &bits, sizeof v);
    return v;
}

int wmr_payload_len(uint8_t type)
{
    switch (type) {
    case WMR_HEARTBEAT: return WMR_HEARTBEAT_LEN;
    case WMR_WHEEL_TORQUE: case WMR_WHEEL_DUTY: return WMR_WHEEL_PAIR_LEN;
    case WMR_ESTOP: case WMR_ESTOP_RESET: case WMR_PING: return 0;
    case WMR_CONFIGURE: return WMR_CONFIGURE_LEN;
    case WMR_HELLO: return WMR_HELLO_LEN;
    case WMR_TELEMETRY: return WMR_TELEMETRY_LEN;
    case WMR_STATUS: return WMR_STATUS_LEN;
    case WMR_ACK: return WMR_ACK_LEN;
    default: return -1;
    }
}

size_t wmr_pack_heartbeat(const wmr_heartbeat *m, uint8_t *out) { return (size_t)(put_u8(out, m->arm) - out); }

size_t wmr_pack_wheel_pair(const wmr_wheel_pair *m, uint8_t *out)
{
    return (size_t)(put_f32(put_f32(out, m->left), m->right) - out);
}

size_t wmr_pack_configure(const wmr_configure *m, uint8_t *out)
{
    return (size_t)(put_u16(put_u16(put_u8(out, m->control_mode), m->watchdog_ms), m->telemetry_hz) - out);
}

size_t wmr_pack_hello(const wmr_hello *m, uint8_t *out)
{
    uint8_t *p = put_u8(out, m->protocol_version);
    p = put_u8(put_u8(put_u8(p, m->fw_major), m->fw_minor), m->fw_patch);
    return (size_t)(put_u8(put_u32(p, m->board_id), m->capabilities) - out);
}

size_t wmr_pack_telemetry(const wmr_telemetry *m, uint8_t *out)
{
    uint8_t *p = put_u32(out, m->timestamp_us);
    p = put_u32(put_u32(p, (uint32_t)m->left_count), (uint32_t)m->right_count);
    p = put_f32(put_f32(p, m->left_rate_rad_s), m->right_rate_rad_s);
    p = put_f32(put_f32(p, m->left_current_a), m->right_current_a);
    p = put_f32(p, m->bus_voltage_v);
    return (size_t)(put_u16(put_u16(p, m->flags), m->faults) - out);
}

size_t wmr_pack_status(const wmr_status *m, uint8_t *out)
{
    uint8_t *p = put_u8(put_u32(out, m->timestamp_us), m->control_mode);
    p = put_u16(put_u16(put_u16(put_u16(p, m->watchdog_ms), m->telemetry_hz), m->flags), m->faults);
    p = put_u32(put_u32(put_u32(p, m->rx_frames), m->rx_crc_errors), m->rx_framing_errors);
    p = put_u32(put_u32(put_u32(p, m->rx_sequence_gaps), m->rx_unknown_types), m->rx_rejected);
    return (size_t)(put_u32(p, m->watchdog_trips) - out);
}

size_t wmr_pack_ack(const wmr_ack *m, uint8_t *out)
{
    return (size_t)(put_u8(put_u8(put_u16(out, m->acked_seq), m->acked_type), m->result) - out);
}

enum wmr_result wmr_unpack_heartbeat(const uint8_t *p, size_t len, wmr_heartbeat *m)
{
    if (len != WMR_HEARTBEAT_LEN)
        return WMR_BAD_LENGTH;
    if (p[0] > 1)
        return WMR_BAD_VALUE;
    m->arm = p[0];
    return WMR_OK;
}

enum wmr_result wmr_unpack_wheel_pair(const uint8_t *p, size_t len, wmr_wheel_pair *m)
{
    if (len != WMR_WHEEL_PAIR_LEN)
        return WMR_BAD_LENGTH;
    m->left = get_f32(&p);
    m->right = get_f32(&p);
    return WMR_OK;
}

enum wmr_result wmr_unpack_configure(const uint8_t *p, size_t len, wmr_configure *m)
{
    if (len != WMR_CONFIGURE_LEN)
        return WMR_BAD_LENGTH;
    if (p[0] > WMR_MODE_DUTY)
        return WMR_BAD_VALUE;
    m->control_mode = get_u8(&p);
    m->watchdog_ms = get_u16(&p);
    m->telemetry_hz = get_u16(&p);
    return WMR_OK;
}

enum wmr_result wmr_unpack_hello(const uint8_t *p, size_t len, wmr_hello *m)
{
    if (len != WMR_HELLO_LEN)
        return WMR_BAD_LENGTH;
    m->protocol_version = get_u8(&p);
    m->fw_major = get_u8(&p);
    m->fw_minor = get_u8(&p);
    m->fw_patch = get_u8(&p);
    m->board_id = get_u32(&p);
    m->capabilities = get_u8(&p);
    return WMR_OK;
}

enum wmr_result wmr_unpack_telemetry(const uint8_t *p, size_t len, wmr_telemetry *m)
{
    if (len != WMR_TELEMETRY_LEN)
        return WMR_BAD_LENGTH;
    m->timestamp_us = get_u32(&p);
    m->left_count = (int32_t)get_u32(&p);
    m->right_count = (int32_t)get_u32(&p);
    m->left_rate_rad_s = get_f32(&p);
    m->right_rate_rad_s = get_f32(&p);
    m->left_current_a = get_f32(&p);
    m->right_current_a = get_f32(&p);
    m->bus_voltage_v = get_f32(&p);
    m->flags = get_u16(&p);
    m->faults = get_u16(&p);
    return WMR_OK;
}

enum wmr_result wmr_unpack_status(const uint8_t *p, size_t len, wmr_status *m)
{
    if (len != WMR_STATUS_LEN)
        return WMR_BAD_LENGTH;
    m->timestamp_us = get_u32(&p);
    m->control_mode = get_u8(&p);
    m->watchdog_ms = get_u16(&p);
    m->telemetry_hz = get_u16(&p);
    m->flags = get_u16(&p);
    m->faults = get_u16(&p);
    m->rx_frames = get_u32(&p);
    m->rx_crc_errors = get_u32(&p);
    m->rx_framing_errors = get_u32(&p);
    m->rx_sequence_gaps = get_u32(&p);
    m->rx_unknown_types = get_u32(&p);
    m->rx_rejected = get_u32(&p);
    m->watchdog_trips = get_u32(&p);
    return WMR_OK;
}

enum wmr_result wmr_unpack_ack(const uint8_t *p, size_t len, wmr_ack *m)
{
    if (len != WMR_ACK_LEN)
        return WMR_BAD_LENGTH;
    m->acked_seq = get_u16(&p);
    m->acked_type = get_u8(&p);
    m->result = get_u8(&p);
    return WMR_OK;
}
