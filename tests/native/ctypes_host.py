"""In-process Python FMI host built on ctypes only (no fmpy), for any python3.

Usage: python ctypes_host.py <unpacked-fmu-dir> <modelIdentifier> <guid> <stop> <step> <nvr>

Prints one CSV line per communication point (time, values of vr 0..nvr-1), then a
final line ``libpython:<n>`` with the number of libpython files mapped into this
process after the run (0 for a statically linked interpreter: proves the loader did
not bring in a second Python).
"""
import ctypes
import os
import sys


def main() -> int:
    fmu_dir, ident, guid, stop, step, nvr = sys.argv[1:7]
    stop, step, nvr = float(stop), float(step), int(nvr)
    lib = ctypes.CDLL(os.path.join(fmu_dir, "binaries", "linux64", ident + ".so"))
    logger_t = ctypes.CFUNCTYPE(
        None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p
    )

    class Callbacks(ctypes.Structure):
        _fields_ = [
            ("logger", logger_t),
            ("allocateMemory", ctypes.c_void_p),
            ("freeMemory", ctypes.c_void_p),
            ("stepFinished", ctypes.c_void_p),
            ("componentEnvironment", ctypes.c_void_p),
        ]

    def log(env, name, status, category, message):
        print(f"[fmu {status}] {message.decode(errors='replace')}", file=sys.stderr)

    logger = logger_t(log)
    callbacks = Callbacks(logger, None, None, None, None)
    lib.fmi2Instantiate.restype = ctypes.c_void_p
    lib.fmi2Instantiate.argtypes = [
        ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
        ctypes.POINTER(Callbacks), ctypes.c_int, ctypes.c_int,
    ]
    c = lib.fmi2Instantiate(
        b"instance", 1, guid.encode(), ("file://" + fmu_dir + "/resources").encode(),
        ctypes.byref(callbacks), 0, 0,
    )
    if not c:
        print("fmi2Instantiate returned NULL", file=sys.stderr)
        return 4
    c = ctypes.c_void_p(c)
    d = ctypes.c_double
    checks = [
        lib.fmi2SetupExperiment(c, 0, d(0.0), d(0.0), 1, d(stop)),
        lib.fmi2EnterInitializationMode(c),
        lib.fmi2ExitInitializationMode(c),
    ]
    if any(checks):
        return 4
    vrs = (ctypes.c_uint * nvr)(*range(nvr))
    vals = (ctypes.c_double * nvr)()
    n = int(round(stop / step))
    for i in range(n + 1):
        t = i * step
        if lib.fmi2GetReal(c, vrs, ctypes.c_size_t(nvr), vals):
            return 4
        print(",".join(repr(x) for x in [t, *vals]))
        if i < n and lib.fmi2DoStep(c, d(t), d(step), 1):
            return 4
    lib.fmi2Terminate(c)
    lib.fmi2FreeInstance(c)
    with open("/proc/self/maps", encoding="utf-8") as maps:
        libs = {ln.split()[-1] for ln in maps if "/libpython3" in ln}
    print(f"libpython:{len(libs)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
