"""Reading what a user writes: text files with a size bound, TOML, and the checks of its
tables.

Plant files (:mod:`plant_models.plant_file`), scenarios (:mod:`tpsmc.scenario`) and
study files (:mod:`tpsmc.sweep.study`) are read and checked by these functions, so
each problem reads the same whichever file it is in:

* :func:`read_text_file`: a regular file of UTF-8 text, read with a bound before it is
  held in memory (a FIFO, a folder, ``/dev/zero`` or a file of gigabytes is refused);
* :func:`parse_toml`: TOML, every problem one line, and every integer within the 64-bit
  range the TOML standard gives its integers;
* :func:`check_table`: a table's keys against the allowed and the required ones
  (what counts as an integer or a real number is :mod:`tpsmc.runtime.checks`).
"""

from __future__ import annotations

import os
import stat
import tomllib

from .runtime.checks import is_int
from .runtime.errors import TPSMCError, clipped, shown

__all__ = ["TextFileError", "read_text_file", "parse_toml", "check_table", "TOML_INTEGERS"]

#: The range of a TOML integer (64-bit signed): a file with a larger one is refused.
TOML_INTEGERS = (-2**63, 2**63 - 1)


class TextFileError(TPSMCError, ValueError):
    """A text file cannot be read; the message says why, without the file's name (the
    caller adds it): ``"unreadable (No such file or directory)"``, ``"not a regular
    file"``, ``"larger than 1048576 bytes, ..."``, ``"not UTF-8 text"``."""


def read_text_file(path, limit: int, limit_name: str = "") -> str:
    """The UTF-8 text of the regular file ``path``, read with a bound of ``limit`` bytes.

    ``limit_name`` names the constant that sets the bound, for the message.

    Raises
    ------
    TextFileError
    """
    try:  # O_NONBLOCK: a FIFO is refused below instead of waiting for a writer
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0))
    except OSError as exc:
        raise TextFileError(f"unreadable ({exc.strerror or exc})") from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise TextFileError("not a regular file")
        chunks, size = [], 0
        while size <= limit:
            chunk = os.read(fd, limit + 1 - size)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
    except OSError as exc:
        raise TextFileError(f"unreadable ({exc.strerror or exc})") from None
    finally:
        os.close(fd)
    data = b"".join(chunks)
    if len(data) > limit:
        raise TextFileError(f"larger than {limit} bytes, the most such a file may have"
                            + (f" ({limit_name})" if limit_name else ""))
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise TextFileError(f"not UTF-8 text (byte {exc.start}: {exc.reason})") from None


def _toml_key(keys) -> str:
    return ".".join(k if k.replace("_", "").replace("-", "").isalnum() else repr(k)
                    for k in keys) or "the file"


def parse_toml(text: str) -> dict:
    """The TOML text as data, or a ValueError that says why in one line (an integer
    outside :data:`TOML_INTEGERS` included, named by its key)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"invalid TOML: {exc}") from None
    except ValueError:  # tomllib: an integer of more than 4300 digits
        raise ValueError("invalid TOML: a number of more than 4300 digits") from None
    except RecursionError:
        raise ValueError("invalid TOML: arrays or tables nested too deeply") from None
    stack = [((), data)]
    while stack:  # iteratively: any nesting depth
        keys, value = stack.pop()
        if isinstance(value, dict):
            stack.extend((keys + (k,), v) for k, v in value.items())
        elif isinstance(value, list):
            stack.extend((keys, v) for v in value)
        elif is_int(value) and not TOML_INTEGERS[0] <= value <= TOML_INTEGERS[1]:
            raise ValueError(f"invalid TOML: {clipped(_toml_key(keys))} holds the integer "
                             f"{shown(value)}, outside the 64-bit range of a TOML integer "
                             f"[{TOML_INTEGERS[0]}, {TOML_INTEGERS[1]}]")
    return data


def check_table(where: str, table, allowed, required=(), *, error=TPSMCError) -> dict:
    """``table`` if it is a table whose keys are among ``allowed`` and include
    ``required``; else ``error`` (an exception class) with the message that says which,
    prefixed by ``where`` (``"plant file x.toml: [plant]"``)."""
    if not isinstance(table, dict):
        raise error(f"{where} must be a table, got {type(table).__name__}")
    allowed = list(allowed)
    unknown = sorted(set(table) - set(allowed), key=str)
    if unknown:
        raise error(f"{where}: unknown key(s) {shown(unknown)}; allowed: "
                    f"{clipped(', '.join(map(str, allowed)), 400)}")
    missing = [k for k in required if k not in table]
    if missing:
        raise error(f"{where}: missing required key(s) {missing}")
    return table
