/*
 * force_bench.c: timings of the C API from a C program, run by `cargo bench -p hfguide-capi`
 * (capi/benches/capi.rs publishes the field and its generations).
 *
 *   force_bench NAME CALLS SECONDS
 *
 * Waits for a field, then times CALLS calls of hfg_device_force at pseudo-random device
 * states (each call timed on its own with CLOCK_MONOTONIC), then calls hfg_update every
 * millisecond for SECONDS seconds and times each call, separately for the calls that took
 * a new generation. Prints one JSON line (nanoseconds).
 */
#define _POSIX_C_SOURCE 200809L
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "hfguide.h"

static uint64_t now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (uint64_t)t.tv_sec * 1000000000ull + (uint64_t)t.tv_nsec;
}

static int cmp(const void *a, const void *b) {
    uint64_t x = *(const uint64_t *)a, y = *(const uint64_t *)b;
    return (x > y) - (x < y);
}

static double quantile(uint64_t *v, size_t n, double q) {
    if (n == 0) return -1.0;
    qsort(v, n, sizeof *v, cmp);
    size_t i = (size_t)(q * (double)(n - 1) + 0.5);
    return (double)v[i];
}

static uint64_t state = 0x9e3779b97f4a7c15ull;
static double uniform(void) {
    state = state * 6364136223846793005ull + 1442695040888963407ull;
    return (double)(state >> 11) / 9007199254740992.0;
}

static void rotation(const double rpy[3], double r[9]) {
    double sr = sin(rpy[0]), cr = cos(rpy[0]), sp = sin(rpy[1]), cp = cos(rpy[1]);
    double sy = sin(rpy[2]), cy = cos(rpy[2]);
    r[0] = cy * cp; r[1] = cy * sp * sr - sy * cr; r[2] = cy * sp * cr + sy * sr;
    r[3] = sy * cp; r[4] = sy * sp * sr + cy * cr; r[5] = sy * sp * cr - cy * sr;
    r[6] = -sp;     r[7] = cp * sr;                r[8] = cp * cr;
}

int main(int argc, char **argv) {
    if (argc < 4) {
        fprintf(stderr, "usage: force_bench NAME CALLS SECONDS\n");
        return 2;
    }
    const char *name = argv[1];
    size_t calls = (size_t)atol(argv[2]);
    double seconds = atof(argv[3]);
    char err[256];
    hfg_client *c = hfg_open(name, NULL, "premium", err, sizeof err);
    if (!c) {
        fprintf(stderr, "force_bench: %s\n", err);
        return 2;
    }
    hfg_set_fade(c, 0.0);
    uint64_t start = now_ns(), g = 0;
    while ((g = hfg_update(c)) == 0 || hfg_gain(c) < 1.0) {
        if (now_ns() - start > 600000000000ull) {
            fprintf(stderr, "force_bench: no field within 600 s\n");
            return 1;
        }
        struct timespec ms = {0, 1000000};
        nanosleep(&ms, NULL);
    }
    uint64_t *t = malloc(calls * sizeof *t);
    double (*states)[15] = malloc(calls * sizeof *states);
    for (size_t i = 0; i < calls; i++) {
        /* A random walk, as a stylus moves: small steps between ticks. */
        double *s = states[i];
        const double *p = i ? states[i - 1] : NULL;
        for (int k = 0; k < 3; k++) {
            s[k] = p ? fmin(0.05, fmax(-0.05, p[k] + 2e-4 * (uniform() - 0.5))) : 0.0;
            s[3 + k] = 0.01 * (uniform() - 0.5);
        }
        double rpy[3];
        for (int k = 0; k < 3; k++) rpy[k] = 0.3 * (uniform() - 0.5);
        rotation(rpy, s + 6);
    }
    size_t active = 0;
    double force[3], torque[3], w[3] = {0.0, 0.0, 0.0};
    for (size_t i = 0; i < calls; i++) {
        uint64_t a = now_ns();
        int rc = hfg_device_force(c, states[i], states[i] + 6, states[i] + 3, w, force, torque);
        t[i] = now_ns() - a;
        active += rc == HFG_OK;
    }
    double force_p50 = quantile(t, calls, 0.5), force_p999 = quantile(t, calls, 0.999);
    double force_max = (double)t[calls - 1];

    size_t cap = (size_t)(seconds * 2000.0) + 16, n_new = 0, n_same = 0;
    uint64_t *t_new = malloc(cap * sizeof *t_new), *t_same = malloc(cap * sizeof *t_same);
    uint64_t end = now_ns() + (uint64_t)(seconds * 1e9), last = g;
    while (now_ns() < end && n_same < cap && n_new < cap) {
        uint64_t a = now_ns();
        uint64_t gen = hfg_update(c);
        uint64_t dt = now_ns() - a;
        if (gen != last) t_new[n_new++] = dt; else t_same[n_same++] = dt;
        last = gen;
        struct timespec ms = {0, 1000000};
        nanosleep(&ms, NULL);
    }
    double new_p50 = quantile(t_new, n_new, 0.5);
    double new_max = n_new ? (double)t_new[n_new - 1] : -1.0;
    double same_p50 = quantile(t_same, n_same, 0.5);
    printf("{\"calls\": %zu, \"active\": %zu, \"device_force_p50_ns\": %.0f, "
           "\"device_force_p999_ns\": %.0f, \"device_force_max_ns\": %.0f, "
           "\"update_new_count\": %zu, \"update_new_p50_ns\": %.0f, \"update_new_max_ns\": %.0f, "
           "\"update_same_p50_ns\": %.0f, \"last_generation\": %llu, \"dimension\": %zu}\n",
           calls, active, force_p50, force_p999, force_max, n_new,
           new_p50, new_max, same_p50, (unsigned long long)last, hfg_dimension(c));
    hfg_close(c);
    return 0;
}
