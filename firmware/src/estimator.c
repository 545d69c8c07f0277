#include "estimator.h"

#include <math.h>

#define PI_F 3.14159265358979f
#define SPEED_TAU_S 0.05f
#define COMPASS_RATE_TAU_S 0.10f

float wrap_pi(float a)
{
    if (!isfinite(a)) {
        return 0.0f;
    }
    a = fmodf(a + PI_F, 2.0f * PI_F);
    if (a < 0.0f) {
        a += 2.0f * PI_F;
    }
    return a - PI_F;
}

void est_init(estimator_t *e)
{
    e->initialised = false;
    e->last_ms = 0;
    e->last_ticks = 0;
    e->last_heading_rad = 0.0f;
    e->encoder_seen_ms = 0;
    e->compass_seen_ms = 0;
    e->encoder_seen = false;
    e->compass_seen = false;
    e->yaw_rad = 0.0f;
    e->yaw_rate_rad_s = 0.0f;
    e->speed_m_s = 0.0f;
    e->distance_m = 0.0f;
    e->north_m = 0.0f;
    e->east_m = 0.0f;
    e->gyro_used = false;
}

static float lowpass(float y, float x, float dt_s, float tau_s)
{
    const float a = dt_s / (tau_s + dt_s);
    return y + a * (x - y);
}

void est_update(estimator_t *e, const params_t *p, const sensor_sample_t *s, uint32_t now_ms)
{
    const bool compass_ok = s->compass_ok && isfinite(s->heading_rad);
    const bool gyro_ok = s->gyro_ok && isfinite(s->gyro_rad_s);
    if (!e->initialised) {
        e->initialised = true;
        e->last_ms = now_ms;
        e->last_ticks = s->encoder_ticks;
        e->last_heading_rad = s->heading_rad;
        if (s->encoder_ok) {
            e->encoder_seen = true;
            e->encoder_seen_ms = now_ms;
        }
        if (compass_ok) {
            e->compass_seen = true;
            e->compass_seen_ms = now_ms;
            e->yaw_rad = wrap_pi(s->heading_rad);
        }
        return;
    }
    const uint32_t dt_ms = now_ms - e->last_ms;
    if (dt_ms == 0u) {
        return;
    }
    const float dt_s = (float)dt_ms * 1e-3f;
    e->last_ms = now_ms;

    if (s->encoder_ok) {
        if (!e->encoder_seen) {
            e->last_ticks = s->encoder_ticks; /* first valid reading: no step */
        }
        /* unsigned difference: correct across the int32 wrap of a long-running counter */
        const int32_t dticks = (int32_t)((uint32_t)s->encoder_ticks - (uint32_t)e->last_ticks);
        e->last_ticks = s->encoder_ticks;
        const float dist = (float)dticks / params_ticks_per_m(p);
        e->speed_m_s = lowpass(e->speed_m_s, dist / dt_s, dt_s, SPEED_TAU_S);
        e->distance_m += dist;
        e->north_m += dist * cosf(e->yaw_rad);
        e->east_m += dist * sinf(e->yaw_rad);
        e->encoder_seen = true;
        e->encoder_seen_ms = now_ms;
    }
    if (compass_ok) {
        const float yaw = wrap_pi(s->heading_rad);
        if (gyro_ok) {
            e->yaw_rate_rad_s = s->gyro_rad_s;
        } else if (e->compass_seen) {
            const float raw = wrap_pi(yaw - e->last_heading_rad) / dt_s;
            e->yaw_rate_rad_s = lowpass(e->yaw_rate_rad_s, raw, dt_s, COMPASS_RATE_TAU_S);
        }
        e->last_heading_rad = yaw;
        e->yaw_rad = yaw;
        e->compass_seen = true;
        e->compass_seen_ms = now_ms;
    } else if (gyro_ok) {
        e->yaw_rate_rad_s = s->gyro_rad_s;
    }
    e->gyro_used = gyro_ok;
}

bool est_healthy(const estimator_t *e, uint32_t now_ms)
{
    return e->encoder_seen && e->compass_seen &&
           (now_ms - e->encoder_seen_ms) <= EST_SENSOR_TIMEOUT_MS &&
           (now_ms - e->compass_seen_ms) <= EST_SENSOR_TIMEOUT_MS;
}
