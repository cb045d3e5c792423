/* The drive of one wheel (portable): wrap-safe encoder accumulation, the wheel-rate observer and
 * the DC motor model that turns a wheel torque or duty target into the PWM duty, with the current
 * limit (docs/protocol.md §3, §7.1; docs/firmware.md "Drive"). Signs: positive = robot forward. */
#ifndef WMR_DRIVE_H
#define WMR_DRIVE_H

#include <stdbool.h>
#include <stdint.h>

typedef struct {
    float ticks_per_rev;              /* encoder ticks per wheel revolution (config/robot.yaml) */
    float torque_limit_nm;            /* per wheel (config/robot.yaml): the current limit */
    float resistance_ohm;             /* config/motor.yaml */
    float torque_constant_nm_per_a;
    float back_emf_v_s_per_rad;
    float gear_ratio;
    float rate_bandwidth_hz;          /* the rate observer's triple pole, Hz */
    /* the wheel's angular acceleration per N·m of its own and of the other wheel's torque, through the
     * robot's mass and yaw inertia (config/robot.yaml, generated header): the observer's model input */
    float accel_own_rad_s2_per_nm;
    float accel_other_rad_s2_per_nm;
} wmr_drive_params;

typedef struct {
    bool started;
    uint32_t last_raw;                /* the timer's counter at the previous sample */
    uint32_t count;                   /* cumulative ticks since boot (int32 on the wire, wraps) */
    uint32_t estimate_base;           /* observer position = estimate_base + estimate_frac ticks */
    float estimate_frac;
    float rate_ticks_s;               /* observer rate */
    float acceleration_ticks_s2;      /* observer acceleration beyond the drive torques' (friction, slip, load) */
} wmr_wheel;

/* Samples further apart than this restart the rate observer (at 10 Hz its discrete form is stable
 * up to about 5 ms steps; the control step is 1 ms). */
#define WMR_OBSERVER_MAX_DT_S 0.004f

/* Take one encoder sample (the raw 32-bit counter, forward-positive) dt_s after the previous one;
 * drive_accel_rad_s2 is the wheel acceleration the drive torques applied since then give
 * (wmr_drive_acceleration), the observer's model input. */
void wmr_wheel_sample(wmr_wheel *wheel, const wmr_drive_params *params, uint32_t raw, float dt_s,
                      float drive_accel_rad_s2);
/* The acceleration [rad/s²] of the wheel driven with own_current_a while the other takes other_current_a. */
float wmr_drive_acceleration(const wmr_drive_params *params, float own_current_a, float other_current_a);
float wmr_wheel_rate_rad_s(const wmr_wheel *wheel, const wmr_drive_params *params);

typedef struct {
    float duty;        /* [-1, 1], fraction of the bus voltage, forward-positive */
    float current_a;   /* the motor current the model gives for that duty at the present rate */
} wmr_drive_output;

/* The duty that makes wheel torque torque_nm at wheel rate rate_rad_s on bus voltage bus_v, with
 * the current limited to torque_limit / (k_t G) and the duty to [-1, 1]. */
wmr_drive_output wmr_duty_for_torque(const wmr_drive_params *params, float torque_nm, float rate_rad_s, float bus_v);
/* A duty target, reduced where it would exceed the current limit. */
wmr_drive_output wmr_duty_limited(const wmr_drive_params *params, float duty, float rate_rad_s, float bus_v);

#endif
