"""Reading the FMU and SSP archives a user gives: each file checked once, one clear error.

Every reader of an FMU or SSP file in tpsmc (``tpsmc info``, the master
:class:`tpsmc.cosim.master.CoSimulation`, ``tpsmc simulate --fmus``, the closed-loop
checks, the SSP export and simulation, the container FMU) opens it through
this module, so that a file that is not what it claims to be gives one
:class:`ArchiveError` (a ``ValueError``: exit status 2 from the command line)
naming the file and what is wrong, never a traceback:

* not a file, not a zip archive (an empty file, a truncated one, a text file);
* an entry whose path is absolute, has a drive letter or a backslash, or a
  ``..`` component (:func:`check_entry_name`, the one archive-path check; it
  runs on the whole listing before anything is extracted or read);
* a missing ``modelDescription.xml`` (FMU) or ``SystemStructure.ssd`` (SSP);
* an XML file that is not well formed, has another root element or no
  ``fmiVersion``, or that FMPy cannot read;
* an entry that cannot be decompressed (a CRC error, an unknown method), or
  one that would decompress to more than :data:`MAX_XML_BYTES`.
"""

from __future__ import annotations

import io
import re
import zipfile
import zlib
from contextlib import contextmanager
from pathlib import Path, PurePosixPath
from xml.etree import ElementTree as ET

from ..runtime.errors import TPSMCError

__all__ = ["ArchiveError", "check_entry_name", "open_archive", "read_member",
           "read_model_description", "extract", "read_ssd", "ssp_model_descriptions",
           "MAX_XML_BYTES", "MODEL_DESCRIPTION", "SSD"]

#: The model description at the root of an FMU.
MODEL_DESCRIPTION = "modelDescription.xml"
#: The system structure at the root of an SSP archive.
SSD = "SystemStructure.ssd"
#: Largest XML (or JSON) entry read into memory, by its declared size: a bound on the
#: work of reading a model description (a few hundred kB for this project's FMUs).
MAX_XML_BYTES = 64 * 2**20

_DRIVE = re.compile(r"^[A-Za-z]:")


class ArchiveError(TPSMCError, ValueError):
    """An FMU or SSP file that cannot be used as one; the message names the file."""


def check_entry_name(name: str, where: str) -> None:
    """Refuse an archive entry whose path would leave the folder it is extracted to.

    Allowed: relative paths with ``/`` separators.  Refused: a leading ``/``, a
    drive letter (``C:``), a backslash, a ``..`` component, a NUL character.

    Raises
    ------
    ArchiveError
        ``"<where>: the entry '../evil.txt' is not allowed: ..."``.
    """
    parts = PurePosixPath(name).parts
    if (not name or name.startswith("/") or "\\" in name or "\0" in name or _DRIVE.match(name)
            or ".." in parts):
        raise ArchiveError(
            f"{where}: the entry {name!r} is not allowed: an archive entry must be a "
            f"relative path inside the archive (no leading '/', drive letter, backslash or "
            f"'..'); the file is refused before anything is extracted")


def _is_file(path: Path, kind: str) -> None:
    if not path.exists():
        raise ArchiveError(f"{kind} {str(path)!r} not found")
    if not path.is_file():
        raise ArchiveError(f"{kind} {str(path)!r} is not a file")


@contextmanager
def open_archive(path, kind: str = "FMU"):
    """The zip archive ``path`` (an FMU or SSP), every entry name checked.

    Yields
    ------
    zipfile.ZipFile
    """
    path = Path(path)
    _is_file(path, kind)
    where = f"{kind} {str(path)!r}"
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, ValueError, OSError) as exc:
        size = path.stat().st_size
        raise ArchiveError(f"{where} is not a zip archive ({'an empty file' if size == 0 else exc}); "
                           f"an {kind} is a zip file") from None
    with zf:
        for name in zf.namelist():
            check_entry_name(name, where)
        yield zf


def read_member(zf: zipfile.ZipFile, member: str, where: str, *, required: bool = True,
                what: str = "") -> bytes | None:
    """The bytes of ``member`` of an open archive (None if absent and not ``required``)."""
    try:
        info = zf.getinfo(member)
    except KeyError:
        if not required:
            return None
        raise ArchiveError(f"{where} has no {member}{what}") from None
    if info.file_size > MAX_XML_BYTES:
        raise ArchiveError(f"{where}: {member} is {info.file_size} bytes, more than the "
                           f"{MAX_XML_BYTES} bytes tpsmc reads (tpsmc.cosim.archive.MAX_XML_BYTES)")
    try:
        return zf.read(member)
    except (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, RuntimeError,
            ValueError, OSError) as exc:
        raise ArchiveError(f"{where}: {member} cannot be read ({type(exc).__name__}: {exc})") \
            from None


def _check_xml(data: bytes, where: str, member: str, root_tag: str):
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise ArchiveError(f"{where}: {member} is not well-formed XML ({exc})") from None
    tag = root.tag.split("}", 1)[-1]
    if tag != root_tag:
        raise ArchiveError(f"{where}: {member} has the root element <{tag}>, expected "
                           f"<{root_tag}>")
    return root


def _parse_md(data: bytes, where: str, source):
    from fmpy import read_model_description as _fmpy_read

    root = _check_xml(data, where, MODEL_DESCRIPTION, "fmiModelDescription")
    version = root.get("fmiVersion")
    if version is None:
        raise ArchiveError(f"{where}: {MODEL_DESCRIPTION} has no fmiVersion attribute")
    if version not in ("1.0", "2.0") and not version.startswith("3."):
        raise ArchiveError(f"{where}: fmiVersion = {version!r} is not an FMI version "
                           f"(allowed: 1.0, 2.0, 3.x)")
    try:
        return _fmpy_read(source, validate=False)
    except Exception as exc:  # noqa: BLE001 - FMPy raises plain exceptions on bad content
        raise ArchiveError(f"{where}: {MODEL_DESCRIPTION} is not a valid FMI {version} model "
                           f"description ({type(exc).__name__}: {exc})") from None


def read_model_description(path, kind: str = "FMU"):
    """The model description (FMPy's ``ModelDescription``) of an FMU file or extracted folder.

    The archive's entry names are checked first (:func:`check_entry_name`).

    Raises
    ------
    ArchiveError
    """
    path = Path(path)
    where = f"{kind} {str(path)!r}"
    if path.is_dir():
        md_file = path / MODEL_DESCRIPTION
        if not md_file.is_file():
            raise ArchiveError(f"{where} (an extracted FMU folder) has no {MODEL_DESCRIPTION}")
        if md_file.stat().st_size > MAX_XML_BYTES:
            raise ArchiveError(f"{where}: {MODEL_DESCRIPTION} is larger than {MAX_XML_BYTES} "
                               f"bytes (tpsmc.cosim.archive.MAX_XML_BYTES)")
        return _parse_md(md_file.read_bytes(), where, str(path))
    with open_archive(path, kind) as zf:
        data = read_member(zf, MODEL_DESCRIPTION, where,
                           what=" (an FMU has its model description at the root)")
    return _parse_md(data, where, str(path))


def extract(path, unzip_dir, kind: str = "FMU") -> Path:
    """Extract the archive ``path`` into ``unzip_dir`` after the entry names are checked."""
    path = Path(path)
    where = f"{kind} {str(path)!r}"
    with open_archive(path, kind) as zf:
        try:
            zf.extractall(unzip_dir)
        except (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, RuntimeError,
                ValueError) as exc:
            raise ArchiveError(f"{where} cannot be extracted ({type(exc).__name__}: {exc})") \
                from None
    return Path(unzip_dir)


def read_ssd(path):
    """FMPy's reading of the SSP archive ``path`` (``fmpy.ssp.ssd.read_ssd``), after the
    archive, its entry names and its ``SystemStructure.ssd`` are checked."""
    from fmpy.ssp.ssd import read_ssd as _fmpy_read_ssd

    path = Path(path)
    where = f"SSP {str(path)!r}"
    with open_archive(path, "SSP") as zf:
        data = read_member(zf, SSD, where, what=" (an SSP archive has it at the root)")
    _check_xml(data, where, SSD, "SystemStructureDescription")
    try:
        return _fmpy_read_ssd(str(path))
    except Exception as exc:  # noqa: BLE001 - FMPy raises plain exceptions on bad content
        raise ArchiveError(f"{where}: {SSD} is not a valid SSP system structure "
                           f"({type(exc).__name__}: {exc})") from None


def ssp_model_descriptions(path) -> dict:
    """``{component name: model description}`` of the FMUs an SSP archive holds, each
    nested FMU checked like a file (entry names, model description)."""
    from fmpy.ssp.ssd import find_components

    path = Path(path)
    ssd = read_ssd(path)
    where = f"SSP {str(path)!r}"
    out = {}
    with open_archive(path, "SSP") as zf:
        for comp in find_components(ssd.system):
            source = comp.source or ""
            check_entry_name(source, where)
            inner_where = f"{where}, component {comp.name!r} ({source})"
            if source not in zf.NameToInfo:
                raise ArchiveError(f"{where} has no {source} (the FMU of component "
                                   f"{comp.name!r})")
            try:
                data = zf.read(source)
            except (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError,
                    RuntimeError, ValueError, OSError) as exc:
                raise ArchiveError(f"{inner_where} cannot be read ({type(exc).__name__}: "
                                   f"{exc})") from None
            try:
                inner = zipfile.ZipFile(io.BytesIO(data))
            except zipfile.BadZipFile as exc:
                raise ArchiveError(f"{inner_where} is not a zip archive ({exc})") from None
            with inner:
                for name in inner.namelist():
                    check_entry_name(name, inner_where)
                md_data = read_member(inner, MODEL_DESCRIPTION, inner_where)
            out[comp.name] = _parse_md(md_data, inner_where, io.BytesIO(data))
    return out
