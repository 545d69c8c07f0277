#include "physics_internal.h"

#include <math.h>

#define PI_D 3.14159265358979323846

void phys_internal_init(phys_internal_t *p, bool with_gyro)
{
    p->north_m = p->east_m = p->yaw_rad = p->speed_m_s = 0.0;
    p->yaw_rate_rad_s = p->distance_m = 0.0;
    p->steer_norm = p->throttle_norm = 0.0;
    p->gyro = with_gyro;
}

static double clampd(double x, double lo, double hi) { return x < lo ? lo : (x > hi ? hi : x); }

void phys_internal_step(phys_internal_t *p, double dt_s)
{
    if (!(dt_s > 0.0)) {
        return;
    }
    const double steer = clampd(p->steer_norm, -1.0, 1.0);
    const double thr = clampd(p->throttle_norm, -1.0, 1.0);
    const double delta = steer * PHYS_STEER_MAX_DEG * PI_D / 180.0;
    const double v_target = thr * PHYS_SPEED_MAX_M_S;
    /* exact first-order response over dt */
    p->speed_m_s = v_target + (p->speed_m_s - v_target) * exp(-dt_s / PHYS_SPEED_TAU_S);
    p->yaw_rate_rad_s = p->speed_m_s / PHYS_WHEELBASE_M * tan(delta);
    p->north_m += p->speed_m_s * cos(p->yaw_rad) * dt_s;
    p->east_m += p->speed_m_s * sin(p->yaw_rad) * dt_s;
    p->distance_m += p->speed_m_s * dt_s;
    p->yaw_rad = fmod(p->yaw_rad + p->yaw_rate_rad_s * dt_s, 2.0 * PI_D);
    if (p->yaw_rad < 0.0) {
        p->yaw_rad += 2.0 * PI_D;
    }
}

void phys_internal_sense(const phys_internal_t *p, uint32_t t_ms, phys_sen_t *out)
{
    out->t_ms = t_ms;
    out->encoder_ticks = (int32_t)floor(p->distance_m * PHYS_TICKS_PER_M);
    int32_t hdg = (int32_t)lround(p->yaw_rad * 18000.0 / PI_D);
    out->heading_cdeg = ((hdg % 36000) + 36000) % 36000;
    out->has_gyro = p->gyro;
    out->yaw_rate_mrad_s = (int32_t)lround(p->yaw_rate_rad_s * 1000.0);
}
