"""Per-user private cache folders, content-addressed.

What tpsmc keeps between runs lives here: the studies' design and FMU builds (keyed by a
hash of everything they are made from), the FMUs a study worker received (keyed by the
hash of their bytes) and the compiled study driver (keyed by the hash of its source and
the compiler).  One helper, :func:`cache_dir`, makes every folder, so every one follows
the same rules:

* the root is ``$TPSMC_CACHE_DIR``, else ``$XDG_CACHE_HOME/tpsmc``, else
  ``~/.cache/tpsmc``;
* every folder is created with mode 0700 and must be owned by the current user and
  not writable by group or others; anything else is refused with :class:`CacheError`
  (set ``TPSMC_CACHE_DIR`` to a folder of your own);
* content is written atomically (a temporary file in the same folder, then a rename),
  and read back through :func:`read_verified`, which checks the SHA-256 of the bytes
  it returns: the caller uses those very bytes (FMUs are extracted from them, not
  from the file a second time); a small JSON record (a build's index with its start
  values, a design's start values) carries its own digest (:func:`write_record`,
  :func:`read_record`); an entry that does not match is removed and made again;
* a cache that cannot be written (no space left, a quota, an I/O error, no permission)
  is a :class:`CacheError` naming the folder and the system's reason, never a result:
  a study stops with it rather than record runs that failed for want of disk space;
* temporary folders (:func:`private_tempdir`) carry the host and process id of their
  owner; :func:`remove_stale_tempdirs` removes the ones whose owner process is gone
  (a study or worker that was killed), and a study calls it when it starts.
"""

from __future__ import annotations

import contextlib
import errno as _errno
import hashlib
import json
import os
import re
import shutil
import socket
import stat
import tempfile
from pathlib import Path

from .runtime.errors import TPSMCError, shown

__all__ = ["CacheError", "ENV", "cache_root", "cache_dir", "sha256", "write_atomic",
           "read_verified", "write_record", "read_record", "private_tempdir",
           "remove_stale_tempdirs", "cache_failure", "writing"]

#: Environment variable that relocates the cache.
ENV = "TPSMC_CACHE_DIR"


class CacheError(TPSMCError, OSError):
    """A cache folder cannot be used safely (owner, permissions), created or written (no
    space left, a quota, an I/O error)."""


def cache_failure(path, exc: OSError) -> CacheError:
    """The :class:`CacheError` of ``exc`` raised while writing ``path`` of the cache."""
    code = exc.errno
    name = _errno.errorcode.get(code, "") if code is not None else ""
    reason = exc.strerror or str(exc)
    err = CacheError(f"the cache folder {shown(str(path), 120)} cannot be written: {reason}"
                     + (f" ({name})" if name else "")
                     + f"; free space there, or set {ENV} to another folder of your own")
    err.errno = code
    return err


@contextlib.contextmanager
def writing(path):
    """A block that writes the cache at ``path``: its OSErrors become :class:`CacheError`
    (:func:`cache_failure`)."""
    try:
        yield
    except CacheError:
        raise
    except OSError as exc:
        raise cache_failure(path, exc) from None


def sha256(data: bytes) -> str:
    """SHA-256 hex digest of ``data``."""
    return hashlib.sha256(data).hexdigest()


def cache_root() -> Path:
    """The cache root (not created): ``$TPSMC_CACHE_DIR``, ``$XDG_CACHE_HOME/tpsmc`` or
    ``~/.cache/tpsmc``."""
    env = os.environ.get(ENV)
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "tpsmc"


def _check(path: Path) -> None:
    try:
        st = path.lstat()
    except OSError as exc:
        raise CacheError(f"cache folder {str(path)!r}: {exc.strerror}") from None
    if stat.S_ISLNK(st.st_mode) or not stat.S_ISDIR(st.st_mode):
        raise CacheError(f"cache folder {str(path)!r} is not a plain folder (a link or a file); "
                         f"remove it or set {ENV} to a folder of your own")
    uid = getattr(os, "getuid", lambda: st.st_uid)()
    if st.st_uid != uid:
        raise CacheError(f"cache folder {str(path)!r} is owned by uid {st.st_uid}, not by you "
                         f"(uid {uid}); set {ENV} to a folder of your own")
    if st.st_mode & 0o022:
        raise CacheError(f"cache folder {str(path)!r} is writable by group or others (mode "
                         f"{stat.S_IMODE(st.st_mode):o}); chmod 700 it or set {ENV} to a "
                         f"folder of your own")


def cache_dir(*parts: str) -> Path:
    """The cache folder ``root/part/...``, created (mode 0700) and checked (see the module
    documentation).

    Raises
    ------
    CacheError
    """
    path = cache_root()
    for i, part in enumerate(("",) + parts):
        if part:
            if part in (".", "..") or "/" in part or os.sep in part:
                raise CacheError(f"cache folder name {part!r} is not allowed")
            path = path / part
        try:
            path.mkdir(mode=0o700, parents=(i == 0), exist_ok=True)
        except OSError as exc:
            raise CacheError(f"cannot create the cache folder {str(path)!r}: "
                             f"{exc.strerror}; set {ENV} to a writable folder") from None
        _check(path)
    return path


def write_atomic(path: Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in its folder and a rename."""
    path = Path(path)
    with writing(path.parent):
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=path.suffix)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            os.replace(tmp, path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
    return path


def read_verified(path: Path, digest: str) -> bytes | None:
    """The bytes of ``path`` if their SHA-256 is ``digest``; else None (a missing file, or
    one that does not match, which is removed)."""
    try:
        data = Path(path).read_bytes()
    except OSError:
        return None
    if sha256(data) != digest:
        with contextlib.suppress(OSError):
            Path(path).unlink()
        return None
    return data


def _canonical(data) -> bytes:
    return json.dumps(data, sort_keys=True, separators=(",", ":")).encode()


def write_record(path: Path, data) -> Path:
    """The JSON value ``data`` as the file ``path``, with its SHA-256 (:func:`read_record`
    checks it), written atomically."""
    body = _canonical(data)
    return write_atomic(path, _canonical({"sha256": sha256(body), "data": data}))


def read_record(path: Path):
    """The value :func:`write_record` stored at ``path``, or None: a missing file, or one
    that is not such a record or whose digest does not match (it is removed)."""
    try:
        text = Path(path).read_bytes()
    except OSError:
        return None
    try:
        doc = json.loads(text)
        ok = (isinstance(doc, dict) and set(doc) == {"sha256", "data"}
              and sha256(_canonical(doc["data"])) == doc["sha256"])
    except (ValueError, RecursionError):
        ok = False
    if not ok:
        with contextlib.suppress(OSError):
            Path(path).unlink()
        return None
    return doc["data"]


_HOST = re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname())[:64] or "host"
#: ``<prefix><host>.<pid>.<random>``: the name of a temporary folder (letters, digits,
#: ``-``, ``_`` and ``.`` only: it ends up in the resource URIs of FMUs).
_TEMP_NAME = re.compile(r"^[A-Za-z]+-(?P<host>[A-Za-z0-9-]+)\.(?P<pid>[0-9]+)\.[A-Za-z0-9_]+$")


def private_tempdir(prefix: str = "tmp-") -> Path:
    """A fresh folder (0700) inside the cache's ``tmp`` folder, named after its owner (this
    process and host); the caller removes it, else :func:`remove_stale_tempdirs` does once
    the owner is gone."""
    if not re.fullmatch(r"[A-Za-z]+-", prefix):
        raise ValueError(f"temporary folder prefix {prefix!r} must be letters and a '-'")
    folder = cache_dir("tmp")
    with writing(folder):
        return Path(tempfile.mkdtemp(prefix=f"{prefix}{_HOST}.{os.getpid()}.", dir=folder))


def _process_alive(pid: int) -> bool:
    """Whether process ``pid`` of this host exists."""
    if pid <= 0:
        return False
    if os.name == "nt":  # os.kill(pid, 0) would end the process on Windows
        import ctypes

        kernel32 = ctypes.windll.kernel32
        handle = kernel32.OpenProcess(0x1000, False, pid)  # PROCESS_QUERY_LIMITED_INFORMATION
        if not handle:
            return kernel32.GetLastError() != 87  # ERROR_INVALID_PARAMETER: no such process
        code = ctypes.c_ulong()
        kernel32.GetExitCodeProcess(handle, ctypes.byref(code))
        kernel32.CloseHandle(handle)
        return code.value == 259  # STILL_ACTIVE
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # PermissionError: another user's process
        return True
    try:  # Linux: a zombie (ended, not yet reaped) is gone too
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rpartition(b")")[2].split()[0] != b"Z"
    except (OSError, IndexError):
        return True


def remove_stale_tempdirs() -> list[Path]:
    """Remove the temporary folders of the cache whose owner process (on this host) is
    gone; return them.  Folders of other hosts (a cache shared over a network) and of
    live processes are kept."""
    folder = cache_dir("tmp")
    removed = []
    try:
        names = os.listdir(folder)
    except OSError as exc:
        raise cache_failure(folder, exc) from None
    for name in names:
        m = _TEMP_NAME.match(name)
        if m is None or m["host"] != _HOST or _process_alive(int(m["pid"])):
            continue
        path = folder / name
        with contextlib.suppress(OSError):
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
                removed.append(path)
    return removed
