"""Compilers, targets and flags of the native FMUs: the host compiler and a
cross toolchain (zig) for the other desktop platforms.

The native FMUs carry one binary per platform, in the folder its FMI version
prescribes:

==================  =================  ==========================  =========
platform            FMI 3.0 folder     FMI 2.0 folder              binary
==================  =================  ==========================  =========
``x86_64-linux``    ``x86_64-linux``   ``linux64``                 ``.so``
``aarch64-linux``   ``aarch64-linux``  ``aarch64-linux`` (1)       ``.so``
``x86_64-windows``  ``x86_64-windows`` ``win64``                   ``.dll``
``x86_64-darwin``   ``x86_64-darwin``  ``darwin64``                ``.dylib``
``aarch64-darwin``  ``aarch64-darwin`` ``aarch64-darwin`` (1)      ``.dylib``
==================  =================  ==========================  =========

(1) FMI 2.0 names only win32/win64, linux32/linux64 and darwin32/darwin64,
which cannot tell an arm64 binary from an x86-64 one; for these two the FMI 3.0
platform tuple is used as the folder name (hosts that know only the 2.0 names
ignore the folder; the sources in the FMU still build there).

The host platform (``x86_64-linux``) is compiled with the system compiler
(``$CC``, gcc or cc), exactly as before.  The others use zig's C compiler
(clang with its own libc headers and import libraries for every target), from
the optional ``ziglang`` package (``pip install "tpsmc[cross]"``), run as
``python -m ziglang cc -target <zig target>``.  Every compiler runs in the
FMU's sources folder on relative paths, so the binaries do not depend on where
the build ran.
"""

from __future__ import annotations

import importlib.util
import os
import platform as _platform
import shutil
import sys
from dataclasses import dataclass

from ..runtime.errors import TPSMCError

__all__ = [
    "Platform", "PLATFORMS", "HOST_PLATFORM", "ToolchainError", "parse_platforms",
    "binary_folder", "host_compiler", "zig_command", "cross_available", "compile_command",
    "CFLAGS", "CROSS_INSTALL_HINT",
]


class ToolchainError(TPSMCError, ValueError):
    """A platform list that cannot be built (unknown names, no cross compiler)."""


@dataclass(frozen=True)
class Platform:
    """A desktop platform the native FMUs are built for.

    Attributes
    ----------
    name : str
        The FMI 3.0 platform tuple (``"x86_64-windows"``).
    fmi2_folder : str
        The folder under ``binaries/`` of an FMI 2.0 FMU.
    zig_target : str
        The ``-target`` of ``zig cc``.
    suffix : str
        ``.so``, ``.dll`` or ``.dylib``.
    format : {"elf", "pe", "macho"}
    arch : {"x86_64", "aarch64"}
    """

    name: str
    fmi2_folder: str
    zig_target: str
    suffix: str
    format: str
    arch: str


PLATFORMS = {p.name: p for p in (
    Platform("x86_64-linux", "linux64", "x86_64-linux-gnu", ".so", "elf", "x86_64"),
    Platform("aarch64-linux", "aarch64-linux", "aarch64-linux-gnu", ".so", "elf", "aarch64"),
    Platform("x86_64-windows", "win64", "x86_64-windows-gnu", ".dll", "pe", "x86_64"),
    Platform("x86_64-darwin", "darwin64", "x86_64-macos", ".dylib", "macho", "x86_64"),
    Platform("aarch64-darwin", "aarch64-darwin", "aarch64-macos", ".dylib", "macho", "aarch64"),
)}
#: The platform built with the system compiler (where native FMUs are built).
HOST_PLATFORM = "x86_64-linux"

#: What to install for the other platforms.
CROSS_INSTALL_HINT = ('pip install ziglang (or pip install "tpsmc[cross]"): zig\'s C compiler '
                      "cross-compiles the other platforms")

#: Compiler flags of every binary (C99, warnings are errors, no FMA contraction so that
#: the operation order and rounding are the Python ones, only the FMI functions exported).
#: -O3 unrolls and vectorizes the short fixed-size loops of the models (lanes of
#: independent operations; without -ffast-math no floating-point operation is reordered).
CFLAGS = ("-O3", "-std=c99", "-Wall", "-Wextra", "-Werror", "-fPIC", "-ffp-contract=off",
          "-fvisibility=hidden")
#: Linker flags of the host (GNU ld) build: a shared object that resolves every symbol
#: against libc and libm.
_HOST_LDFLAGS = ("-shared", "-Wl,-Bsymbolic", "-Wl,--no-undefined", "-Wl,--as-needed")
#: Per target format, the linker flags of the zig builds: stripped (``-s``: no debug
#: information, whose object paths and build ids would make the binary depend on the
#: build folder), a shared library; ELF resolves every symbol like the host build.
_CROSS_LDFLAGS = {
    "elf": ("-shared", "-s", "-Wl,-Bsymbolic", "-Wl,--no-undefined", "-Wl,--as-needed"),
    "pe": ("-shared", "-s"),
    "macho": ("-shared", "-s"),
}


def parse_platforms(spec, *, option: str = "--platforms") -> tuple:
    """The platform names of ``spec``, host first, without repeats.

    Parameters
    ----------
    spec : None, str or sequence of str
        None or ``"host"``: the host platform only; ``"all"``: every platform of
        :data:`PLATFORMS`; else names, a comma-separated string or a list (``"host"``
        may be one of them).

    Raises
    ------
    ToolchainError
        An unknown name (the message lists the allowed ones).
    """
    if spec is None:
        return (HOST_PLATFORM,)
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    names = []
    for item in items:
        item = str(item).strip()
        if item == "all":
            names += list(PLATFORMS)
        elif item == "host":
            names.append(HOST_PLATFORM)
        elif item in PLATFORMS:
            names.append(item)
        else:
            raise ToolchainError(
                f"{option} = {spec if isinstance(spec, str) else ','.join(map(str, items))!r}: "
                f"unknown platform {item!r}; allowed: all, host or a comma-separated list of "
                f"{', '.join(PLATFORMS)}")
    if not names:
        raise ToolchainError(f"{option} = {spec!r} names no platform; allowed: all, host, "
                             f"{', '.join(PLATFORMS)}")
    ordered = [HOST_PLATFORM] if HOST_PLATFORM in names else []
    ordered += [n for n in PLATFORMS if n in names and n != HOST_PLATFORM]
    return tuple(ordered)


def binary_folder(platform_name: str, fmi_version: int) -> str:
    """The folder under ``binaries/`` of ``platform_name`` in an FMI ``fmi_version`` FMU."""
    p = PLATFORMS[platform_name]
    return p.fmi2_folder if fmi_version == 2 else p.name


def host_compiler() -> str | None:
    """The C compiler of the host platform (``$CC``, else ``gcc``, else ``cc``), or None."""
    for name in (os.environ.get("CC"), "gcc", "cc"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def host_is_build_platform() -> bool:
    """True on x86-64 Linux, where the host compiler builds the ``x86_64-linux`` binary."""
    return sys.platform.startswith("linux") and _platform.machine() in ("x86_64", "AMD64")


def zig_command() -> list | None:
    """``[python, "-m", "ziglang"]`` when the ``ziglang`` package is installed, else None."""
    if importlib.util.find_spec("ziglang") is None:
        return None
    return [sys.executable, "-m", "ziglang"]


def cross_available() -> bool:
    """True when the cross compiler (zig) is installed."""
    return zig_command() is not None


def compile_command(platform_name: str, sources, out_name: str, *, extra_flags=()) -> list:
    """The command that compiles ``sources`` (relative paths) into ``out_name`` for a platform.

    Raises
    ------
    ToolchainError
        No compiler for that platform (the message says what to install).
    """
    p = PLATFORMS[platform_name]
    if platform_name == HOST_PLATFORM and host_is_build_platform():
        cc = host_compiler()
        if cc is None:
            raise ToolchainError("no C compiler found ($CC, gcc or cc): cannot build native FMUs")
        return [cc, *CFLAGS, *extra_flags, "-I", ".", *sources, "-o", out_name,
                *_HOST_LDFLAGS, "-lm"]
    zig = zig_command()
    if zig is None:
        raise ToolchainError(f"no cross compiler for {platform_name}: {CROSS_INSTALL_HINT}")
    libs = ("-lm",) if p.format == "elf" else ()
    flags = [f for f in CFLAGS if not (p.format == "pe" and f == "-fPIC")]
    return [*zig, "cc", "-target", p.zig_target, *flags, *extra_flags, "-I", ".", *sources,
            "-o", out_name, *_CROSS_LDFLAGS[p.format], *libs]
