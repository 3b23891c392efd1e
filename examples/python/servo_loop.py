#!/usr/bin/env python3
"""A servo loop on the hfguide C API through ctypes (no packages beyond the standard library).

    hfguide serve scenes/bend_corridor.toml --name demo &
    HFGUIDE_LIB=target/release/libhfguide_capi.so python3 examples/python/servo_loop.py demo

Arguments: instance name (default demo), device preset (omni), seconds (1). Waits for a
field, then queries C-space guidance at the field's dimension along a line through the
cube and the device force on a circle, at about 1 kHz (Python's sleep is not a real-time
timer: this shows the calls, not the rate). Prints one JSON line at the end.
"""
import ctypes
import json
import math
import os
import sys
import time

HFG_OK, HFG_IDLE = 0, 1


def load():
    here = os.path.dirname(os.path.abspath(__file__))
    path = os.environ.get("HFGUIDE_LIB") or os.path.join(
        here, "..", "..", "target", "release", "libhfguide_capi.so")
    lib = ctypes.CDLL(path)
    d = ctypes.POINTER(ctypes.c_double)
    lib.hfg_open.restype = ctypes.c_void_p
    lib.hfg_open.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p,
                             ctypes.c_char_p, ctypes.c_size_t]
    lib.hfg_update.restype = ctypes.c_uint64
    lib.hfg_update.argtypes = [ctypes.c_void_p]
    lib.hfg_dimension.restype = ctypes.c_size_t
    lib.hfg_dimension.argtypes = [ctypes.c_void_p]
    lib.hfg_cspace_force.restype = ctypes.c_int
    lib.hfg_cspace_force.argtypes = [ctypes.c_void_p, d, d, ctypes.c_size_t, d]
    lib.hfg_device_force.restype = ctypes.c_int
    lib.hfg_device_force.argtypes = [ctypes.c_void_p, d, d, d, d, d, d]
    lib.hfg_set_fade.restype = ctypes.c_int
    lib.hfg_set_fade.argtypes = [ctypes.c_void_p, ctypes.c_double]
    lib.hfg_close.restype = None
    lib.hfg_close.argtypes = [ctypes.c_void_p]
    lib.hfg_version.restype = ctypes.c_char_p
    lib.hfg_version.argtypes = []
    return lib


def vec(n, values=()):
    v = (ctypes.c_double * n)(*values)
    return v


def main():
    name = sys.argv[1] if len(sys.argv) > 1 else "demo"
    device = sys.argv[2] if len(sys.argv) > 2 else "omni"
    seconds = float(sys.argv[3]) if len(sys.argv) > 3 else 1.0
    lib = load()
    err = ctypes.create_string_buffer(256)
    c = lib.hfg_open(name.encode(), None, device.encode(), err, len(err))
    if not c:
        print("servo_loop.py: " + err.value.decode(), file=sys.stderr)
        return 2
    try:
        deadline = time.monotonic() + 30.0
        generation = lib.hfg_update(c)
        while generation == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
            generation = lib.hfg_update(c)
        if generation == 0:
            print("servo_loop.py: no field within 30 s", file=sys.stderr)
            return 1
        dim = lib.hfg_dimension(c)
        lib.hfg_set_fade(c, 0.0)
        first = None
        active = 0
        ticks = int(seconds * 1000)
        for tick in range(ticks):
            generation = lib.hfg_update(c)
            s = tick / max(ticks - 1, 1)
            q = vec(dim, [0.1 + 0.8 * s] * dim)
            dq = vec(dim, [0.0] * dim)
            out = vec(dim)
            rc = lib.hfg_cspace_force(c, q, dq, dim, out)
            if rc < 0:
                print("servo_loop.py: hfg_cspace_force returned %d" % rc, file=sys.stderr)
                return 1
            if first is None:
                first = {"q": list(q), "force": list(out), "rc": rc}
            t = tick * 1e-3
            pos = vec(3, [0.02 * math.cos(t), 0.02 * math.sin(t), 0.0])
            vel = vec(3, [-0.02 * math.sin(t), 0.02 * math.cos(t), 0.0])
            force, torque = vec(3), vec(3)
            rc = lib.hfg_device_force(c, pos, None, vel, None, force, torque)
            if rc < 0:
                print("servo_loop.py: hfg_device_force returned %d" % rc, file=sys.stderr)
                return 1
            active += rc == HFG_OK
            time.sleep(0.001)
        print(json.dumps({
            "version": lib.hfg_version().decode(),
            "generation": generation,
            "dimension": dim,
            "ticks": ticks,
            "active": active,
            "first": first,
        }))
        return 0
    finally:
        lib.hfg_close(c)


if __name__ == "__main__":
    sys.exit(main())
