/* The firmware's superloop (docs/firmware.md "Timing"): poll the host link, run the control step
 * every WMR_CONTROL_PERIOD_US on the microsecond clock, keep the transmit DMA busy. Robot constants
 * come from wmr_robot_config.h, generated from config/robot.yaml and config/motor.yaml. */
#include "bsp.h"
#include "wmr_board.h"
#include "wmr_robot_config.h"

#define FIRMWARE_MAJOR 0
#define FIRMWARE_MINOR 1
#define FIRMWARE_PATCH 0

static wmr_board board;

static const wmr_board_params PARAMS = {
    .fw_major = FIRMWARE_MAJOR, .fw_minor = FIRMWARE_MINOR, .fw_patch = FIRMWARE_PATCH,
    .capabilities = WMR_CAP_TORQUE | WMR_CAP_DUTY,
    .telemetry_hz = WMR_DEFAULT_TELEMETRY_HZ,
    .undervoltage_v = WMR_BUS_VOLTAGE_MIN_V, .overvoltage_v = WMR_BUS_VOLTAGE_MAX_V, .voltage_hysteresis_v = 0.5f,
    .drive = {
        .ticks_per_rev = WMR_ENCODER_TICKS_PER_REV,
        .torque_limit_nm = WMR_TORQUE_LIMIT_NM,
        .resistance_ohm = WMR_MOTOR_RESISTANCE_OHM,
        .torque_constant_nm_per_a = WMR_MOTOR_TORQUE_CONSTANT_NM_PER_A,
        .back_emf_v_s_per_rad = WMR_MOTOR_BACK_EMF_V_S_PER_RAD,
        .gear_ratio = WMR_MOTOR_GEAR_RATIO,
        .rate_bandwidth_hz = 10.0f,
        .accel_own_rad_s2_per_nm = WMR_WHEEL_ACCEL_OWN_RAD_S2_PER_NM,
        .accel_other_rad_s2_per_nm = WMR_WHEEL_ACCEL_OTHER_RAD_S2_PER_NM,
    },
};

static bool time_reached(uint32_t now, uint32_t deadline) { return (int32_t)(now - deadline) >= 0; }

int main(void)
{
    bsp_init();
    wmr_board_params params = PARAMS;
    params.board_id = bsp_board_id();
    uint32_t now = bsp_clock_us();
    wmr_board_init(&board, &params, now);
    uint32_t next_step = now + WMR_CONTROL_PERIOD_US;
    size_t in_flight = 0;
    for (;;) {
        now = bsp_clock_us();
        const uint8_t *data;
        bool overflowed;
        for (size_t n; (n = bsp_rx_take(&data, &overflowed, now)) > 0;)   /* twice when the ring wrapped */
            wmr_board_receive(&board, data, n, now);
        if (overflowed)
            wmr_board_rx_overflow(&board);
        if (time_reached(now, next_step)) {
            wmr_board_inputs inputs = {
                .encoder_left = bsp_encoder_left(), .encoder_right = bsp_encoder_right(),
                .bus_voltage_v = bsp_bus_voltage_v(), .estop_button = bsp_estop_pressed(),
            };
            wmr_board_outputs outputs;
            wmr_board_step(&board, &inputs, now, &outputs);
            bsp_drive(outputs.enable, outputs.duty_left, outputs.duty_right);
            bsp_watchdog_refresh();
            next_step += WMR_CONTROL_PERIOD_US;
            if (time_reached(now, next_step))   /* fell a whole period behind: skip, do not burst */
                next_step = now + WMR_CONTROL_PERIOD_US;
        }
        if ((in_flight > 0 || wmr_board_tx_peek(&board, &data) > 0) && bsp_tx_idle()) {
            wmr_board_tx_consume(&board, in_flight);
            in_flight = wmr_board_tx_peek(&board, &data);
            if (in_flight > 0)
                bsp_tx_start(data, in_flight);
        }
    }
}
