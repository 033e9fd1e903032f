"""FMI 2.0 statuses in a native host: the C harness (no Python in it) runs every misuse case
against the project's plant FMU and gets fmi2Error with a message naming the culprit, never
fmi2Fatal or a crash; each error leaves the instance in FMI's error state, which fmi2Reset and
fmi2SetFMUstate leave; after the errors a new instance in the same process works."""
from __future__ import annotations

import subprocess
import xml.etree.ElementTree as ET
import zipfile

import pytest

from ehss_fmi.fmu.build import Model, build_fmu

OK, ERROR = 0, 3

EXPECTED = {
    "instantiate_wrong_guid": ERROR,
    # each fmi2Error puts the instance into the error state (FMI 2.0 section 2.1.3): the
    # cases leave it by fmi2Reset or fmi2SetFMUstate of a state taken before the error
    "do_step_before_init": ERROR,
    "setup_experiment_in_error_state": ERROR,
    "reset_after_order_error": OK,
    "get_real_before_init": ERROR,
    "reset_after_get_error": OK,
    "setup_experiment": OK,
    "enter_init": OK,
    "get_state_in_init": OK,
    "set_real_output": ERROR,
    "get_real_in_error_state": OK,  # fmi2Get* stays allowed, for debugging
    "restore_after_set_real_output": OK,
    "get_real_unknown_vr": ERROR,
    "restore_after_unknown_vr": OK,
    "get_integer_of_real": ERROR,
    "restore_after_integer_of_real": OK,
    "get_real_null_values": ERROR,
    "restore_after_null_values": OK,
    "get_real_null_vrs": ERROR,
    "restore_after_null_vrs": OK,
    "get_real_null_component": ERROR,
    "get_real_freed_component": ERROR,
    "free_init_state": OK,
    "set_bad_parameter": OK,  # checked at exitInitializationMode (FMI 2.0)
    "exit_init_bad_parameter": ERROR,
    "do_step_after_error": ERROR,
    "reset_after_error": OK,
    "enter_init_after_reset": OK,
    "exit_init_after_reset": OK,
    "set_input": OK,
    "do_step": OK,
    "get_good_state": OK,
    "set_fixed_parameter_after_init": ERROR,
    "restore_after_fixed_parameter": OK,
    "get_state": OK,
    "free_state": OK,
    "set_freed_state": ERROR,
    "restore_after_freed_state": OK,
    "free_freed_state": ERROR,
    "restore_after_free_freed_state": OK,
    "set_foreign_state": ERROR,
    "restore_after_foreign_state": OK,
    "set_null_state": ERROR,
    "restore_after_null_state": OK,
    "deserialize_garbage": ERROR,
    "do_step_in_error_state": ERROR,
    "restore_after_garbage": OK,
    "do_step_after_restore": OK,
    "free_good_state": OK,
    "terminate": OK,
    "do_step_after_terminate": ERROR,
    "second_instance": OK,
    "second_exit_init_bad_parameter": ERROR,
    "third_exit_init": OK,
    "third_do_step": OK,
    "third_get_real": OK,
}


@pytest.fixture(scope="module")
def plant(tmp_path_factory, compiler):
    out = tmp_path_factory.mktemp("plant")
    path = build_fmu(Model.PLANT, out, check=False)
    unpacked = out / "unpacked"
    with zipfile.ZipFile(path) as zf:
        zf.extractall(unpacked)
    for so in (unpacked / "binaries" / "linux64").glob("*.so"):
        so.chmod(0o755)
    root = ET.parse(unpacked / "modelDescription.xml").getroot()
    vrs = {sv.get("name"): sv.get("valueReference") for sv in root.iter("ScalarVariable")}
    return unpacked, root.get("guid"), vrs


def test_every_misuse_is_an_error_in_the_c_host(chost, plant):
    unpacked, guid, vrs = plant
    done = subprocess.run(
        [str(chost), "--status-cases", str(unpacked), "EhssPlant", guid, vrs["u"], vrs["x"],
         vrs["m"], "-1"],
        env={}, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    got = dict((name, int(status)) for name, status in
               (line.split() for line in done.stdout.splitlines()))
    assert got == EXPECTED, done.stderr[-3000:]
    log = done.stderr
    # the messages name the variable and value (logging was off: errors are logged anyway)
    for text in ("invalid parameter m = -1.0: must be > 0",
                 f"fmi2SetReal: x (vr {vrs['x']}) is an output",
                 "unknown value reference 99999",
                 "is the Real variable x, not an Integer",
                 "nvr = 1 but the value array is NULL",
                 f"m (vr {vrs['m']}) is a fixed parameter",
                 "is not a live FMU state of EhssPlant",
                 "not an FMU state serialized by EhssPlant",
                 "fmi2DoStep called in state error",
                 "fmi2DoStep called in state terminated",
                 "GUID {wrong} does not match"):
        assert text in log, (text, log[-3000:])
    assert "status=4" not in log


def test_ctrl_c_still_stops_a_native_host(chost, plant):
    """PythonFMU's Py_Initialize installs Python's SIGINT handler, which nothing in a native
    host acts on (measured before the fix: the C host ran on 5 s after SIGINT). The loader
    gives the host its SIGINT disposition back, here the default: terminate."""
    import signal
    import time

    unpacked, guid, vrs = plant
    proc = subprocess.Popen([str(chost), str(unpacked), "EhssPlant", guid, "600.0", "1e-4",
                             vrs["x"]], env={}, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL)
    assert proc.stdout.readline()  # the FMU is instantiated and stepping
    time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    try:
        rc = proc.wait(timeout=20)
    finally:
        proc.kill()
        proc.stdout.close()
    assert rc == -signal.SIGINT
