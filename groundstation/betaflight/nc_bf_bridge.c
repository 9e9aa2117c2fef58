#define _GNU_SOURCE
#include "nc_bf_bridge.h"

#include <arpa/inet.h>
#include <errno.h>
#include <math.h>
#include <netinet/in.h>
#include <poll.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "nc_quad.h"
#include "nc_sim_api.h"

/* Our rotors [FR, BL, BR, FL] in Betaflight's motor packet [M2 FR, M3 RL, M4 FL, M1 RR] (sitl.c
 * pwmCompleteMotorUpdate puts motor 1 last). */
static const int nc_bf_packet_index[NC_BF_MOTORS] = {0, 1, 3, 2};

/* The model's states over the last NC_BF_HISTORY steps, each with the monotonic time it stands for: a reader late
 * by a few ms still gets the state of the time it asks for (the vehicle's 200 Hz truth samples). */
#define NC_BF_HISTORY 64

typedef struct {
    double t_s;
    double state[17];
} nc_bf_sample;

struct nc_bf_bridge {
    int state_socket, motor_socket;
    struct sockaddr_in state_address;
    double period_s, reply_timeout_s, max_behind_s, speed_full_rad_s;
    pthread_t thread;
    int thread_started;
    atomic_int running;
    pthread_mutex_t lock; /* guards everything below */
    nc_quad_state quad;
    double specific_force_flu[3];
    double motor_output[NC_BF_MOTORS];
    nc_bf_bridge_stats stats;
    nc_bf_sample history[NC_BF_HISTORY]; /* a ring: the newest at history_next - 1 */
    int history_next, history_count;
};

/* Keep the state the model has now as the one of time t_s (under the lock). */
static void nc_remember(nc_bf_bridge *b, double t_s)
{
    nc_bf_sample *sample = &b->history[b->history_next];
    sample->t_s = t_s;
    nc_quad_store(&b->quad, sample->state);
    b->history_next = (b->history_next + 1) % NC_BF_HISTORY;
    if (b->history_count < NC_BF_HISTORY) b->history_count++;
}

static double nc_now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static void nc_sleep_until(double t_s)
{
    struct timespec ts;
    ts.tv_sec = (time_t)floor(t_s);
    ts.tv_nsec = (long)((t_s - floor(t_s)) * 1e9);
    if (ts.tv_nsec >= 1000000000L) ts.tv_nsec = 999999999L;
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR) {
    }
}

void nc_bf_bridge_state_packet(const double state[17], const double specific_force_flu[3], double time_s,
                               double packet[NC_BF_STATE_DOUBLES])
{
    packet[0] = time_s;
    /* gyro: body rates in FRD (Betaflight negates pitch and yaw into its own axes, which are FLU's: roll right,
     * nose down and counter-clockwise positive) */
    packet[1] = state[10];
    packet[2] = -state[11];
    packet[3] = -state[12];
    /* specific force in FRD: FLU with y and z negated */
    packet[4] = specific_force_flu[0];
    packet[5] = -specific_force_flu[1];
    packet[6] = -specific_force_flu[2];
    /* quaternion w x y z: ours (body FLU -> world ENU) turned half a revolution about x, body and world alike (y
     * and z negated): the same rotation in FRD axes, from which Betaflight's roll, pitch (nose down positive) and
     * heading (clockwise from our x) come out with its own signs */
    packet[7] = state[6];
    packet[8] = state[7];
    packet[9] = -state[8];
    packet[10] = -state[9];
    for (int i = 0; i < 3; i++) packet[11 + i] = state[3 + i];  /* velocity, ENU (used by Betaflight's virtual GPS) */
    for (int i = 0; i < 3; i++) packet[14 + i] = state[0 + i];  /* position, ENU */
    /* the standard atmosphere's pressure at the height (Betaflight's barometer) */
    packet[17] = 101325.0 * pow(1.0 - 2.25577e-5 * state[2], 5.25588);
}

/* Held: the specific force is gravity's reaction (up in the world, in the body), whatever the rates. */
static void nc_hold(nc_bf_bridge *b)
{
    nc_real rot[9];
    nc_quad_rotation(b->quad.quaternion_wxyz, rot);
    for (int i = 0; i < 3; i++) b->specific_force_flu[i] = (double)(rot[2 * 3 + i] * (nc_real)NC_SIM_GRAVITY_M_S2);
    b->stats.flying = 0;
    b->history_count = 0; /* a state set from outside is no step's: what came before it is not read back */
}

int nc_bf_bridge_reset(nc_bf_bridge *b, const double spawn[4])
{
    for (int i = 0; i < 4; i++)
        if (!isfinite(spawn[i])) return -1;
    pthread_mutex_lock(&b->lock);
    nc_quad_plant plant = b->quad.plant;
    nc_quad_hover_state(&plant, &b->quad);
    for (int i = 0; i < 3; i++) b->quad.position_m[i] = (nc_real)spawn[i];
    b->quad.quaternion_wxyz[0] = (nc_real)cos(0.5 * spawn[3]);
    b->quad.quaternion_wxyz[3] = (nc_real)sin(0.5 * spawn[3]);
    nc_hold(b);
    b->stats.non_finite = 0;
    pthread_mutex_unlock(&b->lock);
    return 0;
}

int nc_bf_bridge_hold_state(nc_bf_bridge *b, const double state[17])
{
    for (int i = 0; i < 17; i++)
        if (!isfinite(state[i])) return -1;
    pthread_mutex_lock(&b->lock);
    nc_quad_load(&b->quad, state);
    nc_hold(b);
    b->stats.non_finite = 0;
    pthread_mutex_unlock(&b->lock);
    return 0;
}

void nc_bf_bridge_hold(nc_bf_bridge *b)
{
    pthread_mutex_lock(&b->lock);
    for (int i = 0; i < 3; i++) {
        b->quad.velocity_m_s[i] = 0;
        b->quad.body_rate_rad_s[i] = 0;
    }
    nc_hold(b);
    pthread_mutex_unlock(&b->lock);
}

void nc_bf_bridge_fly(nc_bf_bridge *b)
{
    pthread_mutex_lock(&b->lock);
    if (!b->stats.non_finite) b->stats.flying = 1;
    pthread_mutex_unlock(&b->lock);
}

int nc_bf_bridge_read_at(nc_bf_bridge *b, double t_s, double state[17])
{
    pthread_mutex_lock(&b->lock);
    int found = -1, status = 0;
    for (int k = 1; k <= b->history_count; k++) { /* newest first: the newest sample at or before t_s */
        int i = (b->history_next - k + NC_BF_HISTORY) % NC_BF_HISTORY;
        if (b->history[i].t_s <= t_s + 1e-9) {
            found = i;
            status = k == 1 ? 1 : 0;
            break;
        }
    }
    if (found < 0 && b->history_count > 0) { /* older than the ring: its oldest */
        found = (b->history_next - b->history_count + NC_BF_HISTORY) % NC_BF_HISTORY;
        status = -1;
    }
    if (found >= 0)
        memcpy(state, b->history[found].state, sizeof b->history[found].state);
    else
        nc_quad_store(&b->quad, state);
    pthread_mutex_unlock(&b->lock);
    return status;
}

void nc_bf_bridge_read(nc_bf_bridge *b, double state[17], double motor_output[NC_BF_MOTORS], nc_bf_bridge_stats *stats)
{
    pthread_mutex_lock(&b->lock);
    nc_quad_store(&b->quad, state);
    memcpy(motor_output, b->motor_output, sizeof b->motor_output);
    *stats = b->stats;
    pthread_mutex_unlock(&b->lock);
}

/* One model step on Betaflight's outputs (in our rotor order), and the specific force it produced. */
static void nc_step_model(nc_bf_bridge *b, const double output[NC_BF_MOTORS])
{
    nc_real q0[4], v0[3], motor_des[4], rot[9];
    memcpy(q0, b->quad.quaternion_wxyz, sizeof q0);
    memcpy(v0, b->quad.velocity_m_s, sizeof v0);
    for (int i = 0; i < 4; i++) motor_des[i] = (nc_real)(output[i] * b->speed_full_rad_s);
    nc_quad_step_inner_motors(&b->quad, motor_des);
    if (!nc_quad_finite(&b->quad)) {
        b->stats.non_finite = 1;
        b->stats.flying = 0;
        return;
    }
    /* specific force = R(q)^T (a + g e_z), with a the step's acceleration and q at its start */
    nc_quad_rotation(q0, rot);
    double a[3];
    for (int i = 0; i < 3; i++) a[i] = (double)(b->quad.velocity_m_s[i] - v0[i]) / NC_SIM_DT_INNER_S;
    a[2] += NC_SIM_GRAVITY_M_S2;
    for (int i = 0; i < 3; i++)
        b->specific_force_flu[i] = (double)rot[0 * 3 + i] * a[0] + (double)rot[1 * 3 + i] * a[1]
                                   + (double)rot[2 * 3 + i] * a[2];
}

/* Wait until the motor packet for the state packet just sent (or the deadline); 1 when one came, with the
 * outputs in our rotor order. */
static int nc_await_reply(nc_bf_bridge *b, double deadline_s, double output[NC_BF_MOTORS])
{
    for (;;) {
        double left_s = deadline_s - nc_now_s();
        if (left_s <= 0) return 0;
        struct pollfd pfd = {.fd = b->motor_socket, .events = POLLIN};
        int ready = poll(&pfd, 1, (int)ceil(left_s * 1e3));
        if (ready < 0 && errno != EINTR) return 0;
        if (ready <= 0) continue;
        float values[NC_BF_MOTORS + 1];
        ssize_t n = recv(b->motor_socket, values, sizeof values, MSG_DONTWAIT);
        if (n < 0) continue;
        int valid = n == (ssize_t)(NC_BF_MOTORS * sizeof(float));
        for (int i = 0; valid && i < NC_BF_MOTORS; i++) valid = isfinite(values[i]) && values[i] >= 0.0f && values[i] <= 1.0f;
        if (!valid) {
            pthread_mutex_lock(&b->lock);
            b->stats.bad_replies++;
            pthread_mutex_unlock(&b->lock);
            continue;
        }
        for (int i = 0; i < NC_BF_MOTORS; i++) output[i] = (double)values[nc_bf_packet_index[i]];
        return 1;
    }
}

/* Motor packets still queued from steps that gave up waiting: dropped, so that no step takes another's reply. */
static unsigned long long nc_drain(nc_bf_bridge *b)
{
    unsigned long long dropped = 0;
    float values[NC_BF_MOTORS + 1];
    while (recv(b->motor_socket, values, sizeof values, MSG_DONTWAIT) >= 0) dropped++;
    return dropped;
}

/* Betaflight's SITL sets its clock's rate to a packet's time delta over the real time since the previous packet,
 * when that delta is under 20 ms (sitl.c updateState); at 1 kHz over loopback the real intervals jitter, and the
 * rate, the ratio of successive intervals, ran its millis() 1.1-1.5x fast (measured over MSP_RTC). Stamps 25 ms
 * apart leave its rate at 1: Betaflight's clock is then the monotonic clock, like the model's. */
#define NC_BF_STAMP_STEP_S 0.025

/* Send the state and take Betaflight's answer as the outputs from now on. */
static void nc_exchange(nc_bf_bridge *b)
{
    double state[17], packet[NC_BF_STATE_DOUBLES], output[NC_BF_MOTORS];
    pthread_mutex_lock(&b->lock);
    nc_quad_store(&b->quad, state);
    nc_bf_bridge_state_packet(state, b->specific_force_flu, (double)b->stats.exchanges * NC_BF_STAMP_STEP_S, packet);
    b->stats.stale_replies += nc_drain(b);
    pthread_mutex_unlock(&b->lock);
    double sent_s = nc_now_s();
    sendto(b->state_socket, packet, sizeof packet, 0, (const struct sockaddr *)&b->state_address,
           sizeof b->state_address);
    int replied = nc_await_reply(b, sent_s + b->reply_timeout_s, output);
    double latency_s = nc_now_s() - sent_s;
    pthread_mutex_lock(&b->lock);
    b->stats.exchanges++;
    if (replied) {
        memcpy(b->motor_output, output, sizeof output);
        b->stats.reply_latency_sum_s += latency_s;
        if (latency_s > b->stats.reply_latency_max_s) b->stats.reply_latency_max_s = latency_s;
    } else {
        b->stats.missed_replies++;
    }
    pthread_mutex_unlock(&b->lock);
}

static void *nc_bf_thread(void *arg)
{
    nc_bf_bridge *b = arg;
    static const double bin_edges_s[NC_BF_LATE_BINS - 1] = {1e-4, 5e-4, 1e-3, 2e-3, 5e-3, 10e-3};
    const long long max_behind_steps = (long long)ceil(b->max_behind_s / b->period_s);
    double start_s = nc_now_s();
    long long done = 0; /* steps integrated since start_s */
    nc_exchange(b);
    while (atomic_load(&b->running)) {
        double due_s = start_s + (double)(done + 1) * b->period_s;
        nc_sleep_until(due_s);
        double now_s = nc_now_s(), late_s = now_s - due_s;
        /* Every step whose time has come is integrated now, on the outputs Betaflight gave for the last state
         * sent: the model's time is the monotonic clock's. Steps beyond the first flew on outputs from an older
         * gyro reading: late. */
        long long steps = (long long)floor((now_s - start_s) / b->period_s) - done;
        if (steps < 1) steps = 1;
        int resync = steps > max_behind_steps;
        if (resync) steps = 1;
        int bin = 0;
        while (bin < NC_BF_LATE_BINS - 1 && late_s >= bin_edges_s[bin]) bin++;
        pthread_mutex_lock(&b->lock);
        b->stats.late_bins[bin]++;
        if (late_s > b->stats.max_late_s) b->stats.max_late_s = late_s;
        for (long long k = 0; k < steps; k++) {
            if (b->stats.flying) nc_step_model(b, b->motor_output);
            nc_remember(b, start_s + (double)(done + k + 1) * b->period_s);
        }
        b->stats.steps += (unsigned long long)steps;
        b->stats.late_steps += (unsigned long long)(steps - 1);
        b->stats.sim_time_s += (double)steps * b->period_s;
        b->stats.resyncs += (unsigned long long)resync;
        pthread_mutex_unlock(&b->lock);
        if (resync) { /* too far behind to catch up in one go: the airframe loses that time, counted */
            start_s = now_s - b->period_s;
            done = 0;
        }
        done += steps;
        nc_exchange(b);
    }
    return NULL;
}

nc_bf_bridge *nc_bf_bridge_open(const char *host, int state_port, int motor_port, double reply_timeout_s,
                                double max_behind_s, const double spawn[4], const double *plant, char *err,
                                int err_size)
{
    if (!(reply_timeout_s > 0 && reply_timeout_s < 1.0 && max_behind_s > 0)) {
        snprintf(err, (size_t)err_size, "reply timeout %g s or max behind %g s out of range", reply_timeout_s,
                 max_behind_s);
        return NULL;
    }
    nc_bf_bridge *b = calloc(1, sizeof *b);
    if (!b) {
        snprintf(err, (size_t)err_size, "out of memory");
        return NULL;
    }
    b->state_socket = b->motor_socket = -1;
    pthread_mutex_init(&b->lock, NULL);
    b->period_s = NC_SIM_DT_INNER_S;
    b->reply_timeout_s = reply_timeout_s;
    b->max_behind_s = max_behind_s;
    b->speed_full_rad_s = sqrt(NC_MOTOR_THRUST_MAX_PER_ROTOR_N / NC_VEHICLE_THRUST_COEFF_N_PER_RAD_S2);
    if (nc_sim_vehicle_reset(&b->quad, spawn, 0, plant) != 0 || nc_bf_bridge_reset(b, spawn) != 0) {
        snprintf(err, (size_t)err_size, "spawn or plant refused");
        nc_bf_bridge_close(b);
        return NULL;
    }
    memset(&b->state_address, 0, sizeof b->state_address);
    b->state_address.sin_family = AF_INET;
    b->state_address.sin_port = htons((uint16_t)state_port);
    if (state_port <= 0 || state_port > 65535 || motor_port <= 0 || motor_port > 65535
        || inet_pton(AF_INET, host, &b->state_address.sin_addr) != 1) {
        snprintf(err, (size_t)err_size, "bad address %s:%d or port %d", host, state_port, motor_port);
        nc_bf_bridge_close(b);
        return NULL;
    }
    b->state_socket = socket(AF_INET, SOCK_DGRAM, 0);
    b->motor_socket = socket(AF_INET, SOCK_DGRAM, 0);
    struct sockaddr_in motor_address = {.sin_family = AF_INET, .sin_port = htons((uint16_t)motor_port)};
    motor_address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (b->state_socket < 0 || b->motor_socket < 0
        || bind(b->motor_socket, (const struct sockaddr *)&motor_address, sizeof motor_address) != 0) {
        snprintf(err, (size_t)err_size, "UDP port %d: %s", motor_port, strerror(errno));
        nc_bf_bridge_close(b);
        return NULL;
    }
    return b;
}

int nc_bf_bridge_start(nc_bf_bridge *b)
{
    if (b->thread_started) return -1;
    atomic_store(&b->running, 1);
    if (pthread_create(&b->thread, NULL, nc_bf_thread, b) != 0) return -1;
    b->thread_started = 1;
    return 0;
}

void nc_bf_bridge_close(nc_bf_bridge *b)
{
    if (!b) return;
    if (b->thread_started) {
        atomic_store(&b->running, 0);
        pthread_join(b->thread, NULL);
    }
    if (b->state_socket >= 0) close(b->state_socket);
    if (b->motor_socket >= 0) close(b->motor_socket);
    pthread_mutex_destroy(&b->lock);
    free(b);
}
