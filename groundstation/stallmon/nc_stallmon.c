/* nc_stallmon: measures whether the ground-station machine keeps time. One thread per CPU, pinned to it, at the
 * highest SCHED_FIFO priority (where permitted), sleeps to an absolute deadline every --period-us; a wake-up later
 * than --report-us is a stall of that CPU (a hypervisor's steal, the kernel), published as nclcm_host_stall_t on
 * NC_HOST_STALL. Nothing of the session runs above it, so what it sees was not caused by the session's own load.
 * A hypervisor also takes a CPU in many short slices that no single wake-up shows: every --steal-period-us the
 * main thread reads each CPU's steal time (/proc/stat) and publishes a STEAL message for a CPU that lost at least
 * --report-us of it in that span.
 * At exit (SIGINT/SIGTERM) one JSON line: wake-ups, stalls, the lateness percentiles and the steal per CPU, and
 * the first 256 stalls as [utime, cpu, source, lost_us].
 * It is a witness, not part of the control chain: no process reads its messages in flight; analyse.py puts an
 * aborted episode down to the machine when a stall came just before it. */
#define _GNU_SOURCE
#include <errno.h>
#include <inttypes.h>
#include <pthread.h>
#include <sched.h>
#include <signal.h>
#include <stdatomic.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include <lcm/lcm.h>

#include "nclcm_host_stall_t.h"

enum { MAX_CPUS = 256, HISTOGRAM_BINS = 1000, KEPT_STALLS = 256 }; /* lateness in 100 us bins; the last holds
                                                                     * 100 ms and more */
static const int64_t BIN_US = 100;

typedef struct {
    int cpu;
    pthread_t thread;
    uint64_t wakeups, stalls;
    int64_t late_max_us;
    int64_t steal_ticks_last, steal_us_total, steal_us_max; /* steal: the main thread's, per sampling span */
    uint64_t histogram[HISTOGRAM_BINS];
} Monitor;

static atomic_int g_stop;
static lcm_t *g_lcm;
static pthread_mutex_t g_publish_lock = PTHREAD_MUTEX_INITIALIZER;
static int64_t g_seq;
static int g_priority;
static int64_t g_period_us = 2000, g_report_us = 5000, g_steal_period_us = 100000;
static struct {
    int64_t utime, lost_us;
    int cpu, source;
} g_kept[KEPT_STALLS]; /* the first stalls, for the exit JSON (a witness on memq:// publishes to nobody) */

static void on_signal(int sig) {
    (void)sig;
    atomic_store(&g_stop, 1);
}

static int64_t clock_us(clockid_t id) {
    struct timespec ts;
    clock_gettime(id, &ts);
    return (int64_t)ts.tv_sec * 1000000 + ts.tv_nsec / 1000;
}

static void publish(int cpu, int8_t source, int64_t lost_us, int64_t over_us) {
    pthread_mutex_lock(&g_publish_lock);
    nclcm_host_stall_t msg = {.utime = clock_us(CLOCK_REALTIME), .seq = g_seq++, .cpu = cpu, .source = source,
                              .lost_us = lost_us, .over_us = over_us, .priority = g_priority};
    nclcm_host_stall_t_publish(g_lcm, "NC_HOST_STALL", &msg);
    if (msg.seq < KEPT_STALLS) {
        g_kept[msg.seq].utime = msg.utime;
        g_kept[msg.seq].lost_us = lost_us;
        g_kept[msg.seq].cpu = cpu;
        g_kept[msg.seq].source = source;
    }
    pthread_mutex_unlock(&g_publish_lock);
}

/* Each CPU's steal in clock ticks from /proc/stat ("cpuN user nice system idle iowait irq softirq steal ..."), into
 * ticks[cpu]; -1 where a CPU has no line. Returns 0, or -1 when the file cannot be read. */
static int read_steal(int64_t *ticks, int n) {
    for (int k = 0; k < n; k++) ticks[k] = -1;
    FILE *f = fopen("/proc/stat", "r");
    if (f == NULL) return -1;
    char line[512];
    while (fgets(line, sizeof line, f) != NULL) {
        int cpu;
        long long v[8];
        if (sscanf(line, "cpu%d %lld %lld %lld %lld %lld %lld %lld %lld", &cpu, &v[0], &v[1], &v[2], &v[3], &v[4],
                   &v[5], &v[6], &v[7]) == 9 && cpu >= 0 && cpu < n)
            ticks[cpu] = v[7];
    }
    fclose(f);
    return 0;
}

static void *monitor(void *arg) {
    Monitor *m = arg;
    struct timespec deadline;
    clock_gettime(CLOCK_MONOTONIC, &deadline);
    while (!atomic_load(&g_stop)) {
        deadline.tv_nsec += (long)(g_period_us * 1000);
        while (deadline.tv_nsec >= 1000000000L) {
            deadline.tv_nsec -= 1000000000L;
            deadline.tv_sec += 1;
        }
        int rc;
        do {
            rc = clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &deadline, NULL);
        } while (rc == EINTR && !atomic_load(&g_stop));
        const int64_t now_us = clock_us(CLOCK_MONOTONIC);
        const int64_t due_us = (int64_t)deadline.tv_sec * 1000000 + deadline.tv_nsec / 1000;
        const int64_t late_us = now_us > due_us ? now_us - due_us : 0;
        m->wakeups++;
        const int64_t bin = late_us / BIN_US;
        m->histogram[bin < HISTOGRAM_BINS ? bin : HISTOGRAM_BINS - 1]++;
        if (late_us > m->late_max_us) m->late_max_us = late_us;
        if (late_us >= g_report_us) {
            m->stalls++;
            publish(m->cpu, NCLCM_HOST_STALL_T_LATE_WAKEUP, late_us, late_us);
            deadline.tv_sec = (time_t)(now_us / 1000000); /* the missed deadlines are one stall, not many */
            deadline.tv_nsec = (long)(now_us % 1000000) * 1000;
        }
    }
    return NULL;
}

static double percentile_us(const Monitor *m, double q) {
    const uint64_t target = (uint64_t)(q * (double)m->wakeups);
    uint64_t seen = 0;
    for (int b = 0; b < HISTOGRAM_BINS; b++) {
        seen += m->histogram[b];
        if (seen > target) return (double)((b + 1) * BIN_US); /* the bin's upper edge */
    }
    return (double)(HISTOGRAM_BINS * BIN_US);
}

static void usage(FILE *out) {
    fprintf(out,
            "usage: nc_stallmon [options]\n"
            "  One top-priority thread per CPU; a wake-up late by --report-us or more is published on\n"
            "  NC_HOST_STALL (nclcm_host_stall_t). JSON statistics on stdout at SIGINT/SIGTERM.\n"
            "  --lcm-url URL     LCM provider (default udpm://239.255.76.67:7667?ttl=0)\n"
            "  --period-us N     each thread's wake-up period (default 2000)\n"
            "  --report-us N     lateness, or steal in one sampling span, that counts as a stall (default 5000)\n"
            "  --steal-period-us N  the steal sampling span (default 100000)\n"
            "  --no-realtime     ordinary scheduling (the figures then include the machine's load)\n");
}

static int parse_us(const char *flag, const char *text, int64_t lo, int64_t hi, int64_t *out) {
    char *end = NULL;
    errno = 0;
    const long long v = strtoll(text, &end, 10);
    if (errno != 0 || end == text || *end != '\0' || v < lo || v > hi) {
        fprintf(stderr, "nc_stallmon: %s %s: expected an integer from %" PRId64 " to %" PRId64 "\n", flag, text,
                lo, hi);
        return -1;
    }
    *out = v;
    return 0;
}

int main(int argc, char **argv) {
    const char *url = "udpm://239.255.76.67:7667?ttl=0";
    int realtime = 1;
    for (int i = 1; i < argc; i++) {
        const int has_value = i + 1 < argc;
        if (!strcmp(argv[i], "--help") || !strcmp(argv[i], "-h")) {
            usage(stdout);
            return 0;
        } else if (!strcmp(argv[i], "--lcm-url") && has_value) {
            url = argv[++i];
        } else if (!strcmp(argv[i], "--period-us") && has_value) {
            if (parse_us(argv[i], argv[i + 1], 100, 1000000, &g_period_us)) return 2;
            i++;
        } else if (!strcmp(argv[i], "--report-us") && has_value) {
            if (parse_us(argv[i], argv[i + 1], 100, 10000000, &g_report_us)) return 2;
            i++;
        } else if (!strcmp(argv[i], "--steal-period-us") && has_value) {
            if (parse_us(argv[i], argv[i + 1], 10000, 10000000, &g_steal_period_us)) return 2;
            i++;
        } else if (!strcmp(argv[i], "--no-realtime")) {
            realtime = 0;
        } else {
            fprintf(stderr, "nc_stallmon: unknown or incomplete option %s\n", argv[i]);
            usage(stderr);
            return 2;
        }
    }
    g_lcm = lcm_create(url);
    if (g_lcm == NULL) {
        fprintf(stderr, "nc_stallmon: cannot open LCM at %s\n", url);
        return 1;
    }
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);

    cpu_set_t allowed;
    CPU_ZERO(&allowed);
    if (sched_getaffinity(0, sizeof allowed, &allowed) != 0) {
        perror("nc_stallmon: sched_getaffinity");
        return 1;
    }
    static Monitor monitors[MAX_CPUS];
    int count = 0;
    const int max_priority = sched_get_priority_max(SCHED_FIFO);
    g_priority = 0;
    if (realtime) { /* one check for the whole process: every thread gets the same policy, or none does */
        struct sched_param sp = {.sched_priority = max_priority};
        if (pthread_setschedparam(pthread_self(), SCHED_FIFO, &sp) == 0) g_priority = max_priority;
        else fprintf(stderr, "nc_stallmon: no SCHED_FIFO here (%s): ordinary scheduling\n", strerror(errno));
    }
    for (int cpu = 0; cpu < MAX_CPUS && cpu < CPU_SETSIZE; cpu++) {
        if (!CPU_ISSET(cpu, &allowed)) continue;
        Monitor *m = &monitors[count];
        m->cpu = cpu;
        pthread_attr_t attr;
        pthread_attr_init(&attr);
        cpu_set_t one;
        CPU_ZERO(&one);
        CPU_SET(cpu, &one);
        pthread_attr_setaffinity_np(&attr, sizeof one, &one);
        pthread_attr_setinheritsched(&attr, PTHREAD_INHERIT_SCHED); /* the priority just set, if any */
        const int rc = pthread_create(&m->thread, &attr, monitor, m);
        pthread_attr_destroy(&attr);
        if (rc != 0) {
            fprintf(stderr, "nc_stallmon: thread for CPU %d: %s\n", cpu, strerror(rc));
            atomic_store(&g_stop, 1);
            break;
        }
        count++;
    }
    fprintf(stderr, "nc_stallmon: %d CPUs, period %" PRId64 " us, stall >= %" PRId64 " us, SCHED_FIFO %d\n", count,
            g_period_us, g_report_us, g_priority);
    /* Steal, sampled by this thread. Clock ticks are 1/CLK_TCK s (10 ms here): a span of 100 ms is +-10 %. */
    static int64_t ticks[MAX_CPUS];
    const double us_per_tick = 1e6 / (double)sysconf(_SC_CLK_TCK);
    const int have_steal = read_steal(ticks, MAX_CPUS) == 0;
    for (int k = 0; k < count; k++) monitors[k].steal_ticks_last = ticks[monitors[k].cpu];
    int64_t last_us = clock_us(CLOCK_MONOTONIC);
    while (!atomic_load(&g_stop)) {
        const struct timespec span = {.tv_sec = (time_t)(g_steal_period_us / 1000000),
                                      .tv_nsec = (long)(g_steal_period_us % 1000000) * 1000};
        if (nanosleep(&span, NULL) != 0 || !have_steal || read_steal(ticks, MAX_CPUS) != 0) continue;
        const int64_t now_us = clock_us(CLOCK_MONOTONIC);
        for (int k = 0; k < count; k++) {
            Monitor *m = &monitors[k];
            const int64_t now_ticks = ticks[m->cpu];
            if (now_ticks < 0 || m->steal_ticks_last < 0) continue;
            const int64_t stolen_us = (int64_t)((double)(now_ticks - m->steal_ticks_last) * us_per_tick);
            m->steal_ticks_last = now_ticks;
            m->steal_us_total += stolen_us;
            if (stolen_us > m->steal_us_max) m->steal_us_max = stolen_us;
            if (stolen_us >= g_report_us) publish(m->cpu, NCLCM_HOST_STALL_T_STEAL, stolen_us, now_us - last_us);
        }
        last_us = now_us;
    }
    for (int k = 0; k < count; k++) pthread_join(monitors[k].thread, NULL);

    printf("{\"process\": \"stallmon\", \"priority\": %d, \"period_us\": %" PRId64 ", \"report_us\": %" PRId64
           ", \"steal_period_us\": %" PRId64 ", \"cpus\": [",
           g_priority, g_period_us, g_report_us, g_steal_period_us);
    for (int k = 0; k < count; k++) {
        const Monitor *m = &monitors[k];
        printf("%s{\"cpu\": %d, \"wakeups\": %" PRIu64 ", \"stalls\": %" PRIu64 ", \"late_p50_us\": %.0f, "
               "\"late_p99_us\": %.0f, \"late_p999_us\": %.0f, \"late_max_us\": %" PRId64 ", \"steal_us\": %" PRId64
               ", \"steal_span_max_us\": %" PRId64 "}",
               k ? ", " : "", m->cpu, m->wakeups, m->stalls, percentile_us(m, 0.5), percentile_us(m, 0.99),
               percentile_us(m, 0.999), m->late_max_us, m->steal_us_total, m->steal_us_max);
    }
    printf("], \"stalls\": [");
    for (int64_t k = 0; k < g_seq && k < KEPT_STALLS; k++)
        printf("%s[%" PRId64 ", %d, %d, %" PRId64 "]", k ? ", " : "", g_kept[k].utime, g_kept[k].cpu, g_kept[k].source,
               g_kept[k].lost_us);
    printf("]}\n");
    fflush(stdout);
    lcm_destroy(g_lcm);
    return 0;
}
