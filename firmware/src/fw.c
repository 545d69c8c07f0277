#include "fw.h"

#include <math.h>

uint16_t fw_norm_to_pwm(float norm)
{
    if (!isfinite(norm)) {
        norm = 0.0f;
    }
    if (norm > 1.0f) {
        norm = 1.0f;
    } else if (norm < -1.0f) {
        norm = -1.0f;
    }
    return (uint16_t)lroundf((float)FW_PWM_TRIM_US + norm * (float)FW_PWM_RANGE_US);
}

float fw_pwm_to_norm(uint16_t pulse_us)
{
    return ((float)pulse_us - (float)FW_PWM_TRIM_US) / (float)FW_PWM_RANGE_US;
}

void fw_init(fw_t *fw, uint8_t sysid, uint8_t compid)
{
    const uint32_t now = hal_millis();
    params_defaults(&fw->params);
    est_init(&fw->est);
    vehicle_init(&fw->veh);
    gcs_init(&fw->gcs, sysid, compid, now);
    fw->last_control_ms = now;
    fw->control_started = false;
    fw->boot_ms = now;
    for (int i = 0; i < HAL_PWM_COUNT; i++) {
        fw->pwm_us[i] = FW_PWM_TRIM_US;
        hal_pwm_write((hal_pwm_channel_t)i, FW_PWM_TRIM_US);
    }
}

void fw_rx_bytes(fw_t *fw, const uint8_t *buf, size_t len, uint32_t now_ms)
{
    for (size_t i = 0; i < len; i++) {
        gcs_rx_byte(fw, buf[i], now_ms);
    }
}

static void control_step(fw_t *fw, uint32_t now_ms)
{
    sensor_sample_t s = {0};
    s.encoder_ok = hal_encoder_read(&s.encoder_ticks);
    s.compass_ok = hal_compass_read(&s.heading_rad);
    s.gyro_ok = hal_gyro_read(&s.gyro_rad_s);
    fw->last_sample = s;
    const float dt_s = fw->control_started ? (float)(now_ms - fw->last_control_ms) * 1e-3f
                                           : (float)FW_CONTROL_PERIOD_MS * 1e-3f;
    fw->control_started = true;
    fw->last_control_ms = now_ms;
    est_update(&fw->est, &fw->params, &s, now_ms);
    vehicle_update(&fw->veh, &fw->params, &fw->est, est_healthy(&fw->est, now_ms), now_ms, dt_s);
    fw->pwm_us[HAL_PWM_STEERING] = fw_norm_to_pwm(fw->veh.steer_out);
    fw->pwm_us[HAL_PWM_THROTTLE] = fw_norm_to_pwm(fw->veh.throttle_out);
    hal_pwm_write(HAL_PWM_STEERING, fw->pwm_us[HAL_PWM_STEERING]);
    hal_pwm_write(HAL_PWM_THROTTLE, fw->pwm_us[HAL_PWM_THROTTLE]);
}

void fw_poll(fw_t *fw)
{
    uint8_t buf[128];
    uint32_t now = hal_millis();
    for (int chunk = 0; chunk < 8; chunk++) {
        const size_t n = hal_uart_read(buf, sizeof(buf));
        if (n == 0) {
            break;
        }
        fw_rx_bytes(fw, buf, n, now);
    }
    now = hal_millis();
    if (!fw->control_started || (now - fw->last_control_ms) >= FW_CONTROL_PERIOD_MS) {
        control_step(fw, now);
    }
    gcs_update(fw, now);
}
