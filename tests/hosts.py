"""The C hosts the FMU tests run units in, and how to run them (one place for the lookup).

* fmusim (``../shared/tools/fmusim``, built by its ``build.sh``): on ``PATH``, else
  ``$TPSMC_FMUSIM``, else ``/work/fmusim-bin/fmusim``, else ``../fmusim-bin/fmusim``
  beside the repository;
* the FMU Compliance Checker: ``fmuCheck.linux64`` on ``PATH``, else ``$TPSMC_FMUCHECK``,
  else ``../shared/tools/fmucheck/fmuCheck.linux64`` beside the repository;
* libpython, preloaded into a C host for PythonFMU units: the shared library of the
  Python running the tests (``sysconfig``).

Each lookup returns None where the tool is missing; :func:`need` turns that into a
skip with the reason.  :func:`c_host_env` is the environment of a C host that runs
PythonFMU units: libpython preloaded and this Python's numpy on ``PYTHONPATH``.
:func:`compile_c_host` compiles our own C hosts (``tests/native_host/``).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sysconfig
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
#: Our own C hosts (host.c: FMI 2.0, host3.c: FMI 3.0, states.c: the FMU state checks).
NATIVE_HOST = REPO / "tests" / "native_host"
FMUSIM_ENV = "TPSMC_FMUSIM"
FMUCHECK_ENV = "TPSMC_FMUCHECK"


def _executable(path) -> Path | None:
    if path and os.path.isfile(path) and os.access(path, os.X_OK):
        return Path(path)
    return None


def _first(*candidates) -> Path | None:
    for c in candidates:
        found = _executable(c)
        if found is not None:
            return found
    return None


def fmusim() -> Path | None:
    """The fmusim executable, or None."""
    return _first(shutil.which("fmusim"), os.environ.get(FMUSIM_ENV),
                  "/work/fmusim-bin/fmusim", REPO.parent / "fmusim-bin" / "fmusim")


def fmucheck() -> Path | None:
    """The FMU Compliance Checker, or None."""
    return _first(shutil.which("fmuCheck.linux64"), os.environ.get(FMUCHECK_ENV),
                  REPO.parent / "shared" / "tools" / "fmucheck" / "fmuCheck.linux64")


def libpython() -> Path | None:
    """The shared libpython of this interpreter (for LD_PRELOAD), or None."""
    libdir, name = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LDLIBRARY")
    if not (libdir and name and ".so" in name):
        return None
    path = Path(libdir) / name
    return path if path.is_file() else None


MISSING = {
    "fmusim": f"fmusim not found (PATH, ${FMUSIM_ENV}, /work/fmusim-bin/fmusim, "
              f"../fmusim-bin/fmusim; build it with ../shared/tools/fmusim/build.sh)",
    "fmucheck": f"fmuCheck.linux64 not found (PATH, ${FMUCHECK_ENV}, "
                f"../shared/tools/fmucheck/)",
    "libpython": "this Python has no shared libpython to preload into a C host",
}


def need(tool: str) -> Path:
    """The tool ("fmusim", "fmucheck", "libpython"), or skip the test with the reason."""
    found = {"fmusim": fmusim, "fmucheck": fmucheck, "libpython": libpython}[tool]()
    if found is None:
        pytest.skip(MISSING[tool])
    return found


def c_host_env(preload: bool = True) -> dict:
    """The environment of a C host process: with PythonFMU units, libpython preloaded
    and this interpreter's numpy importable (PYTHONMALLOC left to its default)."""
    import numpy

    env = {k: v for k, v in os.environ.items()
           if k not in ("LD_PRELOAD", "PYTHONMALLOC", "PYTHONPATH", "PYTHONHOME")}
    if preload:
        env["LD_PRELOAD"] = str(need("libpython"))
        env["PYTHONPATH"] = str(Path(numpy.__file__).resolve().parent.parent)
    return env


def run(cmd, *, preload=True, cwd=None, timeout=300) -> subprocess.CompletedProcess:
    """Run a C host; stdout and stderr as text."""
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True,
                          env=c_host_env(preload), cwd=cwd, timeout=timeout)


def fmucheck_run(fmu, out_csv, *, stop=0.1, step=1e-3, preload=True):
    """fmuCheck on ``fmu`` (co-simulation): ``(process, warnings, errors)`` as it counts."""
    proc = run([need("fmucheck"), "-k", "cs", "-h", repr(step), "-s", repr(stop),
                "-o", out_csv, fmu], preload=preload)
    text = proc.stdout + proc.stderr
    m = re.search(r"Checker reported:\s*(\d+) Warning\(s\)\s*(\d+) Error\(s\)", text)
    counts = (int(m.group(1)), int(m.group(2))) if m else (None, None)
    return proc, *counts


def fmusim_run(fmu, out_csv, *options, stop=0.1, step=1e-3, preload=True):
    """fmusim on ``fmu`` (co-simulation, the FMU last, as fmusim wants)."""
    return run([need("fmusim"), "--interface-type", "cs", "--stop-time", repr(stop),
                "--output-interval", repr(step), "--output-file", out_csv, *options, fmu],
               preload=preload)


def host_config(extracted, name, n_steps, *, extra=(), record_all=True):
    """The configuration of tests/native_host/host.c for the closed loop of the bundled
    scenario ``name``, from ``extracted(name) -> {"controller": (dir, md), "plant": ...}``:
    ``(text, {kind: {variable: value reference}})``.  Recorded columns: those of
    :data:`fmu_cases.COLS` (``record_all``)."""
    from fmu_cases import COLS
    from tpsmc.runtime.variables import closed_loop_wiring
    from tpsmc.scenario import load_scenario
    sc = load_scenario(name)
    fm = extracted(name)
    lines, vrs = [], {}
    for kind in ("plant", "controller"):
        udir, md = fm[kind]
        so = Path(udir) / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
        lines.append(f"fmu {kind} {so} {md.guid} {Path(udir, 'resources').as_uri()}")
        vrs[kind] = {v.name: v.valueReference for v in md.modelVariables}
    wiring = closed_loop_wiring(sc.plant.n_states)
    for src, dst in wiring.connections:
        (si, sv), (di, dv) = src.split(".", 1), dst.split(".", 1)
        lines.append(f"connect {si} {vrs[si][sv]} {di} {vrs[di][dv]}")
    lines.append("order controller plant")
    if record_all:
        for col in COLS[1:]:
            kind, var = wiring.record[col].split(".", 1)
            lines.append(f"record {kind} {vrs[kind][var]} {col}")
    lines.append(f"run 0 {sc.step!r} {n_steps}")
    lines += list(extra)
    return "\n".join(lines) + "\n", vrs



def compile_c_host(source, out, *, target=None, defines=()) -> Path:
    """Compile the C host ``source`` (a file of :data:`NATIVE_HOST`) into ``out``: C99,
    warnings as errors, against fmpy's FMI headers and the FMI function table of
    ``tpsmc/native/fmi_host.h``.  ``target``: a zig target (``"x86_64-windows-gnu"``) to
    cross-compile with zig, default the system compiler; ``defines``: ``-D`` macros."""
    from tpsmc.export import native as nb
    from tpsmc.export import toolchain

    flags = ["-O2", "-std=c99", "-Wall", "-Wextra", "-Werror", "-I", str(nb.fmi_headers_dir()),
             "-I", str(REPO / "tpsmc" / "native"), *(f"-D{d}" for d in defines)]
    src = str(NATIVE_HOST / source)
    if target is None:
        cmd = [nb.compiler(), *flags, src, "-o", str(out), "-ldl", "-lm"]
    else:
        cmd = [*toolchain.zig_command(), "cc", "-target", target, *flags, src, "-o", str(out)]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return Path(out)
