#include "test_hal.h"

#include <string.h>

test_hal_t T;

#define TX_CAP (1u << 20)
static uint8_t tx_buf[TX_CAP];
static size_t tx_len;
static size_t tx_pos;
static mavlink_message_t parse_msg;
static mavlink_status_t parse_status;

void test_hal_reset(void)
{
    memset(&T, 0, sizeof(T));
    T.now_ms = 1000;
    T.encoder_ok = true;
    T.compass_ok = true;
    T.capture = true;
    tx_len = tx_pos = 0;
    memset(&parse_msg, 0, sizeof(parse_msg));
    memset(&parse_status, 0, sizeof(parse_status));
}

void test_hal_drain(void) { tx_len = tx_pos = 0; }

uint32_t hal_millis(void) { return T.now_ms; }

size_t hal_uart_read(uint8_t *buf, size_t max)
{
    (void)buf;
    (void)max;
    return 0; /* tests feed bytes with fw_rx_bytes */
}

size_t hal_uart_write(const uint8_t *buf, size_t len)
{
    if (!T.capture) {
        return len;
    }
    if (tx_len + len > TX_CAP) {
        return 0;
    }
    memcpy(tx_buf + tx_len, buf, len);
    tx_len += len;
    return len;
}

void hal_pwm_write(hal_pwm_channel_t channel, uint16_t pulse_us) { T.pwm[channel] = pulse_us; }

bool hal_encoder_read(int32_t *ticks)
{
    *ticks = T.encoder_ticks;
    return T.encoder_ok;
}

bool hal_compass_read(float *heading_rad)
{
    *heading_rad = T.heading_rad;
    return T.compass_ok;
}

bool hal_gyro_read(float *yaw_rate_rad_s)
{
    *yaw_rate_rad_s = T.gyro_rad_s;
    return T.gyro_ok;
}

bool test_hal_next_message(mavlink_message_t *out)
{
    while (tx_pos < tx_len) {
        mavlink_status_t st;
        const uint8_t r = mavlink_frame_char_buffer(&parse_msg, &parse_status, tx_buf[tx_pos++],
                                                    out, &st);
        if (r == MAVLINK_FRAMING_OK) {
            return true;
        }
    }
    return false;
}

bool test_find_message(uint32_t msgid, mavlink_message_t *out)
{
    while (test_hal_next_message(out)) {
        if (out->msgid == msgid) {
            return true;
        }
    }
    return false;
}

void test_send(fw_t *fw, mavlink_message_t *msg)
{
    uint8_t buf[MAVLINK_MAX_PACKET_LEN];
    const uint16_t n = mavlink_msg_to_send_buffer(buf, msg);
    fw_rx_bytes(fw, buf, n, T.now_ms);
}
