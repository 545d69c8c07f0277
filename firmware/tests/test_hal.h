/* Scripted HAL for unit tests and the fuzz target: time is set by the test, UART output is
 * captured and can be parsed back into messages. */
#ifndef LQD_FW_TEST_HAL_H
#define LQD_FW_TEST_HAL_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "fw.h"
#include "mavlink_dialect.h"

typedef struct {
    uint32_t now_ms;
    bool encoder_ok;
    int32_t encoder_ticks;
    bool compass_ok;
    float heading_rad;
    bool gyro_ok;
    float gyro_rad_s;
    uint16_t pwm[HAL_PWM_COUNT];
    bool capture; /* keep UART output for test_hal_next_message (else discard) */
} test_hal_t;

extern test_hal_t T;

void test_hal_reset(void);

/* Next message the firmware sent since the last reset/drain, or false when none. */
bool test_hal_next_message(mavlink_message_t *out);

/* Drop captured output. */
void test_hal_drain(void);

/* Serialise msg and feed it to fw's parser at T.now_ms. */
void test_send(fw_t *fw, mavlink_message_t *msg);

/* Find the next captured message with this id (others are skipped); false when none. */
bool test_find_message(uint32_t msgid, mavlink_message_t *out);

#endif
