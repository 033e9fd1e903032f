"""The runtime's entry-point guard in process (fmu/runtime.py): a SIGINT that arrives
while a guarded call runs on the main thread is deferred (the handler finds the guard's
frame on the stack) and passed on once, when the outermost call is over; outside any call
it goes to the host's handler at once. The handler is called here as the interpreter calls
it (signal number, interrupted frame); re-delivery is recorded instead of done.
tests/fmu/test_fmu_interrupt.py does the same with a real SIGINT through a real FMU."""

from __future__ import annotations

import signal
import sys
import threading
import types

import pytest

from ehss_fmi.fmu import runtime


@pytest.fixture
def deliveries(monkeypatch):
    """The re-deliveries asked for, with the pending flag clear before and after."""
    asked = []
    monkeypatch.setattr(runtime, "_deliver_later", lambda channel: asked.append(channel))
    runtime._S.pending[0] = False
    yield asked
    runtime._S.pending[0] = False


def _interrupt_here() -> None:
    """What the interpreter does on SIGINT: call the installed handler with the frame."""
    runtime._S.handler(signal.SIGINT, sys._getframe(1))


class Probe:
    """A slave without a loader: what the guard logs (status, message)."""

    def __init__(self):
        self.logged = []

    def _rt_log(self, status, message):
        self.logged.append((int(status), message))


class Slave:
    """A slave with the guard on a one-, a two- and a many-argument entry point."""

    def __init__(self, inner=None):
        self.inner = inner
        self.seen = []

    @runtime.entry_point()
    def one(self, a):
        _interrupt_here()
        self.seen.append(runtime._S.pending[0])
        if self.inner is not None:
            self.inner.one(a)
        return a

    @runtime.entry_point()
    def two(self, a, b):
        _interrupt_here()
        return a + b

    @runtime.entry_point()
    def many(self, *args):
        _interrupt_here()
        return len(args)


def test_a_sigint_in_a_call_is_deferred_and_passed_on_once_after_it(deliveries):
    slave = Slave()
    assert slave.one(7) == 7 and slave.seen == [True]  # recorded, the call went on
    assert len(deliveries) == 1 and runtime._S.pending[0] is False
    assert slave.two(1, 2) == 3 and slave.many(1, 2, 3) == 3
    assert len(deliveries) == 3


def test_nested_calls_pass_it_on_from_the_outermost_only(deliveries):
    inner = Slave()
    outer = Slave(inner=inner)
    asked_inside = []
    inner_one = Slave.one.__wrapped__

    def watch(self, a):
        result = inner_one(self, a)
        asked_inside.append(len(deliveries))
        return result

    inner.one = types.MethodType(runtime.entry_point()(watch), inner)
    outer.one(1)
    assert asked_inside == [0]  # the inner call's guard left it to the outer one
    assert len(deliveries) == 1


def test_outside_any_call_the_host_handler_gets_it_at_once(deliveries):
    got = []
    previous = runtime._S.previous[0]
    runtime._S.previous[0] = lambda signum, frame: got.append(signum)
    try:
        _interrupt_here()
    finally:
        runtime._S.previous[0] = previous
    assert got == [signal.SIGINT] and runtime._S.pending[0] is False and deliveries == []


def test_a_call_on_another_thread_never_passes_it_on(deliveries):
    runtime._S.pending[0] = True  # deferred during a main-thread call still under way

    @runtime.entry_point()
    def call(self, a):
        return a

    done = []
    worker = threading.Thread(target=lambda: done.append(call(object(), 5)))
    worker.start()
    worker.join()
    assert done == [5] and deliveries == [] and runtime._S.pending[0] is True


def test_a_native_host_calling_with_no_python_frame_below_gets_it_passed_on(deliveries, monkeypatch):
    """A C host (the loader's fast path, PythonFMU's binary) calls the guarded method with
    no Python frame under the guard's: the deferred SIGINT is still passed on once, and
    the next call is not affected. The call runs as the first frame of a thread started
    from C (``_thread.start_new_thread``), taken for the host's main thread."""
    import _thread
    import time

    monkeypatch.setattr(runtime, "_get_ident", lambda: runtime._MAIN_IDENT)
    slave = Slave()
    for expected in (1, 2):
        running = _thread._count()
        _thread.start_new_thread(slave.one, (7,))
        deadline = time.monotonic() + 30.0
        while _thread._count() <= running and time.monotonic() < deadline and len(slave.seen) < expected:
            time.sleep(0.001)  # started
        while _thread._count() > running and time.monotonic() < deadline:
            time.sleep(0.001)  # and ended
        assert slave.seen == [True] * expected
        assert len(deliveries) == expected and runtime._S.pending[0] is False


def test_the_guard_code_carries_the_name_the_handler_looks_for():
    for method in (Slave.one, Slave.two, Slave.many):
        assert method.__code__.co_name == runtime._GUARD_NAME
        assert method.__name__ in ("one", "two", "many")  # the method's own name outside


def test_beside_an_older_copy_of_the_runtime_calls_count_themselves(deliveries, monkeypatch):
    """An FMU built by an older version made the process's deferral state first: its
    handler looks only at ``depth``, so this copy's guards count their calls."""
    old = types.SimpleNamespace(depth=[0], pending=[False], previous=[None],
                                handler=runtime._S.handler)
    monkeypatch.setattr(runtime, "_S", old)
    inside = []

    @runtime.entry_point()
    def call(self, a):
        inside.append(old.depth[0])
        old.pending[0] = True  # the old handler deferred a SIGINT
        return a

    assert call(object(), 3) == 3
    assert inside == [1] and old.depth[0] == 0
    assert len(deliveries) == 1 and old.pending[0] is False


def test_an_exception_still_becomes_the_fallback(deliveries):
    @runtime.entry_point(fallback=lambda self, a: [-1.0] * a)
    def broken(self, a):
        raise ZeroDivisionError("division by zero")

    probe = Probe()
    assert broken(probe, 2) == [-1.0, -1.0]
    assert probe.logged == [(3, "internal error in broken: ZeroDivisionError: division by zero")]


def test_an_own_copy_has_its_own_code_and_the_same_guard():
    @runtime.entry_point(fallback=lambda self, a: [-2.0] * a)
    def broken(self, a):
        raise ValueError("no")

    copy = runtime.own_copy(broken)
    assert copy.__code__ is not broken.__code__  # the guard's code, specialized apart
    assert copy.__wrapped__.__code__ is not broken.__wrapped__.__code__  # and the method's
    assert copy.__code__.co_name == runtime._GUARD_NAME and copy.__name__ == "broken"
    probe = Probe()
    assert copy(probe, 3) == [-2.0] * 3
    assert probe.logged == [(3, "internal error in broken: ValueError: no")]


def test_every_model_class_steps_with_code_of_its_own():
    from ehss_fmi.fmu.facades import SLAVES

    for name in ("get_real", "set_real", "do_step"):
        codes = {id(getattr(cls, name).__wrapped__.__code__) for cls in SLAVES}  # (equal, not the same)
        assert len(codes) == len(SLAVES), name
    assert len({id(cls._refresh.__code__) for cls in SLAVES}) == len(SLAVES)


def test_a_subclass_keeps_its_own_step_and_copies_what_it_inherits():
    from ehss_fmi.fmu.facades import EhssPlant

    class Counting(EhssPlant):
        steps = 0

        @runtime.entry_point(fallback=False)
        def do_step(self, current_time, step_size):
            Counting.steps += 1
            return EhssPlant.do_step.__wrapped__(self, current_time, step_size)

    assert Counting.__dict__["do_step"].__wrapped__.__name__ == "do_step"
    assert id(Counting.get_real.__wrapped__.__code__) != id(EhssPlant.get_real.__wrapped__.__code__)
    slave = Counting(instance_name="c")
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    assert slave.do_step(0.0, 1e-4) is True and Counting.steps == 1
