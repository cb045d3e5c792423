/* Drive of one wheel; see wmr_drive.h. */
#include "wmr_drive.h"

#define TWO_PI 6.28318530717958647692f

void wmr_wheel_sample(wmr_wheel *w, const wmr_drive_params *p, uint32_t raw, float dt_s, float drive_accel_rad_s2)
{
    if (!w->started) {
        *w = (wmr_wheel){.started = true, .last_raw = raw, .count = raw, .estimate_base = raw};
        return;
    }
    /* modulo-2^32 difference: right across the counter's wrap (unsigned arithmetic, no overflow UB) */
    w->count += raw - w->last_raw;
    w->last_raw = raw;
    if (!(dt_s <= WMR_OBSERVER_MAX_DT_S)) {
        /* a long step (the loop stalled): the discrete observer would be unstable at this step
         * (3·pole·dt > 2), so it restarts from the mean rate over the gap */
        uint32_t moved = w->count - w->estimate_base;
        w->rate_ticks_s = dt_s > 0.0f ? ((float)(int32_t)moved - w->estimate_frac) / dt_s : 0.0f;
        w->acceleration_ticks_s2 = 0.0f;
        w->estimate_base = w->count;
        w->estimate_frac = 0.0f;
        return;
    }
    /* type-3 tracking observer (position, rate, acceleration; triple pole at 2π·bandwidth) with the drive
     * torques' acceleration as its model input (docs/firmware.md "Drive"). Without that input the
     * estimate lags the true rate by 70° at 11 Hz, where the controller's velocity loop closes, and the
     * loop limit-cycles between the current limits; with it the estimate follows a torque change at
     * once and the observer's own dynamics (its acceleration state: friction, slip, model error, and
     * the one-tick quantisation a plain difference per 1 ms would turn into 5 rad/s steps) stay slow. */
    float pole = TWO_PI * p->rate_bandwidth_hz;
    float accel = w->acceleration_ticks_s2 + drive_accel_rad_s2 * (p->ticks_per_rev / TWO_PI);
    /* predict to this sample, then correct with it: the estimate is of the sample's instant (a predictor
     * form would report the rate one step ahead, a bias of acceleration × 1 ms the drive turns into torque) */
    w->estimate_frac += (w->rate_ticks_s + 0.5f * accel * dt_s) * dt_s;
    w->rate_ticks_s += accel * dt_s;
    float error = (float)(int32_t)(w->count - w->estimate_base) - w->estimate_frac;
    w->estimate_frac += 3.0f * pole * error * dt_s;
    w->rate_ticks_s += 3.0f * pole * pole * error * dt_s;
    w->acceleration_ticks_s2 += pole * pole * pole * error * dt_s;
    int32_t whole = (int32_t)w->estimate_frac;
    if ((float)whole > w->estimate_frac)
        whole--;
    w->estimate_base += (uint32_t)whole;
    w->estimate_frac -= (float)whole;
}

float wmr_drive_acceleration(const wmr_drive_params *p, float own_current_a, float other_current_a)
{
    float nm_per_a = p->torque_constant_nm_per_a * p->gear_ratio;
    return nm_per_a * (p->accel_own_rad_s2_per_nm * own_current_a + p->accel_other_rad_s2_per_nm * other_current_a);
}

float wmr_wheel_rate_rad_s(const wmr_wheel *w, const wmr_drive_params *p)
{
    return w->rate_ticks_s * (TWO_PI / p->ticks_per_rev);
}

static float clamp(float v, float low, float high) { return v < low ? low : v > high ? high : v; }

static float current_limit_a(const wmr_drive_params *p)
{
    return p->torque_limit_nm / (p->torque_constant_nm_per_a * p->gear_ratio);
}

/* V = R I + k_e G ω (protocol.md §7.1); the current the model gives back for the duty really applied */
static wmr_drive_output output_for_voltage(const wmr_drive_params *p, float volts, float rate_rad_s, float bus_v)
{
    if (!(bus_v > 1.0f))
        return (wmr_drive_output){0.0f, 0.0f};
    float duty = clamp(volts / bus_v, -1.0f, 1.0f);
    float back_emf = p->back_emf_v_s_per_rad * p->gear_ratio * rate_rad_s;
    return (wmr_drive_output){duty, (duty * bus_v - back_emf) / p->resistance_ohm};
}

wmr_drive_output wmr_duty_for_torque(const wmr_drive_params *p, float torque_nm, float rate_rad_s, float bus_v)
{
    float limit = current_limit_a(p);
    float current = clamp(torque_nm / (p->torque_constant_nm_per_a * p->gear_ratio), -limit, limit);
    float back_emf = p->back_emf_v_s_per_rad * p->gear_ratio * rate_rad_s;
    return output_for_voltage(p, p->resistance_ohm * current + back_emf, rate_rad_s, bus_v);
}

wmr_drive_output wmr_duty_limited(const wmr_drive_params *p, float duty, float rate_rad_s, float bus_v)
{
    float limit = current_limit_a(p);
    float back_emf = p->back_emf_v_s_per_rad * p->gear_ratio * rate_rad_s;
    float current = clamp((duty * bus_v - back_emf) / p->resistance_ohm, -limit, limit);
    return output_for_voltage(p, p->resistance_ohm * current + back_emf, rate_rad_s, bus_v);
}
