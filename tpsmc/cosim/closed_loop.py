"""The project's closed loop: the controller and plant FMUs of a scenario, wired.

:func:`closed_loop` is a :class:`tpsmc.cosim.master.CoSimulation` of the two FMUs
with the connections of :func:`tpsmc.runtime.variables.closed_loop_wiring`
(``plant.x[i] -> controller.x[i]``, ``controller.u -> plant.u``), the
scenario's values as start values (:func:`closed_loop_start_values`, read off
the variable tables) and results in the columns of
:func:`tpsmc.simulate.simulate`.  The SSP export, the container FMU and the
studies use the same wiring and start values.

A scenario with a plant FMU from another tool (``[plant_fmu]``,
:mod:`tpsmc.cosim.plant_fmu`) runs the controller FMU with that FMU instead: the
same connections by the FMU's own names (:func:`loop_wiring`: ``plant.<states[i]>
-> controller.x[i]``, ``controller.u -> plant.<input>``), its ``[plant_fmu.start]``
and ``x(0)`` as start values, through Model Exchange integrated by the master or
through Co-Simulation; the table's ``w`` column is 0 (the FMU has no disturbance).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Mapping

import numpy as np

from ..export.common import controller_config, plant_config
from ..runtime.variables import (CONTROL, DISTURBANCE, STATE, Wiring, closed_loop_wiring,
                                 controller_variables, element, plant_variables)
from ..result import SimulationResult, result_columns
from .fmi import ConfigurationError
from .master import CoSimulation

__all__ = ["closed_loop", "closed_loop_start_values", "closed_loop_layout",
           "check_closed_loop_fmus", "check_start_values", "closed_loop_wiring", "loop_wiring",
           "plant_fmu_wiring", "plant_fmu_options"]


def loop_wiring(scenario) -> Wiring:
    """The connections and recorded columns of the scenario's closed loop:
    :func:`tpsmc.runtime.variables.closed_loop_wiring`, or with a plant FMU
    (``[plant_fmu]``) :func:`plant_fmu_wiring`."""
    spec = scenario.plant_fmu
    if spec is None:
        return closed_loop_wiring(scenario.plant.n_states, scenario.plant.n_inputs)
    return plant_fmu_wiring(spec.states, spec.input)


def plant_fmu_wiring(states, input_name: str) -> Wiring:
    """:func:`tpsmc.runtime.variables.closed_loop_wiring` with a plant FMU's own names for
    ``x[i]`` (``states[i]``) and ``u`` (``input_name``), and no ``w``."""
    wiring = closed_loop_wiring(len(states))
    rename = {f"plant.{element(STATE, j + 1)}": f"plant.{s}" for j, s in enumerate(states)}
    rename[f"plant.{CONTROL}"] = f"plant.{input_name}"
    connections = tuple((rename.get(a, a), rename.get(b, b)) for a, b in wiring.connections)
    record = {c: rename.get(v, v) for c, v in wiring.record.items()
              if v != f"plant.{DISTURBANCE}"}
    return Wiring(len(states), connections, record)


def closed_loop_start_values(scenario, design=None) -> dict:
    """FMU start values that make the controller and plant FMUs run ``scenario``.

    Parameters
    ----------
    scenario : tpsmc.scenario.Scenario
    design : tpsmc.scenario.Design, optional
        Default ``scenario.design()``: its PDC gains become ``K[i,j]``.

    Returns
    -------
    dict
        ``"controller.<name>"`` and ``"plant.<name>"`` for every parameter of the
        two variable tables built for ``scenario`` (:mod:`tpsmc.runtime.variables`),
        with its start value there: the plant parameters (arrays element-wise,
        1-based: ``plant.x0[3]``), the sliding-mode constants, the integer codes
        of ``surface`` and ``adaptation``, the gains ``K[i,j]`` (vertex i, state
        j) and the reference ``ref_*`` (zero when the scenario has none).  With a plant
        FMU (``[plant_fmu]``) the plant's are its ``[plant_fmu.start]`` and its states at
        ``x(0)``, by the FMU's names (``plant.rope.length``).
    """
    design = scenario.design() if design is None else design
    out = {}
    tables = [("controller", controller_variables(controller_config(scenario, design)))]
    if scenario.plant_fmu is None:
        tables.insert(0, ("plant", plant_variables(scenario.plant, plant_config(scenario))))
    else:  # the plant FMU's own start values and x(0), by its names
        from .plant_fmu import open_plant_fmu
        start = open_plant_fmu(scenario).start_values(scenario.plant_params.x0)
        out.update({f"plant.{k}": v for k, v in start.items()})
    for prefix, table in tables:
        out.update({f"{prefix}.{v.name}": v.start for v in table if v.causality == "parameter"})
    return out


def plant_fmu_options(states, interface: str, integrator) -> dict:
    """The arguments of :class:`tpsmc.cosim.master.CoSimulation` that run a plant FMU:
    its ``states`` (connectable whatever their causality) and, through Model Exchange
    (``interface == "me"``), the master's ``integrator``."""
    out = {"states": {"plant": list(states)}}
    if interface == "me":
        out["model_exchange"] = {"plant": integrator}
    return out


def _same_tp_model(data, model, rtol: float = 1e-9) -> bool:
    """True if the TP model ``data`` (``TPModel.to_dict()``) equals ``model`` up to round-off."""
    from ..runtime.tp_model import TPModel
    try:
        other = TPModel.from_dict(data)
    except Exception:  # noqa: BLE001 - any unreadable model is "not the same"
        return False
    if other.n_vertices != model.n_vertices or len(other.U) != len(model.U):
        return False
    scale = max(1.0, float(np.abs(model.core).max()))
    a, b = other.vertex_matrices(), model.vertex_matrices()
    if any(x.shape != y.shape or not np.allclose(x, y, rtol=rtol, atol=rtol * scale)
           for x, y in zip(a, b)):
        return False
    for ta, tb in zip(other.weight_tables(), model.weight_tables()):
        if (ta.U.shape != tb.U.shape or not np.allclose([ta.lo, ta.hi], [tb.lo, tb.hi], rtol=rtol)
                or not np.allclose(ta.U, tb.U, rtol=rtol, atol=rtol)):
            return False
    return True


def _paths(build_result_or_paths) -> tuple[Path, Path]:
    b = build_result_or_paths
    if isinstance(b, Mapping):
        return Path(b["controller"]), Path(b["plant"])
    if isinstance(b, (tuple, list)) and len(b) == 2:
        return Path(b[0]), Path(b[1])
    if hasattr(b, "controller_fmu") and hasattr(b, "plant_fmu"):
        return Path(b.controller_fmu), Path(b.plant_fmu)
    raise ConfigurationError(
        f"expected a BuildResult, a (controller, plant) pair of FMU paths or a mapping "
        f"with 'controller' and 'plant', got {b!r}")


def check_start_values(build_result_or_paths, values) -> dict:
    """``values`` (``{"controller.K[1,2]": ..., "plant.w_seed": ...}``) checked against the
    variables of the controller and plant FMUs with the master's check
    (:meth:`tpsmc.cosim.master.SystemVariables.coerce`), for hosts other than the master (the
    container FMU run by ``fmpy.simulate_fmu``).

    Returns
    -------
    dict
        The same names, the values as the Python values of their FMI types.
    """
    from .archive import read_model_description
    from .system import SystemVariables
    ctrl, plant = _paths(build_result_or_paths)
    system = SystemVariables({name: {v.name: v for v in read_model_description(path).modelVariables}
                              for name, path in (("controller", ctrl), ("plant", plant))})
    checked = {f"{inst}.{v.name}": value for inst, items in system.resolve_values(values).items()
               for v, value in items}
    return {name: checked[name] for name in values}


def check_closed_loop_fmus(build_result_or_paths, scenario, design=None) -> tuple[Path, Path]:
    """The ``(controller, plant)`` FMU paths, checked against ``scenario``.

    The TP model (vertex systems and weighting functions) is baked into the
    controller FMU at build time; everything else is set through start
    values.  A PythonFMU controller's configuration (``resources/tpsmc_controller.json``)
    must therefore hold the scenario's TP model, and the plant FMU the
    scenario's plant model (native FMUs carry no configuration to compare).

    With a plant FMU (``[plant_fmu]``) the plant must be that FMU (the same bytes), and
    its right-hand side must agree with the plant file the controller was designed from
    (:func:`tpsmc.cosim.plant_fmu.check_agreement`; a scenario designed from the FMU has
    none).

    Raises
    ------
    ConfigurationError
        Missing files or FMUs built for a different TP model or plant.
    tpsmc.cosim.plant_fmu.PlantFmuError
        The plant FMU does not fit the scenario or disagrees with the plant file.
    """
    from .archive import ArchiveError, open_archive, read_member

    ctrl, plant = _paths(build_result_or_paths)
    for kind, p in (("controller", ctrl), ("plant", plant)):
        if not p.is_file():
            raise ConfigurationError(f"{kind} FMU not found: {str(p)!r}")
    design = scenario.design() if design is None else design

    def config(path, name):
        where = f"FMU {str(path)!r}"
        with open_archive(path) as zf:
            data = read_member(zf, f"resources/{name}", where, required=False)
        if data is None:
            return None
        try:
            cfg = json.loads(data)
        except (ValueError, UnicodeDecodeError) as exc:
            raise ArchiveError(f"{where}: resources/{name} is not valid JSON ({exc})") from None
        if not isinstance(cfg, dict):
            raise ArchiveError(f"{where}: resources/{name} is not a JSON object")
        return cfg

    hint = f"build the FMUs for it: tpsmc build --scenario {scenario.name}"
    digest = scenario.plant.digest
    ccfg = config(ctrl, "tpsmc_controller.json")
    if ccfg is not None:
        if ccfg.get("plant_digest") != digest:
            raise ConfigurationError(
                f"the controller FMU {ctrl} was built for another plant "
                f"({ccfg.get('plant_model')!r}) than scenario {scenario.name!r} uses "
                f"({scenario.plant.name!r}); {hint}")
        if not _same_tp_model(ccfg.get("tp_model"), design.model):
            raise ConfigurationError(
                f"the controller FMU {ctrl} was built with another TP model (scenario "
                f"{ccfg.get('scenario')!r}, settings {ccfg.get('design_settings', {}).get('tp')}) "
                f"than scenario {scenario.name!r} uses ({scenario.tp}); {hint}")
    if scenario.plant_fmu is not None:
        from .plant_fmu import check_agreement, open_plant_fmu
        fmu = open_plant_fmu(scenario)
        import hashlib
        if hashlib.sha256(plant.read_bytes()).hexdigest() != fmu.digest():
            raise ConfigurationError(
                f"the plant FMU {plant} is not the FMU of scenario {scenario.name!r} "
                f"([plant_fmu] path = {scenario.plant_fmu.path})")
        if not scenario.designed_from_fmu:
            check_agreement(scenario, fmu)
        return ctrl, plant
    pcfg = config(plant, "tpsmc_plant.json")
    if pcfg is not None and pcfg.get("plant_digest") != digest:
        raise ConfigurationError(
            f"the plant FMU {plant} models {pcfg.get('plant_model')!r}, scenario "
            f"{scenario.name!r} the plant {scenario.plant.name!r} (another definition); {hint}")
    return ctrl, plant


def closed_loop_layout(table: np.ndarray, scenario) -> np.ndarray:
    """A closed-loop table in the columns of :func:`tpsmc.simulate.simulate`.

    Parameters
    ----------
    table : structured ndarray
        With ``time`` and, per quantity, either the column name (``x1``, ``u``,
        ...) or the FMU variable (``plant.x[1]``, ``controller.u``, ...) of
        :func:`tpsmc.runtime.variables.closed_loop_wiring`.
    scenario : tpsmc.scenario.Scenario
        ``xd1..xdn`` are its reference evaluated at ``time`` (zero without one).

    Returns
    -------
    structured ndarray
        Columns ``time, x1..xn, xd1..xdn, u, u_eq, u_as, sigma, k, w`` (``w`` 0 with a plant
        FMU, which has no disturbance; m > 1 inputs: each of u .. w as its m channels,
        :func:`tpsmc.result.result_columns`).
    """
    n, m = scenario.plant.n_states, scenario.plant.n_inputs
    cols = result_columns(n, m)
    have = set(table.dtype.names)
    source = {"time": "time", **loop_wiring(scenario).record}
    out = np.empty(len(table), dtype=[(c, float) for c in cols])
    ref = scenario.reference
    t = table["time"]
    xd = np.zeros((len(table), n)) if ref is None else \
        np.array([ref(ti) for ti in t], dtype=float).reshape(len(table), n)
    for c in cols:
        if c.startswith("xd"):
            out[c] = xd[:, int(c[2:]) - 1]
        elif c in have:
            out[c] = table[c]
        elif source.get(c) in have:
            out[c] = table[source[c]]
        elif c == "w" and scenario.plant_fmu is not None:
            out[c] = 0.0  # a plant FMU has no disturbance
        else:
            raise ConfigurationError(
                f"closed-loop table has neither {c!r} nor {source.get(c)!r}; columns: {sorted(have)}")
    return out


class _ClosedLoop(CoSimulation):
    """:class:`CoSimulation` of the project's two FMUs with the simulate() table layout."""

    def __init__(self, paths, scenario, **kwargs):
        self.scenario = scenario
        self.n_states = scenario.plant.n_states
        wiring = loop_wiring(scenario)
        design = kwargs.pop("design", None)
        design = scenario.design() if design is None else design
        if scenario.plant_fmu is not None and not isinstance(paths, (Mapping, tuple, list)) \
                and not hasattr(paths, "plant_fmu"):
            paths = (paths, scenario.plant_fmu.path)  # the controller FMU alone
        ctrl, plant = check_closed_loop_fmus(paths, scenario, design)
        params = closed_loop_start_values(scenario, design)
        params.update(kwargs.pop("parameters", None) or {})
        meta = {"scenario": scenario.name, **kwargs.pop("meta", {})}
        if scenario.plant_fmu is not None:
            from .plant_fmu import open_plant_fmu
            fmu = open_plant_fmu(scenario)
            for key, value in plant_fmu_options(
                    fmu.states, fmu.interface,
                    fmu.integrator(scenario.plant_params.internal_step)).items():
                kwargs.setdefault(key, value)
            meta.setdefault("plant_interface", fmu.interface)
        super().__init__({"plant": plant, "controller": ctrl}, wiring.connections,
                         step=kwargs.pop("step", scenario.step),
                         stop_time=kwargs.pop("stop_time", scenario.stop_time),
                         max_steps=kwargs.pop("max_steps", scenario.max_steps),
                         parameters=params, record=wiring.record, meta=meta, **kwargs)

    def run(self, **kwargs) -> SimulationResult:
        """:meth:`CoSimulation.run`, then the columns of :func:`tpsmc.simulate.simulate`."""
        on_error = kwargs.get("on_error", "raise")
        kwargs["on_error"] = "return"
        res = super().run(**kwargs)
        res.table = closed_loop_layout(res.table, self.scenario)
        if res.error is not None:
            res.error.result = res
            if on_error == "raise":
                raise res.error
        return res


def closed_loop(build_result_or_paths, scenario, **kwargs) -> CoSimulation:
    """The project's controller and plant FMUs wired for ``scenario``.

    Parameters
    ----------
    build_result_or_paths : tpsmc.export.BuildResult or (controller, plant) or mapping
        The two FMUs (``tpsmc.export.build_fmus``); with a plant FMU (``[plant_fmu]``)
        the controller FMU alone may be given (the plant is the scenario's FMU).
    scenario : tpsmc.scenario.Scenario
        Its plant parameters, controller constants, design gains and reference
        become start values (:func:`closed_loop_start_values`); its ``step``
        and ``stop_time`` the defaults of ``run()``.
    **kwargs
        ``design`` (default ``scenario.design()``), and the arguments of
        :class:`~tpsmc.cosim.master.CoSimulation` (``algorithm``, ``order``,
        ``parameters`` (added to the scenario's), ``initial_inputs``, ...).  The
        FMUs are checked with :func:`check_closed_loop_fmus`.

    Returns
    -------
    CoSimulation
        Connections ``plant.x[i] -> controller.x[i]``, ``controller.u ->
        plant.u`` (m > 1 inputs: ``controller.u[j] -> plant.u[j]``); Gauss-Seidel by default (plant outputs read first, then
        the controller, then the plant's input; see :mod:`tpsmc.cosim.master`).  Its
        results have the columns of :func:`tpsmc.simulate.simulate` (time,
        x1..xn, xd1..xdn, u, u_eq, u_as, sigma, k, w), ``xd`` evaluated from
        the scenario's reference at the communication points.
    """
    return _ClosedLoop(build_result_or_paths, scenario, **kwargs)
