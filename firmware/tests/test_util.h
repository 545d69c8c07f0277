/* Minimal test harness: CHECK macros count checks and failures; main() in test_main.c. */
#ifndef LQD_FW_TEST_UTIL_H
#define LQD_FW_TEST_UTIL_H

#include <math.h>
#include <stdio.h>

extern int g_checks;
extern int g_failures;

#define CHECK(cond)                                                                    \
    do {                                                                               \
        g_checks++;                                                                    \
        if (!(cond)) {                                                                 \
            g_failures++;                                                              \
            fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond);   \
        }                                                                              \
    } while (0)

#define CHECK_NEAR(a, b, tol)                                                          \
    do {                                                                               \
        const double a_ = (double)(a), b_ = (double)(b), t_ = (double)(tol);           \
        g_checks++;                                                                    \
        if (!(fabs(a_ - b_) <= t_)) {                                                  \
            g_failures++;                                                              \
            fprintf(stderr, "%s:%d: CHECK_NEAR failed: %s = %.6g, %s = %.6g, tol %.3g\n", \
                    __FILE__, __LINE__, #a, a_, #b, b_, t_);                           \
        }                                                                              \
    } while (0)

/* xorshift64*: the only random source of the tests, always seeded explicitly. */
typedef struct {
    unsigned long long s;
} test_rng_t;

static inline unsigned long long rng_next(test_rng_t *r)
{
    r->s ^= r->s >> 12;
    r->s ^= r->s << 25;
    r->s ^= r->s >> 27;
    return r->s * 2685821657736338717ULL;
}

static inline unsigned rng_below(test_rng_t *r, unsigned n) { return (unsigned)(rng_next(r) % n); }

void test_params(void);
void test_control(void);
void test_parser(void);
void test_vehicle(void);
void test_physics_proto(void);

#endif
