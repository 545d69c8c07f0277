/*
 * MAVLink 2 endpoint: parses received bytes, handles what the companion runtime sends, and
 * schedules the telemetry streams. Message handling follows ArduPilot Rover (GCS_MAVLink_Rover).
 */
#ifndef LQD_FW_GCS_H
#define LQD_FW_GCS_H

#include <stdbool.h>
#include <stdint.h>

#include "mavlink_dialect.h"

struct fw;

typedef enum {
    STREAM_HEARTBEAT,
    STREAM_SYS_STATUS,
    STREAM_ATTITUDE,
    STREAM_VFR_HUD,
    STREAM_WHEEL_DISTANCE,
    STREAM_SERVO_OUTPUT_RAW,
    STREAM_LOCAL_POSITION_NED,
    STREAM_SYSTEM_TIME,
    STREAM_COUNT
} gcs_stream_t;

typedef struct {
    uint8_t sysid;
    uint8_t compid;
    mavlink_message_t rx_msg;
    mavlink_status_t rx_status;
    uint32_t rx_ok;       /* frames with a good CRC */
    uint32_t rx_bad_crc;  /* frames rejected for CRC (or signature) */
    uint32_t tx_dropped;  /* bytes the UART did not accept */
    uint32_t interval_ms[STREAM_COUNT]; /* 0 = stream off */
    uint32_t next_ms[STREAM_COUNT];
    int param_list_next; /* index of the next PARAM_VALUE of a PARAM_REQUEST_LIST, -1 idle */
} gcs_t;

void gcs_init(gcs_t *g, uint8_t sysid, uint8_t compid, uint32_t now_ms);

/* Parse one byte; a complete frame is handled at once. */
void gcs_rx_byte(struct fw *fw, uint8_t c, uint32_t now_ms);

/* Handle one decoded message (also the fuzz target's entry point for valid frames). */
void gcs_handle_message(struct fw *fw, const mavlink_message_t *msg, uint32_t now_ms);

/* Send due streams, pending STATUSTEXTs and parameter-list entries. */
void gcs_update(struct fw *fw, uint32_t now_ms);

/* Default interval of a stream in ms (0 = off by default). */
uint32_t gcs_default_interval_ms(gcs_stream_t s);

#endif
