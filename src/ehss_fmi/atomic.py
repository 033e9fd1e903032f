"""Atomic files and directories: readers see the old content or the complete new one.

Every file the project writes for users (results, summaries, reports, figures, FMUs,
archives) goes through :func:`atomic_path`: the content is written to a temporary file
in the target's directory, which replaces the target only when writing succeeded.

A run's output directory is published as a whole (:class:`OutputDirectory`): one writer
at a time holds a lock beside it (a second one is refused, naming the holder), the files
are written into a hidden sibling directory, a ``manifest.json`` listing them is written
last, and the sibling replaces the directory by a rename. A run that fails or is
killed (even by SIGKILL) leaves the directory as it was: the earlier complete run, or
nothing. Leftover hidden siblings of a killed run are removed by the next writer.

Files and directories are created with the modes the process's umask allows (0666 and
0777 masked), as ``open()`` and ``mkdir()`` would, not ``mkstemp``'s 0600.
Standard library only, so that every layer may use it.
"""

from __future__ import annotations

import datetime
import errno
import hashlib
import json
import os
import shlex
import shutil
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Mapping

from . import supervision

MANIFEST_NAME = "manifest.json"
"""Written last into a published directory; lists its files (bytes, sha256)."""
MANIFEST_KIND = "ehss-fmi output"


# --------------------------------------------------------------------------- modes


def current_umask() -> int:
    """The process's umask (read from /proc where possible: no window with umask 0)."""
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def file_mode() -> int:
    """Mode of a new regular file: 0666 minus the umask."""
    return 0o666 & ~current_umask()


def dir_mode() -> int:
    """Mode of a new directory: 0777 minus the umask."""
    return 0o777 & ~current_umask()


# --------------------------------------------------------------------------- files


@contextmanager
def atomic_path(target: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; on success rename it onto ``target``.

    The target's directory is created if missing. If the body raises, the temporary
    file is removed and ``target`` is left as it was. The new file's mode follows the
    umask (0666 masked).
    """
    target = Path(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except OSError as exc:  # name the file the user asked for, not the temporary one
        raise _located(exc, target) from None
    supervision.created(tmp, supervision.FILE)  # removed if the process dies
    try:
        os.fchmod(fd, file_mode())
    finally:
        os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
        supervision.removed(tmp)


def write_text(target: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``target`` atomically; returns the target path."""
    with atomic_path(target) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(target)


def write_bytes(target: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``target`` atomically; returns the target path."""
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)
    return Path(target)


# --------------------------------------------------------------------------- directories


def _located(exc: OSError, path: Path) -> OSError:
    """``exc`` naming ``path`` (e.g. instead of a temporary file beside it)."""
    if isinstance(exc, FileExistsError) and exc.filename and not Path(exc.filename).is_dir():
        return NotADirectoryError(errno.ENOTDIR, f"{exc.filename} is not a directory", str(path))
    return type(exc)(exc.errno, exc.strerror, str(path))


class OutputError(OSError):
    """An output directory that cannot be written now; ``filename`` is the directory."""

    def __init__(self, path: Path, reason: str, code: int = errno.EBUSY) -> None:
        super().__init__(code, reason, str(path))

    def __str__(self) -> str:
        return f"{self.filename}: {self.strerror}"


class OutputBusyError(OutputError):
    """Another process holds the output directory's lock; the message names it."""


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")


def _command() -> str:
    argv = list(sys.argv)
    if argv and (argv[0].endswith(("ehss-fmi", "cli.py")) or argv[0] == "-m"):
        argv[0] = "ehss-fmi"
    return shlex.join(argv) if argv else "python"


def read_manifest(directory: str | os.PathLike) -> dict | None:
    """The manifest of a published directory, or None (no manifest, or not ours)."""
    try:
        data = json.loads((Path(directory) / MANIFEST_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("kind") == MANIFEST_KIND else None


def describe_run(directory: str | os.PathLike) -> str | None:
    """One phrase on what a published directory holds, e.g. for "left unchanged" notes."""
    manifest = read_manifest(directory)
    if manifest is None:
        return None
    what = manifest.get("source") or manifest.get("command") or "an earlier run"
    return f"{what}, finished {manifest.get('finished', '?')}"


class OutputDirectory:
    """Exclusive, all-or-nothing writing of one output directory.

    ``with OutputDirectory(out) as output:`` takes the lock ``.<name>.lock`` beside
    ``out`` (a second writer gets :class:`OutputBusyError` naming the holder's pid and
    command), refuses an ``out`` that is neither absent, empty, nor an earlier published
    directory (a folder of the user's), and removes what killed writers left behind.
    ``with output.staging() as stage:`` yields the hidden sibling directory to write
    into; when the body succeeds, the manifest is written last and ``stage`` replaces
    ``out``. With ``replace=False`` (incremental outputs such as sweep stores) only the
    lock is taken.
    """

    def __init__(self, target: str | os.PathLike, *, replace: bool = True,
                 info: Mapping[str, Any] | None = None) -> None:
        self.target = Path(target)
        self.replace = replace
        self.info = dict(info or {})
        self.lock_path = self.target.parent / f".{self.target.name}.lock"
        self._fd: int | None = None
        self.started = _now()

    # -- lock
    def __enter__(self) -> OutputDirectory:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def acquire(self) -> None:
        parent = self.target.parent
        if not self.target.name or self.target.name in (".", ".."):
            raise OutputError(self.target, "not usable as an output directory (give a folder name)",
                              errno.EINVAL)
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX: no lock, still atomic
            fcntl = None
        while True:
            try:
                parent.mkdir(parents=True, exist_ok=True)
                fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0),
                             file_mode())
            except OSError as exc:
                raise _located(exc, self.target) from None
            if fcntl is None:
                break
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                if exc.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                    os.close(fd)
                    raise
                holder = self._holder(fd)
                os.close(fd)
                raise OutputBusyError(self.target, f"in use by {holder}; wait for it to finish "
                                                   "or choose another output directory") from None
            try:  # the holder before us may have unlinked the file it locked: retry
                if os.fstat(fd).st_ino == os.stat(self.lock_path).st_ino:
                    break
            except FileNotFoundError:
                pass
            os.close(fd)
        self._fd = fd
        supervision.created(self.target, supervision.OUTPUT)  # released if the process dies
        record = json.dumps({"pid": os.getpid(), "command": _command(), "since": self.started})
        os.ftruncate(fd, 0)
        os.pwrite(fd, record.encode("utf-8"), 0)
        try:
            self._remove_leftovers()
            if self.replace:
                self._check_replaceable()
        except BaseException:
            self.release()
            raise

    @staticmethod
    def _holder(fd: int) -> str:
        try:
            data = json.loads(os.pread(fd, 65536, 0).decode("utf-8"))
            return f"pid {data['pid']} ({data['command']}, since {data['since']})"
        except (OSError, ValueError, KeyError, TypeError):
            return "another process"

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is None:
            return
        try:
            os.unlink(self.lock_path)  # while still locked: see the inode check in acquire
        except OSError:
            pass
        os.close(fd)
        supervision.removed(self.target)

    def _leftovers(self) -> list[Path]:
        parent, name = self.target.parent, self.target.name
        try:
            entries = list(parent.iterdir())
        except OSError:
            return []
        return [p for p in entries
                if p.name.startswith((f".{name}.stage-", f".{name}.old-")) and p.is_dir()
                and not p.is_symlink()]

    def _remove_leftovers(self) -> None:
        for path in self._leftovers():  # we hold the lock: nobody else writes these
            shutil.rmtree(path, ignore_errors=True)

    def _check_replaceable(self) -> None:
        target = self.target
        if target.is_symlink():
            raise OutputError(target, "is a symbolic link: not replaced (give the folder it points to)",
                              errno.EEXIST)
        if target.exists() and not target.is_dir():
            raise OutputError(target, "exists and is not a directory", errno.EEXIST)
        if target.is_dir() and any(target.iterdir()) and read_manifest(target) is None:
            raise OutputError(target, f"exists, is not empty and holds no {MANIFEST_NAME} of an "
                                      "earlier ehss-fmi run: not replaced (choose a new or empty "
                                      "folder)", errno.ENOTEMPTY)

    # -- staging and publishing
    @contextmanager
    def staging(self) -> Iterator[Path]:
        """A fresh hidden sibling directory; on success it replaces the target."""
        if self._fd is None:
            raise RuntimeError("OutputDirectory.staging() needs the lock (use 'with')")
        try:
            stage = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.stage-", dir=self.target.parent))
        except OSError as exc:
            raise _located(exc, self.target) from None
        try:
            os.chmod(stage, dir_mode())
            yield stage
            self._write_manifest(stage)
            self._swap(stage)
        finally:
            if stage.exists():
                shutil.rmtree(stage, ignore_errors=True)

    def _write_manifest(self, stage: Path) -> None:
        files = {}
        for path in sorted(stage.rglob("*")):
            if path.is_file() and path.name != MANIFEST_NAME:
                digest = hashlib.sha256()
                with open(path, "rb") as handle:
                    for block in iter(lambda: handle.read(1 << 20), b""):
                        digest.update(block)
                files[path.relative_to(stage).as_posix()] = {
                    "bytes": path.stat().st_size, "sha256": digest.hexdigest()}
        from . import __version__

        manifest = {"kind": MANIFEST_KIND, "version": __version__, **self.info,
                    "command": _command(), "pid": os.getpid(), "started": self.started,
                    "finished": _now(), "files": files}
        write_text(stage / MANIFEST_NAME, json.dumps(manifest, indent=2) + "\n")

    def _swap(self, stage: Path) -> None:
        target = self.target
        if not target.exists():
            os.rename(stage, target)
            return
        if _exchange(stage, target):  # Linux: one atomic step, no moment without target
            shutil.rmtree(stage, ignore_errors=True)
            return
        old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
        os.rmdir(old)
        os.rename(target, old)
        try:
            os.rename(stage, target)
        except BaseException:
            os.rename(old, target)
            raise
        shutil.rmtree(old, ignore_errors=True)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux renameat2 RENAME_EXCHANGE); False if unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(code, os.strerror(code), str(b))
