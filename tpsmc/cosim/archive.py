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
  one that would decompress to more than :data:`MAX_XML_BYTES`;
* a zip bomb: more than :data:`MAX_ENTRIES` entries (counted in the archive's
  end record before its listing is read), entries that declare more than
  :data:`MAX_ARCHIVE_BYTES` decompressed bytes in all (refused before anything
  is read or extracted), or entries whose data decompresses to more than they
  declare.  Every opened archive is read through once, its bytes counted
  against these bounds and their CRCs checked (:func:`open_archive`);
  :func:`extract` counts the bytes it writes again, since declared sizes can
  lie, and removes what it wrote when it stops.

The other modules do not unzip a user's archive themselves: they extract with
:func:`extract`, read entries with :func:`read_member` or :func:`read_entries`,
and hand an archive to FMPy (which extracts it again) only after it passed
:func:`open_archive` (an SSP's FMUs: :func:`ssp_model_descriptions`).
"""

from __future__ import annotations

import io
import os
import re
import struct
import zipfile
import zlib
from contextlib import contextmanager
from pathlib import Path, PurePosixPath
from xml.etree import ElementTree as ET

from ..runtime.errors import TPSMCError

__all__ = ["ArchiveError", "check_entry_name", "open_archive", "read_member", "read_entries",
           "read_model_description", "extract", "read_ssd", "ssp_model_descriptions",
           "MAX_XML_BYTES", "MAX_ARCHIVE_BYTES", "MAX_ENTRIES", "MODEL_DESCRIPTION", "SSD"]

#: The model description at the root of an FMU.
MODEL_DESCRIPTION = "modelDescription.xml"
#: The system structure at the root of an SSP archive.
SSD = "SystemStructure.ssd"
#: Largest XML (or JSON) entry read into memory, by its declared size: a bound on the
#: work of reading a model description (a few hundred kB for this project's FMUs).
MAX_XML_BYTES = 64 * 2**20
#: Most bytes the entries of one FMU or SSP archive may decompress to, in all: the bound
#: on the disk one extraction fills and on the work of reading an archive through (this
#: project's FMUs hold well under 1 MB).
MAX_ARCHIVE_BYTES = 2**30
#: Most entries (files and folders) of one archive.
MAX_ENTRIES = 10_000

_CHUNK = 2**20  # bytes decompressed at a time
_ZIP_ERRORS = (zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, EOFError,
               NotImplementedError, RuntimeError, ValueError, OSError)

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


def _end_record_count(fp) -> int | None:
    """The number of entries the end-of-central-directory record of the zip file ``fp``
    declares (the ZIP64 one where the classic record says so), or None when there is
    none: read from the last bytes of the file, before the listing is."""
    fp.seek(0, os.SEEK_END)
    size = fp.tell()
    tail_len = min(size, 22 + 0xFFFF)  # the record and the longest comment
    fp.seek(size - tail_len)
    tail = fp.read(tail_len)
    at = tail.rfind(b"PK\x05\x06")
    if at < 0 or len(tail) < at + 22:
        return None
    count = struct.unpack("<H", tail[at + 10:at + 12])[0]
    locator = at - 20  # the ZIP64 end-of-central-directory locator, if any
    if count == 0xFFFF and locator >= 0 and tail[locator:locator + 4] == b"PK\x06\x07":
        offset = struct.unpack("<Q", tail[locator + 8:locator + 16])[0]
        if offset < size:
            fp.seek(offset)
            record = fp.read(56)
            if len(record) == 56 and record[:4] == b"PK\x06\x06":
                count = struct.unpack("<Q", record[32:40])[0]
    return count


def _too_many(n: int, where: str) -> ArchiveError:
    return ArchiveError(f"{where} has {n} entries, more than the {MAX_ENTRIES} tpsmc opens in "
                        f"one archive (tpsmc.cosim.archive.MAX_ENTRIES); refused before anything is "
                        f"extracted")


def _check_listing(zf: zipfile.ZipFile, where: str) -> None:
    """The names, the number of entries and their declared sizes, before any is read."""
    infos = zf.infolist()
    if len(infos) > MAX_ENTRIES:
        raise _too_many(len(infos), where)
    total = 0
    for info in infos:
        check_entry_name(info.filename, where)
        total += info.file_size
    if total > MAX_ARCHIVE_BYTES:
        raise ArchiveError(
            f"{where}: its entries declare {total} bytes decompressed, more than the "
            f"{MAX_ARCHIVE_BYTES} bytes tpsmc reads or extracts from one archive "
            f"(tpsmc.cosim.archive.MAX_ARCHIVE_BYTES); refused before anything is extracted")


@contextmanager
def _zip(source, where: str, kind: str):
    """The zip archive of a path or of bytes, its listing checked (:func:`_check_listing`);
    the number of entries is checked in the end record before the listing is read."""
    try:
        fp = io.BytesIO(source) if isinstance(source, (bytes, bytearray)) else open(source, "rb")
    except OSError as exc:
        raise ArchiveError(f"{where} cannot be read ({exc})") from None
    with fp:
        try:
            count = _end_record_count(fp)
            if count is not None and count > MAX_ENTRIES:
                raise _too_many(count, where)
            fp.seek(0)
            zf = zipfile.ZipFile(fp)
        except ArchiveError:
            raise
        except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, ValueError, OSError,
                struct.error) as exc:
            empty = fp.seek(0, os.SEEK_END) == 0
            raise ArchiveError(f"{where} is not a zip archive "
                               f"({'an empty file' if empty else exc}); an {kind} is a zip "
                               f"file") from None
        with zf:
            _check_listing(zf, where)
            yield zf


def _copy_entry(zf: zipfile.ZipFile, info: zipfile.ZipInfo, where: str, total: int,
                out=None) -> int:
    """Decompress the entry ``info`` (into the file ``out``, or nowhere), counting its bytes
    against its declared size and the archive's bound; the new total."""
    written = 0
    try:
        with zf.open(info) as src:
            while True:
                chunk = src.read(_CHUNK)
                if not chunk:
                    break
                written += len(chunk)
                total += len(chunk)
                if written > info.file_size:
                    raise ArchiveError(
                        f"{where}: the entry {info.filename!r} decompresses to more than the "
                        f"{info.file_size} bytes it declares (a corrupt archive or a zip bomb)")
                if total > MAX_ARCHIVE_BYTES:
                    raise ArchiveError(
                        f"{where} decompresses to more than the {MAX_ARCHIVE_BYTES} bytes "
                        f"tpsmc reads or extracts from one archive "
                        f"(tpsmc.cosim.archive.MAX_ARCHIVE_BYTES), at the entry {info.filename!r}")
                if out is not None:
                    out.write(chunk)
    except ArchiveError:
        raise
    except _ZIP_ERRORS as exc:
        raise ArchiveError(f"{where}: the entry {info.filename!r} cannot be read "
                           f"({type(exc).__name__}: {exc}): its data does not match its "
                           f"declared size ({info.file_size} bytes) and checksum") from None
    return total


def _read_through(zf: zipfile.ZipFile, where: str) -> None:
    """Every entry decompressed once and counted (:func:`_copy_entry`), nothing kept."""
    total = 0
    for info in zf.infolist():
        if not info.is_dir():
            total = _copy_entry(zf, info, where, total)


@contextmanager
def open_archive(path, kind: str = "FMU"):
    """The zip archive ``path`` (an FMU or SSP), checked whole before it is used: its entry
    names (:func:`check_entry_name`), the number of entries (:data:`MAX_ENTRIES`), their
    declared sizes, then every entry read through, its bytes counted against its declared
    size and :data:`MAX_ARCHIVE_BYTES` and its CRC checked.

    Yields
    ------
    zipfile.ZipFile
    """
    path = Path(path)
    _is_file(path, kind)
    where = f"{kind} {str(path)!r}"
    with _zip(path, where, kind) as zf:
        _read_through(zf, where)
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
        with zf.open(info) as f:
            data = f.read(MAX_XML_BYTES + 1)
    except _ZIP_ERRORS as exc:
        raise ArchiveError(f"{where}: {member} cannot be read ({type(exc).__name__}: {exc})") \
            from None
    if len(data) > MAX_XML_BYTES:
        raise ArchiveError(f"{where}: {member} decompresses to more than the {MAX_XML_BYTES} "
                           f"bytes tpsmc reads (tpsmc.cosim.archive.MAX_XML_BYTES)")
    return data


def read_entries(path, kind: str = "FMU") -> dict[str, bytes]:
    """``{name: bytes}`` of every file of the archive ``path`` (folders skipped), with the
    checks of :func:`open_archive`: at most :data:`MAX_ARCHIVE_BYTES` in all."""
    path = Path(path)
    _is_file(path, kind)
    where = f"{kind} {str(path)!r}"
    out, total = {}, 0
    with _zip(path, where, kind) as zf:
        for info in zf.infolist():
            if not info.is_dir():
                buf = io.BytesIO()
                total = _copy_entry(zf, info, where, total, buf)
                out[info.filename] = buf.getvalue()
    return out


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


def extract(source, unzip_dir, kind: str = "FMU") -> Path:
    """Extract the archive ``source`` (a path, or the bytes of an archive) into
    ``unzip_dir`` (created), within the bounds of this module.

    The listing is checked first (entry names, :data:`MAX_ENTRIES`, declared sizes against
    :data:`MAX_ARCHIVE_BYTES`); while extracting, the bytes written are counted against each
    entry's declared size and the archive's bound.  When the extraction stops, the files
    and folders it made are removed again.

    Raises
    ------
    ArchiveError
    """
    unzip_dir = Path(unzip_dir)
    if isinstance(source, (bytes, bytearray)):
        where = f"the {kind} ({len(source)} bytes)"
    else:
        source = Path(source)
        _is_file(source, kind)
        where = f"{kind} {str(source)!r}"
    made: list[Path] = []  # what this extraction created, in order

    def folder(d: Path) -> None:
        missing = []
        while not d.exists():
            missing.append(d)
            d = d.parent
        for m in reversed(missing):
            m.mkdir()
            made.append(m)

    with _zip(source, where, kind) as zf:
        try:
            folder(unzip_dir)
            total = 0
            for info in zf.infolist():
                target = unzip_dir.joinpath(*PurePosixPath(info.filename).parts)
                if info.is_dir():
                    folder(target)
                    continue
                folder(target.parent)
                if not target.exists():
                    made.append(target)
                with open(target, "wb") as out:
                    total = _copy_entry(zf, info, where, total, out)
        except BaseException as exc:
            for p in reversed(made):  # files before their folders
                try:
                    if p.is_dir():
                        p.rmdir()
                    else:
                        p.unlink()
                except OSError:
                    pass
            if isinstance(exc, OSError):
                raise ArchiveError(f"{where} cannot be extracted into {str(unzip_dir)!r} "
                                   f"({type(exc).__name__}: {exc})") from None
            raise
    return unzip_dir


def _read_ssp(path):
    """The SSD (FMPy's reading) of the SSP archive ``path`` and its components' FMUs, each
    checked whole like a file (FMPy extracts them): ``(ssd, {component: (where, FMU bytes,
    model description bytes)})``."""
    from fmpy.ssp.ssd import find_components
    from fmpy.ssp.ssd import read_ssd as _fmpy_read_ssd

    path = Path(path)
    where = f"SSP {str(path)!r}"
    with open_archive(path, "SSP") as zf:
        data = read_member(zf, SSD, where, what=" (an SSP archive has it at the root)")
        _check_xml(data, where, SSD, "SystemStructureDescription")
        try:
            ssd = _fmpy_read_ssd(str(path))
        except Exception as exc:  # noqa: BLE001 - FMPy raises plain exceptions on bad content
            raise ArchiveError(f"{where}: {SSD} is not a valid SSP system structure "
                               f"({type(exc).__name__}: {exc})") from None
        fmus = {}
        for comp in find_components(ssd.system):
            source = comp.source or ""
            check_entry_name(source, where)
            inner_where = f"{where}, component {comp.name!r} ({source})"
            if source not in zf.NameToInfo:
                raise ArchiveError(f"{where} has no {source} (the FMU of component "
                                   f"{comp.name!r})")
            buf = io.BytesIO()
            _copy_entry(zf, zf.getinfo(source), where, 0, buf)
            fmu = buf.getvalue()
            with _zip(fmu, inner_where, "FMU") as inner:
                _read_through(inner, inner_where)
                md_data = read_member(inner, MODEL_DESCRIPTION, inner_where)
            fmus[comp.name] = (inner_where, fmu, md_data)
    return ssd, fmus


def read_ssd(path):
    """FMPy's reading of the SSP archive ``path`` (``fmpy.ssp.ssd.read_ssd``), after the
    archive, its entry names, its ``SystemStructure.ssd`` and the FMUs of its components
    are checked (each as :func:`open_archive` checks a file)."""
    return _read_ssp(path)[0]


def ssp_model_descriptions(path) -> dict:
    """``{component name: model description}`` of the FMUs an SSP archive holds, each
    nested FMU checked like a file (entry names, the bounds of :func:`open_archive`, model
    description)."""
    _, fmus = _read_ssp(path)
    return {name: _parse_md(md_data, where, io.BytesIO(fmu))
            for name, (where, fmu, md_data) in fmus.items()}
