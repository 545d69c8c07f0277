#define _XOPEN_SOURCE 700
#define _DEFAULT_SOURCE

#include "hal_host.h"

#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <netdb.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "../src/fw.h"
#include "../src/hal.h"
#include "physics_internal.h"
#include "physics_proto.h"

#define PI_F 3.14159265358979f
#define RECONNECT_MS 500u
/* Bytes queued towards the pty client beyond this mean nobody is reading: drop them, as a UART
 * with no listener loses them, so a client that connects later sees fresh telemetry only. */
#define PTY_STALE_BYTES 3072 /* the line discipline buffers at most 4095 */
#define PTY_CHECK_MS 100u

static struct {
    int master;
    int slave; /* kept open so the pty stays raw and never hangs up between clients */
    char pty_path[128];
    const char *link;
    bool internal;
    phys_internal_t phys;
    uint32_t phys_ms;
    char host[256];
    char port[16];
    bool unix_sock;
    int sock;
    int pending; /* socket with a connect in progress */
    unsigned attempt;
    uint32_t next_connect_ms;
    uint32_t next_pty_check_ms;
    phys_linebuf_t lb;
    bool have_sen;
    uint32_t sen_rx_ms; /* local time of the last valid SEN */
    phys_sen_t sen;
    uint32_t bad_lines;
    uint16_t pwm[HAL_PWM_COUNT];
    struct timespec t0;
} H = {.master = -1, .slave = -1, .sock = -1, .pending = -1};

uint32_t hal_millis(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    const long long ms = (long long)(t.tv_sec - H.t0.tv_sec) * 1000LL +
                         (t.tv_nsec - H.t0.tv_nsec) / 1000000LL;
    return (uint32_t)ms;
}

size_t hal_uart_read(uint8_t *buf, size_t max)
{
    const ssize_t n = read(H.master, buf, max);
    return n > 0 ? (size_t)n : 0u; /* EAGAIN, or EIO while no client has the pty open */
}

size_t hal_uart_write(const uint8_t *buf, size_t len)
{
    const ssize_t n = write(H.master, buf, len);
    return n > 0 ? (size_t)n : 0u;
}

void hal_pwm_write(hal_pwm_channel_t channel, uint16_t pulse_us)
{
    if ((unsigned)channel < (unsigned)HAL_PWM_COUNT) {
        H.pwm[channel] = pulse_us;
    }
}

static bool sen_fresh(void)
{
    return H.have_sen && (hal_millis() - H.sen_rx_ms) <= EST_SENSOR_TIMEOUT_MS / 2u;
}

bool hal_encoder_read(int32_t *ticks)
{
    if (!sen_fresh()) {
        return false;
    }
    *ticks = H.sen.encoder_ticks;
    return true;
}

bool hal_compass_read(float *heading_rad)
{
    if (!sen_fresh()) {
        return false;
    }
    *heading_rad = (float)H.sen.heading_cdeg * (PI_F / 18000.0f);
    return true;
}

bool hal_gyro_read(float *yaw_rate_rad_s)
{
    if (!sen_fresh() || !H.sen.has_gyro) {
        return false;
    }
    *yaw_rate_rad_s = (float)H.sen.yaw_rate_mrad_s * 1e-3f;
    return true;
}

static bool open_pty(void)
{
    H.master = posix_openpt(O_RDWR | O_NOCTTY);
    if (H.master < 0 || grantpt(H.master) != 0 || unlockpt(H.master) != 0) {
        perror("lqd-fw: pseudo-terminal");
        return false;
    }
    const char *name = ptsname(H.master);
    if (name == NULL || strlen(name) >= sizeof(H.pty_path)) {
        perror("lqd-fw: ptsname");
        return false;
    }
    strcpy(H.pty_path, name);
    H.slave = open(H.pty_path, O_RDWR | O_NOCTTY);
    if (H.slave < 0) {
        perror("lqd-fw: open pty slave");
        return false;
    }
    struct termios tio;
    if (tcgetattr(H.slave, &tio) == 0) {
        cfmakeraw(&tio);
        cfsetispeed(&tio, B115200);
        cfsetospeed(&tio, B115200);
        tcsetattr(H.slave, TCSANOW, &tio);
    }
    fcntl(H.master, F_SETFL, fcntl(H.master, F_GETFL) | O_NONBLOCK);
    return true;
}

static bool parse_physics(const char *spec)
{
    if (strcmp(spec, "internal") == 0) {
        H.internal = true;
        return true;
    }
    if (strncmp(spec, "unix:", 5) == 0) {
        if (strlen(spec + 5) == 0 || strlen(spec + 5) >= sizeof(((struct sockaddr_un *)0)->sun_path)) {
            fprintf(stderr, "lqd-fw: --physics unix:PATH needs a path shorter than 108 bytes\n");
            return false;
        }
        H.unix_sock = true;
        snprintf(H.host, sizeof(H.host), "%s", spec + 5);
        return true;
    }
    const char *colon = strrchr(spec, ':');
    if (colon == NULL || colon == spec || (size_t)(colon - spec) >= sizeof(H.host) ||
        strlen(colon + 1) == 0 || strlen(colon + 1) >= sizeof(H.port)) {
        fprintf(stderr, "lqd-fw: --physics expects internal, HOST:PORT or unix:PATH, got '%s'\n", spec);
        return false;
    }
    char *end = NULL;
    const long port = strtol(colon + 1, &end, 10);
    if (*end != '\0' || port < 1 || port > 65535) {
        fprintf(stderr, "lqd-fw: --physics port must be 1..65535, got '%s'\n", colon + 1);
        return false;
    }
    memcpy(H.host, spec, (size_t)(colon - spec));
    H.host[colon - spec] = '\0';
    snprintf(H.port, sizeof(H.port), "%s", colon + 1);
    return true;
}

static void on_connected(int fd)
{
    H.sock = fd;
    phys_linebuf_init(&H.lb);
    char hello[32];
    const int n = snprintf(hello, sizeof(hello), "HELLO lqd-fw %d\n", PHYS_PROTO_VERSION);
    if (write(fd, hello, (size_t)n) != n) {
        close(fd);
        H.sock = -1;
        return;
    }
    fprintf(stderr, "lqd-fw: physics connected\n");
}

/* Start a non-blocking connect (never stalls the control loop); each retry uses the next
 * address getaddrinfo returned, so "localhost" reaches a server on either 127.0.0.1 or ::1. */
static void try_connect(void)
{
    const uint32_t now = hal_millis();
    if (H.pending >= 0 || (int32_t)(now - H.next_connect_ms) < 0) {
        return;
    }
    H.next_connect_ms = now + RECONNECT_MS;
    int fd = -1;
    int rc = -1;
    if (H.unix_sock) {
        struct sockaddr_un a;
        memset(&a, 0, sizeof(a));
        a.sun_family = AF_UNIX;
        memcpy(a.sun_path, H.host, strlen(H.host) + 1); /* length checked in parse_physics */
        fd = socket(AF_UNIX, SOCK_STREAM, 0);
        if (fd >= 0) {
            fcntl(fd, F_SETFL, fcntl(fd, F_GETFL) | O_NONBLOCK);
            rc = connect(fd, (struct sockaddr *)&a, sizeof(a));
        }
    } else {
        struct addrinfo hints, *res = NULL;
        memset(&hints, 0, sizeof(hints));
        hints.ai_socktype = SOCK_STREAM;
        if (getaddrinfo(H.host, H.port, &hints, &res) != 0) {
            return;
        }
        unsigned count = 0;
        for (struct addrinfo *ai = res; ai != NULL; ai = ai->ai_next) {
            count++;
        }
        struct addrinfo *ai = res;
        for (unsigned k = H.attempt++ % count; k > 0; k--) {
            ai = ai->ai_next;
        }
        fd = socket(ai->ai_family, ai->ai_socktype, ai->ai_protocol);
        if (fd >= 0) {
            fcntl(fd, F_SETFL, fcntl(fd, F_GETFL) | O_NONBLOCK);
            rc = connect(fd, ai->ai_addr, ai->ai_addrlen);
        }
        freeaddrinfo(res);
    }
    if (fd < 0) {
        return;
    }
    if (rc == 0) {
        on_connected(fd);
    } else if (errno == EINPROGRESS || errno == EAGAIN) {
        H.pending = fd;
    } else {
        close(fd);
    }
}

static void finish_connect(void)
{
    int err = 0;
    socklen_t len = sizeof(err);
    const int fd = H.pending;
    H.pending = -1;
    if (getsockopt(fd, SOL_SOCKET, SO_ERROR, &err, &len) == 0 && err == 0) {
        on_connected(fd);
    } else {
        close(fd);
    }
}

static void drop_socket(void)
{
    if (H.sock >= 0) {
        close(H.sock);
        H.sock = -1;
        fprintf(stderr, "lqd-fw: physics disconnected, retrying\n");
    }
}

static void read_socket(void)
{
    char buf[512];
    for (;;) {
        const ssize_t n = read(H.sock, buf, sizeof(buf));
        if (n == 0 || (n < 0 && errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR)) {
            drop_socket();
            return;
        }
        if (n < 0) {
            return;
        }
        for (ssize_t i = 0; i < n; i++) {
            const char *line = phys_linebuf_push(&H.lb, buf[i]);
            if (line == NULL) {
                continue;
            }
            phys_sen_t s;
            if (phys_parse_sen(line, &s)) {
                H.sen = s;
                H.have_sen = true;
                H.sen_rx_ms = hal_millis();
            } else if (H.bad_lines++ < 5) {
                fprintf(stderr, "lqd-fw: ignoring malformed physics line '%.60s'\n", line);
            }
        }
    }
}

bool host_hal_open(const host_hal_config_t *cfg)
{
    clock_gettime(CLOCK_MONOTONIC, &H.t0);
    for (int i = 0; i < HAL_PWM_COUNT; i++) {
        H.pwm[i] = FW_PWM_TRIM_US;
    }
    if (!parse_physics(cfg->physics) || !open_pty()) {
        return false;
    }
    if (cfg->pty_link != NULL) {
        unlink(cfg->pty_link); /* a stale link from an earlier run */
        if (symlink(H.pty_path, cfg->pty_link) != 0) {
            perror("lqd-fw: --pty-link");
            return false;
        }
        H.link = cfg->pty_link;
    }
    if (H.internal) {
        phys_internal_init(&H.phys, cfg->internal_gyro);
        H.phys_ms = hal_millis();
        phys_internal_sense(&H.phys, H.phys_ms, &H.sen);
        H.have_sen = true;
        H.sen_rx_ms = H.phys_ms;
    }
    return true;
}

const char *host_hal_pty_path(void) { return H.pty_path; }

static void drop_unread_pty_output(void)
{
    const uint32_t now = hal_millis();
    if ((int32_t)(now - H.next_pty_check_ms) < 0) {
        return;
    }
    H.next_pty_check_ms = now + PTY_CHECK_MS;
    int queued = 0;
    if (ioctl(H.slave, FIONREAD, &queued) == 0 && queued > PTY_STALE_BYTES) {
        tcflush(H.slave, TCIFLUSH);
    }
}

void host_hal_wait(int timeout_ms)
{
    drop_unread_pty_output();
    if (!H.internal && H.sock < 0) {
        try_connect();
    }
    struct pollfd fds[3];
    nfds_t nfds = 0;
    fds[nfds].fd = H.master;
    fds[nfds].events = POLLIN;
    nfds++;
    const nfds_t sock_i = nfds;
    if (H.sock >= 0) {
        fds[nfds].fd = H.sock;
        fds[nfds].events = POLLIN;
        nfds++;
    }
    const nfds_t pend_i = nfds;
    if (H.pending >= 0) {
        fds[nfds].fd = H.pending;
        fds[nfds].events = POLLOUT;
        nfds++;
    }
    if (poll(fds, nfds, timeout_ms) > 0) {
        if (H.sock >= 0 && sock_i < nfds && fds[sock_i].fd == H.sock &&
            (fds[sock_i].revents & (POLLIN | POLLHUP | POLLERR))) {
            read_socket();
        }
        if (H.pending >= 0 && pend_i < nfds && fds[pend_i].fd == H.pending &&
            (fds[pend_i].revents & (POLLOUT | POLLHUP | POLLERR))) {
            finish_connect();
        }
    }
    if (H.internal) {
        const uint32_t now = hal_millis();
        const uint32_t dt_ms = now - H.phys_ms;
        if (dt_ms > 0u) {
            H.phys.steer_norm = fw_pwm_to_norm(H.pwm[HAL_PWM_STEERING]);
            H.phys.throttle_norm = fw_pwm_to_norm(H.pwm[HAL_PWM_THROTTLE]);
            phys_internal_step(&H.phys, (double)dt_ms * 1e-3);
            H.phys_ms = now;
            phys_internal_sense(&H.phys, now, &H.sen);
            H.sen_rx_ms = now;
        }
    }
}

void host_hal_send_actuators(uint32_t t_ms)
{
    if (H.sock < 0) {
        return;
    }
    char line[PHYS_LINE_MAX];
    const size_t n = phys_format_act(line, sizeof(line), t_ms, fw_pwm_to_norm(H.pwm[HAL_PWM_STEERING]),
                                     fw_pwm_to_norm(H.pwm[HAL_PWM_THROTTLE]));
    if (n > 0 && write(H.sock, line, n) < 0 && errno != EAGAIN) {
        drop_socket();
    }
}

void host_hal_close(void)
{
    if (H.link != NULL) {
        unlink(H.link);
        H.link = NULL;
    }
    if (H.sock >= 0) {
        close(H.sock);
    }
    if (H.pending >= 0) {
        close(H.pending);
    }
    if (H.slave >= 0) {
        close(H.slave);
    }
    if (H.master >= 0) {
        close(H.master);
    }
}
