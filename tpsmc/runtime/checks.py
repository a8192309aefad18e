"""What counts as an integer and as a real number, for every check of a user's value."""

from __future__ import annotations

import numbers

__all__ = ["is_int", "is_real"]


def is_int(v) -> bool:
    """An integer (Python or numpy), not a boolean."""
    return isinstance(v, numbers.Integral) and not isinstance(v, bool) and \
        type(v).__name__ != "bool_"


def is_real(v) -> bool:
    """A real number (an integer or a float, Python or numpy), not a boolean."""
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and \
        type(v).__name__ != "bool_"
