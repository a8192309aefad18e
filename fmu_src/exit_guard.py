"""A guard against PythonFMU 0.7.0's double release of its interpreter state at exit.

Standard library only: the build copies it into the FMUs' private runtime
package (``fmu_glue`` guards each TPSMC binary on its first instance), and
``fmu_src.exit_guard`` guards other PythonFMU binaries from a Python host (the
test suite guards the test units of ``tests/fmus`` with
:func:`guard_loaded_binaries`).

The bug (Linux; read from PythonFMU 0.7.0's sources and binary, seen under gdb):
the binary keeps a global ``std::shared_ptr<PyState>``, the object that owns
the interpreter when PythonFMU started it.  When the library is loaded, the C
runtime registers that object's destructor as an exit handler; at exit it runs
first, then the library's ``__attribute__((destructor))`` assigns ``nullptr``
to the destroyed pointer and releases its control block a second time, which
corrupts the heap now and then ("free(): corrupted unsorted chunks", exit
status 134).

The guard registers the binary's exported ``finalizePythonInterpreter()``
(``pyState = nullptr``) as a C exit handler with ``__cxa_atexit``.  Exit
handlers run in reverse order of registration and this one is registered after
the library was loaded, so it runs before the static destructor, while the
pointer is valid: the state is released exactly once, by PythonFMU's own code,
and the two later steps find ``nullptr``.

* Non-Python host (libpython preloaded; PythonFMU's thread started Python):
  releasing the state makes that thread finalize Python, which is what the
  static destructor does; the main thread does not hold the GIL at exit.
* Python host: Python has finalized before the C exit handlers run, and the
  state's thread returned at once when it was created (Python was running);
  releasing it calls nothing in Python.

The handler is code of the binary itself, so the binary must stay mapped until
exit: it is opened again with ``RTLD_NOLOAD | RTLD_NODELETE``, which never loads
a second copy and only marks the loaded one as never unloaded (glibc already
treats it so, as it has unique symbols).
"""

import ctypes
import os
import sys

__all__ = ["guard_exit", "guard_loaded_binaries"]

_GUARDED = set()  # binaries whose exit guard is registered in this process


def guard_exit(library):
    """Register the exit guard of the loaded PythonFMU binary ``library`` (a path).

    Once per binary file and process; False where it cannot be done (not
    Linux, not loaded, no ``finalizePythonInterpreter``), True when the guard
    is in place.
    """
    if not sys.platform.startswith("linux"):
        return False
    path = os.path.realpath(library)
    if path in _GUARDED:
        return True
    try:  # (a file deleted since it was loaded is still found by its name)
        lib = ctypes.CDLL(path, mode=os.RTLD_NOW | os.RTLD_NOLOAD | os.RTLD_NODELETE)
        release = lib.finalizePythonInterpreter
        cxa_atexit = getattr(ctypes.CDLL(None), "__cxa_atexit")
    except (OSError, AttributeError):
        return False
    cxa_atexit.restype = ctypes.c_int
    cxa_atexit.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    if cxa_atexit(ctypes.cast(release, ctypes.c_void_p), None, None) != 0:
        return False
    _GUARDED.add(path)
    return True


def guard_loaded_binaries():
    """Guard every FMU binary (``.../binaries/linux64/*.so``) mapped into this process
    that exports ``finalizePythonInterpreter``; the paths guarded."""
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as f:
            mapped = {line.split(None, 5)[5].strip() for line in f if len(line.split(None, 5)) == 6}
    except OSError:
        return []
    mapped = {p[:-len(" (deleted)")] if p.endswith(" (deleted)") else p for p in mapped}
    found = sorted(p for p in mapped
                   if p.endswith(".so") and os.sep.join(("binaries", "linux64", "")) in p)
    return [p for p in found if guard_exit(p)]
