/*
 * The firmware as one object: parameters, estimator, vehicle logic and the MAVLink endpoint.
 * A board's main() calls fw_init() once and fw_poll() as often as it can (at least every 5 ms);
 * everything else is scheduled from hal_millis().
 */
#ifndef LQD_FW_FW_H
#define LQD_FW_FW_H

#include <stdbool.h>
#include <stdint.h>

#include "estimator.h"
#include "gcs.h"
#include "hal.h"
#include "params.h"
#include "vehicle.h"

#define FW_CONTROL_PERIOD_MS 20u /* 50 Hz steering and throttle loops */
#define FW_PWM_TRIM_US 1500
#define FW_PWM_RANGE_US 400 /* ArduPilot SERVOn_MIN/MAX defaults 1100/1900 */

typedef struct fw {
    params_t params;
    estimator_t est;
    vehicle_t veh;
    gcs_t gcs;
    sensor_sample_t last_sample;
    uint32_t last_control_ms;
    bool control_started;
    uint16_t pwm_us[HAL_PWM_COUNT];
    uint32_t boot_ms;
} fw_t;

void fw_init(fw_t *fw, uint8_t sysid, uint8_t compid);

/* Read the UART, run the control loop when due, send due telemetry. */
void fw_poll(fw_t *fw);

/* Feed received bytes to the MAVLink parser (fw_poll does this with hal_uart_read). */
void fw_rx_bytes(fw_t *fw, const uint8_t *buf, size_t len, uint32_t now_ms);

/* Normalised output (-1..1) <-> PWM pulse width. */
uint16_t fw_norm_to_pwm(float norm);
float fw_pwm_to_norm(uint16_t pulse_us);

#endif
