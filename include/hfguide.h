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
 * The client's reader thread runs under the normal scheduler whatever the opening
 * thread's policy, and off the opening thread's CPU when that thread is pinned to one.
 *
 * Threads: use one client from one thread at a time (the servo thread), every call on it
 * included (hfg_gain, hfg_dimension, hfg_refused, hfg_fields_taken, hfg_field_state);
 * distinct clients are independent. hfg_version may be called from any thread. hfg_open
 * and hfg_close may be called from any thread, but not while another thread uses the same
 * client. An instance serves at most 3 followers at once (an `hfguide haptic` is one):
 * a fourth hfg_open fails with a message saying so.
 *
 * Errors: no call crashes on a NULL pointer or a pointer misaligned for double. A closed
 * client is recognised while its memory has not been reused; a pointer to a client closed
 * earlier is undefined behaviour, as for free(). The int-returning calls return a negative
 * code on bad input, and every output pointer that is usable (not NULL, aligned) is then
 * zeroed (hfg_cspace_force's out: its d values when d is at most 8); hfg_update,
 * hfg_dimension, hfg_gain, hfg_refused and hfg_fields_taken return 0 (so does hfg_update
 * on a client that met HFG_EINTERNAL: check the int-returning calls), and hfg_close does
 * nothing.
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
#define HFG_ERANGE (-6)   /* an argument is out of range (a time below its least or above
                             an hour, a rot9 that is not a rotation) */
#define HFG_EINTERNAL (-7) /* an internal error was caught; close the client */

/* States of hfg_field_state. */
#define HFG_FIELD_NONE 0  /* no field yet (nothing published under the name, or refused) */
#define HFG_FIELD_LIVE 1  /* guiding on a field whose planner's heartbeat is current */
#define HFG_FIELD_STALE 2 /* the planner stopped past the timeout: guidance fades out */

typedef struct hfg_client hfg_client;

/* Follows instance `name` (as `hfguide haptic --name`). `scene` may be NULL; when given,
   fields of another scene are refused and the scene's contact model adds the reaction
   force. `device` is "omni", "desktop" or "premium". A name nothing serves yet is not an
   error (the client waits for a field: see hfg_field_state).
   NULL on error, with a message in err (always NUL-terminated). */
hfg_client *hfg_open(const char *name, const char *scene, const char *device,
                     char *err, size_t err_len);

/* Takes the newest complete field generation, if there is one; call it between ticks.
   Returns the generation now in use (0 = no field yet). Never blocks.
   A new generation is taken once the reader thread has validated it (a 3*10^5-cell field:
   about 0.1 s after it was published; the time grows with the cells). Also steps the fade.
   A restarted planner numbers its fields from 1 again, so the generation alone does not
   tell that the field changed: hfg_fields_taken does. */
uint64_t hfg_update(hfg_client *c);

/* Fields hfg_update has taken so far: changes exactly when the field in use changes,
   whichever planner sent it. */
uint64_t hfg_fields_taken(const hfg_client *c);

/* HFG_FIELD_NONE, HFG_FIELD_LIVE or HFG_FIELD_STALE as of the last tick call
   (hfg_update, hfg_cspace_force, hfg_device_force); negative on a bad client. */
int hfg_field_state(const hfg_client *c);

/* Dimension of the field in use, 0 when there is none. */
size_t hfg_dimension(const hfg_client *c);

/* C-space guidance force at q (unit-cube coordinates, d values) moving at dq.
   Writes d values to out.
   Returns 0 when guidance is active, 1 when there is nothing to render (no field,
   faded out), < 0 on bad input (NULL, d != dimension or, before the first field, d > 8,
   non-finite q or dq).
   The force is the generalised force per C-space axis (the sum of the guidance levels,
   before the device mapping), times the fade gain. out may be q or dq. */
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
   field's start at the first call). force and torque may share memory with the inputs.
   rot9 must be a rotation (orthonormal within 1e-3 per entry of R^T R, determinant > 0):
   HFG_ERANGE otherwise. */
int hfg_device_force(hfg_client *c, const double pos[3], const double *rot9,
                     const double vel[3], const double *angvel3,
                     double force[3], double torque[3]);

/* Seconds without a planner heartbeat after which guidance fades out (default 1, as
   `hfguide haptic --planner-timeout`). At least 0.1, two of the planner's heartbeat
   periods (50 ms), and at most 3600: HFG_ERANGE outside that, or for a non-finite value.
   Returns HFG_OK or a negative code. */
int hfg_set_planner_timeout(hfg_client *c, double seconds);

/* Seconds of the fade out and back in (default 0.5, as `hfguide haptic --fade`; 0: at
   once; at most 3600). Returns HFG_OK or a negative code. */
int hfg_set_fade(hfg_client *c, double seconds);

/* The gain guidance is scaled with now: 0 (faded out) to 1. */
double hfg_gain(const hfg_client *c);

/* Field samples refused so far (corrupted, inconsistent, another scene). The last
   refusal's message goes to msg (NUL-terminated; msg may be NULL). Takes a lock that the
   reader thread holds while it records a refusal: call it from the client's thread at a
   low rate (between ticks, not on every one), not from another thread. */
uint64_t hfg_refused(const hfg_client *c, char *msg, size_t msg_len);

void hfg_close(hfg_client *c);

const char *hfg_version(void);

#ifdef __cplusplus
}
#endif

#endif /* HFGUIDE_H */
