/* The board's firmware contract (docs/protocol.md §6) as a state machine on board time, portable:
 * the board support code passes in the bytes received, the sampled inputs and the microsecond clock,
 * and takes out the PWM outputs and the bytes to send. No register access, no allocation. */
#ifndef WMR_BOARD_H
#define WMR_BOARD_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "wmr_drive.h"
#include "wmr_frame.h"
#include "wmr_messages.h"

enum {
    WMR_TX_BUFFER_BYTES = 2048,   /* a frame that does not fit is dropped (its seq still advances) */
    WMR_STATUS_PERIOD_US = 1000000,
    WMR_DEFAULT_WATCHDOG_MS = 200,
    WMR_DEFAULT_TELEMETRY_HZ = 100,
};
#define WMR_NACK_RATE_PER_S 100.0f    /* NACKs answered at most this often ... */
#define WMR_NACK_BURST 20.0f          /* ... with this burst (protocol.md §6.4) */

typedef struct {
    uint8_t fw_major, fw_minor, fw_patch;
    uint32_t board_id;
    uint8_t capabilities;             /* WMR_CAP_* */
    uint16_t telemetry_hz;            /* at power-up */
    float undervoltage_v, overvoltage_v, voltage_hysteresis_v;
    wmr_drive_params drive;
} wmr_board_params;

typedef struct {                      /* sampled by the board support code once per control step */
    uint32_t encoder_left, encoder_right;   /* raw 32-bit counters, forward-positive */
    float bus_voltage_v;
    bool estop_button;                /* pressed now */
    uint16_t fault_conditions;        /* causes present now that the hardware reports (WMR_FAULT_*) */
} wmr_board_inputs;

typedef struct {
    bool enable;                      /* both bridges enabled (only while armed) */
    float duty_left, duty_right;      /* [-1, 1], forward-positive */
} wmr_board_outputs;

typedef struct {
    wmr_board_params params;
    /* configuration (CONFIGURE) */
    uint8_t control_mode;
    uint16_t watchdog_ms, telemetry_hz;
    /* state */
    uint32_t now_us;
    bool armed, estop_latched, estop_button, watchdog_tripped;
    uint16_t fault_conditions, latched_faults;
    float target_left, target_right;  /* N·m (TORQUE) or duty (DUTY) */
    uint32_t last_valid_command_us;
    wmr_wheel left, right;
    bool stepped;
    uint32_t last_step_us;
    float bus_voltage_v, current_left_a, current_right_a;
    /* link */
    wmr_decoder decoder;
    uint32_t rx_unknown_types, rx_rejected, watchdog_trips;
    uint32_t tx_frames, tx_overflows, nacks_suppressed;
    float nack_tokens;
    uint32_t nack_refill_us;
    uint16_t tx_seq;
    uint8_t tx[WMR_TX_BUFFER_BYTES];
    size_t tx_head, tx_tail, tx_used;
    /* schedules */
    uint32_t next_telemetry_us, telemetry_remainder;
    uint32_t next_status_us;
    bool status_sent;
    uint16_t status_flags, status_faults, status_watchdog_ms, status_telemetry_hz;
    uint8_t status_mode;
} wmr_board;

/* Power-up: disarmed, targets zero; queues a 0x00 and HELLO (§6.1). */
void wmr_board_init(wmr_board *board, const wmr_board_params *params, uint32_t now_us);
/* Bytes from the host, received at now_us. */
void wmr_board_receive(wmr_board *board, const uint8_t *data, size_t len, uint32_t now_us);
/* One control step at now_us: inputs in, watchdog, e-stop, faults, outputs, TELEMETRY/STATUS when due. */
void wmr_board_step(wmr_board *board, const wmr_board_inputs *inputs, uint32_t now_us, wmr_board_outputs *outputs);
/* The next contiguous run of bytes to send (0 when none) and how many of them were sent. */
size_t wmr_board_tx_peek(const wmr_board *board, const uint8_t **data);
void wmr_board_tx_consume(wmr_board *board, size_t len);
/* A receive overflow seen by the board support code (bytes were lost): latches RX_OVERFLOW. */
void wmr_board_rx_overflow(wmr_board *board);

uint16_t wmr_board_flags(const wmr_board *board);
uint16_t wmr_board_faults(const wmr_board *board);

#endif
