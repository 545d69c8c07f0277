/* Parameter table and the PARAM_* protocol. */
#include <string.h>

#include "test_hal.h"
#include "test_util.h"

/* A 16-byte MAVLink param_id field (the pack functions copy all 16 bytes). */
typedef struct {
    char s[16];
} id16_t;

static id16_t id16(const char *name)
{
    id16_t id;
    memset(&id, 0, sizeof(id));
    memcpy(id.s, name, strlen(name) < 16 ? strlen(name) : 16);
    return id;
}

static void send_param_set(fw_t *fw, const char *name, float value)
{
    mavlink_message_t m;
    const id16_t id = id16(name);
    mavlink_msg_param_set_pack(255, 191, &m, 1, 1, id.s, value, MAV_PARAM_TYPE_REAL32);
    test_send(fw, &m);
}

static void test_table(void)
{
    params_t p;
    params_defaults(&p);
    CHECK(param(&p, P_WP_SPEED) == 1.0f);
    CHECK(param(&p, P_FS_GCS_TIMEOUT) == 5.0f);
    CHECK(param(&p, P_MAV_GCS_SYSID) == 255.0f);
    CHECK(params_find("WP_SPEED") == P_WP_SPEED);
    CHECK(params_find("CRUISE_THROTTLE") == P_CRUISE_THROTTLE);
    /* a 16-character id carries no NUL terminator */
    CHECK(params_find("ATC_STR_RAT_IMAX") == P_ATC_STR_RAT_IMAX);
    CHECK(params_find("GUID_TIMEOUT") == -1); /* Rover has no such parameter here */
    CHECK(params_find("wp_speed") == -1);
    for (int i = 0; i < P_COUNT; i++) {
        const param_info_t *info = params_info((param_id_t)i);
        CHECK(info != NULL && strlen(info->name) <= 16);
        CHECK(info->def >= info->min && info->def <= info->max);
        CHECK(params_find(info->name) == i);
    }
    CHECK(params_info(P_COUNT) == NULL);
    CHECK(!params_set(&p, P_WP_SPEED, NAN));
    CHECK(!params_set(&p, P_WP_SPEED, INFINITY));
    CHECK(!params_set(&p, P_WP_SPEED, -0.5f));
    CHECK(!params_set(&p, P_WP_SPEED, 11.0f));
    CHECK(param(&p, P_WP_SPEED) == 1.0f);
    CHECK(params_set(&p, P_WP_SPEED, 0.5f) && param(&p, P_WP_SPEED) == 0.5f);
    CHECK(params_set(&p, P_CRUISE_THROTTLE, 42.6f) && param(&p, P_CRUISE_THROTTLE) == 43.0f);
    CHECK(!params_set(&p, P_FS_GCS_ENABLE, 3.0f));
    CHECK(!params_set(&p, P_FS_ACTION, 1.0f) && param(&p, P_FS_ACTION) == 2.0f);
    CHECK(params_set(&p, P_FS_ACTION, 0.0f));
    CHECK_NEAR(params_ticks_per_m(&p), 1024.0 / (2.0 * 3.14159265 * 0.05), 0.01);
}

static void test_protocol(void)
{
    static fw_t fw;
    test_hal_reset();
    fw_init(&fw, 1, 1);
    mavlink_message_t m;
    mavlink_param_value_t pv;

    send_param_set(&fw, "WP_SPEED", 0.8f);
    CHECK(test_find_message(MAVLINK_MSG_ID_PARAM_VALUE, &m));
    mavlink_msg_param_value_decode(&m, &pv);
    CHECK(strncmp(pv.param_id, "WP_SPEED", 16) == 0);
    CHECK(pv.param_value == 0.8f && pv.param_index == P_WP_SPEED && pv.param_count == P_COUNT);
    CHECK(pv.param_type == MAV_PARAM_TYPE_REAL32);
    CHECK(param(&fw.params, P_WP_SPEED) == 0.8f);

    /* refused: the reply carries the value still in force, plus a warning */
    test_hal_drain();
    send_param_set(&fw, "WP_SPEED", -3.0f);
    CHECK(test_find_message(MAVLINK_MSG_ID_PARAM_VALUE, &m));
    mavlink_msg_param_value_decode(&m, &pv);
    CHECK(pv.param_value == 0.8f);
    CHECK(param(&fw.params, P_WP_SPEED) == 0.8f);

    /* unknown: no reply at all (what ArduPilot does for GUID_TIMEOUT on Rover) */
    test_hal_drain();
    send_param_set(&fw, "GUID_TIMEOUT", 1.0f);
    CHECK(!test_find_message(MAVLINK_MSG_ID_PARAM_VALUE, &m));
    {
        const id16_t pid = id16("GUID_TIMEOUT");
        mavlink_msg_param_request_read_pack(255, 191, &m, 1, 1, pid.s, -1);
    }
    test_send(&fw, &m);
    CHECK(!test_find_message(MAVLINK_MSG_ID_PARAM_VALUE, &m));

    /* read by name and by index */
    {
        const id16_t pid = id16("FS_GCS_TIMEOUT");
        mavlink_msg_param_request_read_pack(255, 191, &m, 1, 1, pid.s, -1);
    }
    test_send(&fw, &m);
    CHECK(test_find_message(MAVLINK_MSG_ID_PARAM_VALUE, &m));
    mavlink_msg_param_value_decode(&m, &pv);
    CHECK(pv.param_value == 5.0f && pv.param_index == P_FS_GCS_TIMEOUT);
    {
        const id16_t pid = id16("");
        mavlink_msg_param_request_read_pack(255, 191, &m, 1, 1, pid.s, P_MAV_GCS_SYSID);
    }
    test_send(&fw, &m);
    CHECK(test_find_message(MAVLINK_MSG_ID_PARAM_VALUE, &m));
    mavlink_msg_param_value_decode(&m, &pv);
    CHECK(strncmp(pv.param_id, "MAV_GCS_SYSID", 16) == 0 && pv.param_type == MAV_PARAM_TYPE_INT16);
    {
        const id16_t pid = id16("");
        mavlink_msg_param_request_read_pack(255, 191, &m, 1, 1, pid.s, P_COUNT);
    }
    test_send(&fw, &m);
    CHECK(!test_find_message(MAVLINK_MSG_ID_PARAM_VALUE, &m));

    /* addressed to another vehicle: ignored */
    {
        const id16_t pid = id16("WP_SPEED");
        mavlink_msg_param_set_pack(255, 191, &m, 7, 1, pid.s, 0.3f, MAV_PARAM_TYPE_REAL32);
    }
    test_send(&fw, &m);
    CHECK(param(&fw.params, P_WP_SPEED) == 0.8f);

    /* the list: every parameter exactly once, spread over several updates */
    test_hal_drain();
    mavlink_msg_param_request_list_pack(255, 191, &m, 1, 0);
    test_send(&fw, &m);
    int seen[P_COUNT] = {0};
    for (int i = 0; i < 50; i++) {
        T.now_ms += 1;
        gcs_update(&fw, T.now_ms);
    }
    int total = 0;
    while (test_find_message(MAVLINK_MSG_ID_PARAM_VALUE, &m)) {
        mavlink_msg_param_value_decode(&m, &pv);
        CHECK(pv.param_index < P_COUNT);
        if (pv.param_index < P_COUNT) {
            seen[pv.param_index]++;
        }
        total++;
    }
    CHECK(total == P_COUNT);
    for (int i = 0; i < P_COUNT; i++) {
        CHECK(seen[i] == 1);
    }
}

void test_params(void)
{
    test_table();
    test_protocol();
}
