#include <stdio.h>

#include "test_util.h"

int g_checks = 0;
int g_failures = 0;

int main(void)
{
    test_params();
    test_control();
    test_parser();
    test_vehicle();
    test_physics_proto();
    printf("unit tests: %d checks, %d failures\n", g_checks, g_failures);
    return g_failures == 0 ? 0 : 1;
}
