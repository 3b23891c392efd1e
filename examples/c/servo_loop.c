/*
 * servo_loop.c: a 1 kHz servo loop on the hfguide C API with a simulated position source.
 *
 *   cc -std=c99 -O2 -I include examples/c/servo_loop.c -L target/release -lhfguide_capi \
 *      -Wl,-rpath,$PWD/target/release -lm -o servo_loop
 *   hfguide serve scenes/bend_corridor.toml --name demo &
 *   ./servo_loop demo omni 3
 *
 * Arguments: instance name, device preset, seconds (default: demo, omni, 3). The stylus
 * moves on a circle of 2 cm radius in the device's x-y plane; every 100 ticks the loop
 * prints the generation in use, the return code and the force. At exit it prints one
 * summary line: ticks, the last generation, the largest force and the ticks with guidance.
 */
#define _POSIX_C_SOURCE 200809L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "hfguide.h"

static void add_ns(struct timespec *t, long ns) {
    t->tv_nsec += ns;
    while (t->tv_nsec >= 1000000000L) {
        t->tv_nsec -= 1000000000L;
        t->tv_sec += 1;
    }
}

int main(int argc, char **argv) {
    const char *name = argc > 1 ? argv[1] : "demo";
    const char *device = argc > 2 ? argv[2] : "omni";
    double seconds = argc > 3 ? atof(argv[3]) : 3.0;
    char err[256];
    hfg_client *c = hfg_open(name, NULL, device, err, sizeof err);
    if (!c) {
        fprintf(stderr, "servo_loop: %s\n", err);
        return 2;
    }
    printf("servo_loop: hfguide %s, instance %s, device %s\n", hfg_version(), name, device);

    const double period = 1e-3, radius = 0.02, omega = 2.0 * 3.14159265358979323846 * 0.5;
    long ticks = (long)(seconds / period), active = 0;
    double max_force = 0.0;
    uint64_t generation = 0;
    struct timespec next;
    clock_gettime(CLOCK_MONOTONIC, &next);
    for (long tick = 0; tick < ticks; tick++) {
        add_ns(&next, (long)(period * 1e9));
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL);

        generation = hfg_update(c);
        double t = tick * period;
        double pos[3] = {radius * cos(omega * t), radius * sin(omega * t), 0.0};
        double vel[3] = {-radius * omega * sin(omega * t), radius * omega * cos(omega * t), 0.0};
        double force[3], torque[3];
        int rc = hfg_device_force(c, pos, NULL, vel, NULL, force, torque);
        if (rc < 0) {
            fprintf(stderr, "servo_loop: hfg_device_force returned %d\n", rc);
            hfg_close(c);
            return 1;
        }
        double f = sqrt(force[0] * force[0] + force[1] * force[1] + force[2] * force[2]);
        if (f > max_force) max_force = f;
        if (rc == HFG_OK) active++;
        if (tick % 100 == 0) {
            printf("tick %ld generation %llu rc %d force %.6f %.6f %.6f\n", tick,
                   (unsigned long long)generation, rc, force[0], force[1], force[2]);
        }
    }
    printf("summary ticks %ld generation %llu max_force %.6f active %ld\n", ticks,
           (unsigned long long)generation, max_force, active);
    hfg_close(c);
    return 0;
}
