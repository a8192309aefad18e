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
  from the file a second time).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import stat
import tempfile
from pathlib import Path

from .runtime.errors import TPSMCError

__all__ = ["CacheError", "ENV", "cache_root", "cache_dir", "sha256", "write_atomic",
           "read_verified", "private_tempdir"]

#: Environment variable that relocates the cache.
ENV = "TPSMC_CACHE_DIR"


class CacheError(TPSMCError, OSError):
    """A cache folder cannot be used safely (owner, permissions) or created."""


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


def private_tempdir(prefix: str = "tmp-") -> Path:
    """A fresh folder (0700) inside the cache's ``tmp`` folder; the caller removes it."""
    return Path(tempfile.mkdtemp(prefix=prefix, dir=cache_dir("tmp")))
