"""Runners: "given a parameter dict, run once and return a result table".

Two implementations behind one small interface (:class:`Runner`):

* :class:`FMURunner` (engine ``"fmu"``, the default of a study): the
  controller and plant FMUs in closed loop through the co-simulation master
  :mod:`tpsmc.cosim`; the FMUs are extracted and instantiated once, and
  ``reset()`` between runs;
* :class:`LibraryRunner` (engine ``"library"``): the scenario's pure-Python
  reference loop :meth:`tpsmc.scenario.Scenario.simulate`; the design step
  (TP model, PDC gains) is computed once per design input and reused.

What travels to a Dask worker is a small picklable *spec*
(:class:`LibrarySpec`, :class:`FMUSpec`) and, for FMUs, a payload of FMU bytes
(scattered once to every worker).  :func:`get_runner` keeps one runner per
spec and process (keyed by the spec's content hash), so a worker builds its
runner on the first task and reuses it for every later run.

A run never raises: :meth:`Runner.run` returns a :class:`RunOutput` with a
status ``"ok"``, ``"failed"`` (the run could not be set up or the simulation
stopped for a non-numerical reason, e.g. an invalid parameter value) or
``"diverged"`` (the trajectory became non-finite or left the domain where
the controller is defined), and the reason.
"""

from __future__ import annotations

import atexit
import functools
import hashlib
import time
import traceback
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from ..runtime.errors import shown
from ..result import MAX_STEPS

__all__ = [
    "RunOutput", "Runner", "LibrarySpec", "LibraryRunner", "FMUSpec", "FMURunner",
    "get_runner", "clear_runner_cache", "content_hash", "read_fmu_variables", "describe",
    "model_description",
    "extract_fmu",
    "failure_message", "failure_cause", "library_cause", "harmonic_xd",
]

_CACHE_SIZE = 2
_RUNNERS: "OrderedDict[str, Runner]" = OrderedDict()


def content_hash(data: bytes) -> str:
    """SHA-256 hex digest of ``data``."""
    return hashlib.sha256(data).hexdigest()


@dataclass
class RunOutput:
    """What one run produced.

    Attributes
    ----------
    status : {"ok", "failed", "diverged"}
    message : str
        "" when ok; else the reason (exception type and message).
    table : structured ndarray or None
        Canonical columns (``time``, ``x1..xn``, ``xd1..xdn``, ``u``,
        ``sigma``, ``k``, ...); the rows recorded before a failure, or None.
    sim_time : float
        Wall time (s) of the simulation proper (stepping), without setup.
    setup_time : float
        Wall time (s) of applying the parameters and resetting.
    """

    status: str
    message: str = ""
    table: np.ndarray | None = None
    sim_time: float = 0.0
    setup_time: float = 0.0
    t_end: float | None = None
    """Time reached (None: the last row of ``table``)."""
    metrics: dict | None = None
    """The run's metrics when the runner computed them (the FMUs' online metrics); None:
    computed from ``table``."""
    cause: str = ""
    """Why the run is not ok (:data:`tpsmc.sweep.results.CAUSES`); "" when ok."""
    failed_at: float | None = None
    """The time of the failed call (FMU runs)."""


class Runner:
    """Interface: ``run(params) -> RunOutput``; ``close()`` frees resources."""

    def run(self, params: dict) -> RunOutput:  # pragma: no cover - interface
        raise NotImplementedError

    def close(self) -> None:
        """Release instances and temporary files (the default has none)."""


def check_payload(hashes, payload: dict) -> None:
    """Raise ValueError unless ``payload`` holds the FMU bytes of every role in ``hashes``
    (``(("controller", sha256), ...)``) with those content hashes."""
    for role, digest in dict(hashes).items():
        if role not in payload:
            raise ValueError(f"FMU payload lacks the {role!r} FMU")
        if content_hash(payload[role]) != digest:
            raise ValueError(f"{role} FMU bytes do not match their content hash {digest[:12]}")


def describe(exc: BaseException) -> str:
    """``"ExceptionType: message"``: the ``message`` of a failed run."""
    text = str(exc).strip() or repr(exc)
    return f"{type(exc).__name__}: {text}"


_describe = describe


def failure_message(instance: str, t: float, call: str, status: int, logged: dict,
                    detail: str = "", *, text: str | None = None) -> str:
    """The ``message`` of an FMU run that failed in ``call`` of ``instance`` at ``t``: the
    master's :class:`tpsmc.cosim.FMUCallError` text (``text``, or built from the arguments
    with what ``instance`` logged), then the errors the other instances logged
    (``logged``: instance -> the messages of the run, ``"[Error] category: text"``; the
    last five)."""
    from ..cosim import FMUCallError

    if text is None:
        text = describe(FMUCallError(instance, t, call, status, logged.get(instance, ()),
                                     detail))
    for inst in ("controller", "plant"):
        errors = [m for m in logged.get(inst, ()) if m.startswith(("[Error]", "[Fatal]"))]
        extra = [m for m in errors if m not in text]
        if extra:
            text += f"\n{inst} FMU log:\n" + "\n".join(f"  {m}" for m in extra[-5:])
    return text


def failure_cause(logged: dict, *, setup: bool) -> str:
    """The typed cause of a failed FMU run (:data:`tpsmc.sweep.results.CAUSES`):
    "diverged" when a unit logged an error in the category
    :data:`tpsmc.runtime.variables.LOG_DIVERGED`, else "setup" (the run failed before its
    loop: start values, initialization) or "error"."""
    from ..runtime.variables import LOG_DIVERGED

    tag = f"] {LOG_DIVERGED}: "
    if any(tag in m for ms in logged.values() for m in ms):
        return "diverged"
    return "setup" if setup else "error"


def library_cause(exc: BaseException | None) -> str:
    """The typed cause of a failed library run: "diverged" for
    :func:`tpsmc.runtime.errors.is_divergence`, else "error"."""
    from ..runtime.errors import is_divergence

    return "diverged" if is_divergence(exc) else "error"


# ---------------------------------------------------------------------------
# library runner


@dataclass(frozen=True)
class LibrarySpec:
    """Engine ``"library"``: the scenario (as JSON text of ``Scenario.to_dict(embed_plant=True)``,
    so no file needs to be shared, a plant file included), horizon and step."""

    scenario_data: str
    stop_time: float
    step: float
    max_steps: int = MAX_STEPS  # the bound of one run (the study's steps passed its own)

    @classmethod
    def from_scenario(cls, name_or_path: str, stop_time: float, step: float) -> "LibrarySpec":
        import json

        from ..scenario import load_scenario

        data = json.dumps(load_scenario(name_or_path).to_dict(embed_plant=True), sort_keys=True)
        return cls(data, float(stop_time), float(step))

    def scenario(self):
        import json

        from ..scenario import Scenario

        return Scenario.from_dict(json.loads(self.scenario_data))

    @property
    def key(self) -> str:
        text = (f"library\n{self.stop_time!r}\n{self.step!r}\n{self.max_steps!r}\n"
                f"{self.scenario_data}")
        return content_hash(text.encode())

    def make_runner(self, payload=None) -> "LibraryRunner":
        return LibraryRunner(self)

    def check_names(self, names) -> None:
        """Raise ValueError naming the parameters the scenario does not know."""
        allowed = self.scenario().override_names()
        bad = [n for n in names if _strip_index(n) not in allowed]
        if bad:
            raise ValueError(f"unknown parameter name(s) {shown(bad, 120)} for the library engine; "
                             f"allowed: {', '.join(allowed)}")

    def info(self) -> dict:
        return {"engine": "library", "scenario_sha256": content_hash(self.scenario_data.encode())}


def _strip_index(name: str) -> str:
    return name.split("[", 1)[0] if name.endswith("]") else name


class LibraryRunner(Runner):
    """Runs :meth:`Scenario.simulate` of the spec's scenario with per-run overrides."""

    def __init__(self, spec: LibrarySpec):
        self.spec = spec
        self.base = spec.scenario()
        self._designs: dict = {}
        self._design(self.base)  # the design step belongs to the setup, not to a run

    def _design(self, scenario):
        key = scenario.design_key()
        if key not in self._designs:
            self._designs[key] = scenario.design()
            while len(self._designs) > 8:
                self._designs.pop(next(iter(self._designs)))
        return self._designs[key]

    def run(self, params: dict, *, record_every: int = 0) -> RunOutput:
        started = time.perf_counter()
        try:
            scenario = self.base.with_overrides(dict(params))
            design = self._design(scenario)
        except Exception as exc:  # noqa: BLE001 - a run never raises
            return RunOutput("failed", _describe(exc), None, 0.0, time.perf_counter() - started,
                             cause="setup")
        setup = time.perf_counter() - started
        t0 = time.perf_counter()
        try:
            res = scenario.simulate(h=self.spec.step, stop_time=self.spec.stop_time, design=design,
                                    max_steps=self.spec.max_steps)
        except Exception as exc:  # noqa: BLE001
            cause = library_cause(exc)
            return RunOutput("diverged" if cause == "diverged" else "failed", _describe(exc),
                             None, time.perf_counter() - t0, setup, cause=cause)
        sim = time.perf_counter() - t0
        if res.success:
            return RunOutput("ok", "", res.table, sim, setup)
        cause = library_cause(res.error)
        msg = res.message if res.error is None else f"{type(res.error).__name__}: {res.message}"
        return RunOutput("diverged" if cause == "diverged" else "failed", msg, res.table, sim,
                         setup, cause=cause)


# ---------------------------------------------------------------------------
# FMU runner


@dataclass(frozen=True)
class FMUSpec:
    """Engine ``"fmu"``: the two FMUs by content hash, the start values of every run,
    horizon and step.

    The FMU bytes travel separately (the payload ``{"controller": bytes,
    "plant": bytes}``), scattered once to each worker.  ``start_values``
    (``(("plant.d1", 0.3), ...)``) are applied before each run's own values;
    with a scenario they are :func:`tpsmc.cosim.closed_loop.closed_loop_start_values`
    (computed once, where the study is started, so the workers need neither
    the design step nor cvxpy); without one they are empty and the FMUs run
    with the start values they were built with.
    """

    hashes: tuple  # (("controller", sha256), ("plant", sha256))
    stop_time: float
    step: float
    start_values: tuple = ()
    max_steps: int = MAX_STEPS  # the bound of one run (the study's steps passed its own)
    plant_fmu: tuple = ()
    """A plant FMU from another tool (a scenario's ``[plant_fmu]``): ``(states, input,
    interface, (method, internal_step, tolerance))``, wired by its names
    (:func:`tpsmc.cosim.closed_loop.plant_fmu_wiring`); ``()``: tpsmc's own plant FMU."""

    @property
    def key(self) -> str:
        text = (f"fmu\n{self.hashes!r}\n{self.stop_time!r}\n{self.step!r}\n"
                f"{self.start_values!r}\n{self.max_steps!r}")
        if self.plant_fmu:
            text += f"\n{self.plant_fmu!r}"
        return content_hash(text.encode())

    def make_runner(self, payload) -> "FMURunner":
        return FMURunner(self, payload)

    def check_names(self, names, payload) -> None:
        """Raise ValueError naming the parameters that are not FMU variables."""
        known = {role: {name for name, (causality, _) in read_fmu_variables(data).items()
                        if causality in ("parameter", "input")}
                 for role, data in payload.items()}
        if self.plant_fmu:  # a plant FMU's states take x(0); its input is the loop's
            states, inp = self.plant_fmu[0], self.plant_fmu[1]
            known["plant"] = (known.get("plant", set()) | set(states)) - {inp}
        bad = []
        for n in names:
            inst, _, var = n.partition(".")
            if inst not in known or var not in known[inst]:
                bad.append(n)
        if bad:
            hint = "; ".join(f"{r}: {', '.join(sorted(v))}" for r, v in sorted(known.items()))
            raise ValueError(f"unknown parameter name(s) {shown(bad, 120)} for the FMU engine: "
                             f"names are "
                             f"'instance.variable' with a parameter or input of that FMU "
                             f"({hint})")

    def info(self) -> dict:
        return {"engine": "fmu", "fmu_sha256": dict(self.hashes),
                "start_values_sha256": content_hash(repr(self.start_values).encode())}


@functools.lru_cache(maxsize=8)
def model_description(fmu_bytes: bytes):
    """The fmpy model description of an FMU given as bytes (read in memory, not validated;
    kept for the few FMUs of a study: read once per process, not per check)."""
    import io

    from fmpy.model_description import read_model_description

    return read_model_description(io.BytesIO(fmu_bytes), validate=False)


def read_fmu_variables(fmu_bytes: bytes) -> dict:
    """``{variable: (causality, start)}`` of an FMU given as bytes (read in memory)."""
    md = model_description(fmu_bytes)
    out = {}
    for v in md.modelVariables:
        start = v.start
        if isinstance(start, str) and v.type in ("Real", "Integer", "Enumeration"):
            try:
                start = float(start) if v.type == "Real" else int(start)
            except ValueError:
                pass
        out[v.name] = (v.causality, start)
    return out


def harmonic_xd(values: dict, times: np.ndarray, n: int) -> np.ndarray | None:
    """The controller FMU's internal reference (``ref_offset``, ``ref_sin``, ``ref_cos``,
    ``ref_omega``) at ``times``, or None if the FMU has none."""
    try:
        off = np.array([float(values[f"ref_offset[{i}]"]) for i in range(1, n + 1)])
        sin = np.array([float(values[f"ref_sin[{i}]"]) for i in range(1, n + 1)])
        cos = np.array([float(values[f"ref_cos[{i}]"]) for i in range(1, n + 1)])
        omega = float(values["ref_omega"])
    except (KeyError, TypeError, ValueError):
        return None
    t = np.asarray(times, dtype=float)[:, None]
    return off + sin * np.sin(omega * t) + cos * np.cos(omega * t)


def _with_zero_w(table: np.ndarray) -> np.ndarray:
    out = np.empty(len(table), dtype=table.dtype.descr + [("w", float)])
    for c in table.dtype.names:
        out[c] = table[c]
    out["w"] = 0.0
    return out


def extract_fmu(data: bytes, folder) -> str:
    """Extract the FMU ``data`` (bytes already checked against their hash) into ``folder``,
    a private folder of the cache (:func:`tpsmc.cache.private_tempdir`): what is loaded is
    what was checked, never a file another process could replace; within the bounds of
    :func:`tpsmc.cosim.archive.extract`."""
    from ..cosim.archive import extract

    return str(extract(data, folder))


class FMURunner(Runner):
    """The FMU closed loop through :class:`tpsmc.cosim.CoSimulation`, wired as
    :func:`tpsmc.cosim.closed_loop.closed_loop` (``plant.x[i] -> controller.x[i]``,
    ``controller.u -> plant.u``, Gauss-Seidel); instantiated once, ``reset()``
    between runs (done by :meth:`~tpsmc.cosim.CoSimulation.run`)."""

    def __init__(self, spec: FMUSpec, payload: dict):
        from .. import cosim
        from ..runtime.variables import closed_loop_wiring, input_count, state_count

        self.spec = spec
        check_payload(spec.hashes, payload)
        self.loop = None
        self._tmp = None
        try:
            from .. import cache

            self._tmp = cache.private_tempdir("fmus-")
            with cache.writing(self._tmp):
                paths = {role: extract_fmu(data, self._tmp / role)
                         for role, data in payload.items()}
            ctrl_vars = read_fmu_variables(payload["controller"])
            self._ctrl_start = {k: v for k, (_, v) in ctrl_vars.items()}
            self._ctrl_start.update({k.split(".", 1)[1]: v for k, v in spec.start_values
                                     if k.startswith("controller.")})
            options = {}
            if spec.plant_fmu:  # a plant FMU from another tool, wired by its names
                from ..cosim.closed_loop import plant_fmu_options, plant_fmu_wiring
                from ..cosim.model_exchange import Integrator
                states, inp, interface, integrator = spec.plant_fmu
                self.n = len(states)
                wiring = plant_fmu_wiring(states, inp)
                options = plant_fmu_options(states, interface, Integrator(*integrator))
            else:
                plant_vars = read_fmu_variables(payload["plant"])
                self.n = state_count(plant_vars)
                wiring = closed_loop_wiring(self.n, input_count(plant_vars))
            self.loop = cosim.CoSimulation(
                {"plant": paths["plant"], "controller": paths["controller"]},
                wiring.connections, step=spec.step, stop_time=spec.stop_time,
                parameters=dict(spec.start_values), record=wiring.record,
                max_steps=spec.max_steps, **options)
        except BaseException:
            self.close()
            raise

    def _with_reference(self, table: np.ndarray, params: dict) -> np.ndarray:
        """``table`` with ``xd1..xdn`` = the reference the controller FMU used in this run."""
        values = dict(self._ctrl_start)
        values.update({k.split(".", 1)[1]: v for k, v in params.items()
                       if k.startswith("controller.")})
        xd = harmonic_xd(values, table["time"], self.n)
        names = list(table.dtype.names)
        extra = [f"xd{i}" for i in range(1, self.n + 1) if f"xd{i}" not in names]
        if extra:
            out = np.empty(len(table), dtype=table.dtype.descr + [(c, float) for c in extra])
            for c in names:
                out[c] = table[c]
            table = out
        for i in range(1, self.n + 1):
            table[f"xd{i}"] = 0.0 if xd is None else xd[:, i - 1]
        return table

    def run(self, params: dict, *, record_every: int = 0) -> RunOutput:
        started = time.perf_counter()
        try:
            res = self.loop.run(start_values=dict(params), on_error="return")
        except Exception as exc:  # noqa: BLE001 - e.g. an unknown name or a bad value type
            return RunOutput("failed", _describe(exc), None, time.perf_counter() - started, 0.0,
                             cause="setup")
        sim = res.elapsed  # initialization and stepping, without the reset
        setup = time.perf_counter() - started - sim
        table = self._with_reference(res.table, params)
        if self.spec.plant_fmu and "w" not in table.dtype.names:
            table = _with_zero_w(table)  # a plant FMU has no disturbance
        if res.success:
            return RunOutput("ok", "", table, sim, setup)
        error = res.error
        if error is None:  # pragma: no cover - the master reports failures as FMUCallError
            return RunOutput("failed", res.message, table, sim, setup, cause="error")
        logged = {inst: self.loop.messages(inst) for inst in ("controller", "plant")}
        message = failure_message(error.instance, error.time, error.call, error.status, logged,
                                  text=_describe(error))
        cause = failure_cause(logged, setup=len(table) == 0 and error.call not in
                              ("fmi2GetReal", "fmi2DoStep"))
        return RunOutput("diverged" if cause == "diverged" else "failed", message, table, sim,
                         setup, cause=cause, failed_at=error.time)

    def close(self) -> None:
        if self.loop is not None:
            self.loop.close()
            self.loop = None
        if getattr(self, "_tmp", None) is not None:
            import shutil

            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None


# ---------------------------------------------------------------------------
# per-process cache


def get_runner(spec, payload=None) -> Runner:
    """The runner of ``spec`` in this process, built on first use (LRU of 2)."""
    key = spec.key
    runner = _RUNNERS.get(key)
    if runner is not None:
        _RUNNERS.move_to_end(key)
        return runner
    runner = spec.make_runner(payload)
    _RUNNERS[key] = runner
    while len(_RUNNERS) > _CACHE_SIZE:
        _, old = _RUNNERS.popitem(last=False)
        try:
            old.close()
        except Exception:  # noqa: BLE001 - closing must not fail a run
            traceback.print_exc()
    return runner


def clear_runner_cache() -> None:
    """Close and forget every cached runner of this process (also run at exit)."""
    while _RUNNERS:
        _, runner = _RUNNERS.popitem()
        try:
            runner.close()
        except Exception:  # noqa: BLE001 - best effort at exit
            traceback.print_exc()


atexit.register(clear_runner_cache)
