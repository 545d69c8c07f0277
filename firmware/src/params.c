#include "params.h"

#include <math.h>
#include <string.h>

/* MAV_PARAM_TYPE values (common.xml), repeated here so the table needs no MAVLink header. */
enum { TYPE_INT8 = 2, TYPE_INT16 = 4, TYPE_REAL32 = 9 };

/* Defaults are tuned for a 1:10 rear-steer rover (wheelbase 0.335 m, 16 deg steering, top speed
 * about 2 m/s) docking at 0.2-0.5 m/s; see README.md "Parameters". */
static const param_info_t TABLE[P_COUNT] = {
    [P_WP_SPEED] = {"WP_SPEED", TYPE_REAL32, 1.0f, 0.0f, 10.0f},
    [P_CRUISE_SPEED] = {"CRUISE_SPEED", TYPE_REAL32, 1.0f, 0.05f, 10.0f},
    [P_CRUISE_THROTTLE] = {"CRUISE_THROTTLE", TYPE_INT8, 50.0f, 0.0f, 100.0f},
    [P_FS_GCS_ENABLE] = {"FS_GCS_ENABLE", TYPE_INT8, 1.0f, 0.0f, 1.0f},
    [P_FS_GCS_TIMEOUT] = {"FS_GCS_TIMEOUT", TYPE_REAL32, 5.0f, 2.0f, 120.0f},
    [P_FS_TIMEOUT] = {"FS_TIMEOUT", TYPE_REAL32, 1.5f, 0.0f, 100.0f},
    [P_FS_ACTION] = {"FS_ACTION", TYPE_INT8, 2.0f, 0.0f, 2.0f},
    [P_MAV_GCS_SYSID] = {"MAV_GCS_SYSID", TYPE_INT16, 255.0f, 1.0f, 255.0f},
    [P_ATC_STR_RAT_P] = {"ATC_STR_RAT_P", TYPE_REAL32, 1.0f, 0.0f, 10.0f},
    [P_ATC_STR_RAT_I] = {"ATC_STR_RAT_I", TYPE_REAL32, 6.0f, 0.0f, 10.0f},
    [P_ATC_STR_RAT_D] = {"ATC_STR_RAT_D", TYPE_REAL32, 0.0f, 0.0f, 1.0f},
    [P_ATC_STR_RAT_FF] = {"ATC_STR_RAT_FF", TYPE_REAL32, 3.0f, 0.0f, 10.0f},
    [P_ATC_STR_RAT_IMAX] = {"ATC_STR_RAT_IMAX", TYPE_REAL32, 1.0f, 0.0f, 1.0f},
    [P_ATC_STR_RAT_MAX] = {"ATC_STR_RAT_MAX", TYPE_REAL32, 120.0f, 0.0f, 1000.0f},
    [P_ATC_STR_ACC_MAX] = {"ATC_STR_ACC_MAX", TYPE_REAL32, 120.0f, 0.0f, 1000.0f},
    [P_ATC_SPEED_P] = {"ATC_SPEED_P", TYPE_REAL32, 0.2f, 0.0f, 2.0f},
    [P_ATC_SPEED_I] = {"ATC_SPEED_I", TYPE_REAL32, 0.5f, 0.0f, 2.0f},
    [P_ATC_SPEED_D] = {"ATC_SPEED_D", TYPE_REAL32, 0.0f, 0.0f, 0.5f},
    [P_ATC_SPEED_IMAX] = {"ATC_SPEED_IMAX", TYPE_REAL32, 1.0f, 0.0f, 1.0f},
    [P_ATC_ACCEL_MAX] = {"ATC_ACCEL_MAX", TYPE_REAL32, 1.0f, 0.0f, 10.0f},
    [P_WENC_CPR] = {"WENC_CPR", TYPE_INT16, 1024.0f, 1.0f, 32767.0f},
    [P_WENC_RADIUS] = {"WENC_RADIUS", TYPE_REAL32, 0.05f, 0.001f, 5.0f},
};

const param_info_t *params_info(param_id_t id)
{
    if ((unsigned)id >= (unsigned)P_COUNT) {
        return NULL;
    }
    return &TABLE[id];
}

void params_defaults(params_t *p)
{
    for (int i = 0; i < P_COUNT; i++) {
        p->v[i] = TABLE[i].def;
    }
}

int params_find(const char *id16)
{
    char name[17];
    size_t n = 0;
    while (n < 16 && id16[n] != '\0') { /* never reads past a NUL or the 16-byte field */
        name[n] = id16[n];
        n++;
    }
    name[n] = '\0';
    for (int i = 0; i < P_COUNT; i++) {
        if (strcmp(name, TABLE[i].name) == 0) {
            return i;
        }
    }
    return -1;
}

bool params_set(params_t *p, param_id_t id, float value)
{
    const param_info_t *info = params_info(id);
    if (info == NULL || !isfinite(value)) {
        return false;
    }
    if (info->mav_type != TYPE_REAL32) {
        value = roundf(value);
    }
    if (value < info->min || value > info->max) {
        return false;
    }
    if (id == P_FS_ACTION && value == 1.0f) {
        return false; /* Rover's 1 is RTL: this firmware has no RTL, refuse rather than ignore */
    }
    p->v[id] = value;
    return true;
}

float params_ticks_per_m(const params_t *p)
{
    return p->v[P_WENC_CPR] / (2.0f * 3.14159265f * p->v[P_WENC_RADIUS]);
}
