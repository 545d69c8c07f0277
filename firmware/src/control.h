/*
 * Turn-rate -> steering and speed -> throttle controllers, after ArduPilot's AR_AttitudeControl.
 * Pure functions of their state, the parameters and the measurements; dt in seconds.
 * Outputs are normalised: steering -1 (full left) .. +1 (full right, clockwise turn),
 * throttle -1 (full reverse) .. +1 (full forward).
 */
#ifndef LQD_FW_CONTROL_H
#define LQD_FW_CONTROL_H

#include <stdbool.h>

#include "params.h"

typedef struct {
    float integrator;
    float last_error;
    bool have_last;
} pid_state_t;

typedef struct {
    pid_state_t pid;
    float desired_rad_s; /* after rate and acceleration limits */
    bool active;
} steer_ctrl_t;

typedef struct {
    pid_state_t pid;
    float desired_m_s; /* after the acceleration limit */
    bool active;
} speed_ctrl_t;

void steer_ctrl_reset(steer_ctrl_t *c);
void speed_ctrl_reset(speed_ctrl_t *c);

/* Steering output for a desired turn rate (rad/s, clockwise positive):
 *   out = FF * r_d + P * e + I * integral(e) + D * de/dt,  e = r_d - r_measured,
 * r_d limited to ATC_STR_RAT_MAX and slewed at ATC_STR_ACC_MAX. The sign flips when the vehicle
 * moves backwards (a steered wheel turns the other way in reverse). The integrator holds while
 * the output saturates in the error's direction or the vehicle is (almost) stationary. */
float steer_ctrl_update(steer_ctrl_t *c, const params_t *p, float desired_rad_s,
                        float measured_rad_s, float speed_m_s, float dt_s);

/* Throttle for a desired speed (m/s):
 *   out = v_d / CRUISE_SPEED * CRUISE_THROTTLE/100 + PID(v_d - v),
 * v_d slewed at ATC_ACCEL_MAX. Desired and measured speed near zero give zero throttle and
 * reset the integrator (stopped). */
float speed_ctrl_update(speed_ctrl_t *c, const params_t *p, float desired_m_s, float measured_m_s,
                        float dt_s);

#endif
