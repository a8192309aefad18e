"""Test FMU: an integrator ``x' = u`` with the input held over each step.

``x(t + h) = x(t) + h u(t)`` is exact for a held input, so a loop with
:mod:`tpsmc_test_gain` has a closed-form discrete solution.  The output ``x``
has no direct feedthrough from ``u``.

For the error-path tests it fails on purpose: a ``doStep`` that starts at or
after ``fail_at`` (when ``fail_at >= 0``) logs an error and returns a
failure status (``fail_mode = 0``: ``do_step`` returns False, which
PythonFMU reports as fmi2Discard) or raises (``fail_mode = 1``: PythonFMU
reports fmi2Fatal).  Time is counted as ``t0 + n h`` and a communication point that
does not continue the last step is rejected with a logged error.
"""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status

__all__ = ["TpsmcTestIntegrator"]


class TpsmcTestIntegrator(Fmi2Slave):
    """``x' = u``, ``x(t0) = x0``."""

    description = "integrator x' = u (tpsmc test unit)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x0 = 1.0
        self.fail_at = -1.0
        self.fail_mode = 0
        self.u = 0.0
        self.x = 1.0
        self._t = None
        self.register_variable(Real("x0", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed,
                                    description="initial value x(t0)"))
        self.register_variable(Real("fail_at", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed,
                                    description="fail every doStep from this time on (< 0: never)"))
        self.register_variable(Integer("fail_mode", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed,
                                       description="0: return a failure status, 1: raise"))
        self.register_variable(Real("u", causality=Fmi2Causality.input,
                                    variability=Fmi2Variability.continuous,
                                    description="input (held over the step)"))
        self.register_variable(Real("x", causality=Fmi2Causality.output,
                                    variability=Fmi2Variability.continuous,
                                    description="state"))

    def setup_experiment(self, start_time, stop_time, tolerance):
        self._t = start_time

    def exit_initialization_mode(self):
        self.x = self.x0

    def do_step(self, current_time, step_size):
        if self._t is not None and abs(current_time - self._t) > 1e-9 * max(1.0, abs(self._t)):
            self.log(f"doStep at t = {current_time!r} does not continue the last step "
                     f"(expected {self._t!r})", Fmi2Status.error)
            return False
        if self.fail_at >= 0.0 and current_time >= self.fail_at:
            message = (f"integrator told to fail at t = {self.fail_at!r}; doStep at "
                       f"t = {current_time!r} refused")
            if self.fail_mode == 1:
                raise RuntimeError(message)
            self.log(message, Fmi2Status.error)
            return False
        self.x = self.x + step_size * self.u
        self._t = current_time + step_size
        return True
