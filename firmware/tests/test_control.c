/* Steering-rate and speed controllers: their laws, limits, and the closed loop on the built-in
 * physics (the figures printed are the firmware's tracking at docking speed). */
#include "control.h"
#include "estimator.h"
#include "physics_internal.h"
#include "test_util.h"

#define DEG2RAD 0.017453292519943295

static void test_steer_law(void)
{
    params_t p;
    params_defaults(&p);
    params_set(&p, P_ATC_STR_RAT_P, 0.0f);
    params_set(&p, P_ATC_STR_RAT_I, 0.0f);
    params_set(&p, P_ATC_STR_ACC_MAX, 0.0f);
    steer_ctrl_t c;
    steer_ctrl_reset(&c);
    /* pure feed-forward: out = FF * rate */
    CHECK_NEAR(steer_ctrl_update(&c, &p, 0.1f, 0.0f, 0.3f, 0.02f), 0.3, 1e-6);
    CHECK_NEAR(steer_ctrl_update(&c, &p, -0.2f, 0.0f, 0.3f, 0.02f), -0.6, 1e-6);
    /* saturation */
    CHECK_NEAR(steer_ctrl_update(&c, &p, 1.5f, 0.0f, 0.3f, 0.02f), 1.0, 1e-6);
    /* reversing flips the steering direction */
    CHECK_NEAR(steer_ctrl_update(&c, &p, 0.1f, 0.0f, -0.3f, 0.02f), -0.3, 1e-6);
    /* rate limit ATC_STR_RAT_MAX (deg/s) */
    params_set(&p, P_ATC_STR_RAT_MAX, 5.0f);
    CHECK_NEAR(steer_ctrl_update(&c, &p, 1.0f, 0.0f, 0.3f, 0.02f), 3.0 * 5.0 * DEG2RAD, 1e-5);
    /* acceleration limit: from the measured rate, at most ACC_MAX * dt per step */
    params_set(&p, P_ATC_STR_RAT_MAX, 0.0f);
    params_set(&p, P_ATC_STR_ACC_MAX, 10.0f);
    steer_ctrl_reset(&c);
    CHECK_NEAR(steer_ctrl_update(&c, &p, 0.3f, 0.0f, 0.3f, 0.1f), 3.0 * 1.0 * DEG2RAD, 1e-5);
    CHECK_NEAR(c.desired_rad_s, 1.0 * DEG2RAD, 1e-6);
    /* non-finite input: neutral, controller reset */
    CHECK(steer_ctrl_update(&c, &p, NAN, 0.0f, 0.3f, 0.02f) == 0.0f && !c.active);
}

static void test_steer_integrator(void)
{
    params_t p;
    params_defaults(&p);
    params_set(&p, P_ATC_STR_RAT_FF, 0.0f);
    params_set(&p, P_ATC_STR_RAT_P, 0.0f);
    params_set(&p, P_ATC_STR_RAT_I, 1.0f);
    params_set(&p, P_ATC_STR_ACC_MAX, 0.0f);
    steer_ctrl_t c;
    steer_ctrl_reset(&c);
    /* stationary: a turn rate cannot be reached, the integrator must not wind up */
    for (int i = 0; i < 100; i++) {
        steer_ctrl_update(&c, &p, 0.2f, 0.0f, 0.0f, 0.02f);
    }
    CHECK(c.pid.integrator == 0.0f);
    /* moving: integrates error * I * dt, limited by IMAX */
    for (int i = 0; i < 10; i++) {
        steer_ctrl_update(&c, &p, 0.2f, 0.0f, 0.3f, 0.02f);
    }
    CHECK_NEAR(c.pid.integrator, 10 * 0.2 * 0.02, 1e-5);
    params_set(&p, P_ATC_STR_RAT_IMAX, 0.05f);
    for (int i = 0; i < 100; i++) {
        steer_ctrl_update(&c, &p, 0.2f, 0.0f, 0.3f, 0.02f);
    }
    CHECK_NEAR(c.pid.integrator, 0.05, 1e-6);
}

static void test_speed_law(void)
{
    params_t p;
    params_defaults(&p);
    params_set(&p, P_ATC_SPEED_P, 0.0f);
    params_set(&p, P_ATC_SPEED_I, 0.0f);
    params_set(&p, P_ATC_ACCEL_MAX, 0.0f);
    speed_ctrl_t c;
    speed_ctrl_reset(&c);
    /* feed-forward: v / CRUISE_SPEED * CRUISE_THROTTLE / 100 */
    CHECK_NEAR(speed_ctrl_update(&c, &p, 0.3f, 0.3f, 0.02f), 0.15, 1e-6);
    CHECK_NEAR(speed_ctrl_update(&c, &p, -0.5f, -0.5f, 0.02f), -0.25, 1e-6);
    CHECK_NEAR(speed_ctrl_update(&c, &p, 5.0f, 0.0f, 0.02f), 1.0, 1e-6);
    /* stopped and asked to stay stopped: exactly zero */
    CHECK(speed_ctrl_update(&c, &p, 0.0f, 0.0f, 0.02f) == 0.0f);
    /* acceleration limit */
    params_set(&p, P_ATC_ACCEL_MAX, 1.0f);
    speed_ctrl_reset(&c);
    CHECK_NEAR(speed_ctrl_update(&c, &p, 1.0f, 0.0f, 0.1f), 0.1 * 0.5, 1e-6);
    CHECK(speed_ctrl_update(&c, &p, INFINITY, 0.0f, 0.1f) == 0.0f);
}

/* Closed loop: firmware controllers + estimator on the built-in physics, sensors quantised as the
 * physics protocol carries them. Returns the mean turn rate and speed over the last 2 s. */
static void closed_loop(float rate_cmd, float speed_cmd, bool gyro, double *rate_mean,
                        double *speed_mean, double *rate_lag_s)
{
    params_t p;
    params_defaults(&p);
    estimator_t e;
    est_init(&e);
    steer_ctrl_t sc;
    speed_ctrl_t vc;
    steer_ctrl_reset(&sc);
    speed_ctrl_reset(&vc);
    phys_internal_t ph;
    phys_internal_init(&ph, gyro);
    const int steps = 400; /* 8 s at 50 Hz */
    double rate_sum = 0.0, speed_sum = 0.0;
    int n = 0;
    *rate_lag_s = -1.0;
    for (int k = 0; k < steps; k++) {
        const uint32_t t_ms = (uint32_t)k * 20u;
        phys_sen_t s;
        phys_internal_sense(&ph, t_ms, &s);
        sensor_sample_t smp = {.encoder_ok = true,
                               .encoder_ticks = s.encoder_ticks,
                               .compass_ok = true,
                               .heading_rad = (float)(s.heading_cdeg * 3.14159265358979 / 18000.0),
                               .gyro_ok = s.has_gyro,
                               .gyro_rad_s = (float)s.yaw_rate_mrad_s * 1e-3f};
        est_update(&e, &p, &smp, t_ms);
        const bool turning = k >= 150; /* straight 3 s to reach speed, then the turn command */
        ph.steer_norm = steer_ctrl_update(&sc, &p, turning ? rate_cmd : 0.0f, e.yaw_rate_rad_s,
                                          e.speed_m_s, 0.02f);
        ph.throttle_norm = speed_ctrl_update(&vc, &p, speed_cmd, e.speed_m_s, 0.02f);
        for (int i = 0; i < 20; i++) {
            phys_internal_step(&ph, 0.001);
        }
        if (turning && *rate_lag_s < 0.0 && ph.yaw_rate_rad_s >= 0.9 * rate_cmd) {
            *rate_lag_s = (k - 150 + 1) * 0.02;
        }
        if (k >= steps - 100) {
            rate_sum += ph.yaw_rate_rad_s;
            speed_sum += ph.speed_m_s;
            n++;
        }
    }
    *rate_mean = rate_sum / n;
    *speed_mean = speed_sum / n;
}

static void test_closed_loop(void)
{
    static const float speeds[] = {0.2f, 0.3f, 0.5f};
    for (int g = 0; g < 2; g++) {
        for (size_t i = 0; i < sizeof(speeds) / sizeof(speeds[0]); i++) {
            const float v = speeds[i];
            /* 70 % of the largest turn rate the steering can give at this speed */
            const float rate = (float)(0.7 * v / PHYS_WHEELBASE_M * tan(16.0 * DEG2RAD));
            double r, s, lag;
            closed_loop(rate, v, g == 0, &r, &s, &lag);
            printf("  closed loop (%s): V %.2f m/s -> %.3f, turn rate %.3f rad/s -> %.3f "
                   "(%.0f %%), 90 %% rise %.2f s\n",
                   g == 0 ? "gyro" : "compass differences", (double)v, s, (double)rate, r,
                   100.0 * r / rate, lag);
            CHECK_NEAR(s, v, 0.03 * v);
            CHECK_NEAR(r, rate, (g == 0 ? 0.05 : 0.10) * rate);
            CHECK(lag > 0.0 && lag < 2.5);
        }
    }
}

void test_control(void)
{
    test_steer_law();
    test_steer_integrator();
    test_speed_law();
    test_closed_loop();
}
