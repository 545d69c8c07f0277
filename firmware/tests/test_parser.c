/* The firmware's MAVLink receive path against valid, random and corrupted bytes. */
#include <string.h>

#include "test_hal.h"
#include "test_util.h"

static uint16_t frame_gcs_heartbeat(uint8_t *buf, uint8_t chan)
{
    mavlink_message_t m;
    mavlink_msg_heartbeat_pack_chan(255, 191, chan, &m, MAV_TYPE_ONBOARD_CONTROLLER,
                                    MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE);
    return mavlink_msg_to_send_buffer(buf, &m);
}

static uint16_t frame_command(uint8_t *buf, uint16_t command)
{
    mavlink_message_t m;
    mavlink_msg_command_long_pack(255, 191, &m, 1, 1, command, 0, 0, 0, 0, 0, 0, 0, 0);
    return mavlink_msg_to_send_buffer(buf, &m);
}

static void feed(fw_t *fw, const uint8_t *b, size_t n) { fw_rx_bytes(fw, b, n, T.now_ms); }

static int count_acks(uint16_t command)
{
    mavlink_message_t m;
    int n = 0;
    while (test_find_message(MAVLINK_MSG_ID_COMMAND_ACK, &m)) {
        if (mavlink_msg_command_ack_get_command(&m) == command) {
            n++;
        }
    }
    return n;
}

static void test_valid_v1_and_v2(void)
{
    static fw_t fw;
    test_hal_reset();
    fw_init(&fw, 1, 1);
    uint8_t buf[MAVLINK_MAX_PACKET_LEN];
    feed(&fw, buf, frame_gcs_heartbeat(buf, MAVLINK_COMM_0));
    CHECK(fw.gcs.rx_ok == 1 && fw.veh.gcs_seen);
    /* MAVLink 1 framing is accepted too */
    mavlink_get_channel_status(MAVLINK_COMM_1)->flags |= MAVLINK_STATUS_FLAG_OUT_MAVLINK1;
    const uint16_t n1 = frame_gcs_heartbeat(buf, MAVLINK_COMM_1);
    CHECK(buf[0] == MAVLINK_STX_MAVLINK1);
    T.now_ms += 100;
    feed(&fw, buf, n1);
    CHECK(fw.gcs.rx_ok == 2 && fw.veh.gcs_last_ms == T.now_ms);
    /* a heartbeat from another system id does not feed the GCS failsafe */
    mavlink_message_t m;
    mavlink_msg_heartbeat_pack(200, 191, &m, MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, 0);
    T.now_ms += 100;
    test_send(&fw, &m);
    CHECK(fw.veh.gcs_last_ms == T.now_ms - 100);
}

static void test_random_bytes(void)
{
    static fw_t fw;
    test_hal_reset();
    fw_init(&fw, 1, 1);
    test_rng_t rng = {0x9E3779B97F4A7C15ULL};
    static uint8_t noise[1 << 20];
    for (size_t i = 0; i < sizeof(noise); i++) {
        noise[i] = (uint8_t)rng_next(&rng);
    }
    feed(&fw, noise, sizeof(noise));
    /* a CRC-16 lets roughly 1 in 65536 random frames through; 1 MiB of noise holds a few
     * thousand candidate frames, so almost all must be rejected */
    printf("  1 MiB random bytes: %u frames accepted, %u rejected by CRC\n", fw.gcs.rx_ok,
           fw.gcs.rx_bad_crc);
    CHECK(fw.gcs.rx_bad_crc > 1000);
    CHECK(fw.gcs.rx_ok <= 5);
    /* the parser recovers: after 300 zero bytes (longer than any frame) a command is answered */
    uint8_t zeros[300] = {0};
    feed(&fw, zeros, sizeof(zeros));
    test_hal_drain();
    uint8_t buf[MAVLINK_MAX_PACKET_LEN];
    feed(&fw, buf, frame_command(buf, MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES));
    CHECK(count_acks(MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES) == 1);
}

static void test_corrupted_frames(void)
{
    static fw_t fw;
    test_hal_reset();
    fw_init(&fw, 1, 1);
    test_rng_t rng = {12345};
    uint8_t buf[MAVLINK_MAX_PACKET_LEN];
    uint8_t zeros[300] = {0};
    const uint16_t n = frame_command(buf, MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES);
    int accepted_corrupt = 0;
    for (int trial = 0; trial < 2000; trial++) {
        uint8_t bad[MAVLINK_MAX_PACKET_LEN];
        memcpy(bad, buf, n);
        /* flip one bit anywhere after the start marker */
        const unsigned pos = 1 + rng_below(&rng, n - 1u);
        bad[pos] ^= (uint8_t)(1u << rng_below(&rng, 8));
        const uint32_t ok_before = fw.gcs.rx_ok;
        test_hal_drain();
        feed(&fw, bad, n);
        feed(&fw, zeros, sizeof(zeros));
        if (fw.gcs.rx_ok != ok_before || count_acks(MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES) != 0) {
            accepted_corrupt++;
        }
    }
    CHECK(accepted_corrupt == 0);
    /* truncated frames followed by line noise never yield a command, and do not block the next */
    for (int trial = 0; trial < 200; trial++) {
        const unsigned cut = 1 + rng_below(&rng, n - 1u);
        test_hal_drain();
        feed(&fw, buf, cut);
        feed(&fw, zeros, sizeof(zeros));
        CHECK(count_acks(MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES) == 0);
        feed(&fw, buf, n);
        CHECK(count_acks(MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES) == 1);
    }
    /* a frame split into single bytes across calls is still one frame */
    test_hal_drain();
    for (uint16_t i = 0; i < n; i++) {
        feed(&fw, &buf[i], 1);
    }
    CHECK(count_acks(MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES) == 1);
    /* frames for another system get no answer */
    mavlink_message_t m;
    mavlink_msg_command_long_pack(255, 191, &m, 9, 1, MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0,
                                  0, 0, 0, 0);
    test_hal_drain();
    test_send(&fw, &m);
    CHECK(count_acks(MAV_CMD_COMPONENT_ARM_DISARM) == 0 && !fw.veh.armed);
}

void test_parser(void)
{
    test_valid_v1_and_v2();
    test_random_bytes();
    test_corrupted_frames();
}
