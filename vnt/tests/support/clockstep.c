/* Steps the wall clock of the processes it is preloaded into (LD_PRELOAD), and of nothing
 * else: CLOCK_REALTIME, gettimeofday() and time() read VNT_CLOCK_OFFSET_FILE's offset in
 * seconds on top of the real time; CLOCK_MONOTONIC and every sleep are left alone, as a real
 * step of the wall clock (an NTP correction, a user's `date -s`) leaves them. The file is
 * read again at most every 100 ms of monotonic time. Used by vnt/tests/launcher.rs. */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <sys/time.h>
#include <time.h>

static int (*real_clock_gettime)(clockid_t, struct timespec *);
static long long offset_ns;
static long long next_read_ns;

static long long now_ns(clockid_t c) {
    struct timespec t;
    real_clock_gettime(c, &t);
    return (long long)t.tv_sec * 1000000000LL + t.tv_nsec;
}

static long long offset(void) {
    if (!real_clock_gettime) real_clock_gettime = dlsym(RTLD_NEXT, "clock_gettime");
    long long mono = now_ns(CLOCK_MONOTONIC);
    if (mono >= next_read_ns) {
        const char *path = getenv("VNT_CLOCK_OFFSET_FILE");
        FILE *f = path ? fopen(path, "r") : NULL;
        double s;
        if (f) {
            if (fscanf(f, "%lf", &s) == 1) offset_ns = (long long)(s * 1e9);
            fclose(f);
        }
        next_read_ns = mono + 100000000LL;
    }
    return offset_ns;
}

int clock_gettime(clockid_t c, struct timespec *ts) {
    long long off = offset();
    int r = real_clock_gettime(c, ts);
    if (r == 0 && (c == CLOCK_REALTIME || c == CLOCK_REALTIME_COARSE)) {
        long long t = (long long)ts->tv_sec * 1000000000LL + ts->tv_nsec + off;
        ts->tv_sec = t / 1000000000LL;
        ts->tv_nsec = t % 1000000000LL;
    }
    return r;
}

int gettimeofday(struct timeval *restrict tv, void *restrict tz) {
    (void)tz;
    struct timespec ts;
    int r = clock_gettime(CLOCK_REALTIME, &ts);
    if (r == 0 && tv) {
        tv->tv_sec = ts.tv_sec;
        tv->tv_usec = ts.tv_nsec / 1000;
    }
    return r;
}

time_t time(time_t *out) {
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    if (out) *out = ts.tv_sec;
    return ts.tv_sec;
}
