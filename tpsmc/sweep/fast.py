"""The fast path of a study: native FMUs stepped by a compiled driver, no Python per step.

:class:`FastRunner` runs the controller and plant FMUs of a study through their own FMI
2.0 functions, called by a small C library (``tpsmc/native/driver.c``, compiled on first
use into the per-user cache, :mod:`tpsmc.cache`) through ctypes, once per run
(:meth:`FastRunner.run`) or once per block of runs (:meth:`FastRunner.run_block`: the
start values of every run of the block as one matrix per unit and type, the final values
and statuses out as arrays): fmi2Reset, the start values, initialization, the Gauss-Seidel loop of :mod:`tpsmc.cosim.master` for the
wiring of :func:`tpsmc.runtime.variables.closed_loop_wiring` (value references read from the
model descriptions), optional decimated recording into a buffer, and the controller's
metric outputs read at the end (the online metrics, equal to :func:`tpsmc.runtime.metrics.run_metrics`
on the recorded trajectory).

Only native FMI 2.0 units that have the metric outputs take this path
(:func:`fast_path_problem` says why a pair does not); PythonFMU units keep the master
(:class:`tpsmc.sweep.runners.FMURunner`).  Both give the same rows: the same start
values (checked by :meth:`tpsmc.cosim.master.SystemVariables.resolve_values`, the master's own
check), the same loop, the same messages and typed causes.
"""

from __future__ import annotations

import ctypes
import io
import math
import shutil
import subprocess
import time
import zipfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from .. import cache
from ..runtime.variables import (METRIC_OUTPUTS, channel, closed_loop_wiring, input_count,
                                 state_count)
from .runners import (FMUSpec, Runner, RunOutput, check_payload, describe, extract_fmu,
                      failure_cause, failure_message, harmonic_xd, model_description,
                      read_fmu_variables)

__all__ = ["FastSpec", "FastRunner", "fast_path_problem", "driver_library", "load_driver", "CALLS",
           "record_columns"]

#: The FMI calls a run can fail in (the driver's CALL_* codes, in order).
CALLS = ("", "fmi2Reset", "fmi2SetupExperiment", "fmi2SetReal", "fmi2SetInteger",
         "fmi2SetBoolean", "fmi2EnterInitializationMode", "fmi2ExitInitializationMode",
         "fmi2GetReal", "fmi2DoStep", "fmi2Instantiate")
_LOOP_CALLS = ("fmi2GetReal", "fmi2DoStep")
_UNITS = ("controller", "plant")
_STATUS_NAMES = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
#: The driver's sources (tpsmc/native/): the driver, the FMI function table it shares
#: with the C test hosts, the row formatter of the blocks (with its generated constants,
#: :func:`tpsmc.sweep.blocks.c_tables`).
_DRIVER_FILES = ("driver.c", "fmi_host.h", "rows.c")
_DRIVER_FLAGS = ("-O2", "-std=c99", "-Wall", "-Wextra", "-Werror", "-fPIC", "-shared",
                 "-fvisibility=hidden")


# ---------------------------------------------------------------------------
# the compiled driver


class _RunSpec(ctypes.Structure):
    _fields_ = [
        ("t0", ctypes.c_double), ("h", ctypes.c_double), ("stop_time", ctypes.c_double),
        ("n_steps", ctypes.c_longlong),
        ("n_real", ctypes.c_int * 2), ("real_vr", ctypes.POINTER(ctypes.c_uint) * 2),
        ("real_value", ctypes.POINTER(ctypes.c_double) * 2),
        ("n_integer", ctypes.c_int * 2), ("integer_vr", ctypes.POINTER(ctypes.c_uint) * 2),
        ("integer_value", ctypes.POINTER(ctypes.c_int) * 2),
        ("n_boolean", ctypes.c_int * 2), ("boolean_vr", ctypes.POINTER(ctypes.c_uint) * 2),
        ("boolean_value", ctypes.POINTER(ctypes.c_int) * 2),
        ("n_x", ctypes.c_int), ("plant_x_vr", ctypes.POINTER(ctypes.c_uint)),
        ("ctrl_x_vr", ctypes.POINTER(ctypes.c_uint)), ("n_u", ctypes.c_int),
        ("plant_u_vr", ctypes.POINTER(ctypes.c_uint)),
        ("n_ctrl_read", ctypes.c_int), ("ctrl_read_vr", ctypes.POINTER(ctypes.c_uint)),
        ("n_plant_read", ctypes.c_int), ("plant_read_vr", ctypes.POINTER(ctypes.c_uint)),
        ("n_final", ctypes.c_int), ("final_vr", ctypes.POINTER(ctypes.c_uint)),
        ("final_value", ctypes.POINTER(ctypes.c_double)),
        ("every", ctypes.c_longlong), ("record", ctypes.POINTER(ctypes.c_double)),
        ("record_capacity", ctypes.c_longlong),
    ]


class _RunResult(ctypes.Structure):
    _fields_ = [("status", ctypes.c_int), ("unit", ctypes.c_int), ("call", ctypes.c_int),
                ("time", ctypes.c_double), ("rows", ctypes.c_longlong),
                ("recorded", ctypes.c_longlong), ("elapsed", ctypes.c_double)]


#: The start values of a kind in a _RunSpec: its count and value-reference fields.
_START_FIELDS = {"Real": ("n_real", "real_vr"), "Integer": ("n_integer", "integer_vr"),
                 "Boolean": ("n_boolean", "boolean_vr")}

_RESULT_DTYPE = np.dtype({
    "names": [f for f, _ in _RunResult._fields_],
    "formats": [{ctypes.c_int: np.int32, ctypes.c_double: np.float64,
                 ctypes.c_longlong: np.int64}[t] for _, t in _RunResult._fields_],
    "offsets": [getattr(_RunResult, f).offset for f, _ in _RunResult._fields_],
    "itemsize": ctypes.sizeof(_RunResult)})

_LIBRARY = None


def driver_library() -> Path:
    """The compiled driver (``driver.c``) in the per-user cache, compiled on first use.

    Keyed by the SHA-256 of its sources (:data:`_DRIVER_FILES`), the FMI headers, the
    compiler and its flags; the library's own hash is kept beside it and checked before it
    is loaded.

    Raises
    ------
    tpsmc.export.native.NativeBuildError
        No C compiler, or the compilation failed.
    """
    from ..export.native import NativeBuildError, compiler, fmi_headers_dir

    native = resources.files("tpsmc") / "native"
    from .blocks import c_tables

    files = {name: (native / name).read_bytes() for name in _DRIVER_FILES}
    files["rows_tables.h"] = c_tables().encode()
    cc = compiler()
    if cc is None:
        raise NativeBuildError("the study driver needs a C compiler ($CC, gcc or cc)")
    hdr = fmi_headers_dir()
    headers = b"".join((hdr / h).read_bytes() for h in
                       ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"))
    key = cache.sha256(b"".join(files.values()) + headers
                       + repr((cc, _DRIVER_FLAGS)).encode())[:32]
    folder = cache.cache_dir("driver")
    lib = folder / f"driver-{key}.so"
    digest_file = folder / f"driver-{key}.sha256"
    try:
        digest = digest_file.read_text().strip()
    except OSError:
        digest = ""
    if digest and cache.read_verified(lib, digest) is not None:
        return lib
    tmp = cache.private_tempdir("driver-")
    try:
        with cache.writing(tmp):
            for name, data in files.items():
                (tmp / name).write_bytes(data)
        out = tmp / "driver.so"
        cmd = [cc, *_DRIVER_FLAGS, "-I", str(hdr), "-I", ".", "driver.c", "rows.c", "-o",
               out.name, "-ldl"]
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp)
        if proc.returncode != 0 or not out.is_file():
            raise NativeBuildError(f"compiling the study driver failed (exit {proc.returncode}):"
                                   f"\n{' '.join(cmd)}\n{proc.stderr.strip()}")
        data = out.read_bytes()
        cache.write_atomic(lib, data)
        cache.write_atomic(digest_file, cache.sha256(data).encode())
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return lib


def load_driver():
    """The compiled driver loaded through ctypes (once per process), its functions typed."""
    global _LIBRARY
    if _LIBRARY is None:
        lib = ctypes.CDLL(str(driver_library()))
        lib.tpsmc_driver_open.restype = ctypes.c_void_p
        lib.tpsmc_driver_open.argtypes = [ctypes.POINTER(ctypes.c_char_p)] * 3 + [
            ctypes.c_char_p, ctypes.c_int]
        lib.tpsmc_driver_close.restype = None
        lib.tpsmc_driver_close.argtypes = [ctypes.c_void_p]
        lib.tpsmc_driver_run.restype = ctypes.c_int
        lib.tpsmc_driver_run.argtypes = [ctypes.c_void_p, ctypes.POINTER(_RunSpec),
                                         ctypes.POINTER(_RunResult),
                                         ctypes.POINTER(ctypes.c_double),
                                         ctypes.POINTER(ctypes.c_double)]
        p = ctypes.c_void_p
        lib.tpsmc_driver_run_block.restype = ctypes.c_longlong
        lib.tpsmc_driver_run_block.argtypes = [p, ctypes.POINTER(_RunSpec), ctypes.c_longlong,
                                               p, p, p, p, p, p, p, p]
        lib.tpsmc_format_rows.restype = ctypes.c_int
        lib.tpsmc_format_rows.argtypes = [
            ctypes.c_longlong, ctypes.c_int, p, ctypes.c_int, p, p, ctypes.c_char_p,
            ctypes.c_char_p, p, ctypes.c_int, ctypes.c_int, ctypes.c_char_p, p, p, p, p, p, p]
        lib.tpsmc_hash_rows.restype = ctypes.c_int
        lib.tpsmc_hash_rows.argtypes = [ctypes.c_longlong, ctypes.c_int, p, ctypes.c_char_p,
                                        p, ctypes.c_int, ctypes.c_int, ctypes.c_char_p, p]
        lib.tpsmc_format_doubles.restype = None
        lib.tpsmc_format_doubles.argtypes = [ctypes.c_longlong, p, ctypes.c_int,
                                             ctypes.c_char_p, p]
        lib.tpsmc_driver_message_count.restype = ctypes.c_long
        lib.tpsmc_driver_message_count.argtypes = [ctypes.c_void_p, ctypes.c_int]
        lib.tpsmc_driver_message.restype = ctypes.c_int
        lib.tpsmc_driver_message.argtypes = [
            ctypes.c_void_p, ctypes.c_int, ctypes.c_long, ctypes.POINTER(ctypes.c_int),
            ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_int]
        _LIBRARY = lib
    return _LIBRARY


# ---------------------------------------------------------------------------
# which FMUs can take the fast path


def _binary(md) -> str:
    return f"binaries/linux64/{md.coSimulation.modelIdentifier}.so"


def fast_path_problem(payload: dict) -> str | None:
    """Why the FMUs ``{"controller": bytes, "plant": bytes}`` cannot take the fast path
    (None when they can): both must be native FMI 2.0 Co-Simulation units with a linux64
    binary, the controller with the metric outputs, on an x86-64 Linux host with a C
    compiler."""
    from ..export import toolchain
    from ..export.native import native_unavailable_reason

    if not toolchain.host_is_build_platform():
        return "the compiled driver runs on x86-64 Linux only"
    reason = native_unavailable_reason()
    if reason:
        return reason
    for role in _UNITS:
        data = payload.get(role)
        if data is None:
            return f"no {role} FMU"
        try:
            md = model_description(data)
        except Exception as exc:  # noqa: BLE001 - any unreadable FMU keeps the master
            return f"the {role} FMU cannot be read: {exc}"
        if md.fmiVersion != "2.0" or md.coSimulation is None:
            return f"the {role} FMU is not an FMI 2.0 Co-Simulation FMU"
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            names = set(zf.namelist())
        if "resources/slavemodule.txt" in names:
            return f"the {role} FMU is a PythonFMU unit (they run in the master)"
        if _binary(md) not in names:
            return f"the {role} FMU has no linux64 binary"
        variables = {v.name for v in md.modelVariables}
        if role == "controller":
            missing = [m for m in METRIC_OUTPUTS if m not in variables]
            if missing:
                return (f"the controller FMU has no metric outputs {missing} (built by an "
                        f"older tpsmc)")
    return None


# ---------------------------------------------------------------------------
# the runner


#: Columns a study can record (``[record] columns``): the closed loop's table columns.
def record_columns(n: int, m: int = 1) -> list[str]:
    """The columns of a recorded trajectory of an ``n``-state, ``m``-input loop (besides
    ``time``)."""
    from ..result import result_columns

    return [c for c in result_columns(n, m) if c != "time"]


@dataclass(frozen=True)
class FastSpec(FMUSpec):
    """:class:`FMUSpec` of the fast path (the same FMUs, start values, horizon and step)."""

    @property
    def key(self) -> str:
        return "fast-" + super().key

    def make_runner(self, payload) -> Runner:
        """The compiled driver; where it cannot be compiled or loaded (a worker without a C
        compiler), the master over the same FMUs, which gives the same rows."""
        from ..export.native import NativeBuildError
        from .runners import FMURunner

        try:
            return FastRunner(self, payload)
        except cache.CacheError:  # the cache cannot be written: no other runner can run
            raise
        except (NativeBuildError, OSError) as exc:
            import warnings

            warnings.warn(f"the study driver is not available here ({exc}); this worker runs "
                          f"the FMUs in the Python master", RuntimeWarning, stacklevel=2)
            return FMURunner(self, payload)


def _u32(values):
    return (ctypes.c_uint * max(1, len(values)))(*values)


class FastRunner(Runner):
    """One instance of each FMU in the compiled driver, ``fmi2Reset`` between runs.

    ``run(..., record_every=k)`` returns the recorded rows already decimated
    (``records_decimated``).

    Parameters
    ----------
    spec : FastSpec
    payload : dict of bytes
        The FMU bytes; checked against the spec's hashes, extracted from these very bytes
        into a private folder of the cache.
    """

    records_decimated = True

    def __init__(self, spec: FMUSpec, payload: dict):
        from ..cosim.system import SystemVariables

        self.spec = spec
        self._driver = None
        self._tmp = None
        check_payload(spec.hashes, payload)
        problem = fast_path_problem(payload)
        if problem:
            raise ValueError(f"the FMUs cannot take the compiled driver: {problem}")
        lib = load_driver()
        self._lib = lib
        try:
            self._tmp = cache.private_tempdir("fmus-")
            mds, libs, guids, uris = {}, [], [], []
            for role in _UNITS:
                data = payload[role]
                md = model_description(data)
                folder = self._tmp / role
                with cache.writing(self._tmp):  # from the verified bytes, into a private folder
                    extract_fmu(data, folder)
                mds[role] = md
                libs.append(str(folder / _binary(md)).encode())
                guids.append(md.guid.encode())
                uris.append((folder / "resources").as_uri().encode())
            self.system = SystemVariables({r: {v.name: v for v in md.modelVariables}
                                           for r, md in mds.items()})
            plant_vars = read_fmu_variables(payload["plant"])
            self.n, self.m = state_count(plant_vars), input_count(plant_vars)
            self._ctrl_start = {k: v for k, (_, v) in read_fmu_variables(
                payload["controller"]).items()}
            self._ctrl_start.update({k.split(".", 1)[1]: v for k, v in spec.start_values
                                     if k.startswith("controller.")})
            self._base = dict(spec.start_values)
            self._prepare_base()
            self._n_steps = round(spec.stop_time / spec.step)
            self._wire(mds)
            err = ctypes.create_string_buffer(2048)
            arr = lambda xs: (ctypes.c_char_p * 2)(*xs)  # noqa: E731
            handle = lib.tpsmc_driver_open(arr(libs), arr(guids), arr(uris), err, len(err))
            if not handle:
                raise RuntimeError(f"the study driver cannot load the FMUs: "
                                   f"{err.value.decode(errors='replace')}")
            self._driver = handle
        except BaseException:
            self.close()
            raise

    # -- set-up ----------------------------------------------------------------
    def _wire(self, mds) -> None:
        wiring = closed_loop_wiring(self.n, self.m)
        vr = {role: {v.name: v.valueReference for v in md.modelVariables}
              for role, md in mds.items()}

        def ref(name):
            inst, var = name.split(".", 1)
            return vr[inst][var]

        to_ctrl = [(s, d) for s, d in wiring.connections if s.startswith("plant.")]
        to_plant = [(s, d) for s, d in wiring.connections if s.startswith("controller.")]
        if len(to_plant) != self.m:
            raise ValueError(f"the closed loop must feed m = {self.m} controller outputs to "
                             f"the plant, got {to_plant}")
        # controller reads: u first (fed to the plant), then the other outputs it records
        fed = [s.split(".", 1)[1] for s, _ in to_plant]
        self._ctrl_names = fed + [v.split(".", 1)[1] for v in wiring.record.values()
                                  if v.startswith("controller.") and v.split(".", 1)[1] not in fed]
        self._plant_names = [s.split(".", 1)[1] for s, _ in to_ctrl] + [
            v.split(".", 1)[1] for v in wiring.record.values()
            if v.startswith("plant.") and v not in dict(to_ctrl)]
        self._record_map = {}   # table column -> ("controller" | "plant", position)
        for col, name in wiring.record.items():
            inst, var = name.split(".", 1)
            names = self._ctrl_names if inst == "controller" else self._plant_names
            self._record_map[col] = (inst, names.index(var))
        self._n_x = len(to_ctrl)
        self._plant_x_vr = _u32([ref(s) for s, _ in to_ctrl])
        self._ctrl_x_vr = _u32([ref(d) for _, d in to_ctrl])
        self._plant_u_vr = _u32([ref(d) for _, d in to_plant])
        self._ctrl_read_all = _u32([vr["controller"][c] for c in self._ctrl_names])
        self._ctrl_read_u = _u32([vr["controller"][c] for c in fed])
        self._plant_read = _u32([vr["plant"][p] for p in self._plant_names])
        self._k_names = [channel("k", j, self.m) for j in range(1, self.m + 1)]
        self._final_names = list(METRIC_OUTPUTS) + self._k_names
        self._final_vr = _u32([vr["controller"][m] for m in self._final_names])
        self._final = (ctypes.c_double * len(self._final_names))()
        self._cvals = (ctypes.c_double * len(self._ctrl_names))()
        self._pvals = (ctypes.c_double * len(self._plant_names))()
        t = self._template = _RunSpec()
        spec = self.spec
        t.t0, t.h, t.stop_time = 0.0, spec.step, spec.stop_time
        t.n_steps = round(spec.stop_time / spec.step)
        t.n_x, t.plant_x_vr, t.ctrl_x_vr = self._n_x, self._plant_x_vr, self._ctrl_x_vr
        t.n_u, t.plant_u_vr = self.m, self._plant_u_vr
        t.n_ctrl_read, t.ctrl_read_vr = self.m, self._ctrl_read_u
        t.n_plant_read, t.plant_read_vr = len(self._plant_names), self._plant_read
        t.n_final, t.final_vr, t.final_value = len(self._final_names), self._final_vr, \
            self._final

    def _arrays(self, resolved: dict):
        """ctypes arrays of the start values ``{instance: [(variable, value), ...]}``."""
        out = []
        for role in _UNITS:
            kinds = {"Real": ([], []), "Integer": ([], []), "Boolean": ([], [])}
            for v, value in resolved.get(role, []):
                kind = "Integer" if v.type == "Enumeration" else v.type
                if kind not in kinds:
                    raise ValueError(f"{role}.{v.name}: a {v.type} cannot be set by the driver")
                kinds[kind][0].append(v.valueReference)
                kinds[kind][1].append(value)
            out.append(kinds)
        return out

    # -- a run -----------------------------------------------------------------
    def _prepare_base(self) -> None:
        """The spec's start values as per-unit arrays, once (a run patches its own)."""
        resolved = self.system.resolve_values(self._base)  # checked once, as the master does
        self._slots = {}   # (unit, kind) -> {vr: position}
        self._base_arrays = {}
        for i, kinds in enumerate(self._arrays(resolved)):
            for kind, (vrs, vals) in kinds.items():
                self._slots[(i, kind)] = {vr: j for j, vr in enumerate(vrs)}
                self._base_arrays[(i, kind)] = (list(vrs), list(vals))

    def _start_arrays(self, params: dict):
        """ctypes arrays of the start values of a run: the spec's, then ``params`` (checked by
        :meth:`tpsmc.cosim.master.SystemVariables.resolve_values`, the master's check)."""
        resolved = self.system.resolve_values(params)
        patch = self._arrays(resolved)
        out = []
        for i in range(2):
            kinds = {}
            for kind in ("Real", "Integer", "Boolean"):
                vrs, vals = self._base_arrays[(i, kind)]
                extra_vrs, extra_vals = patch[i][kind]
                if extra_vrs:
                    vrs, vals = list(vrs), list(vals)
                    slots = self._slots[(i, kind)]
                    for vr, v in zip(extra_vrs, extra_vals):
                        j = slots.get(vr)
                        if j is None:
                            vrs.append(vr)
                            vals.append(v)
                        else:
                            vals[j] = v
                kinds[kind] = (vrs, vals)
            out.append(kinds)
        return out

    def run(self, params: dict, *, record_every: int = 0) -> RunOutput:
        """One run with the start values ``params`` (over the spec's); ``record_every`` > 0
        records every that many communication points (and the last) in ``table``."""
        started = time.perf_counter()
        try:
            arrays = self._start_arrays(params)
        except Exception as exc:  # noqa: BLE001 - the master's check, the master's message
            return RunOutput("failed", describe(exc), None, 0.0, time.perf_counter() - started,
                             cause="setup")
        n_steps = self._n_steps
        rs = _RunSpec()
        ctypes.pointer(rs)[0] = self._template  # the fields every run shares
        keep = []
        for i, kinds in enumerate(arrays):
            for kind, (vrs, vals) in kinds.items():
                if not vrs:
                    continue
                vr_arr = _u32(vrs)
                if kind == "Real":
                    val_arr = (ctypes.c_double * len(vals))(*vals)
                    rs.n_real[i], rs.real_vr[i], rs.real_value[i] = len(vrs), vr_arr, val_arr
                elif kind == "Integer":
                    val_arr = (ctypes.c_int * len(vals))(*vals)
                    rs.n_integer[i], rs.integer_vr[i] = len(vrs), vr_arr
                    rs.integer_value[i] = val_arr
                else:
                    val_arr = (ctypes.c_int * len(vals))(*[int(bool(v)) for v in vals])
                    rs.n_boolean[i], rs.boolean_vr[i] = len(vrs), vr_arr
                    rs.boolean_value[i] = val_arr
                keep += [vr_arr, val_arr]
        if record_every:
            rs.n_ctrl_read, rs.ctrl_read_vr = len(self._ctrl_names), self._ctrl_read_all
        buf = None
        if record_every:
            rows = n_steps // record_every + 2
            width = 1 + rs.n_ctrl_read + rs.n_plant_read
            buf = np.empty((rows, width))
            rs.every = record_every
            rs.record = buf.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
            rs.record_capacity = rows
        res = _RunResult()
        setup = time.perf_counter() - started
        self._lib.tpsmc_driver_run(self._driver, ctypes.byref(rs), ctypes.byref(res),
                                   self._cvals, self._pvals)
        table = None if buf is None else self._table(buf[:res.recorded], params)
        final = [float(v) for v in self._final] if res.status == 0 else None
        return self._output(res.status, res.unit, res.call, res.time, res.rows, res.elapsed,
                            final, setup, table)

    def _output(self, status, unit, call, t, rows, elapsed, final, setup, table) -> RunOutput:
        """The :class:`RunOutput` of a run the driver returned (its status, failing unit,
        call and time, rows exchanged, elapsed time, final values), as the master's."""
        spec = self.spec
        t_end = spec.step * (rows - 1) if rows else math.nan
        if status == 0:
            vals = dict(zip(self._final_names, final))
            metrics = {m: float(vals[m]) for m in METRIC_OUTPUTS if m != "last_outside_time"}
            metrics["k_final"] = max(float(vals[k]) for k in self._k_names)
            return RunOutput("ok", "", table, elapsed, setup, t_end=t_end, metrics=metrics)
        unit = _UNITS[unit] if 0 <= unit < 2 else "driver"
        call = CALLS[call] if 0 <= call < len(CALLS) else str(call)
        logged = {u: self._messages(i) for i, u in enumerate(_UNITS)}
        detail = f"step size {spec.step!r} s" if call == "fmi2DoStep" else ""
        message = failure_message(unit, t, call, status, logged, detail)
        cause = failure_cause(logged, setup=rows == 0 and call not in _LOOP_CALLS)
        status = "diverged" if cause == "diverged" else "failed"
        return RunOutput(status, message, table, elapsed, setup, t_end=t_end, cause=cause,
                         failed_at=t)

    # -- a block of runs -------------------------------------------------------
    def _block_starts(self, fixed: dict, names: list, columns: list):
        """The start values of a block: ``{(unit, kind): (vrs, matrix)}`` (the spec's
        values, ``fixed``, then the varied ``columns``), or None when a value is refused by
        :meth:`tpsmc.cosim.master.SystemVariables.resolve_values` (the master's check; the
        runs then go one by one for its message).  A column is checked at its least and
        greatest value (the checks are monotone: type, range, declared bounds), and
        integer and boolean variables for integral and 0/1 values."""
        try:
            patch = self._arrays(self.system.resolve_values(fixed))
            varied = []
            for name, col in zip(names, columns):
                values, kind = col
                inst, var = self.system.variable(name)
                fmi = "Integer" if var.type == "Enumeration" else var.type
                if not np.isfinite(values).all():
                    return None
                cast = int if kind == "int" else float
                for v in {float(values.min()), float(values.max())}:
                    self.system.resolve_values({name: cast(v)})
                if fmi in ("Integer", "Boolean") and not (values == np.round(values)).all():
                    return None
                if fmi == "Boolean" and not np.isin(values, (0.0, 1.0)).all():
                    return None
                if fmi not in ("Real", "Integer", "Boolean"):
                    return None
                varied.append((_UNITS.index(inst), fmi, var.valueReference, values))
        except Exception:  # noqa: BLE001 - any refusal: the runs one by one, the master's check
            return None
        n = len(columns[0][0]) if columns else 0
        out = {}
        for i in range(2):
            for kind in ("Real", "Integer", "Boolean"):
                vrs, vals = self._base_arrays[(i, kind)]
                vrs, cols = list(vrs), list(vals)
                slots = dict(self._slots[(i, kind)])
                sets = [(vr, v) for vr, v in zip(*patch[i][kind])] + [
                    (vr, col) for u, k, vr, col in varied if u == i and k == kind]
                for vr, v in sets:
                    j = slots.get(vr)
                    if j is None:
                        slots[vr] = len(vrs)
                        vrs.append(vr)
                        cols.append(v)
                    else:
                        cols[j] = v
                dtype = np.float64 if kind == "Real" else np.int32
                m = np.empty((n, max(1, len(vrs))), dtype=dtype)
                for j, v in enumerate(cols):
                    m[:, j] = int(bool(v)) if kind == "Boolean" and np.isscalar(v) else v
                out[(i, kind)] = (vrs, m)
        return out

    def run_block(self, fixed: dict, names: list, columns: list):
        """Runs of the start values ``fixed`` and the varied ``columns``
        (``[(float64 array, kind), ...]`` of ``names``, one row per run), all in one call
        of the driver (``tpsmc_driver_run_block``; after a failed run, its messages are read
        and the block goes on after it).

        Returns None when a value needs the master's check run by run (:meth:`run` then);
        else ``(ok, final, wall, sim_time, t_end, failures)``: whether each run completed,
        the final values (:attr:`final_names`), the wall time of each run in the driver
        (reset to the end), its stepping time (:attr:`RunOutput.sim_time`), its end time,
        and ``{run: RunOutput}`` of the runs that did not complete."""
        starts = self._block_starts(fixed, names, columns)
        if starts is None:
            return None
        n = len(columns[0][0]) if columns else 0
        rs = _RunSpec()
        ctypes.pointer(rs)[0] = self._template
        keep = []   # the value-reference arrays the spec points to
        for (i, kind), (vrs, _) in starts.items():
            count, field = _START_FIELDS[kind]
            keep.append(_u32(vrs))
            getattr(rs, count)[i] = len(vrs)
            getattr(rs, field)[i] = keep[-1]
        ptrs = {kind: (ctypes.c_void_p * 2)() for kind in _START_FIELDS}
        n_final = len(self._final_names)
        results = np.zeros(max(1, n), dtype=_RESULT_DTYPE)
        final = np.full((max(1, n), n_final), np.nan)
        wall = np.zeros(max(1, n))
        failures = {}
        r = 0
        while r < n:
            for (i, kind), (_, m) in starts.items():  # the start values of run r on
                ptrs[kind][i] = m.ctypes.data + r * m.strides[0]
            done = self._lib.tpsmc_driver_run_block(
                self._driver, ctypes.byref(rs), n - r, ptrs["Real"], ptrs["Integer"],
                ptrs["Boolean"], results[r:].ctypes.data, final[r:].ctypes.data,
                wall[r:].ctypes.data, ctypes.addressof(self._cvals),
                ctypes.addressof(self._pvals))
            r += int(done)
            last = results[r - 1]
            if done and last["status"] != 0:
                failures[r - 1] = self._output(int(last["status"]), int(last["unit"]),
                                               int(last["call"]), float(last["time"]),
                                               int(last["rows"]), float(last["elapsed"]),
                                               None, 0.0, None)
            elif not done:  # pragma: no cover - the driver runs at least one run
                raise RuntimeError("the study driver ran no run of the block")
        results, final, wall = results[:n], final[:n], wall[:n]
        t_end = np.where(results["rows"] > 0, self.spec.step * (results["rows"] - 1), np.nan)
        return results["status"] == 0, final, wall, results["elapsed"].copy(), t_end, failures

    @property
    def final_names(self) -> list[str]:
        """The controller outputs read at the end of a run: the metric outputs and ``k``."""
        return list(self._final_names)

    def _messages(self, unit: int) -> list[str]:
        """The messages unit logged in the last run, as the master keeps them
        (``"[Error] category: text"``)."""
        lib, out = self._lib, []
        st = ctypes.c_int()
        cat = ctypes.create_string_buffer(64)
        text = ctypes.create_string_buffer(2048)
        count = lib.tpsmc_driver_message_count(self._driver, unit)
        for j in range(min(count, 32)):
            if lib.tpsmc_driver_message(self._driver, unit, j, ctypes.byref(st), cat, len(cat),
                                        text, len(text)):
                label = _STATUS_NAMES[st.value] if 0 <= st.value < 6 else str(st.value)
                c = cat.value.decode(errors="replace")
                out.append(f"[{label}] {c + ': ' if c else ''}"
                           f"{text.value.decode(errors='replace')}")
        return out

    def _table(self, buf: np.ndarray, params: dict) -> np.ndarray:
        """The recorded rows in the columns of :func:`tpsmc.result.result_columns`."""
        from ..result import result_columns

        cols = result_columns(self.n, self.m)
        table = np.empty(len(buf), dtype=[(c, float) for c in cols])
        table["time"] = buf[:, 0]
        nc = len(self._ctrl_names)
        for col, (inst, pos) in self._record_map.items():
            table[col] = buf[:, 1 + pos] if inst == "controller" else buf[:, 1 + nc + pos]
        values = dict(self._ctrl_start)
        values.update({k.split(".", 1)[1]: v for k, v in params.items()
                       if k.startswith("controller.")})
        xd = harmonic_xd(values, table["time"], self.n)
        for i in range(1, self.n + 1):
            table[f"xd{i}"] = 0.0 if xd is None else xd[:, i - 1]
        return table

    def close(self) -> None:
        if self._driver is not None:
            self._lib.tpsmc_driver_close(self._driver)
            self._driver = None
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None
