/* Host unit tests of the portable core (system gcc, -fsanitize=address,undefined): the golden
 * vectors of docs/protocol_vectors.json byte for byte, COBS and the streaming decoder, the drive
 * (encoder wrap, rate observer, motor model) and the board contract of docs/protocol.md §6 with
 * injected time. Usage: test_core PATH/TO/protocol_vectors.json */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "wmr_board.h"

static int failures, checks;
#define CHECK(cond) check((cond), #cond, __FILE__, __LINE__)
static void check(int ok, const char *what, const char *file, int line)
{
    checks++;
    if (!ok) {
        failures++;
        fprintf(stderr, "%s:%d: check failed: %s\n", file, line, what);
    }
}

/* --- the vectors file: a reader for its fixed shape (keys on their own lines, fields on one) ----- */

static char *read_file(const char *path)
{
    FILE *f = fopen(path, "rb");
    if (!f) {
        perror(path);
        exit(2);
    }
    fseek(f, 0, SEEK_END);
    long n = ftell(f);
    fseek(f, 0, SEEK_SET);
    char *text = malloc((size_t)n + 1);
    if (!text || fread(text, 1, (size_t)n, f) != (size_t)n)
        exit(2);
    text[n] = 0;
    fclose(f);
    return text;
}

/* the value after "key": at or after from, as a number (or the string's start for a string) */
static const char *value_of(const char *from, const char *key)
{
    char pattern[64];
    snprintf(pattern, sizeof pattern, "\"%s\":", key);
    const char *at = strstr(from, pattern);
    if (!at) {
        fprintf(stderr, "vectors file: no key %s\n", key);
        exit(2);
    }
    at += strlen(pattern);
    while (*at == ' ')
        at++;
    return at;
}

static size_t hex_bytes(const char *quoted, uint8_t *out, size_t cap)
{
    size_t n = 0;
    for (const char *p = quoted + 1; *p && *p != '"';) {
        if (*p == ' ') {
            p++;
            continue;
        }
        unsigned byte;
        if (sscanf(p, "%2x", &byte) != 1 || n == cap)
            exit(2);
        out[n++] = (uint8_t)byte;
        p += 2;
    }
    return n;
}

typedef struct { char name[32]; double value; } field;

static int parse_fields(const char *object, field *fields, int cap)
{
    int n = 0;
    const char *p = strchr(object, '{') + 1;
    while (*p != '}') {
        const char *name = strchr(p, '"');
        if (!name || name > strchr(p, '}'))
            break;
        const char *end = strchr(name + 1, '"');
        if (n == cap)
            exit(2);
        snprintf(fields[n].name, sizeof fields[n].name, "%.*s", (int)(end - name - 1), name + 1);
        fields[n].value = strtod(end + 2, (char **)&p);
        n++;
        while (*p == ',' || *p == ' ')
            p++;
    }
    return n;
}

/* --- golden vectors ------------------------------------------------------------------------------ */

typedef struct { const char *name; double value; } named;

/* a decoded payload's fields by protocol.md §4 name, and the payload packed back */
static int message_fields(uint8_t type, const wmr_frame *f, named *out, uint8_t *repacked, size_t *repacked_len)
{
    int n = 0;
#define FIELD(s, name) out[n++] = (named){#name, (double)(s).name}
    switch (type) {
    case WMR_HEARTBEAT: {
        wmr_heartbeat m;
        CHECK(wmr_unpack_heartbeat(f->payload, f->payload_len, &m) == WMR_OK);
        FIELD(m, arm);
        *repacked_len = wmr_pack_heartbeat(&m, repacked);
        break;
    }
    case WMR_WHEEL_TORQUE: {
        wmr_wheel_pair m;
        CHECK(wmr_unpack_wheel_pair(f->payload, f->payload_len, &m) == WMR_OK);
        out[n++] = (named){"left_nm", m.left};
        out[n++] = (named){"right_nm", m.right};
        *repacked_len = wmr_pack_wheel_pair(&m, repacked);
        break;
    }
    case WMR_WHEEL_DUTY: {
        wmr_wheel_pair m;
        CHECK(wmr_unpack_wheel_pair(f->payload, f->payload_len, &m) == WMR_OK);
        FIELD(m, left);
        FIELD(m, right);
        *repacked_len = wmr_pack_wheel_pair(&m, repacked);
        break;
    }
    case WMR_ESTOP: case WMR_ESTOP_RESET: case WMR_PING:
        CHECK(f->payload_len == 0);
        *repacked_len = 0;
        break;
    case WMR_CONFIGURE: {
        wmr_configure m;
        CHECK(wmr_unpack_configure(f->payload, f->payload_len, &m) == WMR_OK);
        FIELD(m, control_mode); FIELD(m, watchdog_ms); FIELD(m, telemetry_hz);
        *repacked_len = wmr_pack_configure(&m, repacked);
        break;
    }
    case WMR_HELLO: {
        wmr_hello m;
        CHECK(wmr_unpack_hello(f->payload, f->payload_len, &m) == WMR_OK);
        FIELD(m, protocol_version); FIELD(m, fw_major); FIELD(m, fw_minor); FIELD(m, fw_patch);
        FIELD(m, board_id); FIELD(m, capabilities);
        *repacked_len = wmr_pack_hello(&m, repacked);
        break;
    }
    case WMR_TELEMETRY: {
        wmr_telemetry m;
        CHECK(wmr_unpack_telemetry(f->payload, f->payload_len, &m) == WMR_OK);
        FIELD(m, timestamp_us); FIELD(m, left_count); FIELD(m, right_count); FIELD(m, left_rate_rad_s);
        FIELD(m, right_rate_rad_s); FIELD(m, left_current_a); FIELD(m, right_current_a); FIELD(m, bus_voltage_v);
        FIELD(m, flags); FIELD(m, faults);
        *repacked_len = wmr_pack_telemetry(&m, repacked);
        break;
    }
    case WMR_STATUS: {
        wmr_status m;
        CHECK(wmr_unpack_status(f->payload, f->payload_len, &m) == WMR_OK);
        FIELD(m, timestamp_us); FIELD(m, control_mode); FIELD(m, watchdog_ms); FIELD(m, telemetry_hz);
        FIELD(m, flags); FIELD(m, faults); FIELD(m, rx_frames); FIELD(m, rx_crc_errors); FIELD(m, rx_framing_errors);
        FIELD(m, rx_sequence_gaps); FIELD(m, rx_unknown_types); FIELD(m, rx_rejected); FIELD(m, watchdog_trips);
        *repacked_len = wmr_pack_status(&m, repacked);
        break;
    }
    case WMR_ACK: {
        wmr_ack m;
        CHECK(wmr_unpack_ack(f->payload, f->payload_len, &m) == WMR_OK);
        FIELD(m, acked_seq); FIELD(m, acked_type); FIELD(m, result);
        *repacked_len = wmr_pack_ack(&m, repacked);
        break;
    }
    default:
        CHECK(!"a vector of a type the core does not know");
    }
#undef FIELD
    return n;
}

static void test_golden_vectors(const char *path)
{
    char *text = read_file(path);
    int vectors = 0, types_seen = 0;
    for (const char *at = strstr(text, "\"type_id\":"); at; at = strstr(at + 1, "\"type_id\":")) {
        uint8_t type = (uint8_t)atoi(value_of(at, "type_id"));
        uint16_t seq = (uint16_t)atoi(value_of(at, "seq"));
        field fields[16];
        int field_count = parse_fields(value_of(at, "fields"), fields, 16);
        uint8_t payload[WMR_MAX_PAYLOAD_LEN], wire[WMR_MAX_WIRE_LEN], out[WMR_MAX_WIRE_LEN];
        size_t payload_len = hex_bytes(value_of(at, "payload"), payload, sizeof payload);
        size_t wire_len = hex_bytes(value_of(at, "wire"), wire, sizeof wire);

        /* decode: exactly one frame, at the final delimiter, with the vector's header and payload */
        wmr_decoder decoder;
        wmr_decoder_init(&decoder);
        wmr_frame frame = {0};
        int frames = 0;
        for (size_t i = 0; i < wire_len; i++) {
            bool done = wmr_decoder_feed(&decoder, wire[i], &frame);
            frames += done;
            CHECK(done == (i + 1 == wire_len));
        }
        CHECK(frames == 1 && frame.version == WMR_PROTOCOL_VERSION && frame.type == type && frame.seq == seq);
        CHECK(frame.payload_len == payload_len && memcmp(frame.payload, payload, payload_len) == 0);
        /* every field the vector names has that value; packing them again gives the payload */
        named decoded[16];
        uint8_t repacked[WMR_MAX_PAYLOAD_LEN];
        size_t repacked_len = 0;
        int decoded_count = message_fields(type, &frame, decoded, repacked, &repacked_len);
        CHECK(decoded_count == field_count);
        for (int i = 0; i < field_count; i++) {
            int found = 0;
            for (int k = 0; k < decoded_count; k++)
                if (strcmp(decoded[k].name, fields[i].name) == 0) {
                    found = 1;
                    CHECK(decoded[k].value == fields[i].value);
                }
            CHECK(found);
        }
        CHECK(repacked_len == payload_len && memcmp(repacked, payload, payload_len) == 0);
        /* encode: the wire bytes exactly */
        size_t n = wmr_frame_encode(WMR_PROTOCOL_VERSION, type, seq, repacked, repacked_len, out, sizeof out);
        CHECK(n == wire_len && memcmp(out, wire, wire_len) == 0);
        types_seen |= 1 << (type & 0x0F) << ((type & 0x80) ? 8 : 0);
        vectors++;
    }
    CHECK(vectors == 12);
    CHECK(types_seen == (0xFE | 0x0F << 8));   /* types 0x01-0x07 and 0x80-0x83 */
    free(text);
}

/* --- framing ------------------------------------------------------------------------------------- */

static uint32_t rng_state = 12345;
static uint32_t rng(void)
{
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 17;
    rng_state ^= rng_state << 5;
    return rng_state;
}

static void test_crc_and_cobs(void)
{
    CHECK(wmr_crc16((const uint8_t *)"123456789", 9, WMR_CRC_INIT) == 0x29B1);
    uint8_t in[600], enc[620], dec[600];
    const size_t lengths[] = {0, 1, 253, 254, 255, 507, 508, 509, 600};
    for (int round = 0; round < 400; round++) {
        size_t len = round < 9 ? lengths[round] : rng() % 600;
        for (size_t i = 0; i < len; i++)
            in[i] = (round % 3 == 0) ? (uint8_t)(1 + rng() % 255) : (uint8_t)(rng() % 4 == 0 ? 0 : rng());
        size_t n = wmr_cobs_encode(in, len, enc, sizeof enc);
        CHECK(n >= len + 1 && n <= len + len / 254 + 1);
        CHECK(memchr(enc, 0, n) == NULL);
        CHECK(wmr_cobs_decode(enc, n, dec, sizeof dec) == (int)len && memcmp(in, dec, len) == 0);
    }
    CHECK(wmr_cobs_encode(in, 10, enc, 10) == 0);             /* no room: refused, not overrun */
    const uint8_t bad[] = {0x05, 0x01, 0x02};                 /* a code pointing past the end */
    CHECK(wmr_cobs_decode(bad, sizeof bad, dec, sizeof dec) == -1);
    const uint8_t code_zero[] = {0x01, 0x00, 0x01};                    /* a code byte of 0 */
    CHECK(wmr_cobs_decode(code_zero, sizeof code_zero, dec, sizeof dec) == -1);
}

static int feed_all(wmr_decoder *d, const uint8_t *data, size_t n, wmr_frame *last)
{
    int frames = 0;
    for (size_t i = 0; i < n; i++)
        frames += wmr_decoder_feed(d, data[i], last);
    return frames;
}

static void test_decoder_rules(void)
{
    wmr_decoder d;
    wmr_decoder_init(&d);
    wmr_frame f;
    uint8_t wire[WMR_MAX_WIRE_LEN], payload[WMR_MAX_PAYLOAD_LEN] = {0};
    size_t n = wmr_frame_encode(1, WMR_PING, 7, NULL, 0, wire, sizeof wire);
    CHECK(feed_all(&d, (const uint8_t *)"\0\0", 2, &f) == 0);          /* empty frames: ignored */
    CHECK(d.counters.framing_errors == 0);
    CHECK(feed_all(&d, wire, n, &f) == 1 && f.seq == 7);
    wire[2] ^= 0x40;                                                     /* damaged: CRC error */
    CHECK(feed_all(&d, wire, n, &f) == 0 && d.counters.crc_errors == 1);
    n = wmr_frame_encode(1, WMR_PING, 9, NULL, 0, wire, sizeof wire);   /* seq 7 -> 9: one gap */
    CHECK(feed_all(&d, wire, n, &f) == 1 && d.counters.sequence_gaps == 1);
    uint8_t junk[300];
    memset(junk, 0x11, sizeof junk);                                     /* oversize: one error */
    CHECK(feed_all(&d, junk, sizeof junk, &f) == 0);
    n = wmr_frame_encode(1, WMR_PING, 10, NULL, 0, wire, sizeof wire);
    CHECK(feed_all(&d, wire, n, &f) == 0);   /* its delimiter ends the oversize run: that frame is lost */
    CHECK(d.counters.framing_errors == 1);
    CHECK(feed_all(&d, wire, n, &f) == 1);   /* back in sync at the next delimiter */
    CHECK(feed_all(&d, (const uint8_t *)"\x03\x01\x01\0", 4, &f) == 0 && d.counters.framing_errors == 2);
    CHECK(wmr_frame_encode(1, 1, 0, payload, WMR_MAX_PAYLOAD_LEN + 1, wire, sizeof wire) == 0);
    n = wmr_frame_encode(1, 0x7E, 11, payload, WMR_MAX_PAYLOAD_LEN, wire, sizeof wire);
    CHECK(n == WMR_MAX_WIRE_LEN && feed_all(&d, wire, n, &f) == 1 && f.payload_len == WMR_MAX_PAYLOAD_LEN);
    /* random garbage: never a crash, counters only grow, and a valid frame after it decodes */
    for (int i = 0; i < 20000; i++) {
        uint8_t byte = (uint8_t)rng();
        wmr_decoder_feed(&d, byte, &f);
    }
    n = wmr_frame_encode(1, WMR_PING, 12, NULL, 0, wire, sizeof wire);
    CHECK(feed_all(&d, (const uint8_t *)"\0", 1, &f) >= 0 && feed_all(&d, wire, n, &f) == 1 && f.seq == 12);
}

/* --- drive --------------------------------------------------------------------------------------- */

static const wmr_drive_params DRIVE = {1200.0f, 2.5f, 0.9f, 0.035f, 0.035f, 30.0f, 10.0f, 33.57f, -10.93f};

static void test_encoder_wraps_and_rate_observer(void)
{
    wmr_wheel w = {0};
    uint32_t raw = 0x7FFFFF00u;   /* near the int32 wrap */
    wmr_wheel_sample(&w, &DRIVE, raw, 0.0f, 0.0f);
    /* 2 rad/s = 381.97 ticks/s for 2 s at 1 kHz: quantised counts, as the timer gives them */
    double ticks_per_s = 2.0 * 1200.0 / (2.0 * 3.14159265358979323846), exact = 0.0;
    for (int k = 1; k <= 2000; k++) {
        exact = ticks_per_s * k * 1e-3;
        wmr_wheel_sample(&w, &DRIVE, raw + (uint32_t)floor(exact), 1e-3f, 0.0f);
    }
    CHECK((int32_t)w.count < 0);                                         /* wrapped past 2^31 - 1 */
    CHECK(w.count - 0x7FFFFF00u == (uint32_t)floor(exact));             /* and kept every tick */
    CHECK(fabs(wmr_wheel_rate_rad_s(&w, &DRIVE) - 2.0) < 0.05);
    for (int k = 0; k < 500; k++)                                        /* stopped: the rate decays to 0 */
        wmr_wheel_sample(&w, &DRIVE, raw + (uint32_t)floor(exact), 1e-3f, 0.0f);
    CHECK(fabs(wmr_wheel_rate_rad_s(&w, &DRIVE)) < 0.01);
    /* a constant acceleration (10 rad/s², as the robot's hardest start) is tracked without a lag */
    wmr_wheel accelerating = {0};
    wmr_wheel_sample(&accelerating, &DRIVE, 0, 0.0f, 0.0f);
    double worst = 0.0;
    for (int k = 1; k <= 2000; k++) {
        double t = k * 1e-3, angle_ticks = 0.5 * 10.0 * t * t * 1200.0 / (2.0 * 3.14159265358979323846);
        wmr_wheel_sample(&accelerating, &DRIVE, (uint32_t)floor(angle_ticks), 1e-3f, 0.0f);
        if (t > 1.0 && fabs(wmr_wheel_rate_rad_s(&accelerating, &DRIVE) - 10.0 * t) > worst)
            worst = fabs(wmr_wheel_rate_rad_s(&accelerating, &DRIVE) - 10.0 * t);
    }
    CHECK(worst < 0.2);
    /* a stall: one 50 ms step at 2 rad/s; the observer restarts from the mean rate and stays accurate */
    wmr_wheel stalled = {0};
    double position = 0.0;
    wmr_wheel_sample(&stalled, &DRIVE, 0, 0.0f, 0.0f);
    for (int k = 1; k <= 1500; k++) {
        double dt = k == 1000 ? 0.05 : 1e-3;
        position += ticks_per_s * dt;
        wmr_wheel_sample(&stalled, &DRIVE, (uint32_t)floor(position), (float)dt, 0.0f);
        if (k >= 1000)
            CHECK(fabs(wmr_wheel_rate_rad_s(&stalled, &DRIVE) - 2.0) < (k < 1050 ? 0.2 : 0.05));
    }
    /* backwards across the unsigned wrap */
    wmr_wheel back = {0};
    wmr_wheel_sample(&back, &DRIVE, 5, 0.0f, 0.0f);
    wmr_wheel_sample(&back, &DRIVE, (uint32_t)-5, 1e-3f, 0.0f);
    CHECK((int32_t)(back.count - 5u) == -10);
}

/* The robot's wheel at 10 rad/s under a 10 Hz square wave of ±2 N·m (the limit cycle the observer
 * without its model input let the controller into, docs/firmware.md "Closed loop") against 2 rad/s² of
 * friction, the other wheel at rest: the mean |rate error| over the last 2 s. */
static double rate_error_under_torque_reversals(bool model_input)
{
    const double ticks_per_rad = 1200.0 / (2.0 * 3.14159265358979323846), amps_per_nm = 1.0 / (0.035 * 30.0);
    wmr_wheel w = {0};
    wmr_wheel_sample(&w, &DRIVE, 0, 0.0f, 0.0f);
    double angle = 0.0, rate = 10.0, error_sum = 0.0, torque = 0.0;
    for (int k = 1; k <= 3000; k++) {
        double accel = DRIVE.accel_own_rad_s2_per_nm * torque - 2.0;
        angle += rate * 1e-3 + 0.5 * accel * 1e-6;
        rate += accel * 1e-3;
        float input = model_input ? wmr_drive_acceleration(&DRIVE, (float)(torque * amps_per_nm), 0.0f) : 0.0f;
        wmr_wheel_sample(&w, &DRIVE, (uint32_t)(int32_t)floor(angle * ticks_per_rad), 1e-3f, input);
        if (k > 1000)
            error_sum += fabs(wmr_wheel_rate_rad_s(&w, &DRIVE) - rate);
        torque = (k / 50) % 2 ? -2.0 : 2.0;   /* the torque applied over the next step */
    }
    return error_sum / 2000.0;
}

static void test_rate_observer_takes_the_drive_torque_in(void)
{
    /* the coupling: the other wheel's torque turns this one backwards (yaw), its own forwards */
    CHECK(fabs(wmr_drive_acceleration(&DRIVE, 1.0f, 0.0f) - 33.57 * 1.05) < 1e-3);
    CHECK(fabs(wmr_drive_acceleration(&DRIVE, 0.0f, 1.0f) + 10.93 * 1.05) < 1e-3);
    /* with the drive's acceleration as its input the estimate follows each torque reversal at once; without
     * it, it lags by 70° (about 1 rad/s) */
    double with_input = rate_error_under_torque_reversals(true), without = rate_error_under_torque_reversals(false);
    printf("rate observer under ±2 N·m reversals at 10 Hz: mean |error| %.3f rad/s with the drive input, "
           "%.3f without\n", with_input, without);
    CHECK(with_input < 0.1);
    CHECK(without > 0.7);
}

static void test_motor_model(void)
{
    /* protocol.md §7.1 worked values: 1 N·m at 12.5 rad/s needs 13.98 V = duty 0.5826 on 24 V */
    wmr_drive_output out = wmr_duty_for_torque(&DRIVE, 1.0f, 12.5f, 24.0f);
    CHECK(fabs(out.duty - 0.5826) < 1e-4 && fabs(out.current_a - 1.0 / 1.05) < 1e-4);
    /* 2.5 N·m at 21 rad/s needs duty 1.008: clipped to 1, and the current really made is less */
    out = wmr_duty_for_torque(&DRIVE, 2.5f, 21.0f, 24.0f);
    CHECK(out.duty == 1.0f && fabs(out.current_a * 1.05 - 2.275) < 1e-3);
    /* the current limit: 10 N·m asked, 2.5 N·m (2.381 A) given */
    out = wmr_duty_for_torque(&DRIVE, 10.0f, 0.0f, 24.0f);
    CHECK(fabs(out.current_a - 2.5 / 1.05) < 1e-4);
    out = wmr_duty_limited(&DRIVE, -1.0f, 0.0f, 24.0f);                  /* full reverse at stall: limited */
    CHECK(fabs(out.current_a + 2.5 / 1.05) < 1e-4 && out.duty > -0.1f);
    out = wmr_duty_limited(&DRIVE, 0.5f, 10.0f, 24.0f);                  /* within the limit: unchanged */
    CHECK(fabs(out.duty - 0.5f) < 1e-6);
    out = wmr_duty_for_torque(&DRIVE, 1.0f, 0.0f, 0.0f);                 /* no bus: no drive */
    CHECK(out.duty == 0.0f && out.current_a == 0.0f);
}

/* --- the board contract -------------------------------------------------------------------------- */

static const wmr_board_params PARAMS = {0, 1, 0, 0x1234ABCDu, WMR_CAP_TORQUE | WMR_CAP_DUTY, 100,
                                        18.0f, 30.0f, 0.5f, {1200.0f, 2.5f, 0.9f, 0.035f, 0.035f, 30.0f, 10.0f, 33.57f, -10.93f}};

typedef struct {
    wmr_board board;
    wmr_decoder out;            /* decodes what the board sends */
    wmr_board_inputs in;
    wmr_board_outputs outputs;
    uint32_t now_us;
    uint16_t host_seq;
    int acks[16], ack_count;    /* results of the first ACKs received, in order */
    int last_result;            /* of the last ACK */
    int telemetry, statuses, hellos;
    wmr_status status;          /* the last one */
    wmr_telemetry last_telemetry;
} rig;

static void drain(rig *r)
{
    const uint8_t *data;
    size_t n;
    wmr_frame f;
    while ((n = wmr_board_tx_peek(&r->board, &data)) > 0) {
        for (size_t i = 0; i < n; i++) {
            if (!wmr_decoder_feed(&r->out, data[i], &f))
                continue;
            if (f.type == WMR_ACK) {
                wmr_ack ack;
                wmr_unpack_ack(f.payload, f.payload_len, &ack);
                r->last_result = ack.result;
                if (r->ack_count < 16)
                    r->acks[r->ack_count] = ack.result;
                r->ack_count++;
            } else if (f.type == WMR_STATUS) {
                wmr_unpack_status(f.payload, f.payload_len, &r->status);
                r->statuses++;
            } else if (f.type == WMR_TELEMETRY) {
                wmr_unpack_telemetry(f.payload, f.payload_len, &r->last_telemetry);
                r->telemetry++;
            } else if (f.type == WMR_HELLO) {
                r->hellos++;
            }
        }
        wmr_board_tx_consume(&r->board, n);
    }
}

static void rig_init(rig *r)
{
    memset(r, 0, sizeof *r);
    r->in.bus_voltage_v = 24.0f;
    wmr_board_init(&r->board, &PARAMS, 0);
    wmr_decoder_init(&r->out);
    drain(r);
}

static void run_ms(rig *r, int ms)
{
    for (int i = 0; i < ms; i++) {
        r->now_us += 1000;
        wmr_board_step(&r->board, &r->in, r->now_us, &r->outputs);
        drain(r);
    }
}

static void send_frame(rig *r, uint8_t version, uint8_t type, const uint8_t *payload, size_t len)
{
    uint8_t wire[WMR_MAX_WIRE_LEN];
    size_t n = wmr_frame_encode(version, type, r->host_seq++, payload, len, wire, sizeof wire);
    wmr_board_receive(&r->board, wire, n, r->now_us);
    drain(r);
}

static void heartbeat(rig *r, uint8_t arm) { send_frame(r, 1, WMR_HEARTBEAT, &arm, 1); }
static void wheels(rig *r, uint8_t type, float left, float right)
{
    uint8_t p[8];
    wmr_pack_wheel_pair(&(wmr_wheel_pair){left, right}, p);
    send_frame(r, 1, type, p, sizeof p);
}
static void configure(rig *r, uint8_t mode, uint16_t watchdog_ms, uint16_t hz)
{
    uint8_t p[5];
    wmr_pack_configure(&(wmr_configure){mode, watchdog_ms, hz}, p);
    send_frame(r, 1, WMR_CONFIGURE, p, sizeof p);
}
static int last_ack(const rig *r) { return r->ack_count ? r->last_result : -1; }

static void test_boot_and_arming(void)
{
    rig r;
    memset(&r, 0, sizeof r);
    r.in.bus_voltage_v = 24.0f;
    wmr_board_init(&r.board, &PARAMS, 0);
    const uint8_t *data;
    CHECK(wmr_board_tx_peek(&r.board, &data) > 1 && data[0] == 0x00);   /* 0x00, then HELLO */
    wmr_decoder_init(&r.out);
    drain(&r);
    CHECK(r.hellos == 1);
    run_ms(&r, 1000);
    CHECK(r.telemetry == 100 && !r.outputs.enable);                     /* 100 Hz at power-up */
    wheels(&r, WMR_WHEEL_TORQUE, 1.0f, 1.0f);                            /* a command never arms */
    run_ms(&r, 1);
    CHECK(!r.board.armed && r.board.rx_rejected == 1 && r.ack_count == 0);
    heartbeat(&r, 1);
    CHECK(r.board.armed && r.status.flags == WMR_FLAG_ARMED);           /* STATUS at once on the change */
    wheels(&r, WMR_WHEEL_TORQUE, 1.0f, -0.5f);
    run_ms(&r, 1);
    CHECK(r.outputs.enable && r.outputs.duty_left > 0.0f && r.outputs.duty_right < 0.0f);
    heartbeat(&r, 0);                                                    /* soft stop */
    run_ms(&r, 1);
    CHECK(!r.board.armed && !r.outputs.enable && r.board.target_left == 0.0f);
    send_frame(&r, 1, WMR_PING, NULL, 0);
    CHECK(r.hellos == 2);
}

static void test_watchdog_exactly_200_ms(void)
{
    rig r;
    rig_init(&r);
    heartbeat(&r, 1);
    wheels(&r, WMR_WHEEL_TORQUE, 0.5f, 0.5f);
    uint32_t last_command_us = r.now_us;
    for (int ms = 1; ms <= 250 && r.board.armed; ms++)
        run_ms(&r, 1);
    CHECK(r.board.watchdog_trips == 1 && r.now_us - last_command_us == 200000u);
    CHECK(!r.outputs.enable && r.status.flags & WMR_FLAG_WATCHDOG_TRIPPED && r.status.watchdog_trips == 1);
    wheels(&r, WMR_WHEEL_TORQUE, 0.5f, 0.5f);                            /* stale commands cannot restart */
    run_ms(&r, 1);
    CHECK(!r.board.armed);
    heartbeat(&r, 1);                                                    /* re-arming clears the flag */
    CHECK(r.board.armed && !(wmr_board_flags(&r.board) & WMR_FLAG_WATCHDOG_TRIPPED));
    configure(&r, WMR_MODE_TORQUE, 50, 100);
    CHECK(last_ack(&r) == WMR_REFUSED_WHILE_ARMED);
    heartbeat(&r, 0);
    configure(&r, WMR_MODE_TORQUE, 50, 100);
    CHECK(last_ack(&r) == WMR_OK);
    heartbeat(&r, 1);
    last_command_us = r.now_us;
    while (r.board.armed)
        run_ms(&r, 1);
    CHECK(r.now_us - last_command_us == 50000u);
}

static void test_estop_latch_and_reset(void)
{
    rig r;
    rig_init(&r);
    heartbeat(&r, 1);
    r.in.estop_button = true;
    run_ms(&r, 1);
    CHECK(!r.board.armed && r.board.estop_latched && r.status.flags == (WMR_FLAG_ESTOP_BUTTON | WMR_FLAG_ESTOP_LATCHED));
    send_frame(&r, 1, WMR_ESTOP_RESET, NULL, 0);
    CHECK(last_ack(&r) == WMR_ESTOP_BUTTON_PRESSED);
    r.in.estop_button = false;
    run_ms(&r, 1);
    heartbeat(&r, 1);                                                    /* the latch survives the release */
    CHECK(!r.board.armed && r.board.estop_latched);
    send_frame(&r, 1, WMR_ESTOP_RESET, NULL, 0);
    CHECK(last_ack(&r) == WMR_OK && !r.board.estop_latched && !r.board.armed);
    heartbeat(&r, 1);
    CHECK(r.board.armed);
    send_frame(&r, 1, WMR_ESTOP, NULL, 0);                               /* the message latches too */
    CHECK(last_ack(&r) == WMR_OK && !r.board.armed && r.board.estop_latched);
}

static void test_refusals(void)
{
    rig r;
    rig_init(&r);
    heartbeat(&r, 1);
    wheels(&r, WMR_WHEEL_TORQUE, 1.0f, 1.0f);
    wheels(&r, WMR_WHEEL_DUTY, 0.5f, 0.5f);
    CHECK(last_ack(&r) == WMR_WRONG_MODE && r.board.target_left == 0.0f);
    wheels(&r, WMR_WHEEL_TORQUE, 1.0f, 1.0f);
    wheels(&r, WMR_WHEEL_TORQUE, NAN, 1.0f);
    CHECK(last_ack(&r) == WMR_BAD_VALUE && r.board.target_right == 0.0f);
    wheels(&r, WMR_WHEEL_TORQUE, 2.6f, 0.0f);                            /* beyond robot.torque_limit_nm */
    CHECK(last_ack(&r) == WMR_BAD_VALUE);
    uint8_t two[2] = {1, 0};
    send_frame(&r, 1, WMR_HEARTBEAT, two, 2);
    CHECK(last_ack(&r) == WMR_BAD_LENGTH);
    send_frame(&r, 1, WMR_HEARTBEAT, (const uint8_t *)"\x02", 1);
    CHECK(last_ack(&r) == WMR_BAD_VALUE);
    send_frame(&r, 2, WMR_PING, NULL, 0);
    CHECK(last_ack(&r) == WMR_VERSION_MISMATCH && r.hellos == 1);
    send_frame(&r, 1, 0x7E, NULL, 0);
    CHECK(last_ack(&r) == WMR_UNKNOWN_TYPE && r.board.rx_unknown_types == 1);
    send_frame(&r, 1, WMR_TELEMETRY, NULL, 0);                           /* a board -> host type */
    CHECK(last_ack(&r) == WMR_UNKNOWN_TYPE && r.board.rx_unknown_types == 2);
    heartbeat(&r, 0);
    configure(&r, 2, 200, 100);
    CHECK(last_ack(&r) == WMR_BAD_VALUE);
    configure(&r, WMR_MODE_DUTY, 9, 100);
    CHECK(last_ack(&r) == WMR_BAD_VALUE);
    configure(&r, WMR_MODE_DUTY, 200, 1001);
    CHECK(last_ack(&r) == WMR_BAD_VALUE);
    CHECK(r.board.control_mode == WMR_MODE_TORQUE && r.board.telemetry_hz == 100);   /* all or nothing */
    configure(&r, WMR_MODE_DUTY, 200, 500);
    CHECK(last_ack(&r) == WMR_OK && r.status.flags == WMR_FLAG_DUTY_MODE && r.status.telemetry_hz == 500);
    int before = r.telemetry;
    run_ms(&r, 1000);
    CHECK(r.telemetry - before == 500);
    heartbeat(&r, 1);
    wheels(&r, WMR_WHEEL_DUTY, 0.05f, -0.05f);   /* 1.33 A at stall: inside the current limit */
    run_ms(&r, 1);
    CHECK(r.outputs.enable && fabsf(r.outputs.duty_left - 0.05f) < 1e-6f && fabsf(r.outputs.duty_right + 0.05f) < 1e-6f);
    wheels(&r, WMR_WHEEL_DUTY, 1.5f, 0.0f);
    CHECK(last_ack(&r) == WMR_BAD_VALUE);
    heartbeat(&r, 0);
    int statuses = r.statuses;
    run_ms(&r, 1000);                                                    /* and STATUS once a second */
    CHECK(r.statuses == statuses + 1 && r.status.rx_rejected == 10 && r.status.rx_unknown_types == 2);
    /* a DUTY-only board refuses TORQUE */
    wmr_board_params duty_only = PARAMS;
    duty_only.capabilities = WMR_CAP_DUTY;
    rig d;
    memset(&d, 0, sizeof d);
    d.in.bus_voltage_v = 24.0f;
    wmr_board_init(&d.board, &duty_only, 0);
    wmr_decoder_init(&d.out);
    drain(&d);
    CHECK(d.board.control_mode == WMR_MODE_DUTY);
    configure(&d, WMR_MODE_TORQUE, 200, 100);
    CHECK(last_ack(&d) == WMR_UNSUPPORTED_MODE);
}

static void test_faults(void)
{
    rig r;
    rig_init(&r);
    heartbeat(&r, 1);
    r.in.bus_voltage_v = 12.0f;                                          /* undervoltage: disarms, self-clearing */
    run_ms(&r, 1);
    CHECK(!r.board.armed && r.status.faults == WMR_FAULT_UNDERVOLTAGE);
    heartbeat(&r, 1);
    CHECK(!r.board.armed);
    r.in.bus_voltage_v = 18.2f;                                          /* inside the hysteresis: still low */
    run_ms(&r, 1);
    CHECK(r.status.faults == WMR_FAULT_UNDERVOLTAGE);
    r.in.bus_voltage_v = 24.0f;
    run_ms(&r, 1);
    CHECK(r.status.faults == 0);
    heartbeat(&r, 1);
    CHECK(r.board.armed);
    r.in.fault_conditions = WMR_FAULT_DRIVER_LEFT;                       /* latched */
    run_ms(&r, 1);
    CHECK(!r.board.armed);
    send_frame(&r, 1, WMR_ESTOP_RESET, NULL, 0);
    CHECK(last_ack(&r) == WMR_FAULT_ACTIVE);
    r.in.fault_conditions = 0;
    run_ms(&r, 1);
    CHECK(r.status.faults == WMR_FAULT_DRIVER_LEFT);
    send_frame(&r, 1, WMR_ESTOP_RESET, NULL, 0);
    CHECK(last_ack(&r) == WMR_OK && wmr_board_faults(&r.board) == 0);
    wmr_board_rx_overflow(&r.board);
    CHECK(wmr_board_faults(&r.board) == WMR_FAULT_RX_OVERFLOW);
}

static void test_transmit_overflow_is_a_sequence_gap(void)
{
    rig r;
    rig_init(&r);
    configure(&r, WMR_MODE_TORQUE, 200, 1000);
    for (int i = 0; i < 200; i++) {                                      /* nobody drains: the buffer fills */
        r.now_us += 1000;
        wmr_board_step(&r.board, &r.in, r.now_us, &r.outputs);
    }
    CHECK(r.board.tx_overflows > 0 && r.board.tx_used <= WMR_TX_BUFFER_BYTES);
    uint32_t gaps = r.out.counters.sequence_gaps;
    drain(&r);
    run_ms(&r, 1);
    CHECK(r.out.counters.sequence_gaps == gaps + 1);
}

static void test_nacks_are_rate_limited_but_requests_always_answered(void)
{
    rig r;
    rig_init(&r);
    for (int i = 0; i < 60; i++)     /* 60 bad heartbeats at once: the burst of 20 is answered */
        send_frame(&r, 1, WMR_HEARTBEAT, (const uint8_t *)"\x07", 1);
    CHECK(r.ack_count == 20 && r.board.nacks_suppressed == 40 && r.board.rx_rejected == 60);
    send_frame(&r, 1, WMR_ESTOP, NULL, 0);                               /* a request: always answered */
    CHECK(r.ack_count == 21 && last_ack(&r) == WMR_OK && r.board.nacks_suppressed == 40);
    uint32_t suppressed = r.board.nacks_suppressed;
    run_ms(&r, 100);                                                     /* 100 ms refill 10 tokens */
    for (int i = 0; i < 15; i++)
        send_frame(&r, 1, 0x7E, NULL, 0);
    CHECK(r.board.nacks_suppressed == suppressed + 5 && r.ack_count == 31 && r.board.rx_unknown_types == 15);
}

static void test_garbage_never_arms(void)
{
    rig r;
    rig_init(&r);
    bool ever_armed = false;
    for (int i = 0; i < 100000; i++) {   /* 1.6 MB of random bytes, a delimiter in every 8 */
        uint8_t chunk[16];
        for (int k = 0; k < 16; k++)
            chunk[k] = (uint8_t)(rng() % 8 == 0 ? 0 : rng());
        wmr_board_receive(&r.board, chunk, sizeof chunk, r.now_us);
        if (i % 16 == 0)
            run_ms(&r, 1);
        ever_armed |= r.board.armed || r.outputs.enable;
    }
    CHECK(!ever_armed);
    run_ms(&r, 1);
    CHECK(r.status.rx_framing_errors + r.status.rx_crc_errors > 1000);
}

int main(int argc, char **argv)
{
    if (argc != 2) {
        fprintf(stderr, "usage: %s docs/protocol_vectors.json\n", argv[0]);
        return 2;
    }
    test_golden_vectors(argv[1]);
    test_crc_and_cobs();
    test_decoder_rules();
    test_encoder_wraps_and_rate_observer();
    test_rate_observer_takes_the_drive_torque_in();
    test_motor_model();
    test_boot_and_arming();
    test_watchdog_exactly_200_ms();
    test_estop_latch_and_reset();
    test_refusals();
    test_faults();
    test_transmit_overflow_is_a_sequence_gap();
    test_nacks_are_rate_limited_but_requests_always_answered();
    test_garbage_never_arms();
    printf("test_core: %d checks, %d failed\n", checks, failures);
    return failures ? 1 : 0;
}
