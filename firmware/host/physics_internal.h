/*
 * Built-in trivial physics for standalone runs and tests (--physics internal): the lead's
 * rear-steer kinematic model (CONVENTIONS.md) with a first-order drive.
 *   delta = steer_norm * 16 deg;  yaw_rate = V / 0.335 m * tan(delta)  (clockwise positive)
 *   dV/dt = (throttle_norm * 2.0 m/s - V) / 0.2 s
 * Sensors: encoder at 1024 counts/rev on a 0.05 m wheel (the firmware's WENC_* defaults),
 * compass heading, gyro yaw rate (optional).
 */
#ifndef LQD_FW_PHYSICS_INTERNAL_H
#define LQD_FW_PHYSICS_INTERNAL_H

#include <stdbool.h>
#include <stdint.h>

#include "physics_proto.h"

#define PHYS_WHEELBASE_M 0.335
#define PHYS_STEER_MAX_DEG 16.0
#define PHYS_SPEED_MAX_M_S 2.0
#define PHYS_SPEED_TAU_S 0.2
#define PHYS_TICKS_PER_M (1024.0 / (2.0 * 3.14159265358979 * 0.05))

typedef struct {
    double north_m, east_m, yaw_rad, speed_m_s, yaw_rate_rad_s, distance_m;
    double steer_norm, throttle_norm;
    bool gyro;
} phys_internal_t;

void phys_internal_init(phys_internal_t *p, bool with_gyro);
void phys_internal_step(phys_internal_t *p, double dt_s);
void phys_internal_sense(const phys_internal_t *p, uint32_t t_ms, phys_sen_t *out);

#endif
