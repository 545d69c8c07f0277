/* Modes, arming, COMMAND_ACK, SET_ATTITUDE_TARGET, the GUIDED timeout and the GCS failsafe,
 * through the MAVLink interface of a whole firmware object on the scripted HAL. */
#include <string.h>

#include "test_hal.h"
#include "test_util.h"

static fw_t fw;

/* Advance simulated time in 1 ms steps, polling the firmware (so control runs at 50 Hz). */
static void run_ms(uint32_t ms)
{
    for (uint32_t i = 0; i < ms; i++) {
        T.now_ms++;
        fw_poll(&fw);
    }
}

static void boot(void)
{
    test_hal_reset();
    fw_init(&fw, 1, 1);
    run_ms(100);
}

static uint8_t command(uint16_t cmd, float p1, float p2)
{
    mavlink_message_t m;
    mavlink_msg_command_long_pack(255, 191, &m, 1, 1, cmd, 0, p1, p2, 0, 0, 0, 0, 0);
    test_hal_drain();
    test_send(&fw, &m);
    while (test_find_message(MAVLINK_MSG_ID_COMMAND_ACK, &m)) {
        mavlink_command_ack_t a;
        mavlink_msg_command_ack_decode(&m, &a);
        if (a.command == cmd) {
            CHECK(a.target_system == 255 && a.target_component == 191);
            return a.result;
        }
    }
    return 255; /* no ACK: always a failure in these tests */
}

static uint8_t set_mode_msg(uint8_t base, uint32_t custom)
{
    mavlink_message_t m;
    mavlink_msg_set_mode_pack(255, 191, &m, 1, base, custom);
    test_hal_drain();
    test_send(&fw, &m);
    if (test_find_message(MAVLINK_MSG_ID_COMMAND_ACK, &m)) {
        mavlink_command_ack_t a;
        mavlink_msg_command_ack_decode(&m, &a);
        CHECK(a.command == MAVLINK_MSG_ID_SET_MODE);
        return a.result;
    }
    return 255;
}

static void attitude_target(uint8_t mask, float yaw_rate, float thrust)
{
    mavlink_message_t m;
    const float q[4] = {1, 0, 0, 0};
    mavlink_msg_set_attitude_target_pack(255, 191, &m, T.now_ms, 1, 1, mask, q, 0, 0, yaw_rate,
                                         thrust);
    test_send(&fw, &m);
}

static void gcs_heartbeat(uint8_t sysid)
{
    mavlink_message_t m;
    mavlink_msg_heartbeat_pack(sysid, 191, &m, MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID,
                               0, 0, MAV_STATE_ACTIVE);
    test_send(&fw, &m);
}

static void test_heartbeat_and_commands(void)
{
    boot();
    mavlink_message_t m;
    run_ms(1000);
    CHECK(test_find_message(MAVLINK_MSG_ID_HEARTBEAT, &m));
    mavlink_heartbeat_t hb;
    mavlink_msg_heartbeat_decode(&m, &hb);
    CHECK(hb.type == MAV_TYPE_GROUND_ROVER && hb.autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA);
    CHECK(hb.custom_mode == 0 && (hb.base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED));
    CHECK((hb.base_mode & MAV_MODE_FLAG_SAFETY_ARMED) == 0);
    CHECK(m.sysid == 1 && m.compid == 1);
    /* heartbeats at 1 Hz: 5 in 5 s */
    test_hal_drain();
    run_ms(5000);
    int n = 0;
    while (test_find_message(MAVLINK_MSG_ID_HEARTBEAT, &m)) {
        n++;
    }
    CHECK(n == 5);

    CHECK(command(MAV_CMD_DO_SET_MODE, 1, MODE_GUIDED) == MAV_RESULT_ACCEPTED);
    CHECK(fw.veh.mode == MODE_GUIDED);
    CHECK(command(MAV_CMD_DO_SET_MODE, 1, 99) == MAV_RESULT_FAILED);
    CHECK(command(MAV_CMD_DO_SET_MODE, 0, MODE_HOLD) == MAV_RESULT_UNSUPPORTED);
    CHECK(command(MAV_CMD_DO_SET_MODE, 1, NAN) == MAV_RESULT_DENIED);
    CHECK(fw.veh.mode == MODE_GUIDED);
    CHECK(set_mode_msg(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_HOLD) == MAV_RESULT_ACCEPTED);
    CHECK(fw.veh.mode == MODE_HOLD);
    CHECK(set_mode_msg(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3) == MAV_RESULT_FAILED);
    CHECK(command(12345, 0, 0) == MAV_RESULT_UNSUPPORTED);
    CHECK(command(MAV_CMD_DO_CHANGE_SPEED, 1, 0.5f) == MAV_RESULT_UNSUPPORTED);
    CHECK(command(MAV_CMD_COMPONENT_ARM_DISARM, 2, 0) == MAV_RESULT_UNSUPPORTED);

    /* message intervals */
    CHECK(command(MAV_CMD_SET_MESSAGE_INTERVAL, MAVLINK_MSG_ID_ATTITUDE, 100000) ==
          MAV_RESULT_ACCEPTED);
    CHECK(fw.gcs.interval_ms[STREAM_ATTITUDE] == 100);
    CHECK(command(MAV_CMD_SET_MESSAGE_INTERVAL, MAVLINK_MSG_ID_ATTITUDE, -1) == MAV_RESULT_ACCEPTED);
    test_hal_drain();
    run_ms(500);
    CHECK(!test_find_message(MAVLINK_MSG_ID_ATTITUDE, &m));
    CHECK(command(MAV_CMD_SET_MESSAGE_INTERVAL, MAVLINK_MSG_ID_ATTITUDE, 0) == MAV_RESULT_ACCEPTED);
    CHECK(fw.gcs.interval_ms[STREAM_ATTITUDE] == gcs_default_interval_ms(STREAM_ATTITUDE));
    CHECK(command(MAV_CMD_SET_MESSAGE_INTERVAL, MAVLINK_MSG_ID_GPS_RAW_INT, 100000) ==
          MAV_RESULT_FAILED);
    CHECK(command(MAV_CMD_REQUEST_MESSAGE, MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0) ==
          MAV_RESULT_ACCEPTED);

    /* arming needs healthy sensors unless forced */
    T.encoder_ok = false;
    run_ms(600);
    CHECK(command(MAV_CMD_COMPONENT_ARM_DISARM, 1, 0) == MAV_RESULT_FAILED && !fw.veh.armed);
    CHECK(command(MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196) == MAV_RESULT_ACCEPTED && fw.veh.armed);
    CHECK(command(MAV_CMD_COMPONENT_ARM_DISARM, 0, 0) == MAV_RESULT_ACCEPTED && !fw.veh.armed);
    T.encoder_ok = true;
    run_ms(100);
    CHECK(command(MAV_CMD_COMPONENT_ARM_DISARM, 1, 0) == MAV_RESULT_ACCEPTED && fw.veh.armed);
    run_ms(1000);
    CHECK(test_find_message(MAVLINK_MSG_ID_HEARTBEAT, &m));
    mavlink_msg_heartbeat_decode(&m, &hb);
    CHECK((hb.base_mode & MAV_MODE_FLAG_SAFETY_ARMED) != 0 && hb.custom_mode == MODE_HOLD);

    /* COMMAND_INT reaches the same handler */
    mavlink_msg_command_int_pack(255, 191, &m, 1, 1, MAV_FRAME_GLOBAL, MAV_CMD_DO_SET_MODE, 0, 0,
                                 1, MODE_GUIDED, 0, 0, 0, 0, 0);
    test_hal_drain();
    test_send(&fw, &m);
    CHECK(test_find_message(MAVLINK_MSG_ID_COMMAND_ACK, &m));
    CHECK(mavlink_msg_command_ack_get_result(&m) == MAV_RESULT_ACCEPTED && fw.veh.mode == MODE_GUIDED);
}

static void enter_guided_armed(void)
{
    boot();
    CHECK(command(MAV_CMD_DO_SET_MODE, 1, MODE_GUIDED) == MAV_RESULT_ACCEPTED);
    CHECK(command(MAV_CMD_COMPONENT_ARM_DISARM, 1, 0) == MAV_RESULT_ACCEPTED);
}

static void test_attitude_target(void)
{
    enter_guided_armed();
    /* GUIDED starts stopped */
    run_ms(100);
    CHECK(T.pwm[HAL_PWM_THROTTLE] == 1500 && T.pwm[HAL_PWM_STEERING] == 1500);
    /* thrust 0.3 with WP_SPEED 1.0 -> 0.3 m/s; a right turn gives steering > neutral */
    attitude_target(131, 0.1f, 0.3f);
    CHECK(fw.veh.have_target);
    CHECK_NEAR(fw.veh.target_speed_m_s, 0.3f * param(&fw.params, P_WP_SPEED), 1e-6);
    CHECK_NEAR(fw.veh.target_rate_rad_s, 0.1f, 1e-7);
    run_ms(100);
    CHECK(T.pwm[HAL_PWM_THROTTLE] > 1500 && T.pwm[HAL_PWM_STEERING] > 1500);
    /* reverse: VFR_HUD.throttle is the unsigned magnitude, as ArduPilot reports it */
    attitude_target(131, 0.0f, -0.3f);
    run_ms(200);
    CHECK(fw.veh.throttle_out < 0.0f);
    test_hal_drain();
    run_ms(100);
    {
        mavlink_message_t m;
        CHECK(test_find_message(MAVLINK_MSG_ID_VFR_HUD, &m));
        const uint16_t thr = mavlink_msg_vfr_hud_get_throttle(&m);
        CHECK(thr > 0 && thr <= 100);
        CHECK_NEAR(thr, -100.0f * fw.veh.throttle_out, 5.0);
    }
    /* WP_SPEED scales thrust, CRUISE_SPEED does not */
    params_set(&fw.params, P_WP_SPEED, 0.5f);
    params_set(&fw.params, P_CRUISE_SPEED, 2.0f);
    attitude_target(131, 0.0f, 0.6f);
    CHECK_NEAR(fw.veh.target_speed_m_s, 0.3f, 1e-6);
    /* thrust clamped to [-1, 1] */
    attitude_target(131, 0.0f, 7.0f);
    CHECK_NEAR(fw.veh.target_speed_m_s, 0.5f, 1e-6);
    attitude_target(131, 0.0f, -7.0f);
    CHECK_NEAR(fw.veh.target_speed_m_s, -0.5f, 1e-6);
    /* ignored: thrust masked out, non-finite values, other vehicle */
    attitude_target(131 | ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE, 0.2f, 0.2f);
    CHECK_NEAR(fw.veh.target_speed_m_s, -0.5f, 1e-6);
    attitude_target(131, NAN, 0.2f);
    attitude_target(131, 0.1f, INFINITY);
    CHECK_NEAR(fw.veh.target_speed_m_s, -0.5f, 1e-6);
    /* outside GUIDED it is ignored, as on Rover */
    CHECK(command(MAV_CMD_DO_SET_MODE, 1, MODE_HOLD) == MAV_RESULT_ACCEPTED);
    CHECK(!fw.veh.have_target);
    attitude_target(131, 0.1f, 0.3f);
    CHECK(!fw.veh.have_target);
    run_ms(40);
    CHECK(T.pwm[HAL_PWM_THROTTLE] == 1500 && T.pwm[HAL_PWM_STEERING] == 1500);
}

static void test_guided_timeout(void)
{
    enter_guided_armed();
    params_set(&fw.params, P_FS_GCS_ENABLE, 0.0f);
    for (int i = 0; i < 100; i++) { /* 2 s of setpoints at 20 Hz */
        attitude_target(131, 0.1f, 0.3f);
        run_ms(50);
    }
    attitude_target(131, 0.1f, 0.3f);
    const uint32_t last_ms = T.now_ms;
    test_hal_drain();
    CHECK(T.pwm[HAL_PWM_THROTTLE] != 1500);
    /* still driving just before 3 s ... */
    run_ms(2990);
    CHECK(fw.veh.have_target && T.pwm[HAL_PWM_THROTTLE] != 1500);
    /* ... neutral within one control period after 3 s */
    while (T.pwm[HAL_PWM_THROTTLE] != 1500 && T.now_ms - last_ms < 4000) {
        run_ms(1);
    }
    const uint32_t stop_after_ms = T.now_ms - last_ms;
    printf("  GUIDED timeout: outputs neutral %u ms after the last setpoint\n", stop_after_ms);
    CHECK(stop_after_ms > GUIDED_TIMEOUT_MS && stop_after_ms <= GUIDED_TIMEOUT_MS + FW_CONTROL_PERIOD_MS);
    CHECK(T.pwm[HAL_PWM_STEERING] == 1500 && !fw.veh.have_target);
    CHECK(fw.veh.mode == MODE_GUIDED && fw.veh.armed); /* Rover stays in GUIDED, stopped */
    mavlink_message_t m;
    bool found = false;
    while (test_find_message(MAVLINK_MSG_ID_STATUSTEXT, &m)) {
        char text[51] = {0};
        mavlink_msg_statustext_get_text(&m, text);
        found = found || strstr(text, "target not received") != NULL;
    }
    CHECK(found);
    /* a new setpoint drives again */
    attitude_target(131, 0.0f, 0.3f);
    run_ms(40);
    CHECK(T.pwm[HAL_PWM_THROTTLE] > 1500);
}

static void test_gcs_failsafe(void)
{
    enter_guided_armed();
    CHECK(param(&fw.params, P_FS_GCS_ENABLE) == 1.0f);
    /* never seen a GCS heartbeat: no failsafe however long */
    for (int i = 0; i < 200; i++) {
        attitude_target(131, 0.0f, 0.2f);
        run_ms(50);
    }
    CHECK(fw.veh.mode == MODE_GUIDED && !fw.veh.gcs_failsafe);
    /* heartbeats from 255 for 3 s, then only from another system id while setpoints continue */
    for (int i = 0; i < 60; i++) {
        if (i % 20 == 0) {
            gcs_heartbeat(255);
        }
        attitude_target(131, 0.0f, 0.2f);
        run_ms(50);
    }
    const uint32_t last_hb = fw.veh.gcs_last_ms;
    const uint32_t deadline_ms = (uint32_t)((param(&fw.params, P_FS_GCS_TIMEOUT) +
                                             param(&fw.params, P_FS_TIMEOUT)) * 1000.0f);
    while (fw.veh.mode == MODE_GUIDED && T.now_ms - last_hb < 20000) {
        if ((T.now_ms - last_hb) % 1000 == 0) {
            gcs_heartbeat(200);
        }
        if ((T.now_ms - last_hb) % 50 == 0) {
            attitude_target(131, 0.0f, 0.2f);
        }
        run_ms(1);
    }
    const uint32_t fs_after = T.now_ms - last_hb;
    printf("  GCS failsafe: HOLD %u ms after the last GCS heartbeat (FS_GCS_TIMEOUT + FS_TIMEOUT = %u ms)\n",
           fs_after, deadline_ms);
    CHECK(fw.veh.mode == MODE_HOLD && fw.veh.gcs_failsafe);
    CHECK(fs_after > deadline_ms && fs_after <= deadline_ms + 2 * FW_CONTROL_PERIOD_MS);
    run_ms(40);
    CHECK(T.pwm[HAL_PWM_THROTTLE] == 1500 && T.pwm[HAL_PWM_STEERING] == 1500);
    mavlink_message_t m;
    run_ms(1000);
    bool critical = false;
    while (test_find_message(MAVLINK_MSG_ID_HEARTBEAT, &m)) {
        critical = mavlink_msg_heartbeat_get_system_status(&m) == MAV_STATE_CRITICAL;
    }
    CHECK(critical);
    /* the link comes back: failsafe clears, the mode stays HOLD */
    gcs_heartbeat(255);
    run_ms(40);
    CHECK(!fw.veh.gcs_failsafe && fw.veh.mode == MODE_HOLD);

    /* FS_GCS_ENABLE 0: no action */
    enter_guided_armed();
    params_set(&fw.params, P_FS_GCS_ENABLE, 0.0f);
    gcs_heartbeat(255);
    for (int i = 0; i < 200; i++) {
        attitude_target(131, 0.0f, 0.2f);
        run_ms(50);
    }
    CHECK(fw.veh.mode == MODE_GUIDED && !fw.veh.gcs_failsafe);

    /* MAV_GCS_SYSID chooses whose heartbeats count */
    enter_guided_armed();
    params_set(&fw.params, P_MAV_GCS_SYSID, 200.0f);
    params_set(&fw.params, P_FS_GCS_TIMEOUT, 2.0f);
    params_set(&fw.params, P_FS_TIMEOUT, 0.0f);
    for (int i = 0; i < 100; i++) {
        if (i % 20 == 0) {
            gcs_heartbeat(200);
        }
        attitude_target(131, 0.0f, 0.2f);
        run_ms(50);
    }
    CHECK(fw.veh.mode == MODE_GUIDED);
}

static void test_sensor_loss(void)
{
    enter_guided_armed();
    params_set(&fw.params, P_FS_GCS_ENABLE, 0.0f);
    for (int i = 0; i < 20; i++) {
        attitude_target(131, 0.1f, 0.3f);
        run_ms(50);
    }
    CHECK(T.pwm[HAL_PWM_THROTTLE] != 1500);
    T.compass_ok = false;
    uint32_t t0 = T.now_ms;
    while (T.pwm[HAL_PWM_THROTTLE] != 1500 && T.now_ms - t0 < 2000) {
        attitude_target(131, 0.1f, 0.3f);
        run_ms(10);
    }
    CHECK(T.now_ms - t0 <= EST_SENSOR_TIMEOUT_MS + 2 * FW_CONTROL_PERIOD_MS);
    CHECK(T.pwm[HAL_PWM_STEERING] == 1500);
    /* disarmed: neutral regardless of setpoints */
    T.compass_ok = true;
    CHECK(command(MAV_CMD_COMPONENT_ARM_DISARM, 0, 0) == MAV_RESULT_ACCEPTED);
    attitude_target(131, 0.1f, 0.3f);
    run_ms(100);
    CHECK(T.pwm[HAL_PWM_THROTTLE] == 1500 && T.pwm[HAL_PWM_STEERING] == 1500);
}

static void test_telemetry(void)
{
    boot();
    T.heading_rad = 3.0f * 3.14159265f / 2.0f; /* 270 deg: west */
    T.gyro_ok = true;
    T.gyro_rad_s = -0.2f;
    test_hal_drain();
    run_ms(1000);
    mavlink_message_t m;
    CHECK(test_find_message(MAVLINK_MSG_ID_ATTITUDE, &m));
    mavlink_attitude_t att;
    mavlink_msg_attitude_decode(&m, &att);
    CHECK_NEAR(att.yaw, -3.14159265 / 2.0, 1e-5);
    test_hal_drain();
    run_ms(1000);
    CHECK(test_find_message(MAVLINK_MSG_ID_ATTITUDE, &m));
    mavlink_msg_attitude_decode(&m, &att);
    CHECK_NEAR(att.yawspeed, -0.2, 1e-6);
    CHECK(test_find_message(MAVLINK_MSG_ID_VFR_HUD, &m));
    CHECK(mavlink_msg_vfr_hud_get_heading(&m) == 270);
    /* drive the encoder 1 m forward in 1 s */
    const float tpm = params_ticks_per_m(&fw.params);
    for (int i = 1; i <= 1000; i++) {
        T.encoder_ticks = (int32_t)lroundf(tpm * (float)i / 1000.0f);
        run_ms(1);
    }
    test_hal_drain();
    run_ms(100);
    CHECK(test_find_message(MAVLINK_MSG_ID_WHEEL_DISTANCE, &m));
    mavlink_wheel_distance_t wd;
    mavlink_msg_wheel_distance_decode(&m, &wd);
    CHECK(wd.count == 1);
    CHECK_NEAR(wd.distance[0], 1.0, 0.01);
    run_ms(300);
    CHECK(test_find_message(MAVLINK_MSG_ID_VFR_HUD, &m));
    CHECK(mavlink_msg_vfr_hud_get_groundspeed(&m) < 0.05f); /* stopped again */
    CHECK(test_find_message(MAVLINK_MSG_ID_SYS_STATUS, &m) || (run_ms(1000), test_find_message(MAVLINK_MSG_ID_SYS_STATUS, &m)));
    CHECK(mavlink_msg_sys_status_get_onboard_control_sensors_health(&m) & MAV_SYS_STATUS_SENSOR_3D_MAG);
    CHECK(mavlink_msg_sys_status_get_battery_remaining(&m) == -1);
    CHECK(mavlink_msg_sys_status_get_voltage_battery(&m) == UINT16_MAX);
    CHECK(mavlink_msg_sys_status_get_drop_rate_comm(&m) == 0 && mavlink_msg_sys_status_get_errors_comm(&m) == 0);
    /* a corrupted frame shows up in errors_comm and drop_rate_comm */
    {
        mavlink_message_t hb;
        uint8_t buf[MAVLINK_MAX_PACKET_LEN];
        mavlink_msg_heartbeat_pack(255, 191, &hb, MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, 0);
        const uint16_t n = mavlink_msg_to_send_buffer(buf, &hb);
        fw_rx_bytes(&fw, buf, n, T.now_ms);
        buf[n - 1] ^= 0x55u;
        fw_rx_bytes(&fw, buf, n, T.now_ms);
        test_hal_drain();
        run_ms(1000);
        CHECK(test_find_message(MAVLINK_MSG_ID_SYS_STATUS, &m));
        CHECK(mavlink_msg_sys_status_get_errors_comm(&m) == 1);
        CHECK(mavlink_msg_sys_status_get_drop_rate_comm(&m) == 5000); /* 1 of 2, in 0.01 % */
    }
    test_hal_drain();
    run_ms(200);
    CHECK(test_find_message(MAVLINK_MSG_ID_LOCAL_POSITION_NED, &m));
    CHECK_NEAR(mavlink_msg_local_position_ned_get_y(&m), -1.0, 0.02); /* 1 m west */
    CHECK(test_find_message(MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, &m) || test_find_message(MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, &m));
}

void test_vehicle(void)
{
    test_heartbeat_and_commands();
    test_attitude_target();
    test_guided_timeout();
    test_gcs_failsafe();
    test_sensor_loss();
    test_telemetry();
}
