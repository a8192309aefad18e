"""Checks of the native FMUs' binaries, for every platform, read from the files.

:func:`inspect_binary` parses the headers of an ELF (Linux), PE (Windows) or
Mach-O (macOS) shared library -- only what the checks need, in the standard
library: the file format, the architecture, the exported symbols and the
libraries it imports.  :func:`check_binary` compares them with what a
binary of a platform and FMI version must be:

* the format and machine of the platform (ELF ``EM_X86_64``/``EM_AARCH64``,
  PE ``AMD64``, Mach-O ``CPU_TYPE_X86_64``/``CPU_TYPE_ARM64``) and a shared
  library (ELF ``ET_DYN``, a PE DLL, ``MH_DYLIB``);
* every common and Co-Simulation function of its FMI version exported (the
  names of ``fmi2Functions.h`` or ``fmi3Functions.h``; an FMU with Model Exchange
  too: those functions as well), and nothing that is not an FMI function of that
  version;
* no library beyond the platform's C runtime: ``libc.so.6`` and ``libm.so.6``;
  ``KERNEL32.dll`` and the C runtime DLLs (``msvcrt.dll``, ``ucrtbase.dll`` or
  the ``api-ms-win-crt-*`` forwarders); ``/usr/lib/libSystem.B.dylib`` -- so
  in particular no Python.

The native build runs the checks on every binary it writes and refuses a
binary that fails one (:class:`tpsmc.export.native.NativeBuildError`).
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass, field
from pathlib import Path

from ..runtime.errors import TPSMCError

__all__ = ["BinaryInfo", "BinaryFormatError", "inspect_binary", "fmi_function_names",
           "allowed_import", "check_binary"]


class BinaryFormatError(TPSMCError, ValueError):
    """The bytes are not a shared library this module can read."""


@dataclass(frozen=True)
class BinaryInfo:
    """What :func:`inspect_binary` read from a shared library.

    Attributes
    ----------
    format : {"elf", "pe", "macho"}
    arch : {"x86_64", "aarch64"} or the raw machine number as text
    shared : bool
        A shared library (ELF ET_DYN, PE DLL, Mach-O MH_DYLIB).
    exports : frozenset of str
        Exported (defined, global, default-visibility) symbols; Mach-O names
        without the leading underscore.
    imports : tuple of str
        Libraries it needs (ELF DT_NEEDED, PE import directory, Mach-O
        LC_LOAD_DYLIB), in file order.
    """

    format: str
    arch: str
    shared: bool
    exports: frozenset = field(repr=False)
    imports: tuple


def _cstr(data: bytes, off: int) -> str:
    end = data.find(b"\0", off)
    if off < 0 or end < 0:
        raise BinaryFormatError(f"string at offset {off} runs past the end of the file")
    return data[off:end].decode("utf-8", "replace")


def _elf(data: bytes) -> BinaryInfo:
    if data[4] != 2 or data[5] != 1:
        raise BinaryFormatError("only 64-bit little-endian ELF files are read")
    e_type, e_machine = struct.unpack_from("<HH", data, 16)
    e_shoff, = struct.unpack_from("<Q", data, 0x28)
    e_shentsize, e_shnum = struct.unpack_from("<HH", data, 0x3A)
    sections = [struct.unpack_from("<IIQQQQIIQQ", data, e_shoff + i * e_shentsize)
                for i in range(e_shnum)]
    exports, imports = set(), []
    for name, sh_type, _f, _a, off, size, link, _i, _al, entsize in sections:
        strtab = sections[link][4] if link < len(sections) else 0
        if sh_type == 11:  # SHT_DYNSYM
            for k in range(1, size // (entsize or 24)):
                st_name, st_info, st_other, st_shndx = struct.unpack_from("<IBBH", data,
                                                                          off + k * 24)
                bind, vis = st_info >> 4, st_other & 3
                if bind in (1, 2) and st_shndx != 0 and vis == 0:
                    exports.add(_cstr(data, strtab + st_name))
        elif sh_type == 6:  # SHT_DYNAMIC
            for k in range(size // (entsize or 16)):
                tag, val = struct.unpack_from("<qQ", data, off + k * 16)
                if tag == 0:
                    break
                if tag == 1:  # DT_NEEDED
                    imports.append(_cstr(data, strtab + val))
    arch = {62: "x86_64", 183: "aarch64"}.get(e_machine, str(e_machine))
    return BinaryInfo("elf", arch, e_type == 3, frozenset(exports), tuple(imports))


def _pe(data: bytes) -> BinaryInfo:
    pe, = struct.unpack_from("<I", data, 0x3C)
    if data[pe:pe + 4] != b"PE\0\0":
        raise BinaryFormatError("no PE signature")
    machine, nsec = struct.unpack_from("<HH", data, pe + 4)
    opt_size, characteristics = struct.unpack_from("<HH", data, pe + 20)
    opt = pe + 24
    magic, = struct.unpack_from("<H", data, opt)
    if magic != 0x20B:
        raise BinaryFormatError("only PE32+ (64-bit) images are read")
    ndirs, = struct.unpack_from("<I", data, opt + 108)
    dirs = [struct.unpack_from("<II", data, opt + 112 + 8 * k) for k in range(min(ndirs, 16))]
    secs = [struct.unpack_from("<8sIIII", data, opt + opt_size + 40 * k) for k in range(nsec)]

    def at(rva):
        for _n, vsize, vaddr, rsize, raw in secs:
            if vaddr <= rva < vaddr + max(vsize, rsize):
                return raw + rva - vaddr
        raise BinaryFormatError(f"RVA {rva:#x} is in no section")

    exports, imports = set(), []
    if dirs and dirs[0][0]:
        ed = at(dirs[0][0])
        n_names, = struct.unpack_from("<I", data, ed + 24)
        names_rva, = struct.unpack_from("<I", data, ed + 32)
        for k in range(n_names):
            name_rva, = struct.unpack_from("<I", data, at(names_rva) + 4 * k)
            exports.add(_cstr(data, at(name_rva)))
    if len(dirs) > 1 and dirs[1][0]:
        d = at(dirs[1][0])
        while True:
            desc = struct.unpack_from("<IIIII", data, d)
            if not any(desc):
                break
            imports.append(_cstr(data, at(desc[3])))
            d += 20
    arch = {0x8664: "x86_64", 0xAA64: "aarch64"}.get(machine, str(machine))
    return BinaryInfo("pe", arch, bool(characteristics & 0x2000), frozenset(exports),
                      tuple(imports))


def _macho(data: bytes) -> BinaryInfo:
    cputype, _sub, filetype, ncmds, _size = struct.unpack_from("<iiIII", data, 4)
    off = 32
    exports, imports = set(), []
    for _ in range(ncmds):
        cmd, cmdsize = struct.unpack_from("<II", data, off)
        if cmd in (0xC, 0x80000018, 0x8000001F):  # LC_LOAD_DYLIB, _WEAK_, LC_REEXPORT_DYLIB
            name_off, = struct.unpack_from("<I", data, off + 8)
            imports.append(_cstr(data, off + name_off))
        elif cmd == 0x2:  # LC_SYMTAB
            symoff, nsyms, stroff, _strsize = struct.unpack_from("<IIII", data, off + 8)
            for k in range(nsyms):
                n_strx, n_type, n_sect = struct.unpack_from("<IBB", data, symoff + 16 * k)
                if n_type & 0xE0 == 0 and n_type & 0x01 and n_type & 0x0E == 0x0E and n_sect:
                    name = _cstr(data, stroff + n_strx)
                    exports.add(name[1:] if name.startswith("_") else name)
        off += cmdsize
    arch = {0x01000007: "x86_64", 0x0100000C: "aarch64"}.get(cputype, str(cputype))
    return BinaryInfo("macho", arch, filetype == 6, frozenset(exports), tuple(imports))


def inspect_binary(data) -> BinaryInfo:
    """Read format, architecture, exports and imports of a shared library.

    Parameters
    ----------
    data : bytes or path-like

    Raises
    ------
    BinaryFormatError
        Not a 64-bit ELF, PE32+ or Mach-O file, or a truncated one.
    """
    if not isinstance(data, (bytes, bytearray)):
        data = Path(data).read_bytes()
    data = bytes(data)
    try:
        if data[:4] == b"\x7fELF":
            return _elf(data)
        if data[:2] == b"MZ":
            return _pe(data)
        if data[:4] == b"\xcf\xfa\xed\xfe":
            return _macho(data)
    except (struct.error, IndexError) as exc:
        raise BinaryFormatError(f"truncated or damaged file: {exc}") from None
    raise BinaryFormatError(f"not an ELF, PE or 64-bit Mach-O file (starts with {data[:4]!r})")


def fmi_function_names(fmi_version: int, header_dir=None, *, required: bool = True,
                       model_exchange: bool = False) -> frozenset:
    """The FMI functions of ``fmi{fmi_version}Functions.h`` (fmpy's copy by default).

    ``required=True``: what a Co-Simulation FMU must export -- the sections "Common
    Functions" and "... Co-Simulation" of the header, with ``model_exchange`` also
    "... Model Exchange" (an FMU with both interfaces); ``False``: every function it
    declares (Model Exchange and Scheduled Execution too)."""
    if header_dir is None:
        import fmpy
        header_dir = Path(fmpy.__file__).parent / "c-code"
    text = (Path(header_dir) / f"fmi{fmi_version}Functions.h").read_text(encoding="utf-8")
    decl = re.compile(rf"FMI{fmi_version}_Export\s+fmi{fmi_version}\w+TYPE\s+"
                      rf"(fmi{fmi_version}\w+)\s*;")
    names = set()
    # the header's sections: "/****...\n<title>\n****/" then declarations
    for part in re.split(r"/\*{10,}\s*\n", text):
        title = part.splitlines()[0].strip() if part.strip() else ""
        if not required or title == "Common Functions" or title.endswith("Co-Simulation") \
                or (model_exchange and title.endswith("Model Exchange")):
            names.update(decl.findall(part))
    if not names:
        raise BinaryFormatError(f"no FMI{fmi_version}_Export declarations in {header_dir}")
    return frozenset(names)


_ALLOWED_IMPORTS = {
    "elf": re.compile(r"^(libc\.so\.6|libm\.so\.6)$"),
    "pe": re.compile(r"^(kernel32\.dll|msvcrt\.dll|ucrtbase\.dll|api-ms-win-crt-[a-z0-9-]+\.dll)$",
                     re.I),
    "macho": re.compile(r"^/usr/lib/libSystem\.B\.dylib$"),
}


#: Symbols the linker defines in every library of a format (not the FMU's own): the
#: Mach-O header and DSO handle of a dylib (``__mh_dylib_header``, ``___dso_handle``).
LINKER_SYMBOLS = {"elf": frozenset(), "pe": frozenset(),
                  "macho": frozenset({"_mh_dylib_header", "__dso_handle"})}


def allowed_import(fmt: str, name: str) -> bool:
    """Is ``name`` part of the C runtime of a platform of format ``fmt``?"""
    return bool(_ALLOWED_IMPORTS[fmt].match(name))


def check_binary(data, platform: str, fmi_version: int, *, header_dir=None,
                 model_exchange: bool = False) -> list[str]:
    """The problems of a binary for ``platform`` (a :data:`tpsmc.export.toolchain.PLATFORMS`
    name) and FMI ``fmi_version`` (``model_exchange``: with Model Exchange beside
    Co-Simulation); empty when it passes every check."""
    from .toolchain import PLATFORMS
    want = PLATFORMS[platform]
    try:
        info = inspect_binary(data)
    except BinaryFormatError as exc:
        return [f"{platform}: {exc}"]
    problems = []
    if info.format != want.format or info.arch != want.arch:
        problems.append(f"{platform}: the binary is {info.format} {info.arch}, expected "
                        f"{want.format} {want.arch}")
    if not info.shared:
        problems.append(f"{platform}: the binary is not a shared library")
    missing = sorted(fmi_function_names(fmi_version, header_dir,
                                        model_exchange=model_exchange) - info.exports)
    extra = sorted(info.exports - fmi_function_names(fmi_version, header_dir, required=False)
                   - LINKER_SYMBOLS[info.format])
    if missing:
        problems.append(f"{platform}: FMI {fmi_version}.0 functions not exported: {missing}")
    if extra:
        problems.append(f"{platform}: exports beyond the FMI {fmi_version}.0 functions: "
                        f"{extra[:10]}{' ...' if len(extra) > 10 else ''}")
    bad = [n for n in info.imports if not allowed_import(info.format, n)]
    if bad:
        problems.append(f"{platform}: imports beyond the C runtime: {bad}")
    return problems
