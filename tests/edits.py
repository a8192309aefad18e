"""Editing nested test data by dotted paths: one helper for the tests of plant files."""

import copy

__all__ = ["edited"]


def edited(data: dict, edits: dict) -> dict:
    """A deep copy of ``data`` with each ``"a.b.c": value`` of ``edits`` set (``None``
    deletes the key)."""
    d = copy.deepcopy(data)
    for path, value in edits.items():
        keys = path.split(".")
        target = d
        for k in keys[:-1]:
            target = target[k]
        if value is None:
            del target[keys[-1]]
        else:
            target[keys[-1]] = value
    return d
