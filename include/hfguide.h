/*
 * hfguide.h: the C API of hfguide's haptic side.
 *
 * A servo loop (an OpenHaptics scheduler callback, a CHAI3D haptic thread) follows the
 * field that `hfguide serve --name NAME` publishes in shared memory, reads it in place and
 * renders the guidance of `hfguide haptic`: the same field checks, device mapping, safety
 * chain (clamp, ramp, slew) and fade on planner loss.
 *
 * Link with -lhfguide_capi (target/release/libhfguide_capi.so, or the static
 * libhfguide_capi.a with -lpthread -ldl -lm).
 *
 * Real time: hfg_update swaps in a generation that the client's reader thread has already
 * validated in full (checksum, layout, contents); it never blocks. hfg_cspace_force and
 * hfg_device_force neither allocate nor take a lock (on a joint-space scene too: its
 * inverse kinematics works in fixed-size scratch).
 *
 * Threads: use one client from one thread at a time (the servo thread); distinct clients
 * are independent. hfg_version may be called from any thread. hfg_open and hfg_close may
 * be called from any thread, but not while another thread uses the same client.
 *
 * Errors: no call crashes on a NULL pointer, a pointer misaligned for double, or a closed
 * client (while its memory has not been reused). The int-returning calls then return a
 * negative code; hfg_update, hfg_dimension, hfg_gain and hfg_refused return 0 (so does
 * hfg_update on a client that met HFG_EINTERNAL: check the int-returning calls), and
 * hfg_close does nothing.
 */
#ifndef HFGUIDE_H
#define HFGUIDE_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Return codes of the int-returning calls. */
#define HFG_OK 0          /* guidance is active: the output was written */
#define HFG_IDLE 1        /* nothing to render (no field yet, faded out): output is 0 */
#define HFG_ENULL (-1)    /* a required pointer is NULL */
#define HFG_EDIM (-2)     /* d is not the dimension of the field in use */
#define HFG_ENONFINITE (-3) /* a coordinate or rate is NaN or infinite */
#define HFG_ECLIENT (-4)  /* not a live client (closed, or not from hfg_open) */
#define HFG_EALIGN (-5)   /* a pointer is not aligned for double */
#define HFG_ERANGE (-6)   /* an argument is out of range (negative or non-finite time) */
#define HFG_EINTERNAL (-7) /* an internal error was caught; close the client */

typedef struct hfg_client hfg_client;

/* Follows instance `name` (as `hfguide haptic --name`). `scene` may be NULL; when given,
   fields of another scene are refused. `device` is "omni", "desktop" or "premium".
   NULL on error, with a message in err (always NUL-terminated). */
hfg_client *hfg_open(const char *name, const char *scene, const char *device,
                     char *err, size_t err_len);

/* Takes the newest complete field generation, if there is one; call it between ticks.
   Returns the generation now in use (0 = no field yet). Never blocks.
   A new generation is taken once the reader thread has validated it (a 10^6-cell field:
   some 100 ms after it was published). Also steps the fade.
   A restarted planner numbers its fields from 1 again: a new field is a changed return
   value, not necessarily a larger one. */
uint64_t hfg_update(hfg_client *c);

/* Dimension of the field in use, 0 when there is none. */
size_t hfg_dimension(const hfg_client *c);

/* C-space guidance force at q (unit-cube coordinates, d values) moving at dq.
   Writes d values to out.
   Returns 0 when guidance is active, 1 when there is nothing to render (no field,
   faded out), < 0 on bad input (NULL, d != dimension or, before the first field, d > 8,
   non-finite q or dq).
   The force is the generalised force per C-space axis (the sum of the guidance levels,
   before the device mapping), times the fade gain. */
int hfg_cspace_force(hfg_client *c, const double *q, const double *dq, size_t d,
                     double *out);

/* The device's end effector: position (m) and linear velocity (m/s) in the device frame,
   rotation (row-major 3x3) and angular velocity, or NULL for a 3-DOF device.
   Writes force (N) and torque (N m), mapped as `hfguide haptic` maps them, after the
   preset's safety chain (clamp, ramp, slew, fade). Same return codes.
   Each C-space axis takes the device coordinate of its role in the scene's mapping (with
   `scene`; else a point mapping): translations from pos/vel, rotations from roll, pitch,
   yaw of rot9 (R = Rz(yaw) Ry(pitch) Rx(roll)) and their rates from angvel3. Axes the
   state does not give stay at the field's start. Joint-space (robot) scenes run inverse
   kinematics here (without allocating), seeded with the last call's solution (the
   field's start at the first call). force and torque may share memory with the inputs. */
int hfg_device_force(hfg_client *c, const double pos[3], const double *rot9,
                     const double vel[3], const double *angvel3,
                     double force[3], double torque[3]);

/* Seconds without a planner heartbeat after which guidance fades out (default 1, as
   `hfguide haptic --planner-timeout`). At least 0.1, two of the planner's heartbeat
   periods (50 ms): HFG_ERANGE below that, or for a non-finite value.
   Returns HFG_OK or a negative code. */
int hfg_set_planner_timeout(hfg_client *c, double seconds);

/* Seconds of the fade out and back in (default 0.5, as `hfguide haptic --fade`; 0: at
   once). Returns HFG_OK or a negative code. */
int hfg_set_fade(hfg_client *c, double seconds);

/* The gain guidance is scaled with now: 0 (faded out) to 1. */
double hfg_gain(const hfg_client *c);

/* Field samples refused so far (corrupted, inconsistent, another scene). The last
   refusal's message goes to msg (NUL-terminated; msg may be NULL). Takes a lock: call it
   outside the servo callback. */
uint64_t hfg_refused(const hfg_client *c, char *msg, size_t msg_len);

void hfg_close(hfg_client *c);

const char *hfg_version(void);

#ifdef __cplusplus
}
#endif

#endif /* HFGUIDE_H */
