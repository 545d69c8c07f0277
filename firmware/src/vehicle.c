#include "vehicle.h"

#include <math.h>

void vehicle_init(vehicle_t *v)
{
    v->mode = MODE_MANUAL;
    v->armed = false;
    v->have_target = false;
    v->target_rate_rad_s = 0.0f;
    v->target_speed_m_s = 0.0f;
    v->target_ms = 0;
    v->gcs_seen = false;
    v->gcs_last_ms = 0;
    v->gcs_lost = false;
    v->gcs_lost_ms = 0;
    v->gcs_failsafe = false;
    v->sensors_stale = false;
    steer_ctrl_reset(&v->steer);
    speed_ctrl_reset(&v->speed);
    v->steer_out = 0.0f;
    v->throttle_out = 0.0f;
    v->desired_speed_m_s = 0.0f;
    v->events = 0;
}

bool vehicle_mode_valid(uint32_t mode)
{
    return mode == MODE_MANUAL || mode == MODE_HOLD || mode == MODE_GUIDED;
}

bool vehicle_set_mode(vehicle_t *v, uint32_t mode)
{
    if (!vehicle_mode_valid(mode)) {
        return false;
    }
    if (v->mode != (vehicle_mode_t)mode) {
        /* entering any mode starts from rest: GUIDED enters its stop submode */
        v->have_target = false;
        steer_ctrl_reset(&v->steer);
        speed_ctrl_reset(&v->speed);
    }
    v->mode = (vehicle_mode_t)mode;
    return true;
}

bool vehicle_arm(vehicle_t *v, bool arm, bool force, bool sensors_ok)
{
    if (!arm) {
        if (v->armed) {
            v->events |= VEH_EVT_DISARMED;
        }
        v->armed = false;
        return true;
    }
    if (!sensors_ok && !force) {
        v->events |= VEH_EVT_PREARM_SENSORS;
        return false;
    }
    if (!v->armed) {
        v->events |= VEH_EVT_ARMED;
        steer_ctrl_reset(&v->steer);
        speed_ctrl_reset(&v->speed);
    }
    v->armed = true;
    return true;
}

void vehicle_set_turn_rate_and_speed(vehicle_t *v, float rate_rad_s, float speed_m_s,
                                     uint32_t now_ms)
{
    if (v->mode != MODE_GUIDED || !isfinite(rate_rad_s) || !isfinite(speed_m_s)) {
        return;
    }
    v->have_target = true;
    v->target_rate_rad_s = rate_rad_s;
    v->target_speed_m_s = speed_m_s;
    v->target_ms = now_ms;
}

void vehicle_gcs_heartbeat(vehicle_t *v, uint32_t now_ms)
{
    v->gcs_seen = true;
    v->gcs_last_ms = now_ms;
}

static void update_gcs_failsafe(vehicle_t *v, const params_t *p, uint32_t now_ms)
{
    const bool enabled = param(p, P_FS_GCS_ENABLE) != 0.0f;
    const uint32_t timeout_ms = (uint32_t)(param(p, P_FS_GCS_TIMEOUT) * 1000.0f);
    const bool lost = enabled && v->gcs_seen && (now_ms - v->gcs_last_ms) > timeout_ms;
    if (lost && !v->gcs_lost) {
        v->gcs_lost = true;
        v->gcs_lost_ms = now_ms;
    } else if (!lost && v->gcs_lost) {
        v->gcs_lost = false;
        if (v->gcs_failsafe) {
            v->gcs_failsafe = false;
            v->events |= VEH_EVT_GCS_FAILSAFE_OFF; /* the mode stays HOLD, as on Rover */
        }
    }
    const uint32_t persist_ms = (uint32_t)(param(p, P_FS_TIMEOUT) * 1000.0f);
    if (v->gcs_lost && !v->gcs_failsafe && v->armed && (now_ms - v->gcs_lost_ms) >= persist_ms) {
        v->gcs_failsafe = true;
        v->events |= VEH_EVT_GCS_FAILSAFE_ON;
        if (param(p, P_FS_ACTION) == 2.0f) {
            vehicle_set_mode(v, MODE_HOLD);
        }
    }
}

static void stop(vehicle_t *v)
{
    steer_ctrl_reset(&v->steer);
    speed_ctrl_reset(&v->speed);
    v->steer_out = 0.0f;
    v->throttle_out = 0.0f;
    v->desired_speed_m_s = 0.0f;
}

void vehicle_update(vehicle_t *v, const params_t *p, const estimator_t *e, bool sensors_ok,
                    uint32_t now_ms, float dt_s)
{
    update_gcs_failsafe(v, p, now_ms);
    if (v->have_target && (now_ms - v->target_ms) > GUIDED_TIMEOUT_MS) {
        v->have_target = false;
        v->events |= VEH_EVT_GUIDED_TIMEOUT;
    }
    if (!sensors_ok && !v->sensors_stale) {
        v->events |= VEH_EVT_SENSOR_STALE;
    }
    v->sensors_stale = !sensors_ok;
    if (!v->armed || !sensors_ok || v->mode != MODE_GUIDED || !v->have_target) {
        stop(v);
        return;
    }
    v->desired_speed_m_s = v->target_speed_m_s;
    v->steer_out = steer_ctrl_update(&v->steer, p, v->target_rate_rad_s, e->yaw_rate_rad_s,
                                     e->speed_m_s, dt_s);
    v->throttle_out = speed_ctrl_update(&v->speed, p, v->target_speed_m_s, e->speed_m_s, dt_s);
}
