"""What an FMU call error quotes of the FMU's log (``LogBuffer.for_error``): the last five
messages, leaving out ok-status ones once a warning or error is there. The native loader's
"[ok] ... the host process already provides Python" came before every error of our FMUs
and said nothing about it (docs/examples/error-fmu.txt)."""
from __future__ import annotations

from ehss_fmi.master.fmi import DISCARD, ERROR, OK, WARNING, LogBuffer


def _buffer(*entries: tuple[int, str]) -> LogBuffer:
    log = LogBuffer("plant", capacity=100)
    for status, text in entries:
        log.append(status, b"logAll", text.encode(), echo=False)
    return log


def test_ok_messages_are_left_out_once_the_fmu_said_something_else():
    log = _buffer((OK, "native loader: the host process already provides Python"),
                  (WARNING, "near the limit"), (OK, "step 2"), (ERROR, "m = -1.0: must be > 0"))
    assert log.for_error() == ("[warning] logAll: near the limit", "[error] logAll: m = -1.0: must be > 0")
    # every message stays in the buffer (what fmu.log and the tests of the log read)
    assert len(log.last(50)) == 4


def test_only_ok_messages_are_quoted_as_they_are():
    log = _buffer((OK, "instantiated"), (OK, "initialized"))
    assert log.for_error() == ("[ok] logAll: instantiated", "[ok] logAll: initialized")


def test_the_last_five_of_the_others_oldest_first():
    log = _buffer(*[(DISCARD if i % 2 else OK, f"message {i}") for i in range(20)])
    assert log.for_error() == tuple(f"[discard] logAll: message {i}" for i in (11, 13, 15, 17, 19))
    assert log.for_error(0) == ()
