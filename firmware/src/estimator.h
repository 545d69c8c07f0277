/*
 * State estimate from the HAL's sensors: heading from the compass, yaw rate from the gyro (or
 * from compass differences when there is no gyro), speed and distance from the wheel encoder,
 * and a dead-reckoned NED position (encoder distance along the compass heading).
 */
#ifndef LQD_FW_ESTIMATOR_H
#define LQD_FW_ESTIMATOR_H

#include <stdbool.h>
#include <stdint.h>

#include "params.h"

/* Sensors are "stale" when a read has failed for longer than this. */
#define EST_SENSOR_TIMEOUT_MS 500u

typedef struct {
    bool encoder_ok;
    int32_t encoder_ticks;
    bool compass_ok;
    float heading_rad; /* clockwise from north */
    bool gyro_ok;
    float gyro_rad_s; /* clockwise positive */
} sensor_sample_t;

typedef struct {
    bool initialised;
    uint32_t last_ms;
    int32_t last_ticks;
    float last_heading_rad;
    uint32_t encoder_seen_ms;
    uint32_t compass_seen_ms;
    bool encoder_seen;
    bool compass_seen;
    /* outputs */
    float yaw_rad;        /* in (-pi, pi], as ATTITUDE.yaw */
    float yaw_rate_rad_s; /* clockwise positive */
    float speed_m_s;      /* signed, forward positive */
    float distance_m;     /* signed travel since boot */
    float north_m;
    float east_m;
    bool gyro_used;
} estimator_t;

void est_init(estimator_t *e);

/* Fold one sensor sample taken at now_ms into the estimate. */
void est_update(estimator_t *e, const params_t *p, const sensor_sample_t *s, uint32_t now_ms);

/* True when compass and encoder have delivered data within EST_SENSOR_TIMEOUT_MS. */
bool est_healthy(const estimator_t *e, uint32_t now_ms);

float wrap_pi(float a);

#endif
