/*
 * Hardware abstraction layer of the rover-base firmware.
 *
 * The portable core (src/) calls only these functions. A board provides one implementation:
 * host/hal_host.c (pseudo-terminal UART + physics socket), tests/test_hal.c (scripted, for unit
 * tests), cross/hal_stm32f4.c (a real microcontroller). All functions are non-blocking.
 *
 * Units: milliseconds, microseconds of PWM pulse, radians, radians per second. Heading is the
 * compass yaw clockwise from north (NED), yaw rate is clockwise positive (body z down).
 */
#ifndef LQD_FW_HAL_H
#define LQD_FW_HAL_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

/* PWM output channels. Numbered like ArduPilot Rover's defaults: SERVO1 steering, SERVO3 throttle. */
typedef enum {
    HAL_PWM_STEERING = 0, /* reported as servo1_raw */
    HAL_PWM_THROTTLE = 1, /* reported as servo3_raw */
    HAL_PWM_COUNT = 2
} hal_pwm_channel_t;

/* Milliseconds since boot, monotonic, wraps after 49 days (callers use unsigned differences). */
uint32_t hal_millis(void);

/* Read up to max bytes received on the telemetry UART; returns the count (0 when none). */
size_t hal_uart_read(uint8_t *buf, size_t max);

/* Queue len bytes for transmission; returns the count accepted (bytes beyond it are dropped, as a
 * UART with a full FIFO drops them). */
size_t hal_uart_write(const uint8_t *buf, size_t len);

/* Command a PWM pulse width (microseconds, 1000..2000 nominal) on one output. */
void hal_pwm_write(hal_pwm_channel_t channel, uint16_t pulse_us);

/* Cumulative signed wheel encoder count (forward positive). False when the encoder is not
 * delivering fresh data (sensor failure). */
bool hal_encoder_read(int32_t *ticks);

/* Compass heading in radians, clockwise from north, in [0, 2 pi). False when stale or absent. */
bool hal_compass_read(float *heading_rad);

/* Gyro yaw rate in rad/s, clockwise positive. False when the board has no gyro or it is stale;
 * the firmware then differentiates the compass heading. */
bool hal_gyro_read(float *yaw_rate_rad_s);

#endif
