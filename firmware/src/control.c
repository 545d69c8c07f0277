#include "control.h"

#include <math.h>

#define DEG2RAD 0.017453292519943295f
#define STOPPED_SPEED_M_S 0.05f

static float clampf(float x, float lo, float hi) { return x < lo ? lo : (x > hi ? hi : x); }

static float slew(float current, float target, float max_rate, float dt_s)
{
    if (max_rate <= 0.0f) {
        return target;
    }
    const float step = max_rate * dt_s;
    return clampf(target, current - step, current + step);
}

/* One PID step: returns P + I + D and updates the integrator unless `hold` is set. The integrator
 * is limited to +-imax (in output units). */
static float pid_step(pid_state_t *s, float kp, float ki, float kd, float imax, float error,
                      float dt_s, bool hold)
{
    float d = 0.0f;
    if (s->have_last && dt_s > 0.0f) {
        d = (error - s->last_error) / dt_s;
    }
    s->last_error = error;
    s->have_last = true;
    if (!hold && dt_s > 0.0f) {
        s->integrator = clampf(s->integrator + ki * error * dt_s, -imax, imax);
    }
    return kp * error + s->integrator + kd * d;
}

void steer_ctrl_reset(steer_ctrl_t *c)
{
    c->pid.integrator = 0.0f;
    c->pid.have_last = false;
    c->pid.last_error = 0.0f;
    c->desired_rad_s = 0.0f;
    c->active = false;
}

void speed_ctrl_reset(speed_ctrl_t *c)
{
    c->pid.integrator = 0.0f;
    c->pid.have_last = false;
    c->pid.last_error = 0.0f;
    c->desired_m_s = 0.0f;
    c->active = false;
}

float steer_ctrl_update(steer_ctrl_t *c, const params_t *p, float desired_rad_s,
                        float measured_rad_s, float speed_m_s, float dt_s)
{
    if (!isfinite(desired_rad_s) || !isfinite(measured_rad_s) || !isfinite(speed_m_s)) {
        steer_ctrl_reset(c);
        return 0.0f;
    }
    const float rate_max = param(p, P_ATC_STR_RAT_MAX) * DEG2RAD;
    if (rate_max > 0.0f) {
        desired_rad_s = clampf(desired_rad_s, -rate_max, rate_max);
    }
    if (!c->active) {
        /* start the slew from what the vehicle does now, as AR_AttitudeControl does */
        c->desired_rad_s = measured_rad_s;
        c->active = true;
    }
    c->desired_rad_s = slew(c->desired_rad_s, desired_rad_s,
                            param(p, P_ATC_STR_ACC_MAX) * DEG2RAD, dt_s);
    const float r_d = c->desired_rad_s;
    const float error = r_d - measured_rad_s;
    const float ff = param(p, P_ATC_STR_RAT_FF) * r_d;
    const float unsat = ff + param(p, P_ATC_STR_RAT_P) * error + c->pid.integrator;
    const bool saturated_same_way = (unsat >= 1.0f && error > 0.0f) || (unsat <= -1.0f && error < 0.0f);
    const bool stationary = fabsf(speed_m_s) < STOPPED_SPEED_M_S;
    float out = ff + pid_step(&c->pid, param(p, P_ATC_STR_RAT_P), param(p, P_ATC_STR_RAT_I),
                              param(p, P_ATC_STR_RAT_D), param(p, P_ATC_STR_RAT_IMAX), error,
                              dt_s, saturated_same_way || stationary);
    if (speed_m_s < -STOPPED_SPEED_M_S) {
        out = -out;
    }
    return clampf(out, -1.0f, 1.0f);
}

float speed_ctrl_update(speed_ctrl_t *c, const params_t *p, float desired_m_s, float measured_m_s,
                        float dt_s)
{
    if (!isfinite(desired_m_s) || !isfinite(measured_m_s)) {
        speed_ctrl_reset(c);
        return 0.0f;
    }
    if (!c->active) {
        c->desired_m_s = measured_m_s;
        c->active = true;
    }
    c->desired_m_s = slew(c->desired_m_s, desired_m_s, param(p, P_ATC_ACCEL_MAX), dt_s);
    const float v_d = c->desired_m_s;
    if (fabsf(desired_m_s) < 1e-3f && fabsf(v_d) < STOPPED_SPEED_M_S &&
        fabsf(measured_m_s) < STOPPED_SPEED_M_S) {
        c->pid.integrator = 0.0f;
        c->pid.have_last = false;
        return 0.0f;
    }
    const float error = v_d - measured_m_s;
    const float ff = v_d / param(p, P_CRUISE_SPEED) * param(p, P_CRUISE_THROTTLE) * 0.01f;
    const float unsat = ff + param(p, P_ATC_SPEED_P) * error + c->pid.integrator;
    const bool saturated_same_way = (unsat >= 1.0f && error > 0.0f) || (unsat <= -1.0f && error < 0.0f);
    const float out = ff + pid_step(&c->pid, param(p, P_ATC_SPEED_P), param(p, P_ATC_SPEED_I),
                                    param(p, P_ATC_SPEED_D), param(p, P_ATC_SPEED_IMAX), error,
                                    dt_s, saturated_same_way);
    return clampf(out, -1.0f, 1.0f);
}
