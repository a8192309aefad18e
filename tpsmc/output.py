"""Writing into the output folder a user chose, without following links.

Every file tpsmc writes into an output folder (``tpsmc sweep --out``, ``tpsmc simulate``,
``figures`` and ``build --out``, the FMU, SSP and container writers) goes through this
module, by the same rules:

* a file is written to a fresh temporary file in its own folder (created exclusively,
  never through a link) and renamed over its name, so a reader never sees half a file
  and nothing is written through a link planted under the temporary name;
* a symbolic link where a file or subfolder (``fmus/``, ``plots/``, ``records/``) is to
  be written is refused with an :class:`OutputError` naming it; a file that is appended
  to or locked in place (a study's ``runs.jsonl``, ``.lock``) is opened with
  ``O_NOFOLLOW``;
* where the platform has them (POSIX), an :class:`OutputFolder` holds its folder open and
  resolves every name relative to it (``dir_fd``), so a folder replaced by a link while
  tpsmc writes is not followed either;
* any other failure (no space left, a read-only or missing folder, a file where a folder
  should be) is an :class:`OutputError` naming the path and the system's reason.

The chosen folder itself may be a link (a user's ``~/results`` pointing to another disk);
the links inside it are not followed.
"""

from __future__ import annotations

import contextlib
import errno as _errno
import io
import os
import secrets
import stat
from pathlib import Path

from .runtime.errors import TPSMCError, shown

__all__ = ["OutputError", "OutputFolder", "write_file", "atomic_file", "output_error"]

_DIR_FD = (hasattr(os, "O_NOFOLLOW") and hasattr(os, "O_DIRECTORY")
           and all(f in os.supports_dir_fd for f in (os.open, os.stat, os.mkdir, os.unlink,
                                                     os.rename))
           and os.listdir in os.supports_fd)
_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)
_BINARY = getattr(os, "O_BINARY", 0)
_DIRECTORY = getattr(os, "O_DIRECTORY", 0)


class OutputError(TPSMCError, OSError):
    """A file or folder of the output cannot be written: a link, a file where a folder
    should be, no space left, no permission (the message names the path and why)."""


def output_error(path, exc: OSError, doing: str = "write") -> OutputError:
    """The :class:`OutputError` of ``exc`` raised while ``doing`` ``path``."""
    where = shown(str(path), 120)
    code = exc.errno
    if code == _errno.ELOOP:
        text = (f"{where} is a symbolic link: tpsmc does not follow links inside the output "
                f"folder; remove the link or choose another output folder")
    elif code == _errno.ENOTDIR:
        text = f"cannot {doing} {where}: it (or a folder on its path) is not a folder"
    else:
        name = _errno.errorcode.get(code, "") if code is not None else ""
        reason = exc.strerror or str(exc)
        text = f"cannot {doing} {where}: {reason}" + (f" ({name})" if name else "")
        if code in (_errno.ENOSPC, getattr(_errno, "EDQUOT", -1)):
            text += "; free space there (or choose another output folder)"
    err = OutputError(text)
    err.errno = code
    return err


def _link_error(path) -> OutputError:
    return output_error(path, OSError(_errno.ELOOP, "symbolic link"))


class OutputFolder:
    """A folder written by the rules of the module docstring.

    Parameters
    ----------
    path : path-like
        The folder, created with its parents when ``create`` (the chosen folder: links on
        its own path are the user's and followed).

    Raises
    ------
    OutputError
        An empty path, a path that is no folder, a folder that cannot be created.

    Use it as a context manager (or call :meth:`close`): it holds the folder open.
    """

    def __init__(self, path, *, create: bool = True):
        if os.fspath(path) == "":
            raise OutputError("the output folder is an empty path; name a folder "
                              "(e.g. --out results)")
        self.path = Path(path)
        self._fd = None
        try:
            if create:
                try:
                    self.path.mkdir(parents=True, exist_ok=True)
                except FileExistsError:  # a file of that name
                    raise NotADirectoryError(_errno.ENOTDIR, "not a folder") from None
            if _DIR_FD:
                self._fd = os.open(self.path, os.O_RDONLY | _DIRECTORY | _CLOEXEC)
            elif not self.path.is_dir():
                raise NotADirectoryError(_errno.ENOTDIR, "not a folder")
        except OSError as exc:
            raise output_error(self.path, exc, "create the folder") from None

    # -- the folder ------------------------------------------------------------
    def __enter__(self) -> "OutputFolder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __del__(self):  # pragma: no cover - a folder forgotten open
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass

    def _name(self, name: str) -> str:
        if not name or name in (".", "..") or "/" in name or os.sep in name or "\0" in name:
            raise OutputError(f"{shown(name)} is not a file name inside the output folder "
                              f"{shown(str(self.path), 120)}")
        return name

    def _kw(self) -> dict:
        return {"dir_fd": self._fd} if self._fd is not None else {}

    def _target(self, name: str):
        """What ``os`` functions take for ``name``: the name (relative to the folder's
        descriptor) or the full path."""
        return name if self._fd is not None else str(self.path / name)

    def lstat(self, name: str):
        """``os.lstat`` of ``name``, or None when it does not exist."""
        try:
            return os.stat(self._target(self._name(name)), follow_symlinks=False, **self._kw())
        except FileNotFoundError:
            return None
        except OSError as exc:
            raise output_error(self.path / name, exc, "read") from None

    def is_file(self, name: str) -> bool:
        """True for a regular file (a link is no file here)."""
        st = self.lstat(name)
        return st is not None and stat.S_ISREG(st.st_mode)

    def exists(self, name: str) -> bool:
        return self.lstat(name) is not None

    def refuse_link(self, name: str) -> None:
        """Raise :class:`OutputError` if ``name`` is a symbolic link."""
        st = self.lstat(name)
        if st is not None and stat.S_ISLNK(st.st_mode):
            raise _link_error(self.path / name)

    def names(self) -> list[str]:
        """The names in the folder."""
        try:
            return os.listdir(self._fd if self._fd is not None else self.path)
        except OSError as exc:
            raise output_error(self.path, exc, "list") from None

    def folder(self, name: str) -> "OutputFolder":
        """The subfolder ``name``, created if missing; a link there is refused."""
        path = self.path / self._name(name)
        try:
            try:
                os.mkdir(self._target(name), 0o777, **self._kw())
            except FileExistsError:
                pass
            sub = object.__new__(OutputFolder)
            sub.path = path
            sub._fd = None
            if self._fd is not None:
                sub._fd = os.open(name, os.O_RDONLY | _DIRECTORY | _NOFOLLOW | _CLOEXEC,
                                  dir_fd=self._fd)
            else:
                self.refuse_link(name)
                if not path.is_dir():
                    raise NotADirectoryError(_errno.ENOTDIR, "not a folder")
        except OSError as exc:
            if isinstance(exc, OutputError):
                raise
            self.refuse_link(name)  # O_NOFOLLOW | O_DIRECTORY on a link: ENOTDIR or ELOOP
            raise output_error(path, exc, "create the folder") from None
        return sub

    # -- files -------------------------------------------------------------------
    def _open(self, name: str, flags: int, mode: int = 0o666) -> int:
        if self._fd is None or not _NOFOLLOW:  # no O_NOFOLLOW to rely on: look first
            self.refuse_link(name)
        return os.open(self._target(name), flags | _NOFOLLOW | _CLOEXEC | _BINARY, mode,
                       **self._kw())

    def unlink(self, name: str) -> bool:
        """Remove ``name`` (a link is removed, never followed); False if it did not exist."""
        try:
            os.unlink(self._target(self._name(name)), **self._kw())
            return True
        except FileNotFoundError:
            return False
        except OSError as exc:
            raise output_error(self.path / name, exc, "remove") from None

    def replace(self, src: str, dst: str) -> None:
        """Rename ``src`` over ``dst`` (both in this folder; a link at ``dst`` is refused)."""
        self.refuse_link(dst)
        try:
            if self._fd is not None:
                os.replace(self._name(src), self._name(dst), src_dir_fd=self._fd,
                           dst_dir_fd=self._fd)
            else:
                os.replace(self.path / self._name(src), self.path / self._name(dst))
        except OSError as exc:
            raise output_error(self.path / dst, exc) from None

    @contextlib.contextmanager
    def atomic(self, name: str, mode: str = "wb", **open_kw):
        """A new file object (``open`` ``mode`` and keywords: ``"w"``, ``newline=""``)
        that becomes ``name`` when the block ends without an error: a temporary file in
        this folder, renamed over ``name``; removed when the block fails.  A link at
        ``name`` is refused.  OSErrors of the writes become :class:`OutputError`."""
        self.refuse_link(self._name(name))
        tmp = f".{name[:64]}.{secrets.token_hex(4)}.tmp"
        path = self.path / name
        try:
            fd = self._open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except OSError as exc:
            raise output_error(path, exc) from None
        try:
            try:
                with os.fdopen(fd, mode, **open_kw) as f:
                    yield f
            except OSError as exc:
                if isinstance(exc, OutputError):
                    raise
                raise output_error(path, exc) from None
            self.replace(tmp, name)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(self._target(tmp), **self._kw())
            raise

    def write_bytes(self, name: str, data: bytes) -> Path:
        """``data`` as the file ``name`` (:meth:`atomic`); returns its path."""
        with self.atomic(name) as f:
            f.write(data)
        return self.path / name

    def write_text(self, name: str, text: str) -> Path:
        return self.write_bytes(name, text.encode("utf-8"))

    def open_append(self, name: str):
        """``name`` opened for appending (binary, unbuffered: every write goes to the
        file), created if missing; a link is refused."""
        try:
            fd = self._open(self._name(name), os.O_WRONLY | os.O_APPEND | os.O_CREAT)
            _check_regular(fd)
            return os.fdopen(fd, "ab", buffering=0)
        except OSError as exc:
            raise output_error(self.path / name, exc, "open") from None

    def open_update(self, name: str):
        """``name`` opened for reading and writing (text), created if missing; a link is
        refused (the lock file of a study)."""
        try:
            fd = self._open(self._name(name), os.O_RDWR | os.O_CREAT)
            _check_regular(fd)
            return os.fdopen(fd, "r+", encoding="utf-8")
        except OSError as exc:
            raise output_error(self.path / name, exc, "open") from None

    def open_read(self, name: str):
        """``name`` opened for reading (binary); a link is refused; FileNotFoundError
        when it does not exist."""
        try:
            fd = self._open(self._name(name), os.O_RDONLY)
        except FileNotFoundError:
            raise
        except OSError as exc:
            raise output_error(self.path / name, exc, "read") from None
        try:
            _check_regular(fd)  # closes fd when it is not a regular file
        except OSError as exc:
            raise output_error(self.path / name, exc, "read") from None
        return os.fdopen(fd, "rb")

    def read_bytes(self, name: str) -> bytes:
        with self.open_read(name) as f:
            return f.read()


def _check_regular(fd: int) -> None:
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise OSError(_errno.EISDIR, "not a regular file")


# ---------------------------------------------------------------------------
# one file by path (the writers that are given a path: FMUs, SSP, CSV, figures)


def _parent(path: Path) -> OutputFolder:
    return OutputFolder(path.parent if str(path.parent) else Path("."))


@contextlib.contextmanager
def atomic_file(path, mode: str = "wb", **open_kw):
    """:meth:`OutputFolder.atomic` for the file ``path`` (its folder is created)."""
    path = Path(path)
    with _parent(path) as folder, folder.atomic(path.name, mode, **open_kw) as f:
        yield f


def write_file(path, data: bytes) -> Path:
    """``data`` as the file ``path``, by the rules of the module (its folder is created);
    returns ``path``."""
    path = Path(path)
    with _parent(path) as folder:
        folder.write_bytes(path.name, data)
    return path


def png_bytes(fig, **savefig_kw) -> bytes:
    """A matplotlib figure as PNG bytes (written with :func:`write_file`)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", **savefig_kw)
    return buf.getvalue()


__all__.append("png_bytes")
