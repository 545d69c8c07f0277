/* Host HAL: the telemetry UART is a pseudo-terminal, sensors and actuators go to a physics engine
 * (built-in or over a socket speaking physics_proto.h). Used only by host/main.c. */
#ifndef LQD_FW_HAL_HOST_H
#define LQD_FW_HAL_HOST_H

#include <stdbool.h>
#include <stdint.h>

typedef struct {
    const char *physics;  /* "internal", "HOST:PORT" or "unix:PATH" */
    const char *pty_link; /* symlink to create to the pty slave, or NULL */
    bool internal_gyro;   /* internal physics provides a gyro */
} host_hal_config_t;

/* Open the pty (and the link), set up the physics. Returns false with a message on stderr. */
bool host_hal_open(const host_hal_config_t *cfg);
const char *host_hal_pty_path(void);

/* Wait up to timeout_ms for UART or physics input, read physics lines, step internal physics. */
void host_hal_wait(int timeout_ms);

/* Send the current actuator values to the physics (after each control step). */
void host_hal_send_actuators(uint32_t t_ms);

void host_hal_close(void);

#endif
