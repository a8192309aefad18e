"""A plant FMU as a user writes it with PythonFMU (Co-Simulation, FMI 2.0): a cart on a
hardening spring with quadratic drag, pushed by a force, integrated by the classical
RK4 method on substeps of ``solver.step``; its states are outputs that take their
initial values as start values (``initial = "exact"``).  Its names are its own (``cart.position``,
``drive.force``, ``spring.k``); the tests pair it with the plant file
``tests/plants/cart.toml``, written independently of it.
"""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Initial


class UserCart(Fmi2Slave):
    author = "a tpsmc user"
    description = "cart on a hardening spring with quadratic drag"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.values = {"cart.position": 0.5, "cart.velocity": 0.0, "drive.force": 0.0,
                       "cart.mass": 2.0, "spring.k": 3.0, "spring.k3": 1.0, "drag.c": 0.4,
                       "solver.step": 1e-3}
        # the states: outputs that take their initial values as start values
        for name in ("cart.position", "cart.velocity"):
            self.register_variable(Real(
                name, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                initial=Fmi2Initial.exact, getter=lambda n=name: self.values[n],
                setter=lambda v, n=name: self.values.__setitem__(n, v)))
        for name, causality, variability in (
                ("drive.force", Fmi2Causality.input, Fmi2Variability.continuous),
                ("cart.mass", Fmi2Causality.parameter, Fmi2Variability.tunable),
                ("spring.k", Fmi2Causality.parameter, Fmi2Variability.tunable),
                ("spring.k3", Fmi2Causality.parameter, Fmi2Variability.tunable),
                ("drag.c", Fmi2Causality.parameter, Fmi2Variability.tunable),
                ("solver.step", Fmi2Causality.parameter, Fmi2Variability.fixed)):
            self.register_variable(Real(
                name, causality=causality, variability=variability,
                getter=lambda n=name: self.values[n],
                setter=lambda v, n=name: self.values.__setitem__(n, v)))

    def rhs(self, x, v, f):
        p = self.values
        a = (-p["spring.k"] * x - p["spring.k3"] * x ** 3 - p["drag.c"] * abs(v) * v + f)
        return v, a / p["cart.mass"]

    def do_step(self, current_time, step_size):
        n = max(1, int(-(-step_size // self.values["solver.step"])))
        dt = step_size / n
        x, v, f = self.values["cart.position"], self.values["cart.velocity"], \
            self.values["drive.force"]
        for _ in range(n):
            k1 = self.rhs(x, v, f)
            k2 = self.rhs(x + 0.5 * dt * k1[0], v + 0.5 * dt * k1[1], f)
            k3 = self.rhs(x + 0.5 * dt * k2[0], v + 0.5 * dt * k2[1], f)
            k4 = self.rhs(x + dt * k3[0], v + dt * k3[1], f)
            x = x + dt / 6.0 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
            v = v + dt / 6.0 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
        self.values["cart.position"], self.values["cart.velocity"] = x, v
        return True
