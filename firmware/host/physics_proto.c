#include "physics_proto.h"

#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static bool parse_i64(const char **s, long long lo, long long hi, long long *out)
{
    const char *p = *s;
    if (*p != ' ') {
        return false;
    }
    p++;
    if (*p == '\0' || *p == ' ') {
        return false;
    }
    char *end = NULL;
    errno = 0;
    const long long v = strtoll(p, &end, 10);
    if (errno != 0 || end == p || (*end != ' ' && *end != '\0') || v < lo || v > hi) {
        return false;
    }
    *out = v;
    *s = end;
    return true;
}

bool phys_parse_sen(const char *line, phys_sen_t *out)
{
    char tmp[PHYS_LINE_MAX];
    size_t n = strlen(line);
    if (n >= sizeof(tmp)) {
        return false;
    }
    memcpy(tmp, line, n + 1);
    while (n > 0 && (tmp[n - 1] == '\n' || tmp[n - 1] == '\r')) {
        tmp[--n] = '\0';
    }
    if (strncmp(tmp, "SEN", 3) != 0) {
        return false;
    }
    const char *p = tmp + 3;
    long long t, ticks, hdg, rate = 0;
    if (!parse_i64(&p, 0, 4294967295LL, &t) || !parse_i64(&p, INT32_MIN, INT32_MAX, &ticks) ||
        !parse_i64(&p, 0, 35999, &hdg)) {
        return false;
    }
    bool has_gyro = true;
    if (strcmp(p, " x") == 0) {
        has_gyro = false;
        p += 2;
    } else if (!parse_i64(&p, -100000, 100000, &rate)) {
        return false;
    }
    if (*p != '\0') {
        return false;
    }
    out->t_ms = (uint32_t)t;
    out->encoder_ticks = (int32_t)ticks;
    out->heading_cdeg = (int32_t)hdg;
    out->has_gyro = has_gyro;
    out->yaw_rate_mrad_s = (int32_t)rate;
    return true;
}

size_t phys_format_act(char *buf, size_t cap, uint32_t t_ms, float steer_norm, float throttle_norm)
{
    const int n = snprintf(buf, cap, "ACT %lu %.4f %.4f\n", (unsigned long)t_ms,
                           (double)steer_norm, (double)throttle_norm);
    if (n < 0 || (size_t)n >= cap) {
        return 0;
    }
    return (size_t)n;
}

void phys_linebuf_init(phys_linebuf_t *lb)
{
    lb->len = 0;
    lb->overflow = false;
}

const char *phys_linebuf_push(phys_linebuf_t *lb, char c)
{
    if (c == '\n') {
        const bool bad = lb->overflow;
        lb->buf[lb->len] = '\0';
        lb->len = 0;
        lb->overflow = false;
        return bad ? NULL : lb->buf;
    }
    if (lb->len + 1 >= sizeof(lb->buf)) {
        lb->overflow = true;
        return NULL;
    }
    lb->buf[lb->len++] = c;
    return NULL;
}
