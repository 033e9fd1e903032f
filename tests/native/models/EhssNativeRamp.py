"""Test FMU for the native loader: y = t, plus facts about the interpreter it runs in."""
import os
import sys

from pythonfmu import Fmi2Causality, Fmi2Slave, Real


def _mapped_libpythons():
    try:
        with open("/proc/self/maps", encoding="utf-8") as maps:
            fields = [line.split() for line in maps]
    except OSError:
        return None
    return {
        os.path.realpath(f[-1])
        for f in fields
        if len(f) >= 6 and f[-1].startswith("/") and "/libpython3" in f[-1]
    }


def _home_ok(libs):
    """1 if the stdlib in use belongs to the libpython in use, 0 if not, 2 if static."""
    if libs is None:
        return -1.0
    if not libs:
        return 2.0
    base = os.path.realpath(sys.base_prefix) + os.sep
    stdlib = os.path.realpath(os.__file__)
    return 1.0 if stdlib.startswith(base) and all(lib.startswith(base) for lib in libs) else 0.0


class EhssNativeRamp(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        libs = _mapped_libpythons()
        self.y = 0.0
        self.py_minor = float(sys.version_info.minor)
        self.py_micro = float(sys.version_info.micro)
        self.home_ok = _home_ok(libs)
        self.n_libpython = -1.0 if libs is None else float(len(libs))
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        self.register_variable(Real("py_minor", causality=Fmi2Causality.output))
        self.register_variable(Real("py_micro", causality=Fmi2Causality.output))
        self.register_variable(Real("home_ok", causality=Fmi2Causality.output))
        self.register_variable(Real("n_libpython", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.y = current_time + step_size
        return True
