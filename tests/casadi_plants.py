"""Plant FMUs exported by CasADi, built during the test session (FMI 3.0 Model Exchange).

Each plant is written twice, independently: as CasADi expressions here (the FMU, with
names of its own: ``pend.angle``, ``motor.torque``) and as a plant file in
``tests/plants/`` (``pendulum.toml``, ``arm.toml``).  The tests check that tpsmc finds
them equal, designs from the file and regulates the FMU.

* :func:`build_pendulum`: 2 states, a pendulum with a cubic spring (``sin`` and a
  polynomial term);
* :func:`build_arm`: 3 states, an arm driven through a first-order motor, with a
  square-root friction law (``sin``, ``sqrt`` and a polynomial term).

CasADi's ``DaeBuilder`` writes the FMU's sources into the working directory
(:func:`build` runs it in a scratch folder) and compiles them against FMPy's FMI
headers.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

__all__ = ["PENDULUM", "ARM", "build", "build_pendulum", "build_arm", "casadi_problem"]

#: The pendulum's parameters, by the FMU's names (the plant file's: the part after the dot).
PENDULUM = {"pend.g_over_l": 8.0, "pend.b": 0.1, "pend.k3": 0.5, "motor.gain": 2.0}
#: The arm's parameters.
ARM = {"arm.k": 4.0, "arm.c": 0.3, "arm.d": 0.2, "motor.a": 5.0, "motor.b": 5.0}


def casadi_problem() -> str | None:
    """Why CasADi FMUs cannot be built here (None: they can)."""
    try:
        import casadi  # noqa: F401
    except ImportError:
        return "casadi is not installed (pip install casadi; it is in the test extra)"
    from tpsmc.export.native import compiler
    if compiler() is None:
        return "no C compiler to compile CasADi's FMU sources"
    return None


@contextlib.contextmanager
def _cwd(path: Path):
    old = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(old)


def build(name: str, define, folder: Path) -> Path:
    """``folder/<name>.fmu`` from ``define(dae)`` (a ``casadi.DaeBuilder``)."""
    import casadi as ca
    import fmpy

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    dae = ca.DaeBuilder(name)
    define(dae)
    with _cwd(folder):
        files = dae.export_fmu({"no_warning": True})
        files = dae.compile_fmu(files, {"include_dirs": [str(Path(fmpy.__file__).parent /
                                                              "c-code")]})
        dae.pack_fmu(files, {})
    return folder / f"{name}.fmu"


def _parameters(dae, values: dict) -> dict:
    return {k: dae.add(k, "parameter", "tunable", {"start": v}) for k, v in values.items()}


def _pendulum(dae):
    import casadi as ca
    p = _parameters(dae, PENDULUM)
    angle = dae.add("pend.angle", {"start": 0.0})
    rate = dae.add("pend.rate", {"start": 0.0})
    torque = dae.add("motor.torque", "input", {"start": 0.0})
    dae.eq(dae.der(angle), rate)
    dae.eq(dae.der(rate), -p["pend.g_over_l"] * ca.sin(angle) - p["pend.k3"] * angle ** 3
           - p["pend.b"] * rate + p["motor.gain"] * torque)


def _arm(dae):
    import casadi as ca
    p = _parameters(dae, ARM)
    angle = dae.add("arm.angle", {"start": 0.0})
    rate = dae.add("arm.rate", {"start": 0.0})
    torque = dae.add("motor.torque", {"start": 0.0})
    voltage = dae.add("drive.voltage", "input", {"start": 0.0})
    dae.eq(dae.der(angle), rate)
    dae.eq(dae.der(rate), -p["arm.k"] * ca.sin(angle) - p["arm.d"] * angle ** 3
           - p["arm.c"] * rate * ca.sqrt(1 + rate ** 2) + torque)
    dae.eq(dae.der(torque), -p["motor.a"] * torque + p["motor.b"] * voltage)


def build_pendulum(folder: Path) -> Path:
    """``Pendulum.fmu``: states ``pend.angle``, ``pend.rate``; input ``motor.torque``."""
    return build("Pendulum", _pendulum, folder)


def build_arm(folder: Path) -> Path:
    """``Arm.fmu``: states ``arm.angle``, ``arm.rate``, ``motor.torque``; input
    ``drive.voltage``."""
    return build("Arm", _arm, folder)
