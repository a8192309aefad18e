"""Waiting for something another process does: one polling helper for the tests."""

import time

__all__ = ["wait_for"]


def wait_for(condition, timeout: float, what: str, interval: float = 0.05) -> None:
    """Return once ``condition()`` is true; an AssertionError naming ``what`` if it is
    still false after ``timeout`` seconds (a bound on a hang, never a measurement)."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(interval)
