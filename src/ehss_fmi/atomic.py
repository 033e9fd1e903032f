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
import math
import os
import re
import shlex
import shutil
import stat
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


def finite_json(data: Any) -> Any:
    """``data`` with every float that is not finite as a string (``"nan"``, ``"inf"``,
    ``"-inf"``): JSON has no such numbers, and Python's ``NaN``/``Infinity`` tokens are
    not JSON."""
    if isinstance(data, float) and not math.isfinite(data):
        return "nan" if math.isnan(data) else ("inf" if data > 0 else "-inf")
    if isinstance(data, Mapping):
        return {key: finite_json(value) for key, value in data.items()}
    if isinstance(data, (list, tuple)):
        return [finite_json(value) for value in data]
    return data


def json_text(data: Any, indent: int | None = 2, **options: Any) -> str:
    """Standard JSON of ``data`` (:func:`finite_json`, ``allow_nan=False``), newline-ended."""
    return json.dumps(finite_json(data), indent=indent, allow_nan=False, **options) + "\n"


def write_json(target: str | os.PathLike, data: Any) -> Path:
    """Write ``data`` as standard JSON (:func:`json_text`) to ``target`` atomically."""
    return write_text(target, json_text(data))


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


_STAGE_PATTERN = re.compile(r"(^|[\\/\s'\"(=])\.([^\\/\s'\"]+?)\.(?:stage|old)-[A-Za-z0-9_]+")


def public_paths(text: str) -> str:
    """``text`` with the hidden staging folders of :class:`OutputDirectory`
    (``.<name>.stage-XXXX``, ``.<name>.old-XXXX``) shown as the folder they become, for
    messages: ``out/.run.stage-3llz8i_n/results.csv`` -> ``out/run/results.csv``."""
    return _STAGE_PATTERN.sub(lambda m: m.group(1) + m.group(2), text)


def describe_run(directory: str | os.PathLike) -> str | None:
    """One phrase on what a published directory holds, e.g. for "left unchanged" notes."""
    manifest = read_manifest(directory)
    if manifest is None:
        return None
    what = manifest.get("source") or manifest.get("command") or "an earlier run"
    return f"{what}, finished {manifest.get('finished', '?')}"


def _identity(path: Path) -> tuple[int, int] | None:
    try:
        info = path.stat()
    except (OSError, ValueError):
        return None
    return info.st_dev, info.st_ino


def check_not_an_input(output: str | os.PathLike, inputs: Mapping[str, str | os.PathLike],
                       folder: bool = False) -> None:
    """Refuse an ``output`` that would replace one of the ``inputs`` (what -> path).

    A file output is refused when it is an input: the same resolved path, or the same
    file under another name (a hard or symbolic link). A ``folder`` output, which is
    replaced whole, is also refused when an input lies inside it. Raises
    :class:`OutputError` naming the input.
    """
    out = Path(output)
    try:
        resolved = out.resolve()
    except (OSError, RuntimeError):
        return  # unresolvable: the writer reports it
    same = _identity(out)
    for what, path in inputs.items():
        source = Path(path)
        try:
            real = source.resolve()
        except (OSError, RuntimeError):
            continue
        if real == resolved or (same is not None and _identity(source) == same):
            raise OutputError(out, f"is {what} ({source}), an input of this command: an output "
                                   "never replaces an input (choose another output)", errno.EEXIST)
        if folder and resolved in real.parents:
            raise OutputError(out, f"holds {what} ({source}), an input of this command: the folder "
                                   "is replaced whole (choose another output folder)", errno.EEXIST)


def _sha256(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def foreign_file(directory: str | os.PathLike, manifest: Mapping[str, Any]) -> str | None:
    """What in a published ``directory`` its ``manifest`` does not account for, or None.

    The first (in sorted order) file, link or special file that the manifest does not
    list, or a listed file whose size or SHA-256 is no longer the recorded one (edited
    since the run wrote it), as a phrase naming it. Folders count only by what they hold.
    """
    root = Path(directory)
    files = manifest.get("files")
    listed = files if isinstance(files, Mapping) else {}
    for folder, dirs, names in os.walk(root):
        dirs.sort()
        here = Path(folder)
        for name in sorted(names) + [d for d in dirs if (here / d).is_symlink()]:
            path = here / name
            rel = path.relative_to(root).as_posix()
            if rel == MANIFEST_NAME:
                continue
            meta = listed.get(rel)
            if path.is_symlink() or not path.is_file():
                return f"holds {rel!r} (not a regular file), which no ehss-fmi run wrote there"
            if not isinstance(meta, Mapping):
                return f"holds {rel!r}, which no ehss-fmi run wrote there (not in its {MANIFEST_NAME})"
            if path.stat().st_size != meta.get("bytes") or _sha256(path) != meta.get("sha256"):
                return f"holds {rel!r}, changed since the run that wrote it"
    return None


_HELD_LOCKS: set[int] = set()
"""The descriptors of the output-directory locks this process holds (:class:`OutputDirectory`)."""


def drop_inherited_locks() -> None:
    """In a process just forked from one that holds output directories: close its copies
    of their locks. A lock (``flock``) belongs to the open file, which a fork shares: a
    helper process that lived on would keep the folder locked after its parent died, and
    the supervisor could not release it (nor remove its stage)."""
    for fd in list(_HELD_LOCKS):
        try:
            os.close(fd)
        except OSError:
            pass
    _HELD_LOCKS.clear()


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
                 info: Mapping[str, Any] | None = None, force: bool = False) -> None:
        self.target = Path(target)
        self.replace = replace
        self.force = force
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
            except OSError as exc:
                raise _located(exc, self.target) from None
            fd = self._open_lock()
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
                if os.fstat(fd).st_ino == os.lstat(self.lock_path).st_ino:
                    break
            except FileNotFoundError:
                pass
            os.close(fd)
        self._fd = fd
        _HELD_LOCKS.add(fd)
        supervision.created(self.target, supervision.OUTPUT)  # released if the process dies
        record = json_text({"pid": os.getpid(), "command": _command(), "since": self.started}, None)
        os.ftruncate(fd, 0)
        os.pwrite(fd, record.encode("utf-8"), 0)
        try:
            self._remove_leftovers()
            if self.replace:
                self._check_replaceable()
        except BaseException:
            self.release()
            raise

    def _open_lock(self) -> int:
        """The lock file, created exclusively, or an existing one of ours; never through a
        symbolic link, never a file that is not a lock record of ours (the lock is
        written: a planted link or hard link must not redirect that write)."""
        flags = os.O_RDWR | os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)
        for _ in range(100):  # created or removed by another writer meanwhile: look again
            try:
                return os.open(self.lock_path, flags | os.O_CREAT | os.O_EXCL, file_mode())
            except FileExistsError:
                pass
            except OSError as exc:
                raise _located(exc, self.target) from None
            try:
                fd = os.open(self.lock_path, flags)
            except FileNotFoundError:
                continue
            except OSError as exc:
                if exc.errno == errno.ELOOP or os.path.islink(self.lock_path):
                    raise self._foreign_lock("is a symbolic link") from None
                raise _located(exc, self.target) from None
            problem = self._lock_problem(fd)
            if problem is None:
                return fd
            os.close(fd)
            raise self._foreign_lock(problem)
        raise OutputError(self.target, f"cannot create the lock {self.lock_path}", errno.EAGAIN)

    @staticmethod
    def _lock_problem(fd: int) -> str | None:
        """Why the open file ``fd`` is not a lock file of ours, or None."""
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            return "is not a regular file"
        if info.st_nlink != 1:
            return f"has {info.st_nlink} hard links"
        if hasattr(os, "geteuid") and info.st_uid != os.geteuid():
            return f"belongs to another user (uid {info.st_uid})"
        if info.st_size == 0:
            return None  # a holder killed before it wrote its record
        if info.st_size > 65536:
            return "is not a lock record of ehss-fmi"
        try:
            record = json.loads(os.pread(fd, 65536, 0).decode("utf-8"))
        except (OSError, ValueError):
            return "is not a lock record of ehss-fmi"
        if not (isinstance(record, dict) and {"pid", "command", "since"} <= set(record)):
            return "is not a lock record of ehss-fmi"
        return None

    def _foreign_lock(self, problem: str) -> OutputError:
        return OutputError(self.target, f"its lock {self.lock_path} {problem}: not used and not "
                                        "touched (remove it if it is not needed, or choose another "
                                        "output directory)", errno.EEXIST)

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
        try:  # while still locked (see the inode check in acquire), and only our file
            if os.lstat(self.lock_path).st_ino == os.fstat(fd).st_ino:
                os.unlink(self.lock_path)
        except OSError:
            pass
        _HELD_LOCKS.discard(fd)
        os.close(fd)
        supervision.removed(self.target)

    def _leftovers(self) -> list[Path]:
        parent, name = self.target.parent, self.target.name
        try:
            entries = list(parent.iterdir())
        except OSError:
            return []
        uid = os.geteuid() if hasattr(os, "geteuid") else None
        return [p for p in entries
                if p.name.startswith((f".{name}.stage-", f".{name}.old-")) and p.is_dir()
                and not p.is_symlink() and (uid is None or p.lstat().st_uid == uid)]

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
        if self.force or not target.is_dir() or not any(target.iterdir()):
            return
        manifest = read_manifest(target)
        if manifest is None:
            raise OutputError(target, f"exists, is not empty and holds no {MANIFEST_NAME} of an "
                                      "earlier ehss-fmi run: not replaced (choose a new or empty "
                                      "folder, or replace it with --force)", errno.ENOTEMPTY)
        problem = foreign_file(target, manifest)
        if problem is not None:
            raise OutputError(target, f"{problem}: not replaced, so as not to lose it (move it "
                                      "away, choose another folder, or replace the folder with "
                                      "--force)", errno.ENOTEMPTY)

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
            rel = path.relative_to(stage).as_posix()
            if path.is_file() and rel != MANIFEST_NAME:
                files[rel] = {"bytes": path.stat().st_size, "sha256": _sha256(path)}
        from . import __version__

        manifest = {"kind": MANIFEST_KIND, "version": __version__, **self.info,
                    "command": _command(), "pid": os.getpid(), "started": self.started,
                    "finished": _now(), "files": files}
        write_json(stage / MANIFEST_NAME, manifest)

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
