/*
 * Line protocol between the host firmware and a physics engine (see README.md "Physics link").
 * ASCII, one message per line, fields separated by single spaces, '\n' terminated.
 *   firmware -> physics:  HELLO lqd-fw 1
 *                         ACT <t_ms> <steer_norm> <throttle_norm>
 *   physics  -> firmware: SEN <t_ms> <encoder_ticks> <heading_cdeg> <yaw_rate_mrad_s | x>
 */
#ifndef LQD_FW_PHYSICS_PROTO_H
#define LQD_FW_PHYSICS_PROTO_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define PHYS_PROTO_VERSION 1
#define PHYS_LINE_MAX 128

typedef struct {
    uint32_t t_ms;
    int32_t encoder_ticks;
    int32_t heading_cdeg; /* 0..35999, clockwise from north */
    bool has_gyro;
    int32_t yaw_rate_mrad_s; /* clockwise positive */
} phys_sen_t;

/* Parse one line (without or with the trailing newline). Returns false for anything malformed:
 * wrong keyword, missing or extra fields, out-of-range numbers. */
bool phys_parse_sen(const char *line, phys_sen_t *out);

/* Format an ACT line including the newline; returns its length, or 0 if it did not fit. */
size_t phys_format_act(char *buf, size_t cap, uint32_t t_ms, float steer_norm, float throttle_norm);

/* Accumulates bytes into lines; returns a completed line (NUL-terminated, no newline) or NULL.
 * Over-long lines are discarded whole. */
typedef struct {
    char buf[PHYS_LINE_MAX];
    size_t len;
    bool overflow;
} phys_linebuf_t;

void phys_linebuf_init(phys_linebuf_t *lb);
const char *phys_linebuf_push(phys_linebuf_t *lb, char c);

#endif
