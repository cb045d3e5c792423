/* The firmware contract of docs/protocol.md §6; see wmr_board.h. The same decisions as the Python
 * stand-in (wmr_sim_stub mock_board's BoardFirmware), which test/integration/test_firmware_conformance.py
 * holds it to. */
#include "wmr_board.h"

static bool time_reached(uint32_t now, uint32_t deadline) { return (int32_t)(now - deadline) >= 0; }

uint16_t wmr_board_flags(const wmr_board *b)
{
    return (uint16_t)((b->estop_button ? WMR_FLAG_ESTOP_BUTTON : 0u) | (b->estop_latched ? WMR_FLAG_ESTOP_LATCHED : 0u)
                      | (b->armed ? WMR_FLAG_ARMED : 0u) | (b->watchdog_tripped ? WMR_FLAG_WATCHDOG_TRIPPED : 0u)
                      | (b->control_mode == WMR_MODE_DUTY ? WMR_FLAG_DUTY_MODE : 0u));
}

uint16_t wmr_board_faults(const wmr_board *b) { return (uint16_t)(b->fault_conditions | b->latched_faults); }

/* --- output ------------------------------------------------------------------------------------ */

static void tx_put(wmr_board *b, const uint8_t *data, size_t len)
{
    for (size_t i = 0; i < len; i++) {
        b->tx[b->tx_head] = data[i];
        b->tx_head = (b->tx_head + 1) % WMR_TX_BUFFER_BYTES;
    }
    b->tx_used += len;
}

/* Frame a payload into the transmit buffer; the seq advances even when the frame is dropped for
 * want of room, so the host sees the loss as a sequence gap. */
static void queue(wmr_board *b, uint8_t type, const uint8_t *payload, size_t len)
{
    uint8_t wire[WMR_MAX_WIRE_LEN];
    size_t n = wmr_frame_encode(WMR_PROTOCOL_VERSION, type, b->tx_seq++, payload, len, wire, sizeof wire);
    if (b->tx_used + n > WMR_TX_BUFFER_BYTES) {
        b->tx_overflows++;
        return;
    }
    tx_put(b, wire, n);
    b->tx_frames++;
}

size_t wmr_board_tx_peek(const wmr_board *b, const uint8_t **data)
{
    *data = b->tx + b->tx_tail;
    size_t to_end = WMR_TX_BUFFER_BYTES - b->tx_tail;
    return b->tx_used < to_end ? b->tx_used : to_end;
}

void wmr_board_tx_consume(wmr_board *b, size_t len)
{
    if (len > b->tx_used)
        len = b->tx_used;
    b->tx_tail = (b->tx_tail + len) % WMR_TX_BUFFER_BYTES;
    b->tx_used -= len;
}

static void send_hello(wmr_board *b)
{
    const wmr_board_params *p = &b->params;
    wmr_hello hello = {WMR_PROTOCOL_VERSION, p->fw_major, p->fw_minor, p->fw_patch, p->board_id, p->capabilities};
    uint8_t payload[WMR_HELLO_LEN];
    queue(b, WMR_HELLO, payload, wmr_pack_hello(&hello, payload));
}

/* NACKs of streamed or unknown frames are rate-limited (protocol.md §6.4: a token bucket of
 * WMR_NACK_RATE_PER_S, burst WMR_NACK_BURST), so a flood of bad frames cannot crowd TELEMETRY out of
 * the transmit buffer; ESTOP, ESTOP_RESET and CONFIGURE are always answered. */
static bool nack_allowed(wmr_board *b, uint8_t type)
{
    if (type == WMR_ESTOP || type == WMR_ESTOP_RESET || type == WMR_CONFIGURE)
        return true;
    float refill = (float)(b->now_us - b->nack_refill_us) * 1e-6f * WMR_NACK_RATE_PER_S;
    b->nack_refill_us = b->now_us;
    b->nack_tokens = b->nack_tokens + refill < WMR_NACK_BURST ? b->nack_tokens + refill : WMR_NACK_BURST;
    if (b->nack_tokens < 1.0f) {
        b->nacks_suppressed++;
        return false;
    }
    b->nack_tokens -= 1.0f;
    return true;
}

static void answer(wmr_board *b, const wmr_frame *frame, enum wmr_result result)
{
    if (result != WMR_OK && !nack_allowed(b, frame->type))
        return;   /* still counted (rx_rejected or rx_unknown_types) */
    wmr_ack ack = {frame->seq, frame->type, (uint8_t)result};
    uint8_t payload[WMR_ACK_LEN];
    queue(b, WMR_ACK, payload, wmr_pack_ack(&ack, payload));
}

/* STATUS at once after any change of flags, faults or configuration, and every second (§4.7). */
static void status_now(wmr_board *b)
{
    uint16_t flags = wmr_board_flags(b), faults = wmr_board_faults(b);
    bool changed = !b->status_sent || flags != b->status_flags || faults != b->status_faults
                   || b->control_mode != b->status_mode || b->watchdog_ms != b->status_watchdog_ms
                   || b->telemetry_hz != b->status_telemetry_hz;
    if (!changed && !time_reached(b->now_us, b->next_status_us))
        return;
    b->status_sent = true;
    b->status_flags = flags;
    b->status_faults = faults;
    b->status_mode = b->control_mode;
    b->status_watchdog_ms = b->watchdog_ms;
    b->status_telemetry_hz = b->telemetry_hz;
    b->next_status_us = b->now_us + WMR_STATUS_PERIOD_US;
    const wmr_decoder_counters *c = &b->decoder.counters;
    wmr_status status = {b->now_us, b->control_mode, b->watchdog_ms, b->telemetry_hz, flags, faults,
                         c->frames, c->crc_errors, c->framing_errors, c->sequence_gaps, b->rx_unknown_types,
                         b->rx_rejected, b->watchdog_trips};
    uint8_t payload[WMR_STATUS_LEN];
    queue(b, WMR_STATUS, payload, wmr_pack_status(&status, payload));
}

static void schedule_telemetry(wmr_board *b, uint32_t from_us)
{
    b->next_telemetry_us = from_us + 1000000u / b->telemetry_hz;
    b->telemetry_remainder = 1000000u % b->telemetry_hz;
}

static void advance_telemetry(wmr_board *b)
{
    /* period 10^6 / hz µs exactly on average: the remainder is carried (e.g. 333.3 µs at 3 kHz) */
    b->next_telemetry_us += 1000000u / b->telemetry_hz;
    b->telemetry_remainder += 1000000u % b->telemetry_hz;
    if (b->telemetry_remainder >= b->telemetry_hz) {
        b->telemetry_remainder -= b->telemetry_hz;
        b->next_telemetry_us++;
    }
    if (time_reached(b->now_us, b->next_telemetry_us))   /* fell behind: restart the schedule from now */
        schedule_telemetry(b, b->now_us);
}

static void send_telemetry(wmr_board *b)
{
    const wmr_drive_params *d = &b->params.drive;
    wmr_telemetry t = {b->now_us, (int32_t)b->left.count, (int32_t)b->right.count,
                       wmr_wheel_rate_rad_s(&b->left, d), wmr_wheel_rate_rad_s(&b->right, d),
                       b->current_left_a, b->current_right_a, b->bus_voltage_v,
                       wmr_board_flags(b), wmr_board_faults(b)};
    uint8_t payload[WMR_TELEMETRY_LEN];
    queue(b, WMR_TELEMETRY, payload, wmr_pack_telemetry(&t, payload));
}

/* --- state ------------------------------------------------------------------------------------- */

static bool may_arm(const wmr_board *b)
{
    return !(b->estop_latched || b->estop_button || wmr_board_faults(b));
}

static void disarm(wmr_board *b)
{
    b->target_left = b->target_right = 0.0f;
    b->armed = false;
}

static void latch_estop(wmr_board *b)
{
    disarm(b);
    b->estop_latched = true;
}

void wmr_board_init(wmr_board *b, const wmr_board_params *params, uint32_t now_us)
{
    *b = (wmr_board){.params = *params, .watchdog_ms = WMR_DEFAULT_WATCHDOG_MS, .now_us = now_us,
                     .last_step_us = now_us, .bus_voltage_v = 0.0f, .nack_tokens = WMR_NACK_BURST,
                     .nack_refill_us = now_us};
    b->control_mode = (params->capabilities & WMR_CAP_TORQUE) ? WMR_MODE_TORQUE : WMR_MODE_DUTY;
    b->telemetry_hz = params->telemetry_hz;
    if (b->telemetry_hz < WMR_TELEMETRY_HZ_MIN || b->telemetry_hz > WMR_TELEMETRY_HZ_MAX)
        b->telemetry_hz = WMR_DEFAULT_TELEMETRY_HZ;
    wmr_decoder_init(&b->decoder);
    schedule_telemetry(b, now_us);
    const uint8_t delimiter = 0;
    tx_put(b, &delimiter, 1);   /* end whatever the host's receiver holds (§2) */
    send_hello(b);
}

/* --- input ------------------------------------------------------------------------------------- */

static void refuse(wmr_board *b, const wmr_frame *frame, enum wmr_result result)
{
    b->rx_rejected++;
    answer(b, frame, result);
    if (frame->type == WMR_WHEEL_TORQUE || frame->type == WMR_WHEEL_DUTY)
        b->target_left = b->target_right = 0.0f;   /* in doubt, zero torque (§6.4) */
}

static void on_heartbeat(wmr_board *b, const wmr_heartbeat *heartbeat)
{
    b->last_valid_command_us = b->now_us;
    if (!heartbeat->arm) {
        disarm(b);
    } else if (!b->armed && may_arm(b)) {
        b->armed = true;
        b->target_left = b->target_right = 0.0f;
        b->watchdog_tripped = false;
    }
}

static bool within(float value, float limit) { return __builtin_isfinite(value) && __builtin_fabsf(value) <= limit; }

static void on_wheel_command(wmr_board *b, const wmr_frame *frame, const wmr_wheel_pair *command)
{
    if (!b->armed) {
        b->rx_rejected++;   /* ignored while disarmed, no NACK (§6.1) */
        return;
    }
    uint8_t mode = frame->type == WMR_WHEEL_TORQUE ? WMR_MODE_TORQUE : WMR_MODE_DUTY;
    float limit = mode == WMR_MODE_TORQUE ? b->params.drive.torque_limit_nm : 1.0f;
    if (mode != b->control_mode) {
        refuse(b, frame, WMR_WRONG_MODE);
    } else if (!within(command->left, limit) || !within(command->right, limit)) {
        refuse(b, frame, WMR_BAD_VALUE);
    } else {
        b->target_left = command->left;
        b->target_right = command->right;
        b->last_valid_command_us = b->now_us;
    }
}

static void on_estop_reset(wmr_board *b, const wmr_frame *frame)
{
    if (b->estop_button) {
        refuse(b, frame, WMR_ESTOP_BUTTON_PRESSED);
    } else if (b->fault_conditions & ~WMR_FAULTS_SELF_CLEARING) {
        refuse(b, frame, WMR_FAULT_ACTIVE);
    } else {
        b->estop_latched = false;
        b->watchdog_tripped = false;
        b->latched_faults &= b->fault_conditions;
        answer(b, frame, WMR_OK);
    }
}

static void on_configure(wmr_board *b, const wmr_frame *frame, const wmr_configure *configure)
{
    uint8_t capability = configure->control_mode == WMR_MODE_TORQUE ? WMR_CAP_TORQUE : WMR_CAP_DUTY;
    if (b->armed) {
        refuse(b, frame, WMR_REFUSED_WHILE_ARMED);
    } else if (configure->watchdog_ms < WMR_WATCHDOG_MS_MIN || configure->watchdog_ms > WMR_WATCHDOG_MS_MAX
               || configure->telemetry_hz < WMR_TELEMETRY_HZ_MIN || configure->telemetry_hz > WMR_TELEMETRY_HZ_MAX) {
        refuse(b, frame, WMR_BAD_VALUE);
    } else if (!(b->params.capabilities & capability)) {
        refuse(b, frame, WMR_UNSUPPORTED_MODE);
    } else {
        b->control_mode = configure->control_mode;
        b->watchdog_ms = configure->watchdog_ms;
        b->telemetry_hz = configure->telemetry_hz;
        schedule_telemetry(b, b->now_us);
        answer(b, frame, WMR_OK);
    }
}

static void handle(wmr_board *b, const wmr_frame *frame)
{
    int expected_len = wmr_payload_len(frame->type);
    if (expected_len < 0 || (frame->type & 0x80u)) {   /* unknown here, or a board -> host type */
        b->rx_unknown_types++;
        answer(b, frame, WMR_UNKNOWN_TYPE);
        return;
    }
    if (frame->version != WMR_PROTOCOL_VERSION) {
        refuse(b, frame, WMR_VERSION_MISMATCH);
        return;
    }
    if (frame->payload_len != expected_len) {
        refuse(b, frame, WMR_BAD_LENGTH);
        return;
    }
    enum wmr_result result = WMR_OK;
    switch (frame->type) {
    case WMR_HEARTBEAT: {
        wmr_heartbeat heartbeat;
        if ((result = wmr_unpack_heartbeat(frame->payload, frame->payload_len, &heartbeat)) == WMR_OK)
            on_heartbeat(b, &heartbeat);
        break;
    }
    case WMR_WHEEL_TORQUE:
    case WMR_WHEEL_DUTY: {
        wmr_wheel_pair command;
        if ((result = wmr_unpack_wheel_pair(frame->payload, frame->payload_len, &command)) == WMR_OK)
            on_wheel_command(b, frame, &command);
        break;
    }
    case WMR_ESTOP:
        latch_estop(b);
        answer(b, frame, WMR_OK);
        break;
    case WMR_ESTOP_RESET:
        on_estop_reset(b, frame);
        break;
    case WMR_CONFIGURE: {
        wmr_configure configure;
        if ((result = wmr_unpack_configure(frame->payload, frame->payload_len, &configure)) == WMR_OK)
            on_configure(b, frame, &configure);
        break;
    }
    default:   /* WMR_PING */
        send_hello(b);
        break;
    }
    if (result != WMR_OK)
        refuse(b, frame, result);
}

void wmr_board_receive(wmr_board *b, const uint8_t *data, size_t len, uint32_t now_us)
{
    b->now_us = now_us;
    wmr_frame frame;
    for (size_t i = 0; i < len; i++) {
        if (wmr_decoder_feed(&b->decoder, data[i], &frame)) {
            handle(b, &frame);
            status_now(b);
        }
    }
}

void wmr_board_rx_overflow(wmr_board *b)
{
    b->latched_faults |= WMR_FAULT_RX_OVERFLOW;
    disarm(b);
}

/* --- the control step -------------------------------------------------------------------------- */

static uint16_t voltage_faults(const wmr_board *b, float volts)
{
    const wmr_board_params *p = &b->params;
    uint16_t present = b->fault_conditions, faults = 0;
    /* hysteresis: a fault present clears only hysteresis_v inside the limit */
    float low = p->undervoltage_v + ((present & WMR_FAULT_UNDERVOLTAGE) ? p->voltage_hysteresis_v : 0.0f);
    float high = p->overvoltage_v - ((present & WMR_FAULT_OVERVOLTAGE) ? p->voltage_hysteresis_v : 0.0f);
    if (!(volts >= low))
        faults |= WMR_FAULT_UNDERVOLTAGE;
    if (!(volts <= high))
        faults |= WMR_FAULT_OVERVOLTAGE;
    return faults;
}

void wmr_board_step(wmr_board *b, const wmr_board_inputs *in, uint32_t now_us, wmr_board_outputs *out)
{
    b->now_us = now_us;
    float dt_s = b->stepped ? (float)(now_us - b->last_step_us) * 1e-6f : 0.0f;
    b->stepped = true;
    b->last_step_us = now_us;
    const wmr_drive_params *d = &b->params.drive;
    /* the currents of the previous step drove the wheels since then (zero while the bridges were off) */
    float accel_left = wmr_drive_acceleration(d, b->current_left_a, b->current_right_a);
    float accel_right = wmr_drive_acceleration(d, b->current_right_a, b->current_left_a);
    wmr_wheel_sample(&b->left, d, in->encoder_left, dt_s, accel_left);
    wmr_wheel_sample(&b->right, d, in->encoder_right, dt_s, accel_right);
    b->bus_voltage_v = in->bus_voltage_v;

    if (b->armed && now_us - b->last_valid_command_us >= (uint32_t)b->watchdog_ms * 1000u) {
        b->watchdog_trips++;   /* §6.2 */
        b->watchdog_tripped = true;
        disarm(b);
    }
    b->estop_button = in->estop_button;
    if (in->estop_button)
        latch_estop(b);
    b->fault_conditions = (uint16_t)(in->fault_conditions | voltage_faults(b, in->bus_voltage_v));
    b->latched_faults |= (uint16_t)(b->fault_conditions & ~WMR_FAULTS_SELF_CLEARING);
    if (wmr_board_faults(b))
        disarm(b);

    wmr_drive_output left = {0.0f, 0.0f}, right = {0.0f, 0.0f};
    if (b->armed) {
        float rate_left = wmr_wheel_rate_rad_s(&b->left, d), rate_right = wmr_wheel_rate_rad_s(&b->right, d);
        if (b->control_mode == WMR_MODE_TORQUE) {
            left = wmr_duty_for_torque(d, b->target_left, rate_left, in->bus_voltage_v);
            right = wmr_duty_for_torque(d, b->target_right, rate_right, in->bus_voltage_v);
        } else {
            left = wmr_duty_limited(d, b->target_left, rate_left, in->bus_voltage_v);
            right = wmr_duty_limited(d, b->target_right, rate_right, in->bus_voltage_v);
        }
    }
    b->current_left_a = left.current_a;
    b->current_right_a = right.current_a;
    *out = (wmr_board_outputs){.enable = b->armed, .duty_left = left.duty, .duty_right = right.duty};

    if (time_reached(now_us, b->next_telemetry_us)) {
        send_telemetry(b);
        advance_telemetry(b);
    }
    status_now(b);
}
