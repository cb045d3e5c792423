/* Board support for the STM32F407 as wired on the robot (docs/firmware.md "Pin map"): clock,
 * microsecond clock, host USART with DMA, encoder timers, PWM for the two BTS7960, e-stop input,
 * bus-voltage ADC, independent watchdog. A polled design: no interrupt is enabled. */
#ifndef WMR_BSP_H
#define WMR_BSP_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define WMR_CONTROL_PERIOD_US 1000u   /* the control step: 1 kHz */
#define WMR_HOST_BAUD 921600u
#define WMR_RX_RING_BYTES 512u        /* 5.5 ms of a full line at 921600 baud */

void bsp_init(void);
uint32_t bsp_board_id(void);          /* CRC-32 of the 96-bit unique ID */
uint32_t bsp_clock_us(void);          /* free-running, wraps every 2^32 µs; call at least every 65 ms */
void bsp_watchdog_refresh(void);

/* host link: bytes received since the last call (*data points into the ring; call again for a
 * wrapped remainder), whether the ring may have overflowed, and a non-blocking send */
size_t bsp_rx_take(const uint8_t **data, bool *overflowed, uint32_t now_us);
bool bsp_tx_idle(void);
void bsp_tx_start(const uint8_t *data, size_t len);

uint32_t bsp_encoder_left(void);      /* forward-positive raw counters */
uint32_t bsp_encoder_right(void);
float bsp_bus_voltage_v(void);
bool bsp_estop_pressed(void);
void bsp_drive(bool enable, float duty_left, float duty_right);   /* forward-positive duties */

#endif
