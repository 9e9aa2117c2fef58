/* The flight computer as a host process on the CAN link: the runtime (core/nc_fc.c) and its codec
 * (core/nc_can.c) behind a TCP socket that carries python-can's `serial` framing, the byte stream the
 * Cortex-M4F firmware speaks on its UART:
 *
 *   0xAA, timestamp u32 LE (ms), DLC u8, arbitration id u32 LE (python-can's flag bits included), DLC data
 *   bytes, 0xBB
 *
 * The ground side opens can.Bus(interface="serial", channel="socket://127.0.0.1:PORT").
 *
 *   nc_fc_link --port N [--bind 127.0.0.1] [--stats-file PATH]
 *
 * One ground connection at a time (a second one is accepted and closed at once; a new one after a
 * disconnect is served). The runtime steps at the control rate whether or not a ground station is connected:
 * a complete state (nc_can_rx.states_completed advancing) triggers the step at once and FC_COMMAND, FC_STATUS
 * go back; without a state for 1.5 control periods the process steps on its own CLOCK_MONOTONIC timer, then
 * every period, so stale input reaches the runtime's failsafe and commands keep flowing. A state that
 * arrives within half a period of the last step (late, after a timer step stood in for it, or a burst) is
 * taken as the runtime's input but does not step again: one step per period either way; the timer then
 * locks to that state's phase. SIGTERM / SIGINT: exit 0, the statistics as JSON on stdout and, atomically,
 * in --stats-file.
 */
#define _POSIX_C_SOURCE 200809L

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "nc_can.h"
#include "nc_fc.h"
#include "nc_link.h"
#include "netcatch_params.h"

#define NC_LINK_TX_CAPACITY 4096

/* The control period from the generated parameter header, in nanoseconds. */
#define NC_LINK_PERIOD_NS ((int64_t)(NC_FIRMWARE_CONTROL_PERIOD_S * 1e9 + 0.5))

static volatile sig_atomic_t nc_stop;

static void nc_on_signal(int sig)
{
    (void)sig;
    nc_stop = 1;
}

static int64_t nc_now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

typedef struct {
    nc_fc fc;
    nc_can_rx rx;
    nc_link_parser parser;
    int listen_fd, conn_fd;
    uint8_t tx[NC_LINK_TX_CAPACITY];
    size_t tx_len;
    uint8_t command_counter, status_counter;
    int64_t start_ns, last_step_ns, deadline_ns;
    uint64_t steps, steps_input, steps_timer, states_absorbed;
    uint64_t connections, connections_refused, disconnects, tx_frames, tx_dropped;
} nc_link;

static void nc_close_conn(nc_link *l)
{
    if (l->conn_fd >= 0) {
        close(l->conn_fd);
        l->conn_fd = -1;
        l->disconnects++;
    }
    l->tx_len = 0;
}

static void nc_flush(nc_link *l)
{
    while (l->conn_fd >= 0 && l->tx_len > 0) {
        ssize_t n = send(l->conn_fd, l->tx, l->tx_len, MSG_NOSIGNAL);
        if (n > 0) {
            memmove(l->tx, l->tx + n, l->tx_len - (size_t)n);
            l->tx_len -= (size_t)n;
        } else if (n < 0 && errno == EINTR) {
            continue;
        } else if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK)) {
            return; /* the rest goes when the socket drains (POLLOUT) */
        } else {
            nc_close_conn(l);
        }
    }
}

/* Queues one frame in the serial framing; a frame that does not fit whole is dropped (never half of one). */
static void nc_queue(nc_link *l, const nc_can_frame *f, int64_t now)
{
    if (l->conn_fd < 0) return;
    uint8_t b[NC_LINK_MAX_FRAME];
    uint32_t ms = (uint32_t)((uint64_t)((now - l->start_ns) / 1000000) & 0xFFFFFFFFu);
    size_t size = nc_link_encode(f, ms, b);
    if (l->tx_len + size > sizeof l->tx) {
        l->tx_dropped++;
        return;
    }
    memcpy(l->tx + l->tx_len, b, size);
    l->tx_len += size;
    l->tx_frames++;
}

/* One control period: step the runtime and send FC_COMMAND then FC_STATUS. */
static void nc_step(nc_link *l, int64_t now)
{
    nc_fc_output out = nc_fc_step(&l->fc);
    l->steps++;
    nc_can_frame f;
    nc_can_command_frame(&out, l->command_counter++, &f);
    nc_queue(l, &f, now);
    nc_can_status_frame(&l->fc, &l->rx, (uint16_t)(l->fc.period & 0xFFFFu), l->status_counter++, &f);
    nc_queue(l, &f, now);
    nc_flush(l);
    l->last_step_ns = now;
}

static void nc_on_state(nc_link *l)
{
    int64_t now = nc_now_ns();
    if (now - l->last_step_ns >= NC_LINK_PERIOD_NS / 2) {
        nc_step(l, now);
        l->steps_input++;
    } else {
        l->states_absorbed++; /* already the runtime's input; the step it would trigger was just taken */
    }
    l->deadline_ns = now + NC_LINK_PERIOD_NS + NC_LINK_PERIOD_NS / 2;
}

static void nc_on_timer(nc_link *l, int64_t now)
{
    nc_step(l, now);
    l->steps_timer++;
    l->deadline_ns += NC_LINK_PERIOD_NS;
    if (l->deadline_ns <= now) l->deadline_ns = now + NC_LINK_PERIOD_NS; /* fell behind: no catch-up bursts */
}

/* Reads everything the socket holds and acts on each frame in stream order. */
static void nc_receive(nc_link *l)
{
    uint8_t chunk[512];
    while (l->conn_fd >= 0) {
        ssize_t n = recv(l->conn_fd, chunk, sizeof chunk, 0);
        if (n == 0) {
            nc_close_conn(l);
            return;
        }
        if (n < 0) {
            if (errno == EINTR) continue;
            if (errno != EAGAIN && errno != EWOULDBLOCK) nc_close_conn(l);
            return;
        }
        for (ssize_t i = 0; i < n; i++) {
            nc_can_frame f;
            if (!nc_link_parser_push(&l->parser, chunk[i], &f)) continue;
            nc_can_rx_stir(&l->rx, (uint32_t)nc_now_ns()); /* arrival times: what makes the next arm token new */
            uint32_t before = l->rx.states_completed;
            nc_can_receive(&l->rx, &l->fc, &f);
            if (l->rx.states_completed != before) nc_on_state(l);
        }
    }
}

static int nc_set_nonblocking(int fd)
{
    int flags = fcntl(fd, F_GETFL, 0);
    return flags < 0 ? -1 : fcntl(fd, F_SETFL, flags | O_NONBLOCK);
}

static void nc_accept(nc_link *l)
{
    for (;;) {
        int fd = accept(l->listen_fd, NULL, NULL);
        if (fd < 0) return; /* EAGAIN, or a connection that went away before it was accepted */
        if (l->conn_fd >= 0) {
            close(fd); /* one ground station at a time */
            l->connections_refused++;
            continue;
        }
        int one = 1;
        if (nc_set_nonblocking(fd) != 0 || setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one) != 0) {
            close(fd);
            continue;
        }
        l->conn_fd = fd;
        l->connections++;
        /* A new byte stream: no half frame, half state, counter history or arm token carries over (the counts
         * do); a request recorded on an earlier connection cannot act on this one. */
        l->parser.len = 0;
        nc_can_rx_new_link(&l->rx);
        l->tx_len = 0;
    }
}

static const char *nc_mode_name(nc_fc_mode mode)
{
    switch (mode) {
    case NC_FC_DISARMED: return "disarmed";
    case NC_FC_ACTIVE: return "active";
    case NC_FC_FAILSAFE_LAND: return "failsafe_land";
    case NC_FC_MOTORS_OFF: return "motors_off";
    case NC_FC_KILLED: return "killed";
    }
    return "unknown";
}

static int nc_stats_json(const nc_link *l, char *buf, size_t size)
{
    const nc_can_rx *rx = &l->rx;
    const nc_fc *fc = &l->fc;
    return snprintf(
        buf, size,
        "{\n"
        "  \"frames_received\": %llu,\n  \"framing_errors\": %llu,\n  \"bytes_skipped\": %llu,\n"
        "  \"rx\": {\"received\": %lu, \"bad_checksum\": %lu, \"duplicate_counter\": %lu, \"stale_counter\": %lu, "
        "\"bad_token\": %lu, \"unknown_id\": %lu, \"bad_length\": %lu, \"resyncs\": %lu, \"states_completed\": %lu, "
        "\"dropped\": %lu, \"arm_token\": %u},\n"
        "  \"steps\": %llu,\n  \"steps_input\": %llu,\n  \"steps_timer\": %llu,\n  \"states_absorbed\": %llu,\n"
        "  \"tx_frames\": %llu,\n  \"tx_dropped\": %llu,\n"
        "  \"connections\": %llu,\n  \"connections_refused\": %llu,\n  \"disconnects\": %llu,\n"
        "  \"period\": %lu,\n  \"mode\": %d,\n  \"mode_name\": \"%s\",\n  \"faults\": %lu,\n"
        "  \"selftest_ok\": %d,\n  \"selftest_worst\": %lu,\n  \"variant\": \"%s\",\n  \"fingerprint\": \"%s\",\n"
        "  \"control_period_s\": %.9g\n"
        "}\n",
        (unsigned long long)l->parser.frames, (unsigned long long)l->parser.framing_errors,
        (unsigned long long)l->parser.bytes_skipped, (unsigned long)rx->received, (unsigned long)rx->bad_checksum,
        (unsigned long)rx->duplicate_counter, (unsigned long)rx->stale_counter, (unsigned long)rx->bad_token,
        (unsigned long)rx->unknown_id, (unsigned long)rx->bad_length, (unsigned long)rx->resyncs,
        (unsigned long)rx->states_completed, (unsigned long)nc_can_dropped(rx), (unsigned)rx->arm_token,
        (unsigned long long)l->steps,
        (unsigned long long)l->steps_input, (unsigned long long)l->steps_timer,
        (unsigned long long)l->states_absorbed, (unsigned long long)l->tx_frames,
        (unsigned long long)l->tx_dropped, (unsigned long long)l->connections,
        (unsigned long long)l->connections_refused, (unsigned long long)l->disconnects, (unsigned long)fc->period,
        (int)fc->mode, nc_mode_name(fc->mode), (unsigned long)fc->faults, (int)fc->selftest_ok,
        (unsigned long)fc->selftest_worst, nc_policy_variant(), nc_policy_fingerprint(),
        NC_FIRMWARE_CONTROL_PERIOD_S);
}

/* temp file + rename: a reader sees the old file or the complete new one. */
static int nc_write_atomic(const char *path, const char *text)
{
    char tmp[4096];
    if (snprintf(tmp, sizeof tmp, "%s.tmp.%ld", path, (long)getpid()) >= (int)sizeof tmp) return -1;
    FILE *f = fopen(tmp, "w");
    if (!f) return -1;
    int ok = fputs(text, f) >= 0;
    ok &= fflush(f) == 0;
    ok &= fsync(fileno(f)) == 0;
    ok &= fclose(f) == 0;
    if (!ok || rename(tmp, path) != 0) {
        remove(tmp);
        return -1;
    }
    return 0;
}

static void nc_usage(FILE *out, const char *argv0)
{
    fprintf(out,
            "usage: %s --port N [--bind ADDR] [--stats-file PATH]\n"
            "  The flight-computer runtime on the CAN link: python-can `serial` framing over TCP\n"
            "  (ground side: can.Bus(interface=\"serial\", channel=\"socket://ADDR:N\")).\n"
            "  --port N          TCP port to listen on (0: any free port; the port is printed on stderr)\n"
            "  --bind ADDR       IPv4 address to listen on (default 127.0.0.1)\n"
            "  --stats-file PATH on SIGTERM/SIGINT, write the statistics (JSON) here atomically\n",
            argv0);
}

static nc_link nc_the_link; /* static: no large object on the stack */

int main(int argc, char **argv)
{
    const char *bind_addr = "127.0.0.1", *stats_path = NULL;
    long port = -1;
    for (int i = 1; i < argc; i++) {
        if (strcmp(argv[i], "--help") == 0 || strcmp(argv[i], "-h") == 0) {
            nc_usage(stdout, argv[0]);
            return 0;
        }
        if (i + 1 < argc && strcmp(argv[i], "--port") == 0) {
            char *end;
            port = strtol(argv[++i], &end, 10);
            if (*end || end == argv[i] || port < 0 || port > 65535) port = -2;
        } else if (i + 1 < argc && strcmp(argv[i], "--bind") == 0) {
            bind_addr = argv[++i];
        } else if (i + 1 < argc && strcmp(argv[i], "--stats-file") == 0) {
            stats_path = argv[++i];
        } else {
            fprintf(stderr, "nc_fc_link: unknown or incomplete argument '%s'\n", argv[i]);
            nc_usage(stderr, argv[0]);
            return 2;
        }
    }
    if (port < 0) {
        fprintf(stderr, "nc_fc_link: --port N (0..65535) is required\n");
        nc_usage(stderr, argv[0]);
        return 2;
    }

    nc_link *l = &nc_the_link;
    l->listen_fd = l->conn_fd = -1;
    nc_fc_init(&l->fc);
    /* The arm token's seed: the wall clock and the pid differ between boots (the token need not be secret). */
    struct timespec wall;
    clock_gettime(CLOCK_REALTIME, &wall);
    nc_can_rx_init(&l->rx, (uint32_t)wall.tv_nsec ^ (uint32_t)wall.tv_sec * 0x9E3779B9u ^ (uint32_t)getpid() << 16);
    fprintf(stderr, "nc_fc_link: selftest %s worst %lu variant %s fingerprint %s%s\n",
            l->fc.selftest_ok ? "ok" : "FAILED", (unsigned long)l->fc.selftest_worst, nc_policy_variant(),
            nc_policy_fingerprint(), l->fc.selftest_ok ? "" : " (faults set; the runtime refuses to arm)");

    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = nc_on_signal;
    sigemptyset(&sa.sa_mask);
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);

    struct sockaddr_in addr;
    memset(&addr, 0, sizeof addr);
    addr.sin_family = AF_INET;
    addr.sin_port = htons((uint16_t)port);
    if (inet_pton(AF_INET, bind_addr, &addr.sin_addr) != 1) {
        fprintf(stderr, "nc_fc_link: --bind %s is not an IPv4 address\n", bind_addr);
        return 2;
    }
    int one = 1;
    l->listen_fd = socket(AF_INET, SOCK_STREAM, 0);
    if (l->listen_fd < 0 || setsockopt(l->listen_fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one) != 0
        || bind(l->listen_fd, (struct sockaddr *)&addr, sizeof addr) != 0 || listen(l->listen_fd, 4) != 0
        || nc_set_nonblocking(l->listen_fd) != 0) {
        fprintf(stderr, "nc_fc_link: cannot listen on %s:%ld: %s\n", bind_addr, port, strerror(errno));
        return 1;
    }
    socklen_t alen = sizeof addr;
    getsockname(l->listen_fd, (struct sockaddr *)&addr, &alen);
    fprintf(stderr, "nc_fc_link: listening on %s:%u control period %.9g s stale after %d periods\n", bind_addr,
            (unsigned)ntohs(addr.sin_port), NC_FIRMWARE_CONTROL_PERIOD_S, (int)NC_FIRMWARE_STALE_INPUT_PERIODS);

    l->start_ns = nc_now_ns();
    l->last_step_ns = l->start_ns - NC_LINK_PERIOD_NS;
    l->deadline_ns = l->start_ns + NC_LINK_PERIOD_NS;
    while (!nc_stop) {
        int64_t now = nc_now_ns();
        int64_t wait_ns = l->deadline_ns - now;
        int timeout_ms = wait_ns <= 0 ? 0 : (int)((wait_ns + 999999) / 1000000);
        struct pollfd pfd[2] = {{l->listen_fd, POLLIN, 0}, {l->conn_fd, POLLIN, 0}};
        if (l->tx_len > 0) pfd[1].events |= POLLOUT;
        int r = poll(pfd, l->conn_fd >= 0 ? 2 : 1, timeout_ms);
        if (r < 0 && errno != EINTR) {
            fprintf(stderr, "nc_fc_link: poll: %s\n", strerror(errno));
            break;
        }
        if (r > 0 && (pfd[0].revents & POLLIN)) nc_accept(l);
        /* Input before the timer: a state already in the socket buffer is never overtaken by a timer step. Once
         * the deadline has passed the socket is drained again, so that a state written before the deadline
         * (while this process was between its read and its clock reading) still steps as input. */
        nc_receive(l);
        nc_flush(l);
        if (nc_now_ns() >= l->deadline_ns) {
            nc_receive(l);
            now = nc_now_ns();
            if (now >= l->deadline_ns) nc_on_timer(l, now);
        }
    }

    static char json[2048];
    nc_stats_json(l, json, sizeof json);
    fputs(json, stdout);
    fflush(stdout);
    int rc = 0;
    if (stats_path && nc_write_atomic(stats_path, json) != 0) {
        fprintf(stderr, "nc_fc_link: cannot write %s: %s\n", stats_path, strerror(errno));
        rc = 1;
    }
    if (l->conn_fd >= 0) close(l->conn_fd);
    close(l->listen_fd);
    return rc;
}
