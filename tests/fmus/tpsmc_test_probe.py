"""Test FMU: a probe of what PythonFMU's binary makes of each Python result.

Every method PythonFMU calls raises when its name is in the module-level set
:data:`FAIL` (``"init"`` for the constructor, so fmi2Instantiate and
fmi2Reset), and ``do_step`` returns False when ``"discard"`` is in it.  The
test changes :data:`FAIL` through ``sys.modules`` (the FMU runs in the test's
interpreter) and reads the status each FMI call returns: the table of
docs/fmus.md ("Errors"), on which the TPSMC units' error reporting rests.
"""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

__all__ = ["TpsmcTestProbe", "FAIL"]

#: Names of the methods that raise (and "discard": do_step returns False).
FAIL = set()


def _check(name):
    if name in FAIL:
        raise RuntimeError(f"probe told to fail in {name}")


class TpsmcTestProbe(Fmi2Slave):
    """One output ``x`` (constant 0); fails on demand."""

    description = "probe of PythonFMU's status mapping (tpsmc test unit)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x = 0.0
        self.register_variable(Real("x", causality=Fmi2Causality.output,
                                    variability=Fmi2Variability.continuous))
        _check("init")

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        _check("setup_experiment")

    def enter_initialization_mode(self):
        _check("enter_initialization_mode")

    def exit_initialization_mode(self):
        _check("exit_initialization_mode")

    def do_step(self, current_time, step_size):
        _check("do_step")
        return "discard" not in FAIL

    def terminate(self):
        _check("terminate")

    def get_real(self, vrs):
        _check("get_real")
        return [self.x for _ in vrs]

    def set_real(self, vrs, values):
        _check("set_real")

    def _get_fmu_state(self):
        _check("_get_fmu_state")
        return {"x": self.x}

    def _set_fmu_state(self, state):
        _check("_set_fmu_state")

    @staticmethod
    def _fmu_state_to_bytes(state):
        _check("_fmu_state_to_bytes")
        return b"{}"

    @staticmethod
    def _fmu_state_from_bytes(data):
        _check("_fmu_state_from_bytes")
        return {"x": 0.0}
