/* The machine's floor for a 1 kHz real-time loop: the bench's clock with no work in the tick.
 *
 *     bare_loop SECONDS [CPU] [FIFO_PRIORITY]
 *
 * Paces ticks to absolute deadlines t0 + k * 1 ms exactly as hil.cosim.master.RealTime does:
 * sleep until 0.2 ms before the deadline, then spin on CLOCK_MONOTONIC; a tick that starts more
 * than 0.5 ms after its deadline is a deadline miss, by cause: "os_wakeup" (the loop was asleep
 * before the deadline and woke late) or "catch_up" (late because an earlier tick was). The tick
 * itself does nothing, so every miss here is the machine's (the OS, the VM), not the loop's.
 * Pinned to CPU and at SCHED_FIFO FIFO_PRIORITY with mlockall where the OS grants them (as the
 * bench asks for its loop). Prints one JSON object:
 *   {"ticks", "deadline_misses", "os_wakeup", "catch_up", "jitter_us": {"p50","p99","p999","max"},
 *    "pinned", "fifo", "mlockall"}
 * Built and run by tools/performance.py (gcc -O2).
 */
#define _GNU_SOURCE
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>

static long long now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (long long)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

static int cmp_ll(const void *a, const void *b) {
    long long x = *(const long long *)a, y = *(const long long *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv) {
    if (argc < 2) {
        fprintf(stderr, "usage: bare_loop SECONDS [CPU] [FIFO_PRIORITY]\n");
        return 2;
    }
    const double seconds = atof(argv[1]);
    const int cpu = argc > 2 ? atoi(argv[2]) : -1;
    const int prio = argc > 3 ? atoi(argv[3]) : 0;
    const long long dt = 1000000LL, spin = 200000LL, slack = 500000LL;
    const long n = (long)(seconds * 1000.0);
    if (n <= 0) {
        fprintf(stderr, "bare_loop: expected SECONDS > 0, found %s\n", argv[1]);
        return 2;
    }
    long long *late = malloc(sizeof(long long) * (size_t)n);
    if (!late) return 1;
    memset(late, 0, sizeof(long long) * (size_t)n);   /* touch every page before the clock starts */
    int pinned = 0, fifo = 0, locked = 0;
    if (cpu >= 0) {
        cpu_set_t set;
        CPU_ZERO(&set);
        CPU_SET(cpu, &set);
        pinned = sched_setaffinity(0, sizeof(set), &set) == 0;
    }
    if (prio > 0) {
        struct sched_param sp = {.sched_priority = prio};
        fifo = sched_setscheduler(0, SCHED_FIFO, &sp) == 0;
    }
    locked = mlockall(MCL_CURRENT | MCL_FUTURE) == 0;
    long misses = 0, wakeup = 0, catchup = 0;
    const long long t0 = now_ns();
    for (long k = 0; k < n; ++k) {
        const long long deadline = t0 + k * dt;
        long long t = now_ns();
        const long long t_enter = t;
        if (t < deadline) {
            long long remaining = deadline - t;
            if (remaining > spin) {
                long long wake = deadline - spin;
                struct timespec ts = {.tv_sec = wake / 1000000000LL, .tv_nsec = wake % 1000000000LL};
                clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL);
            }
            do { t = now_ns(); } while (t < deadline);
        }
        late[k] = t - deadline;
        if (late[k] > slack) {
            ++misses;
            if (t_enter < deadline) ++wakeup; else ++catchup;
        }
    }
    qsort(late, (size_t)n, sizeof(long long), cmp_ll);
    printf("{\"ticks\": %ld, \"deadline_misses\": %ld, \"os_wakeup\": %ld, \"catch_up\": %ld, "
           "\"jitter_us\": {\"p50\": %.3f, \"p99\": %.3f, \"p999\": %.3f, \"max\": %.3f}, "
           "\"pinned\": %s, \"fifo\": %s, \"mlockall\": %s}\n",
           n, misses, wakeup, catchup, late[n / 2] / 1e3, late[(long)(n * 0.99)] / 1e3,
           late[(long)(n * 0.999)] / 1e3, late[n - 1] / 1e3, pinned ? "true" : "false",
           fifo ? "true" : "false", locked ? "true" : "false");
    free(late);
    return 0;
}
