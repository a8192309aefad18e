"""Test FMU: a static gain ``y = k * u`` (direct feedthrough, no state).

Used by the co-simulation tests as the feedback path of an analytic loop.
The output is computed on read, so it reflects the input set in the same
communication point (FMI 2.0 direct feedthrough).
"""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

__all__ = ["TpsmcTestGain"]


class TpsmcTestGain(Fmi2Slave):
    """``y = k * u``."""

    description = "static gain y = k u (tpsmc test unit)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.k = 1.0
        self.u = 0.0
        self.register_variable(Real("k", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable,
                                    description="gain"))
        self.register_variable(Real("u", causality=Fmi2Causality.input,
                                    variability=Fmi2Variability.continuous,
                                    description="input"))
        self.register_variable(Real("y", causality=Fmi2Causality.output,
                                    variability=Fmi2Variability.continuous,
                                    getter=lambda: self.k * self.u,
                                    description="output y = k u"))

    def do_step(self, current_time, step_size):
        return True
