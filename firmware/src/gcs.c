#include "gcs.h"

#include <math.h>
#include <string.h>

#include "fw.h"

#define PI_F 3.14159265358979f
#define FORCE_ARM_MAGIC 21196.0f
#define PARAMS_PER_UPDATE 4

/* Rover's custom modes are ArduPilot numbers; base_mode flags as GCS_MAVLINK_Rover::base_mode. */

static const uint32_t STREAM_MSGID[STREAM_COUNT] = {
    [STREAM_HEARTBEAT] = MAVLINK_MSG_ID_HEARTBEAT,
    [STREAM_SYS_STATUS] = MAVLINK_MSG_ID_SYS_STATUS,
    [STREAM_ATTITUDE] = MAVLINK_MSG_ID_ATTITUDE,
    [STREAM_VFR_HUD] = MAVLINK_MSG_ID_VFR_HUD,
    [STREAM_WHEEL_DISTANCE] = MAVLINK_MSG_ID_WHEEL_DISTANCE,
    [STREAM_SERVO_OUTPUT_RAW] = MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    [STREAM_LOCAL_POSITION_NED] = MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    [STREAM_SYSTEM_TIME] = MAVLINK_MSG_ID_SYSTEM_TIME,
};

static const uint32_t STREAM_DEFAULT_MS[STREAM_COUNT] = {
    [STREAM_HEARTBEAT] = 1000,        [STREAM_SYS_STATUS] = 1000,
    [STREAM_ATTITUDE] = 50,           [STREAM_VFR_HUD] = 100,
    [STREAM_WHEEL_DISTANCE] = 100,    [STREAM_SERVO_OUTPUT_RAW] = 100,
    [STREAM_LOCAL_POSITION_NED] = 100, [STREAM_SYSTEM_TIME] = 1000,
};

uint32_t gcs_default_interval_ms(gcs_stream_t s) { return STREAM_DEFAULT_MS[s]; }

void gcs_init(gcs_t *g, uint8_t sysid, uint8_t compid, uint32_t now_ms)
{
    memset(g, 0, sizeof(*g));
    g->sysid = sysid;
    g->compid = compid;
    for (int i = 0; i < STREAM_COUNT; i++) {
        g->interval_ms[i] = STREAM_DEFAULT_MS[i];
        g->next_ms[i] = now_ms;
    }
    g->param_list_next = -1;
}

/* ---- sending ---------------------------------------------------------------------------- */

static void send_msg(fw_t *fw, mavlink_message_t *msg)
{
    uint8_t buf[MAVLINK_MAX_PACKET_LEN];
    const uint16_t len = mavlink_msg_to_send_buffer(buf, msg);
    const size_t sent = hal_uart_write(buf, len);
    if (sent < len) {
        fw->gcs.tx_dropped += (uint32_t)(len - sent);
    }
}

static uint8_t base_mode(const fw_t *fw)
{
    uint8_t m = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if (fw->veh.mode == MODE_MANUAL) {
        m |= MAV_MODE_FLAG_MANUAL_INPUT_ENABLED;
    }
    if (fw->veh.mode == MODE_GUIDED) {
        m |= MAV_MODE_FLAG_GUIDED_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED;
    }
    if (fw->veh.armed) {
        m |= MAV_MODE_FLAG_SAFETY_ARMED;
    }
    return m;
}

static void send_heartbeat(fw_t *fw)
{
    mavlink_message_t msg;
    uint8_t state = fw->veh.armed ? MAV_STATE_ACTIVE : MAV_STATE_STANDBY;
    if (fw->veh.gcs_failsafe || fw->veh.sensors_stale) {
        state = MAV_STATE_CRITICAL;
    }
    mavlink_msg_heartbeat_pack_chan(fw->gcs.sysid, fw->gcs.compid, MAVLINK_COMM_0, &msg,
                                    MAV_TYPE_GROUND_ROVER, MAV_AUTOPILOT_ARDUPILOTMEGA,
                                    base_mode(fw), (uint32_t)fw->veh.mode, state);
    send_msg(fw, &msg);
}

static void send_sys_status(fw_t *fw, uint32_t now_ms)
{
    mavlink_message_t msg;
    const uint32_t present = MAV_SYS_STATUS_SENSOR_3D_MAG | MAV_SYS_STATUS_SENSOR_3D_GYRO |
                             MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS;
    uint32_t health = MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS;
    if (fw->est.compass_seen && (now_ms - fw->est.compass_seen_ms) <= EST_SENSOR_TIMEOUT_MS) {
        health |= MAV_SYS_STATUS_SENSOR_3D_MAG;
    }
    if (fw->est.gyro_used) {
        health |= MAV_SYS_STATUS_SENSOR_3D_GYRO;
    }
    const uint32_t rx_total = fw->gcs.rx_ok + fw->gcs.rx_bad_crc;
    const uint16_t drop_rate = rx_total ? (uint16_t)((10000ull * fw->gcs.rx_bad_crc) / rx_total) : 0;
    mavlink_msg_sys_status_pack_chan(
        fw->gcs.sysid, fw->gcs.compid, MAVLINK_COMM_0, &msg, present, present, health,
        0 /* load */, UINT16_MAX /* voltage unknown */, -1 /* current unknown */,
        -1 /* battery remaining unknown */, drop_rate,
        (uint16_t)(fw->gcs.rx_bad_crc > UINT16_MAX ? UINT16_MAX : fw->gcs.rx_bad_crc), 0, 0, 0, 0,
        0, 0, 0);
    send_msg(fw, &msg);
}

static void send_attitude(fw_t *fw, uint32_t now_ms)
{
    mavlink_message_t msg;
    mavlink_msg_attitude_pack_chan(fw->gcs.sysid, fw->gcs.compid, MAVLINK_COMM_0, &msg, now_ms,
                                   0.0f, 0.0f, fw->est.yaw_rad, 0.0f, 0.0f,
                                   fw->est.yaw_rate_rad_s);
    send_msg(fw, &msg);
}

static void send_vfr_hud(fw_t *fw)
{
    mavlink_message_t msg;
    /* as ArduPilot: heading = (yaw in whole centidegrees 0..35999) / 100 */
    long cdeg = lroundf(fw->est.yaw_rad * (18000.0f / PI_F)) % 36000L;
    if (cdeg < 0) {
        cdeg += 36000L;
    }
    const float ground = fabsf(fw->est.speed_m_s);
    /* VFR_HUD.throttle is unsigned: ArduPilot reports the magnitude in percent */
    const uint16_t throttle = (uint16_t)lroundf(fabsf(fw->veh.throttle_out) * 100.0f);
    mavlink_msg_vfr_hud_pack_chan(fw->gcs.sysid, fw->gcs.compid, MAVLINK_COMM_0, &msg, ground,
                                  ground, (int16_t)(cdeg / 100), throttle, 0.0f, 0.0f);
    send_msg(fw, &msg);
}

static void send_wheel_distance(fw_t *fw, uint32_t now_ms)
{
    mavlink_message_t msg;
    double distance[16] = {0};
    distance[0] = fw->est.distance_m;
    mavlink_msg_wheel_distance_pack_chan(fw->gcs.sysid, fw->gcs.compid, MAVLINK_COMM_0, &msg,
                                         (uint64_t)now_ms * 1000u, 1, distance);
    send_msg(fw, &msg);
}

static void send_servo_output_raw(fw_t *fw, uint32_t now_ms)
{
    mavlink_message_t msg;
    mavlink_msg_servo_output_raw_pack_chan(
        fw->gcs.sysid, fw->gcs.compid, MAVLINK_COMM_0, &msg, now_ms * 1000u, 0,
        fw->pwm_us[HAL_PWM_STEERING], 0, fw->pwm_us[HAL_PWM_THROTTLE], 0, 0, 0, 0, 0, 0, 0, 0,
        0, 0, 0, 0, 0);
    send_msg(fw, &msg);
}

static void send_local_position(fw_t *fw, uint32_t now_ms)
{
    mavlink_message_t msg;
    const float v = fw->est.speed_m_s;
    mavlink_msg_local_position_ned_pack_chan(fw->gcs.sysid, fw->gcs.compid, MAVLINK_COMM_0, &msg,
                                             now_ms, fw->est.north_m, fw->est.east_m, 0.0f,
                                             v * cosf(fw->est.yaw_rad), v * sinf(fw->est.yaw_rad),
                                             0.0f);
    send_msg(fw, &msg);
}

static void send_system_time(fw_t *fw, uint32_t now_ms)
{
    mavlink_message_t msg;
    mavlink_msg_system_time_pack_chan(fw->gcs.sysid, fw->gcs.compid, MAVLINK_COMM_0, &msg, 0,
                                      now_ms);
    send_msg(fw, &msg);
}

static void send_stream(fw_t *fw, gcs_stream_t s, uint32_t now_ms)
{
    switch (s) {
    case STREAM_HEARTBEAT: send_heartbeat(fw); break;
    case STREAM_SYS_STATUS: send_sys_status(fw, now_ms); break;
    case STREAM_ATTITUDE: send_attitude(fw, now_ms); break;
    case STREAM_VFR_HUD: send_vfr_hud(fw); break;
    case STREAM_WHEEL_DISTANCE: send_wheel_distance(fw, now_ms); break;
    case STREAM_SERVO_OUTPUT_RAW: send_servo_output_raw(fw, now_ms); break;
    case STREAM_LOCAL_POSITION_NED: send_local_position(fw, now_ms); break;
    case STREAM_SYSTEM_TIME: send_system_time(fw, now_ms); break;
    case STREAM_COUNT: break;
    }
}

/* Copy a C string into a fixed MAVLink char field (NUL-padded, not necessarily terminated). */
static void copy_field(char *dst, size_t cap, const char *src)
{
    size_t n = strlen(src);
    if (n > cap) {
        n = cap;
    }
    memset(dst, 0, cap);
    memcpy(dst, src, n);
}

static void send_statustext(fw_t *fw, uint8_t severity, const char *text)
{
    mavlink_message_t msg;
    char buf[MAVLINK_MSG_STATUSTEXT_FIELD_TEXT_LEN] = {0};
    copy_field(buf, sizeof(buf), text);
    mavlink_msg_statustext_pack_chan(fw->gcs.sysid, fw->gcs.compid, MAVLINK_COMM_0, &msg, severity,
                                     buf, 0, 0);
    send_msg(fw, &msg);
}

static void send_param(fw_t *fw, int index)
{
    const param_info_t *info = params_info((param_id_t)index);
    if (info == NULL) {
        return;
    }
    mavlink_message_t msg;
    char id[MAVLINK_MSG_PARAM_VALUE_FIELD_PARAM_ID_LEN] = {0};
    copy_field(id, sizeof(id), info->name);
    mavlink_msg_param_value_pack_chan(fw->gcs.sysid, fw->gcs.compid, MAVLINK_COMM_0, &msg, id,
                                      fw->params.v[index], info->mav_type, P_COUNT,
                                      (uint16_t)index);
    send_msg(fw, &msg);
}

static void send_autopilot_version(fw_t *fw)
{
    mavlink_message_t msg;
    const uint8_t zeros8[8] = {0};
    const uint8_t zeros18[18] = {0};
    const uint64_t caps = MAV_PROTOCOL_CAPABILITY_MAVLINK2 | MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT |
                          MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET |
                          MAV_PROTOCOL_CAPABILITY_COMMAND_INT;
    mavlink_msg_autopilot_version_pack_chan(fw->gcs.sysid, fw->gcs.compid, MAVLINK_COMM_0, &msg,
                                            caps, 0x00010000u /* 0.1.0 */, 0, 0, 0, zeros8,
                                            zeros8, zeros8, 0, 0, 0, zeros18);
    send_msg(fw, &msg);
}

static void send_ack(fw_t *fw, const mavlink_message_t *req, uint16_t command, uint8_t result)
{
    mavlink_message_t msg;
    mavlink_msg_command_ack_pack_chan(fw->gcs.sysid, fw->gcs.compid, MAVLINK_COMM_0, &msg, command,
                                      result, 0, 0, req->sysid, req->compid);
    send_msg(fw, &msg);
}

/* ---- receiving -------------------------------------------------------------------------- */

static bool for_us(const fw_t *fw, uint8_t target_system, uint8_t target_component)
{
    return (target_system == 0 || target_system == fw->gcs.sysid) &&
           (target_component == 0 || target_component == fw->gcs.compid);
}

static int stream_for_msgid(uint32_t msgid)
{
    for (int i = 0; i < STREAM_COUNT; i++) {
        if (STREAM_MSGID[i] == msgid) {
            return i;
        }
    }
    return -1;
}

static uint8_t set_mode_common(fw_t *fw, float base, float custom)
{
    if (!isfinite(base) || !isfinite(custom) || base < 0.0f || base > 255.0f) {
        return MAV_RESULT_DENIED;
    }
    if (((uint32_t)base & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) == 0u) {
        return MAV_RESULT_UNSUPPORTED;
    }
    if (custom < 0.0f || custom > 255.0f || custom != floorf(custom)) {
        return MAV_RESULT_FAILED;
    }
    return vehicle_set_mode(&fw->veh, (uint32_t)custom) ? MAV_RESULT_ACCEPTED : MAV_RESULT_FAILED;
}

static uint8_t cmd_set_message_interval(fw_t *fw, float msgid_f, float interval_us, uint32_t now_ms)
{
    if (!isfinite(msgid_f) || !isfinite(interval_us) || msgid_f < 0.0f || msgid_f > 16777215.0f) {
        return MAV_RESULT_DENIED;
    }
    const int s = stream_for_msgid((uint32_t)msgid_f);
    if (s < 0) {
        return MAV_RESULT_FAILED;
    }
    if (interval_us < -0.5f) {
        fw->gcs.interval_ms[s] = 0; /* -1: disable */
    } else if (interval_us < 0.5f) {
        fw->gcs.interval_ms[s] = STREAM_DEFAULT_MS[s]; /* 0: default */
    } else {
        float ms = interval_us / 1000.0f;
        if (ms < 1.0f) {
            ms = 1.0f;
        }
        if (ms > 60000.0f) {
            ms = 60000.0f;
        }
        fw->gcs.interval_ms[s] = (uint32_t)ms;
    }
    fw->gcs.next_ms[s] = now_ms;
    return MAV_RESULT_ACCEPTED;
}

static uint8_t cmd_request_message(fw_t *fw, float msgid_f, uint32_t now_ms)
{
    if (!isfinite(msgid_f) || msgid_f < 0.0f || msgid_f > 16777215.0f) {
        return MAV_RESULT_DENIED;
    }
    const uint32_t msgid = (uint32_t)msgid_f;
    if (msgid == MAVLINK_MSG_ID_AUTOPILOT_VERSION) {
        send_autopilot_version(fw);
        return MAV_RESULT_ACCEPTED;
    }
    const int s = stream_for_msgid(msgid);
    if (s < 0) {
        return MAV_RESULT_FAILED;
    }
    send_stream(fw, (gcs_stream_t)s, now_ms);
    return MAV_RESULT_ACCEPTED;
}

/* Shared by COMMAND_LONG and COMMAND_INT (params 1-4 are floats in both). */
static uint8_t handle_command(fw_t *fw, uint16_t command, const float prm[4], uint32_t now_ms)
{
    switch (command) {
    case MAV_CMD_COMPONENT_ARM_DISARM:
        if (prm[0] == 1.0f) {
            return vehicle_arm(&fw->veh, true, prm[1] == FORCE_ARM_MAGIC,
                               est_healthy(&fw->est, now_ms))
                       ? MAV_RESULT_ACCEPTED
                       : MAV_RESULT_FAILED;
        }
        if (prm[0] == 0.0f) {
            vehicle_arm(&fw->veh, false, false, true);
            return MAV_RESULT_ACCEPTED;
        }
        return MAV_RESULT_UNSUPPORTED;
    case MAV_CMD_DO_SET_MODE:
        return set_mode_common(fw, prm[0], prm[1]);
    case MAV_CMD_SET_MESSAGE_INTERVAL:
        return cmd_set_message_interval(fw, prm[0], prm[1], now_ms);
    case MAV_CMD_REQUEST_MESSAGE:
        return cmd_request_message(fw, prm[0], now_ms);
    case MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
        send_autopilot_version(fw);
        return MAV_RESULT_ACCEPTED;
    default:
        return MAV_RESULT_UNSUPPORTED;
    }
}

static void handle_set_attitude_target(fw_t *fw, const mavlink_message_t *msg, uint32_t now_ms)
{
    mavlink_set_attitude_target_t p;
    mavlink_msg_set_attitude_target_decode(msg, &p);
    if (!for_us(fw, p.target_system, p.target_component) || fw->veh.mode != MODE_GUIDED) {
        return;
    }
    if ((p.type_mask & ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE) != 0) {
        return; /* Rover needs thrust */
    }
    if ((p.type_mask & ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE) != 0) {
        send_statustext(fw, MAV_SEVERITY_WARNING, "SET_ATTITUDE_TARGET: heading mode unsupported");
        return;
    }
    if (!isfinite(p.thrust) || !isfinite(p.body_yaw_rate)) {
        return;
    }
    float thrust = p.thrust;
    if (thrust > 1.0f) {
        thrust = 1.0f;
    } else if (thrust < -1.0f) {
        thrust = -1.0f;
    }
    vehicle_set_turn_rate_and_speed(&fw->veh, p.body_yaw_rate,
                                    thrust * param(&fw->params, P_WP_SPEED), now_ms);
}

static void handle_param_set(fw_t *fw, const mavlink_message_t *msg)
{
    mavlink_param_set_t p;
    mavlink_msg_param_set_decode(msg, &p);
    if (!for_us(fw, p.target_system, p.target_component)) {
        return;
    }
    const int id = params_find(p.param_id);
    if (id < 0) {
        return; /* unknown: no PARAM_VALUE, as ArduPilot */
    }
    if (!params_set(&fw->params, (param_id_t)id, p.param_value)) {
        send_statustext(fw, MAV_SEVERITY_WARNING, "Param write denied: out of range");
    }
    send_param(fw, id); /* the value now in force */
}

static void handle_param_request_read(fw_t *fw, const mavlink_message_t *msg)
{
    mavlink_param_request_read_t p;
    mavlink_msg_param_request_read_decode(msg, &p);
    if (!for_us(fw, p.target_system, p.target_component)) {
        return;
    }
    const int id = p.param_index >= 0 ? (p.param_index < P_COUNT ? p.param_index : -1)
                                      : params_find(p.param_id);
    if (id >= 0) {
        send_param(fw, id);
    }
}

void gcs_handle_message(fw_t *fw, const mavlink_message_t *msg, uint32_t now_ms)
{
    switch (msg->msgid) {
    case MAVLINK_MSG_ID_HEARTBEAT: {
        mavlink_heartbeat_t hb;
        mavlink_msg_heartbeat_decode(msg, &hb);
        if (msg->sysid == (uint8_t)param(&fw->params, P_MAV_GCS_SYSID) &&
            msg->sysid != fw->gcs.sysid) {
            vehicle_gcs_heartbeat(&fw->veh, now_ms);
        }
        break;
    }
    case MAVLINK_MSG_ID_COMMAND_LONG: {
        mavlink_command_long_t c;
        mavlink_msg_command_long_decode(msg, &c);
        if (!for_us(fw, c.target_system, c.target_component)) {
            break;
        }
        const float prm[4] = {c.param1, c.param2, c.param3, c.param4};
        send_ack(fw, msg, c.command, handle_command(fw, c.command, prm, now_ms));
        break;
    }
    case MAVLINK_MSG_ID_COMMAND_INT: {
        mavlink_command_int_t c;
        mavlink_msg_command_int_decode(msg, &c);
        if (!for_us(fw, c.target_system, c.target_component)) {
            break;
        }
        const float prm[4] = {c.param1, c.param2, c.param3, c.param4};
        send_ack(fw, msg, c.command, handle_command(fw, c.command, prm, now_ms));
        break;
    }
    case MAVLINK_MSG_ID_SET_MODE: {
        mavlink_set_mode_t m;
        mavlink_msg_set_mode_decode(msg, &m);
        if (m.target_system != fw->gcs.sysid) {
            break;
        }
        send_ack(fw, msg, MAVLINK_MSG_ID_SET_MODE,
                 set_mode_common(fw, (float)m.base_mode, (float)m.custom_mode));
        break;
    }
    case MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
        handle_set_attitude_target(fw, msg, now_ms);
        break;
    case MAVLINK_MSG_ID_PARAM_SET:
        handle_param_set(fw, msg);
        break;
    case MAVLINK_MSG_ID_PARAM_REQUEST_READ:
        handle_param_request_read(fw, msg);
        break;
    case MAVLINK_MSG_ID_PARAM_REQUEST_LIST: {
        mavlink_param_request_list_t r;
        mavlink_msg_param_request_list_decode(msg, &r);
        if (for_us(fw, r.target_system, r.target_component)) {
            fw->gcs.param_list_next = 0;
        }
        break;
    }
    default:
        break;
    }
}

void gcs_rx_byte(fw_t *fw, uint8_t c, uint32_t now_ms)
{
    mavlink_message_t msg;
    mavlink_status_t status;
    const uint8_t r = mavlink_frame_char_buffer(&fw->gcs.rx_msg, &fw->gcs.rx_status, c, &msg,
                                                &status);
    if (r == MAVLINK_FRAMING_OK) {
        fw->gcs.rx_ok++;
        gcs_handle_message(fw, &msg, now_ms);
    } else if (r == MAVLINK_FRAMING_BAD_CRC || r == MAVLINK_FRAMING_BAD_SIGNATURE) {
        fw->gcs.rx_bad_crc++;
    }
}

static void send_events(fw_t *fw)
{
    const uint32_t ev = fw->veh.events;
    fw->veh.events = 0;
    if (ev & VEH_EVT_GUIDED_TIMEOUT) {
        send_statustext(fw, MAV_SEVERITY_WARNING, "target not received last 3.0 secs, stopping");
    }
    if (ev & VEH_EVT_GCS_FAILSAFE_ON) {
        send_statustext(fw, MAV_SEVERITY_WARNING, "Failsafe: GCS heartbeat lost");
    }
    if (ev & VEH_EVT_GCS_FAILSAFE_OFF) {
        send_statustext(fw, MAV_SEVERITY_INFO, "Failsafe: GCS heartbeat back, mode unchanged");
    }
    if (ev & VEH_EVT_SENSOR_STALE) {
        send_statustext(fw, MAV_SEVERITY_CRITICAL, "Sensors stale: stopping");
    }
    if (ev & VEH_EVT_PREARM_SENSORS) {
        send_statustext(fw, MAV_SEVERITY_CRITICAL, "PreArm: compass or wheel encoder not healthy");
    }
    if (ev & VEH_EVT_ARMED) {
        send_statustext(fw, MAV_SEVERITY_INFO, "Arming motors");
    }
    if (ev & VEH_EVT_DISARMED) {
        send_statustext(fw, MAV_SEVERITY_INFO, "Disarming motors");
    }
}

void gcs_update(fw_t *fw, uint32_t now_ms)
{
    send_events(fw);
    for (int i = 0; i < STREAM_COUNT; i++) {
        const uint32_t iv = fw->gcs.interval_ms[i];
        if (iv == 0u || (int32_t)(now_ms - fw->gcs.next_ms[i]) < 0) {
            continue;
        }
        send_stream(fw, (gcs_stream_t)i, now_ms);
        fw->gcs.next_ms[i] += iv;
        if ((int32_t)(now_ms - fw->gcs.next_ms[i]) >= 0) {
            fw->gcs.next_ms[i] = now_ms + iv; /* fell behind: do not burst */
        }
    }
    for (int n = 0; n < PARAMS_PER_UPDATE && fw->gcs.param_list_next >= 0; n++) {
        send_param(fw, fw->gcs.param_list_next);
        fw->gcs.param_list_next++;
        if (fw->gcs.param_list_next >= P_COUNT) {
            fw->gcs.param_list_next = -1;
        }
    }
}
