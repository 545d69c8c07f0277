/*
 * Parameter table: ArduPilot Rover names, units and (where sensible for a small rover) defaults.
 * Values are held as float (MAVLink PARAM_VALUE carries float); integer parameters are rounded
 * on set. Every set is validated: NaN, infinities and values outside [min, max] are refused.
 */
#ifndef LQD_FW_PARAMS_H
#define LQD_FW_PARAMS_H

#include <stdbool.h>
#include <stdint.h>

typedef enum {
    P_WP_SPEED,        /* m/s: SET_ATTITUDE_TARGET thrust 1.0 means this speed */
    P_CRUISE_SPEED,    /* m/s: speed reached at CRUISE_THROTTLE (throttle feed-forward) */
    P_CRUISE_THROTTLE, /* percent */
    P_FS_GCS_ENABLE,   /* 0 disabled, 1 enabled */
    P_FS_GCS_TIMEOUT,  /* s without a heartbeat from MAV_GCS_SYSID before the link counts as lost */
    P_FS_TIMEOUT,      /* s the loss must persist before FS_ACTION */
    P_FS_ACTION,       /* 0 nothing (warn), 2 Hold; 1 (RTL on Rover) is refused */
    P_MAV_GCS_SYSID,   /* system id whose heartbeats keep the GCS failsafe off */
    P_ATC_STR_RAT_P,   /* steering output per rad/s of turn-rate error */
    P_ATC_STR_RAT_I,
    P_ATC_STR_RAT_D,
    P_ATC_STR_RAT_FF,  /* steering output per rad/s of desired turn rate */
    P_ATC_STR_RAT_IMAX,
    P_ATC_STR_RAT_MAX, /* deg/s, 0 = no limit */
    P_ATC_STR_ACC_MAX, /* deg/s/s, 0 = no limit */
    P_ATC_SPEED_P,     /* throttle (0..1) per m/s of speed error */
    P_ATC_SPEED_I,
    P_ATC_SPEED_D,
    P_ATC_SPEED_IMAX,
    P_ATC_ACCEL_MAX,   /* m/s/s, 0 = no limit */
    P_WENC_CPR,        /* encoder counts per wheel revolution */
    P_WENC_RADIUS,     /* m */
    P_COUNT
} param_id_t;

typedef struct {
    const char *name; /* at most 16 characters (MAVLink param_id) */
    uint8_t mav_type; /* MAV_PARAM_TYPE_* reported in PARAM_VALUE */
    float def;
    float min;
    float max;
} param_info_t;

typedef struct {
    float v[P_COUNT];
} params_t;

const param_info_t *params_info(param_id_t id);
void params_defaults(params_t *p);

/* Look up a MAVLink param_id (up to 16 bytes, NUL-terminated only when shorter). -1 if unknown. */
int params_find(const char *id16);

/* Validate and set; returns false (value unchanged) for NaN, infinity or out-of-range values. */
bool params_set(params_t *p, param_id_t id, float value);

static inline float param(const params_t *p, param_id_t id) { return p->v[id]; }

/* Encoder counts per metre of travel from WENC_CPR and WENC_RADIUS. */
float params_ticks_per_m(const params_t *p);

#endif
