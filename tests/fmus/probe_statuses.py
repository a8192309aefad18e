"""Measure what PythonFMU 0.7.0's binary makes of each Python result, in a process of its
own: ``python probe_statuses.py UNZIPPED_PROBE_DIR`` prints one JSON object.

The probe unit (``tpsmc_test_probe.py``) raises on demand, and PythonFMU 0.7.0 mishandles
its references after an exception (docs/fmus.md), so these measurements run apart from the
test process: whatever PythonFMU corrupts dies with this process.  The process ends with
``os._exit`` right after printing (the probe has no exit guard).
"""

import ctypes
import json
import os
import sys

from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

H = 1e-3


def status_of(fn, *args):
    try:
        fn(*args)
    except FMICallException as exc:
        return int(exc.status)
    return 0


def main(udir: str) -> dict:
    md = read_model_description(os.path.join(udir, "modelDescription.xml"))

    def instance(name):
        s = FMU2Slave(guid=md.guid, unzipDirectory=udir,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        s.instantiate()
        return s

    calls = [
        ("fmi2SetupExperiment", "setup_experiment", lambda s, st: s.setupExperiment(startTime=0.0)),
        ("fmi2EnterInitializationMode", "enter_initialization_mode",
         lambda s, st: s.enterInitializationMode()),
        ("fmi2ExitInitializationMode", "exit_initialization_mode",
         lambda s, st: s.exitInitializationMode()),
        ("fmi2DoStep", "do_step", lambda s, st: s.doStep(0.0, H)),
        ("fmi2GetReal", "get_real", lambda s, st: s.getReal([0])),
        ("fmi2SetReal", "set_real", lambda s, st: s.setReal([0], [1.0])),
        ("fmi2GetFMUstate", "_get_fmu_state", lambda s, st: s.getFMUstate()),
        ("fmi2SetFMUstate", "_set_fmu_state", lambda s, st: s.setFMUstate(st)),
        ("fmi2SerializeFMUstate", "_fmu_state_to_bytes", lambda s, st: s.serializeFMUstate(st)),
        ("fmi2DeSerializeFMUstate", "_fmu_state_from_bytes",
         lambda s, st: s.deSerializeFMUstate(b"{}")),
        ("fmi2Terminate", "terminate", lambda s, st: s.terminate()),
    ]
    # fmi2Reset with a failing constructor comes last: PythonFMU then releases its log
    # queue twice, and the next fmi2Instantiate of this process may crash
    last = ("fmi2Reset", "init", lambda s, st: s.reset())
    out = {"statuses": {}, "terminated": {}}
    fail = measure(instance, calls, out)
    fail.add("init")  # the constructor: fmi2Instantiate returns NULL
    try:
        instance("noinit")
        out["instantiate"] = "ok"
    except Exception as exc:  # noqa: BLE001 - what fmpy says is the measurement
        out["instantiate"] = str(exc)
    finally:
        fail.clear()
    for label in ("ok", "discard"):
        s = instance(f"probe_{label}")
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        if label == "discard":
            fail.add("discard")
        try:
            status = status_of(s.doStep, 0.0, H)
        finally:
            fail.clear()
        flag = ctypes.c_int(-1)
        s.fmi2GetBooleanStatus(s.component, 3, ctypes.byref(flag))  # fmi2Terminated
        out["terminated"][label] = {"status": status, "terminated": flag.value}
    measure(instance, [last], out)
    return out


def measure(instance, calls, out):
    """The status of each call of ``calls`` when its Python method raises; returns the
    probe's FAIL set."""
    fail = None
    for call, method, do in calls:
        s = instance(call)
        fail = sys.modules["tpsmc_test_probe"].FAIL
        if call != "fmi2SetupExperiment":
            s.setupExperiment(startTime=0.0)
            s.enterInitializationMode()
            s.exitInitializationMode()
        state = s.getFMUstate()
        fail.add(method)
        try:
            out["statuses"][call] = status_of(do, s, state)
        finally:
            fail.clear()
    return fail


if __name__ == "__main__":
    result = main(sys.argv[1])
    sys.stdout.write(json.dumps(result) + "\n")
    sys.stdout.flush()
    os._exit(0)
