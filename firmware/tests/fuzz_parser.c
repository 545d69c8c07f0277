/*
 * Fuzz target: random and corrupted MAVLink frames into the firmware's receive path, under
 * AddressSanitizer and UndefinedBehaviorSanitizer (any finding aborts with a non-zero status).
 *   fuzz_parser FRAMES SEED
 * Each frame is one of: random bytes; a well-formed frame (correct CRC) of a message the firmware
 * handles, with random payload bytes (NaN/inf floats, huge indices, any command number); such a
 * frame corrupted (bit flips, byte overwrites, truncation, length changes, inserted bytes);
 * MAVLink 1 or 2 framing. Time advances and fw_poll() runs between frames, so the control loop,
 * failsafes and telemetry see whatever state the frames produced.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "test_hal.h"
#include "test_util.h"

int g_checks = 0;
int g_failures = 0;

static const uint32_t HANDLED[] = {
    MAVLINK_MSG_ID_HEARTBEAT,          MAVLINK_MSG_ID_COMMAND_LONG, MAVLINK_MSG_ID_COMMAND_INT,
    MAVLINK_MSG_ID_SET_MODE,           MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
    MAVLINK_MSG_ID_PARAM_SET,          MAVLINK_MSG_ID_PARAM_REQUEST_READ,
    MAVLINK_MSG_ID_PARAM_REQUEST_LIST, MAVLINK_MSG_ID_ATTITUDE, MAVLINK_MSG_ID_STATUSTEXT,
};
#define N_HANDLED (sizeof(HANDLED) / sizeof(HANDLED[0]))

static const uint16_t COMMANDS[] = {
    MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE, MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_CMD_REQUEST_MESSAGE, MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
};

/* Interesting float bit patterns for payload fields. */
static const uint32_t FLOATS[] = {
    0x7fc00000u /* NaN */, 0x7f800000u /* inf */, 0xff800000u /* -inf */, 0x00000001u /* denormal */,
    0x3f800000u /* 1 */, 0xbf800000u /* -1 */, 0x00000000u, 0x4f800000u /* 2^32 */,
    0xcf000000u /* -2^31 */, 0x7f7fffffu /* FLT_MAX */, 0x46a5a800u /* 21196 */, 0x41700000u /* 15 */,
};

static void fill_payload(test_rng_t *r, uint8_t *p, unsigned len)
{
    for (unsigned i = 0; i < len; i++) {
        p[i] = (uint8_t)rng_next(r);
    }
    /* sprinkle special floats at aligned offsets */
    for (unsigned off = 0; off + 4 <= len; off += 4) {
        if (rng_below(r, 3) == 0) {
            const uint32_t f = FLOATS[rng_below(r, sizeof(FLOATS) / sizeof(FLOATS[0]))];
            memcpy(p + off, &f, 4);
        }
    }
}

/* Build a frame with a correct CRC for msgid with random payload; returns its length. */
static uint16_t make_frame(test_rng_t *r, uint8_t *out, bool v1)
{
    mavlink_message_t msg;
    memset(&msg, 0, sizeof(msg));
    uint32_t msgid = HANDLED[rng_below(r, N_HANDLED)];
    if (rng_below(r, 8) == 0) {
        msgid = rng_below(r, 1u << 24); /* anything, usually unknown */
    }
    const mavlink_msg_entry_t *e = mavlink_get_msg_entry(msgid);
    const unsigned max_len = e ? e->max_msg_len : rng_below(r, 256);
    const unsigned min_len = e ? e->min_msg_len : 0;
    uint8_t payload[255];
    fill_payload(r, payload, max_len);
    if (msgid == MAVLINK_MSG_ID_COMMAND_LONG && rng_below(r, 2) == 0) {
        /* mostly commands the firmware knows, addressed to it */
        const uint16_t cmd = COMMANDS[rng_below(r, sizeof(COMMANDS) / sizeof(COMMANDS[0]))];
        memcpy(payload + 28, &cmd, 2);
        payload[30] = 1;
        payload[31] = (uint8_t)rng_below(r, 2);
    }
    memcpy(_MAV_PAYLOAD_NON_CONST(&msg), payload, max_len);
    msg.msgid = msgid;
    const uint8_t sysid = rng_below(r, 2) ? 255 : (uint8_t)rng_next(r);
    const unsigned len = v1 ? max_len : min_len + rng_below(r, max_len - min_len + 1);
    mavlink_status_t *st = mavlink_get_channel_status(MAVLINK_COMM_2);
    if (v1) {
        st->flags |= MAVLINK_STATUS_FLAG_OUT_MAVLINK1;
        if (msgid > 255) {
            msg.msgid = msgid & 0xffu;
        }
    } else {
        st->flags &= (uint8_t)~MAVLINK_STATUS_FLAG_OUT_MAVLINK1;
    }
    mavlink_finalize_message_chan(&msg, sysid, 191, MAVLINK_COMM_2, (uint8_t)min_len, (uint8_t)len,
                                  e ? e->crc_extra : (uint8_t)rng_next(r));
    return mavlink_msg_to_send_buffer(out, &msg);
}

static size_t corrupt(test_rng_t *r, uint8_t *buf, size_t n, size_t cap)
{
    switch (rng_below(r, 5)) {
    case 0: /* bit flips */
        for (unsigned k = 1 + rng_below(r, 3); k > 0; k--) {
            buf[rng_below(r, (unsigned)n)] ^= (uint8_t)(1u << rng_below(r, 8));
        }
        return n;
    case 1: /* byte overwrite */
        buf[rng_below(r, (unsigned)n)] = (uint8_t)rng_next(r);
        return n;
    case 2: /* truncation */
        return 1 + rng_below(r, (unsigned)n);
    case 3: /* length byte changed */
        buf[1] = (uint8_t)rng_next(r);
        return n;
    default: { /* inserted bytes */
        const unsigned at = rng_below(r, (unsigned)n);
        const unsigned k = 1 + rng_below(r, 4);
        if (n + k > cap) {
            return n;
        }
        memmove(buf + at + k, buf + at, n - at);
        for (unsigned i = 0; i < k; i++) {
            buf[at + i] = (uint8_t)rng_next(r);
        }
        return n + k;
    }
    }
}

int main(int argc, char **argv)
{
    if (argc != 3) {
        fprintf(stderr, "usage: fuzz_parser FRAMES SEED\n");
        return 2;
    }
    const long frames = strtol(argv[1], NULL, 10);
    const unsigned long long seed = strtoull(argv[2], NULL, 10);
    if (frames <= 0) {
        fprintf(stderr, "fuzz_parser: FRAMES must be positive\n");
        return 2;
    }
    test_rng_t rng = {seed * 0x9E3779B97F4A7C15ULL + 1};
    static fw_t fw;
    test_hal_reset();
    T.capture = false; /* telemetry goes nowhere; we only look for sanitizer findings */
    fw_init(&fw, 1, 1);
    long n_random = 0, n_valid = 0, n_corrupt = 0;
    const clock_t t0 = clock();
    uint8_t buf[2 * MAVLINK_MAX_PACKET_LEN];
    for (long i = 0; i < frames; i++) {
        const unsigned kind = rng_below(&rng, 10);
        size_t n;
        if (kind == 0) {
            n = 1 + rng_below(&rng, 300);
            for (size_t k = 0; k < n; k++) {
                buf[k] = (uint8_t)rng_next(&rng);
            }
            if (rng_below(&rng, 2)) {
                buf[0] = rng_below(&rng, 2) ? MAVLINK_STX : MAVLINK_STX_MAVLINK1;
            }
            n_random++;
        } else {
            n = make_frame(&rng, buf, rng_below(&rng, 4) == 0);
            if (kind >= 6) {
                n = corrupt(&rng, buf, n, sizeof(buf));
                n_corrupt++;
            } else {
                n_valid++;
            }
        }
        fw_rx_bytes(&fw, buf, n, T.now_ms);
        T.now_ms += rng_below(&rng, 40);
        T.encoder_ok = rng_below(&rng, 50) != 0;
        T.encoder_ticks += (int32_t)rng_below(&rng, 60) - 10;
        T.compass_ok = rng_below(&rng, 50) != 0;
        T.heading_rad = (float)rng_below(&rng, 6283) * 1e-3f;
        T.gyro_ok = rng_below(&rng, 2) != 0;
        T.gyro_rad_s = ((float)rng_below(&rng, 2000) - 1000.0f) * 1e-3f;
        fw_poll(&fw);
    }
    const double secs = (double)(clock() - t0) / CLOCKS_PER_SEC;
    printf("fuzz: %ld frames (%ld random, %ld well-formed, %ld corrupted), seed %llu: "
           "%u accepted, %u rejected by CRC, %.2f s CPU, no sanitizer finding\n",
           frames, n_random, n_valid, n_corrupt, seed, fw.gcs.rx_ok, fw.gcs.rx_bad_crc, secs);
    /* the well-formed frames must have got through (the harness itself works) */
    if (fw.gcs.rx_ok < (uint32_t)(n_valid / 2)) {
        fprintf(stderr, "fuzz: only %u of %ld well-formed frames accepted\n", fw.gcs.rx_ok, n_valid);
        return 1;
    }
    return 0;
}
