"""Writing files so that nothing is ever lost: temporary name, fsync, atomic rename, fsync.

A command's files are one unit (``output_set``): inside the block every file is written to
its temporary name and kept there; at the end all of them are renamed into place together,
in the order they were written (the report last), under a lock on the folder and with
SIGINT/SIGTERM held back, after a journal that a later set completes if the process is
killed between two renames. So the folder holds the whole old set or the whole new one.

Safe from several threads at once: nothing here reads or sets process-wide state (the umask
is applied by the kernel when the temporary file is created, not by ``os.umask``) except
the signal handlers, which only the main thread replaces, for the renames alone.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import secrets
import signal
import sys
import tempfile
import threading
from contextvars import ContextVar
from pathlib import Path

try:
    import fcntl
except ImportError:  # Windows: the folder lock is this process's alone (``_folder_lock``)
    fcntl = None

from aobake.errors import OutputError

_WINDOWS = sys.platform == "win32"
# O_EXCL: never open a file someone else created under the name. O_BINARY: Windows only.
_CREATE = os.O_RDWR | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
# Filesystems that cannot sync (some network and virtual ones) answer these; the rename
# itself still happened, so they are not an error.
_SYNC_UNSUPPORTED = {errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP}
# A full disk, a full quota, a file size limit: the fix is room, not permissions.
_NO_SPACE = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG}
#: Hidden names in an output folder: the lock (there only while a set is renamed into place)
#: and the journal of renames (there only while they run, or after a kill during them).
LOCK_NAME = ".aobake-lock"
JOURNAL_PREFIX = ".aobake-commit-"


def _create_temp(path: Path) -> Path:
    """Create an empty file beside ``path`` with a fresh hidden name and the usual mode.

    Mode 0666 is given to ``open``, so the kernel applies the umask (and any default ACL)
    exactly as for a file created in place; mkstemp's 0600 would need a chmod, and reading
    the umask needs ``os.umask``, which sets it for every thread of the process.
    """
    for _ in range(100):
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(8)}.tmp")
        try:
            fd = os.open(tmp, _CREATE, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return tmp
    raise FileExistsError(errno.EEXIST, "no free temporary name", str(path.parent))


def _fsync_file(path: Path) -> None:
    """Flush ``path``'s data to the disk (written by other handles, e.g. a C library's)."""
    # fsync needs a writable handle on Windows; POSIX syncs the file through any handle,
    # and read-only also works when the umask left the owner without write permission.
    _fsync(path, (os.O_RDWR | os.O_BINARY) if _WINDOWS else os.O_RDONLY)


def _fsync_dir(directory: Path) -> None:
    """Make a rename in ``directory`` durable (POSIX; Windows cannot open a directory)."""
    if not _WINDOWS:
        _fsync(directory, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))


def _fsync(path: Path, flags: int) -> None:
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    except OSError as exc:
        if exc.errno not in _SYNC_UNSUPPORTED:
            raise
    finally:
        os.close(fd)


def cannot_write(path: Path, reason: str, no_space: bool) -> str:
    """The one line a failed write of ``path`` ends in (``reason``: the system's words)."""
    if no_space:
        return (f"{path.parent}: no room to write {path.name} ({reason}); free space on the disk (or raise the "
                "quota or file size limit) or choose another --out-dir; the old files are as they were")
    return f"{path}: cannot write ({reason}); check the disk and permissions; the old files are as they were"


def no_space_in(message: str) -> bool:
    """Whether a library's error text (OpenEXR's RuntimeError) is the system's "no space"."""
    return any(os.strerror(code) in message for code in _NO_SPACE)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside ``path``; on success rename it onto ``path`` (inside an
    ``output_set``: hand it to the set, which renames it with the others).

    The temporary file lives in the same directory (so the rename is atomic on POSIX and
    Windows) and is removed if the body raises, including on KeyboardInterrupt, so an
    interrupted bake leaves neither a half-written file nor a clobbered earlier output.
    The body writes the file by name and closes it; then its data is synced to the disk
    before the rename, and the directory after it, so a power loss leaves the old file or
    the complete new one, never a renamed empty one. The new file's mode is 0666 less the
    umask, as for any file created in place.
    """
    path = Path(path)
    try:
        tmp = _create_temp(path)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write here ({exc.strerror}); choose another --out-dir") from exc
    joined = _current_set.get()
    kept = False
    try:
        yield str(tmp)
        _fsync_file(tmp)
        if joined is None:
            os.replace(tmp, path)
            _fsync_dir(path.parent)
        else:
            joined.add(tmp, path)
            kept = True
    except OSError as exc:
        raise OutputError(cannot_write(path, exc.strerror or str(exc), exc.errno in _NO_SPACE)) from exc
    finally:
        if not kept:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)


def check_writable_dir(directory: str | os.PathLike) -> Path:
    """Create ``directory`` if needed and prove it is writable, before any work is done."""
    directory = Path(directory)
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".aobake-probe.", dir=directory)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise OutputError(f"{directory}: output directory is not writable ({reason}); pass a writable --out-dir") from exc
    return directory


@contextlib.contextmanager
def output_dir(directory: str | os.PathLike):
    """``check_writable_dir`` for a command's whole run: yields the directory, and if the block
    fails (an error, an interrupt, an exit) removes again the folders it created, as long as
    they are still empty, so a bake that stops before writing leaves no empty folder behind.
    A folder that holds anything, a file of an earlier command included, is kept."""
    directory = Path(directory)
    # Deepest first: the folders that do not exist yet are the ones this call creates.
    created = [p for p in (directory, *directory.parents) if not p.exists()]
    path = check_writable_dir(directory)
    try:
        yield path
    except BaseException:
        for folder in created:
            try:
                folder.rmdir()
            except OSError:  # not empty (or gone): it and its parents stay
                break
        raise


def write_json(path: str | os.PathLike, data: dict) -> None:
    """Write ``data`` as indented JSON (keys in their order), atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(data, fh, indent=2, sort_keys=False)
            fh.write("\n")


#: The set that ``atomic_path`` hands its files to in this thread (or task), else None.
_current_set: ContextVar["_OutputSet | None"] = ContextVar("aobake_output_set", default=None)
_commits = 0  # output sets renamed into place by this process (``commits``)
_commits_lock = threading.Lock()


def commits() -> int:
    """How many output sets this process has renamed into place: a command that compares the
    count before and after can say whether its interrupt came before or after its outputs."""
    return _commits


@contextlib.contextmanager
def output_set(directory: str | os.PathLike):
    """Write every file of the block as one set: all to temporary names, then renamed into
    place together when the block ends, in the order written (write the report last).

    ``directory`` is the set's home: it holds the journal and its lock. If the block fails
    (an error, a full disk, an interrupt), every temporary file is removed and no file was
    replaced. Sets nest as one: an inner block joins the outer one. An interrupted commit of
    an earlier process (killed between renames) is completed first, under the lock.
    """
    if _current_set.get() is not None:
        yield
        return
    home = Path(directory)
    try:
        with _folder_lock([home]):
            _recover(home)
    except OSError as exc:
        raise OutputError(f"{home}: cannot complete an interrupted earlier save ({exc.strerror or exc}); "
                          "check the disk and permissions") from exc
    pending = _OutputSet(home)
    token = _current_set.set(pending)
    try:
        yield
    except BaseException:
        pending.discard()
        raise
    finally:
        _current_set.reset(token)
    pending.commit()


class _OutputSet:
    """The temporary files of one set: (temporary, final) pairs in the order written."""

    def __init__(self, home: Path):
        self.home = home
        self.renames: list[tuple[Path, Path]] = []

    def add(self, tmp: Path, path: Path) -> None:
        self.renames.append((Path(tmp), Path(path)))

    def discard(self) -> None:
        for tmp, _ in self.renames:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)

    def commit(self) -> None:
        global _commits
        folders = {self.home, *(final.parent for _, final in self.renames)}
        journal = self.home / f"{JOURNAL_PREFIX}{secrets.token_hex(8)}.json"
        started = False
        try:
            with _folder_lock(sorted(folders)):
                _recover(self.home)
                for _, final in self.renames:
                    if final.is_dir():
                        raise IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR), str(final))
                with _signals_held():
                    # Every temporary file is synced already: after the journal, the set can
                    # always be completed, by this process or by the next set in the folder.
                    _write_journal(journal, self.renames)
                    started = True
                    _finish(journal, self.renames)
                    with _commits_lock:  # before a held signal is delivered
                        _commits += 1
        except OSError as exc:
            self.discard()
            path = Path(exc.filename or journal)
            reason = exc.strerror or str(exc)
            if started:
                raise OutputError(f"{path}: cannot be renamed into place ({reason}); the set's other files "
                                  "were written: fix that path and bake again") from exc
            raise OutputError(cannot_write(path, reason, exc.errno in _NO_SPACE)) from exc
        except BaseException:
            # An interrupt before the journal (waiting for the folder's lock, say): nothing was
            # replaced, so the set's temporary files go. After it they are renamed already.
            if not started:
                self.discard()
            raise


def _write_journal(journal: Path, renames: list[tuple[Path, Path]]) -> None:
    """The renames to do, made durable before the first of them (written directly: not a
    member of the set it describes)."""
    tmp = _create_temp(journal)
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump({"renames": [[str(t), str(f)] for t, f in renames]}, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, journal)
        _fsync_dir(journal.parent)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def _finish(journal: Path, renames) -> None:
    """Rename each temporary file still there onto its final name, then drop the journal.

    A rename that fails (the final name became a folder) drops that file and goes on with
    the others, so a journal is never left to fail again; the first failure is raised after.
    """
    failure = None
    for tmp, final in renames:
        try:
            if os.path.exists(tmp):
                os.replace(tmp, final)
        except OSError as exc:
            failure = failure or exc
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
    for folder in {Path(final).parent for _, final in renames}:
        _fsync_dir(folder)
    os.unlink(journal)
    _fsync_dir(journal.parent)
    if failure is not None:
        raise failure


def _recover(home: Path) -> None:
    """Complete the commits that a killed process left journaled in ``home`` (caller holds
    the lock: a journal there is no live process's)."""
    for journal in sorted(home.glob(f"{JOURNAL_PREFIX}*.json")):
        try:
            renames = json.loads(journal.read_text(encoding="utf-8"))["renames"]
        except (OSError, ValueError, KeyError, TypeError):
            # Killed while the journal itself was written: no rename had started, and its
            # temporary files are the old set's leftovers, not a set.
            journal.unlink(missing_ok=True)
            continue
        _finish(journal, renames)


@contextlib.contextmanager
def _signals_held():
    """Hold SIGINT and SIGTERM back during the renames and deliver them after, so an
    interrupt lands before or after the whole set. The handlers are replaced rather than the
    main thread's signal mask: Python runs a handler on the main thread whichever thread the
    kernel chose, and the kernel picks another thread (numba's, OpenEXR's) when the main one
    masks the signal. Other threads leave the handlers alone (only the main thread may set
    them, and only it is interrupted)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []
    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        # None: a handler installed outside Python, which could not be put back.
        if signal.getsignal(sig) is not None:
            previous[sig] = signal.signal(sig, lambda signum, frame: held.append(signum))
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        for sig in dict.fromkeys(held):
            signal.raise_signal(sig)


@contextlib.contextmanager
def _folder_lock(folders: list[Path]):
    """Hold ``LOCK_NAME`` in each folder (in sorted order, so two sets never deadlock), for
    processes and threads alike (``flock`` locks each open file apart, also within one
    process). The lock file is removed on release; a waiter that then holds a removed file
    sees it is no longer the one at the name and takes the lock again."""
    if fcntl is None:
        with _LOCAL_LOCK:
            yield
        return
    held = []
    try:
        for folder in folders:
            held.append(_lock(folder / LOCK_NAME))
        yield
    finally:
        for path, fd in reversed(held):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(path)
            os.close(fd)


_LOCAL_LOCK = threading.Lock()


def _lock(path: Path) -> tuple[Path, int]:
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            if os.path.samestat(os.fstat(fd), os.stat(path)):
                return path, fd
        except FileNotFoundError:
            pass  # removed by the holder we waited for
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)
