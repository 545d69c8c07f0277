/*
 * lqd-fw host build: the rover-base firmware as a Linux process.
 *   lqd-fw [--physics internal|HOST:PORT|unix:PATH] [--pty-link PATH] [--sysid N]
 *          [--no-gyro] [--param NAME=VALUE]...
 * Prints "PTY <path>" (the telemetry UART) on stdout as its first line, then runs until SIGINT or
 * SIGTERM. See README.md.
 */
#define _XOPEN_SOURCE 700

#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../src/fw.h"
#include "hal_host.h"

static volatile sig_atomic_t g_stop = 0;

static void on_signal(int sig)
{
    (void)sig;
    g_stop = 1;
}

static void usage(FILE *f)
{
    fprintf(f,
            "usage: lqd-fw [--physics internal|HOST:PORT|unix:PATH] [--pty-link PATH]\n"
            "              [--sysid N] [--no-gyro] [--param NAME=VALUE]...\n"
            "  --physics   where sensors come from and actuators go (default internal)\n"
            "  --pty-link  also create a symlink PATH to the pseudo-terminal\n"
            "  --sysid     MAVLink system id of the vehicle (default 1)\n"
            "  --no-gyro   internal physics without gyro: yaw rate from compass differences\n"
            "  --param     set a parameter at boot (repeatable), e.g. --param FS_GCS_TIMEOUT=3\n");
}

#define MAX_BOOT_PARAMS 32

int main(int argc, char **argv)
{
    host_hal_config_t cfg = {.physics = "internal", .pty_link = NULL, .internal_gyro = true};
    long sysid = 1;
    const char *boot_params[MAX_BOOT_PARAMS];
    int n_boot = 0;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const bool has_val = i + 1 < argc;
        if (strcmp(a, "--physics") == 0 && has_val) {
            cfg.physics = argv[++i];
        } else if (strcmp(a, "--pty-link") == 0 && has_val) {
            cfg.pty_link = argv[++i];
        } else if (strcmp(a, "--sysid") == 0 && has_val) {
            char *end = NULL;
            sysid = strtol(argv[++i], &end, 10);
            if (*end != '\0' || sysid < 1 || sysid > 254) {
                fprintf(stderr, "lqd-fw: --sysid must be 1..254\n");
                return 2;
            }
        } else if (strcmp(a, "--no-gyro") == 0) {
            cfg.internal_gyro = false;
        } else if (strcmp(a, "--param") == 0 && has_val) {
            if (n_boot >= MAX_BOOT_PARAMS) {
                fprintf(stderr, "lqd-fw: at most %d --param options\n", MAX_BOOT_PARAMS);
                return 2;
            }
            boot_params[n_boot++] = argv[++i];
        } else if (strcmp(a, "--help") == 0 || strcmp(a, "-h") == 0) {
            usage(stdout);
            return 0;
        } else {
            fprintf(stderr, "lqd-fw: unknown or incomplete option '%s'\n", a);
            usage(stderr);
            return 2;
        }
    }

    static fw_t fw;
    /* validate boot parameters before touching the system */
    params_t check;
    params_defaults(&check);
    for (int i = 0; i < n_boot; i++) {
        const char *eq = strchr(boot_params[i], '=');
        char name[17] = {0};
        if (eq == NULL || eq == boot_params[i] || (size_t)(eq - boot_params[i]) > 16) {
            fprintf(stderr, "lqd-fw: --param expects NAME=VALUE, got '%s'\n", boot_params[i]);
            return 2;
        }
        memcpy(name, boot_params[i], (size_t)(eq - boot_params[i]));
        char *end = NULL;
        const float v = strtof(eq + 1, &end);
        const int id = params_find(name);
        if (id < 0) {
            fprintf(stderr, "lqd-fw: unknown parameter '%s'\n", name);
            return 2;
        }
        if (*end != '\0' || end == eq + 1 || !params_set(&check, (param_id_t)id, v)) {
            const param_info_t *info = params_info((param_id_t)id);
            fprintf(stderr, "lqd-fw: %s must be a number in [%g, %g], got '%s'\n", name,
                    (double)info->min, (double)info->max, eq + 1);
            return 2;
        }
    }

    signal(SIGINT, on_signal);
    signal(SIGTERM, on_signal);
    signal(SIGPIPE, SIG_IGN);
    if (!host_hal_open(&cfg)) {
        host_hal_close();
        return 1;
    }
    fw_init(&fw, (uint8_t)sysid, 1);
    fw.params = check;
    printf("PTY %s\n", host_hal_pty_path());
    if (cfg.pty_link != NULL) {
        printf("LINK %s\n", cfg.pty_link);
    }
    fflush(stdout);
    fprintf(stderr, "lqd-fw: sysid %ld, physics %s\n", sysid, cfg.physics);

    uint32_t sent_control_ms = fw.last_control_ms;
    bool sent_any = false;
    while (!g_stop) {
        host_hal_wait(2);
        fw_poll(&fw);
        if (fw.control_started && (!sent_any || fw.last_control_ms != sent_control_ms)) {
            host_hal_send_actuators(fw.last_control_ms);
            sent_control_ms = fw.last_control_ms;
            sent_any = true;
        }
    }
    host_hal_close();
    return 0;
}
