/*
 * Modes, arming, GUIDED targets and failsafes, the way ArduPilot Rover behaves:
 * - modes MANUAL (0), HOLD (4), GUIDED (15); boot in MANUAL (Rover's INITIAL_MODE default). This
 *   board has no RC receiver, so MANUAL outputs neutral steering and zero throttle.
 * - GUIDED starts in its "stop" submode; SET_ATTITUDE_TARGET sets a turn rate and speed, which are
 *   dropped GUIDED_TIMEOUT_MS after the last one ("target not received last 3.0 secs, stopping").
 * - GCS failsafe: with FS_GCS_ENABLE, armed, and a heartbeat from MAV_GCS_SYSID seen at least once,
 *   no such heartbeat for FS_GCS_TIMEOUT s, persisting FS_TIMEOUT s, runs FS_ACTION (2 = HOLD).
 * - a stale compass or encoder stops the vehicle (zero throttle, neutral steering) in every mode.
 */
#ifndef LQD_FW_VEHICLE_H
#define LQD_FW_VEHICLE_H

#include <stdbool.h>
#include <stdint.h>

#include "control.h"
#include "estimator.h"
#include "params.h"

#define GUIDED_TIMEOUT_MS 3000u

typedef enum { MODE_MANUAL = 0, MODE_HOLD = 4, MODE_GUIDED = 15 } vehicle_mode_t;

/* Events the MAVLink layer reports as STATUSTEXT (bit flags, cleared by the reader). */
enum {
    VEH_EVT_GUIDED_TIMEOUT = 1u << 0,
    VEH_EVT_GCS_FAILSAFE_ON = 1u << 1,
    VEH_EVT_GCS_FAILSAFE_OFF = 1u << 2,
    VEH_EVT_SENSOR_STALE = 1u << 3,
    VEH_EVT_PREARM_SENSORS = 1u << 4,
    VEH_EVT_ARMED = 1u << 5,
    VEH_EVT_DISARMED = 1u << 6
};

typedef struct {
    vehicle_mode_t mode;
    bool armed;
    /* GUIDED turn-rate-and-speed target */
    bool have_target;
    float target_rate_rad_s;
    float target_speed_m_s;
    uint32_t target_ms;
    /* GCS link */
    bool gcs_seen;
    uint32_t gcs_last_ms;
    bool gcs_lost;          /* heartbeat older than FS_GCS_TIMEOUT */
    uint32_t gcs_lost_ms;   /* when it was detected */
    bool gcs_failsafe;      /* FS_ACTION taken */
    bool sensors_stale;
    steer_ctrl_t steer;
    speed_ctrl_t speed;
    /* outputs of the last update, normalised */
    float steer_out;
    float throttle_out;
    float desired_speed_m_s;
    uint32_t events;
} vehicle_t;

void vehicle_init(vehicle_t *v);

bool vehicle_mode_valid(uint32_t mode);

/* Change mode; false (mode unchanged) for modes this firmware does not have. */
bool vehicle_set_mode(vehicle_t *v, uint32_t mode);

/* Arm (true) or disarm. Arming fails while the sensors are stale unless forced. */
bool vehicle_arm(vehicle_t *v, bool arm, bool force, bool sensors_ok);

/* SET_ATTITUDE_TARGET in turn-rate mode; ignored outside GUIDED (as Rover does). */
void vehicle_set_turn_rate_and_speed(vehicle_t *v, float rate_rad_s, float speed_m_s,
                                     uint32_t now_ms);

/* A heartbeat from the GCS system id arrived. */
void vehicle_gcs_heartbeat(vehicle_t *v, uint32_t now_ms);

/* Run failsafes and controllers; sets steer_out and throttle_out. */
void vehicle_update(vehicle_t *v, const params_t *p, const estimator_t *e, bool sensors_ok,
                    uint32_t now_ms, float dt_s);

#endif
