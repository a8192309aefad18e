"""A bound on the time of a computation that cannot bound itself (SymPy's ``expand`` and
``integrate``): :func:`within` runs a function and makes it raise :class:`OutOfTime`
once its seconds have passed."""

from __future__ import annotations

from tpsmc.runtime.errors import TPSMCError

__all__ = ["OutOfTime", "within", "raise_in"]


class OutOfTime(TPSMCError):
    """A computation run by :func:`within` ran out of time."""


class _Interrupt(BaseException):
    """Raised inside the computation when its time is up: a BaseException, so that no
    ``except Exception`` on the way (SymPy has none catching more) holds it up;
    :func:`within` turns it into :class:`OutOfTime`."""


def raise_in(thread_id: int, exc) -> None:
    """Make ``exc`` (an exception class; None: the pending one is dropped) be raised in the
    thread ``thread_id`` the next time it runs Python code (CPython's
    ``PyThreadState_SetAsyncExc``)."""
    import ctypes
    ctypes.pythonapi.PyThreadState_SetAsyncExc(
        ctypes.c_ulong(thread_id), None if exc is None else ctypes.py_object(exc))


def within(seconds: float, fn):
    """``fn()`` in this thread, or :class:`OutOfTime` raised in it once ``seconds`` have
    passed (by a watchdog thread, once; a thread cannot be stopped from outside, but it
    can be made to raise).  A C call in progress finishes first: the work has to be
    bounded in size as well."""
    import threading
    target = threading.get_ident()
    lock = threading.Lock()
    done = []
    stop = threading.Event()

    def watchdog():
        if not stop.wait(seconds):
            with lock:
                if not done:
                    raise_in(target, _Interrupt)

    try:  # the watchdog may fire before start() returns: inside the try
        threading.Thread(target=watchdog, name="tpsmc-time-limit", daemon=True).start()
        return fn()
    except _Interrupt:
        raise OutOfTime(f"out of time after {seconds:g} s") from None
    finally:
        # the one timeout may arrive during this hand-over: caught here, and none after it
        while True:
            try:
                with lock:
                    done.append(True)
                    raise_in(target, None)
                break
            except _Interrupt:
                pass
        stop.set()
