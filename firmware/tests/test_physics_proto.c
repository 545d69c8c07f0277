/* The physics line protocol (host/physics_proto.c) and the built-in physics. */
#include <string.h>

#include "physics_internal.h"
#include "physics_proto.h"
#include "test_util.h"

static void test_parse(void)
{
    phys_sen_t s;
    CHECK(phys_parse_sen("SEN 1234 -56 35999 -250", &s));
    CHECK(s.t_ms == 1234 && s.encoder_ticks == -56 && s.heading_cdeg == 35999);
    CHECK(s.has_gyro && s.yaw_rate_mrad_s == -250);
    CHECK(phys_parse_sen("SEN 0 0 0 x\n", &s) && !s.has_gyro);
    CHECK(phys_parse_sen("SEN 5 2147483647 100 0\r\n", &s) && s.encoder_ticks == 2147483647);
    static const char *bad[] = {
        "", "SEN", "SEN 1 2 3", "SEN 1 2 3 4 5", "SEN 1 2 36000 0", "SEN 1 2 -1 0",
        "SEN -1 2 3 4", "SEN 1 2 3 4x", "SEN 1  2 3 4", "SEN 1 2 3 y", "ACT 1 0 0",
        "sen 1 2 3 4", "SEN 1 2147483648 3 4", "SEN 1 2 3 100001", "SEN 1 2 3 4 ", "SEN1 2 3 4",
    };
    for (size_t i = 0; i < sizeof(bad) / sizeof(bad[0]); i++) {
        const bool ok = phys_parse_sen(bad[i], &s);
        CHECK(!ok);
        if (ok) {
            fprintf(stderr, "  accepted malformed line '%s'\n", bad[i]);
        }
    }
    char longline[300];
    memset(longline, '1', sizeof(longline) - 1);
    longline[sizeof(longline) - 1] = '\0';
    CHECK(!phys_parse_sen(longline, &s));
}

static void test_format_and_lines(void)
{
    char buf[64];
    const size_t n = phys_format_act(buf, sizeof(buf), 42, -0.25f, 1.0f);
    CHECK(n > 0 && strcmp(buf, "ACT 42 -0.2500 1.0000\n") == 0);
    CHECK(phys_format_act(buf, 8, 42, 0.0f, 0.0f) == 0);

    phys_linebuf_t lb;
    phys_linebuf_init(&lb);
    const char *text = "SEN 1 2 3 4\nSEN 5 6 7 x\n";
    int lines = 0;
    for (const char *c = text; *c; c++) {
        const char *line = phys_linebuf_push(&lb, *c);
        if (line != NULL) {
            lines++;
            phys_sen_t s;
            CHECK(phys_parse_sen(line, &s));
        }
    }
    CHECK(lines == 2);
    /* an over-long line is dropped whole, the next one is intact */
    for (int i = 0; i < 500; i++) {
        CHECK(phys_linebuf_push(&lb, 'A') == NULL);
    }
    CHECK(phys_linebuf_push(&lb, '\n') == NULL);
    const char *last = NULL;
    for (const char *c = "SEN 9 9 9 9\n"; *c; c++) {
        last = phys_linebuf_push(&lb, *c);
    }
    CHECK(last != NULL && strcmp(last, "SEN 9 9 9 9") == 0);
}

static void test_internal_physics(void)
{
    /* constant steering: steady yaw rate V/L tan(delta), speed -> throttle * 2 m/s */
    phys_internal_t p;
    phys_internal_init(&p, true);
    p.throttle_norm = 0.15;
    p.steer_norm = 0.5;
    for (int i = 0; i < 3000; i++) {
        phys_internal_step(&p, 0.001);
    }
    CHECK_NEAR(p.speed_m_s, 0.3, 0.3 * exp(-15.0) + 1e-9);
    const double rate = 0.3 / 0.335 * tan(8.0 * 3.14159265358979 / 180.0);
    CHECK_NEAR(p.yaw_rate_rad_s, rate, 1e-6);
    phys_sen_t s;
    phys_internal_sense(&p, 3000, &s);
    CHECK(s.has_gyro && s.yaw_rate_mrad_s == (int32_t)lround(rate * 1000.0));
    CHECK(s.heading_cdeg >= 0 && s.heading_cdeg < 36000);
    CHECK_NEAR(s.encoder_ticks, p.distance_m * PHYS_TICKS_PER_M, 1.0);
    /* positive steering turns clockwise: heading grows from 0 */
    CHECK(s.heading_cdeg > 0 && s.heading_cdeg < 18000);
}

void test_physics_proto(void)
{
    test_parse();
    test_format_and_lines();
    test_internal_physics();
}
