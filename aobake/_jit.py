"""The one place numba is imported, and where its compiled kernels are cached.

Kernels release the GIL (``nogil=True``) so worker threads overlap them with Embree, and use
strict IEEE maths (no ``fastmath``) because the ray offsets depend on exact float behaviour.

The on-disk cache is placed once, at import, before any kernel is defined, in the first of
these where a probe file can be created and that no one else could have written to
(``cache_location()`` says which, and why not the earlier ones):

1. ``$NUMBA_CACHE_DIR/aobake/<version>-<key>``, when the user set ``NUMBA_CACHE_DIR``;
2. the per-user cache directory: ``$XDG_CACHE_HOME`` or ``~/.cache`` (Linux and other
   POSIX), ``~/Library/Caches`` (macOS), ``%LOCALAPPDATA%`` (Windows), then
   ``aobake/<version>-<key>``;
3. ``<temp dir>/aobake-<uid>/<version>-<key>``, created private to this user;
4. nowhere: kernels compile in every process (``cache=False``). Baking still works.

numba's cache files are pickles: loading one runs whatever code its author put in it. So a
candidate is trusted only when the directory, everything in it and every directory above it
belong to this user or root, no directory on the way can be written by anyone else (a
directory above the candidate may if it is sticky, as ``/tmp`` is: then no one else can
rename or replace what this user made in it), and nothing in it is a symbolic link
(``untrusted()``). root is trusted because it can replace the package's own code anyway. A
candidate that fails is skipped with a warning (``CacheLocation.warnings``) naming it and
the fix. The directories aobake creates are 0700, numba's subdirectories included (made
before numba would make them by the umask), so no file can appear in them but this user's.

``$AOBAKE_SHARED_CACHE`` names a read-only cache filled once for every user (a container
image's, docs/install.md): numba only uses a directory it can write to, so where that
cache is trusted by the same rules, the kernels this user's cache lacks are copied from it
into this user's cache at import (``seed_from_shared()``), and numba loads only the copies.

``<key>`` hashes every ``.py`` file of the package. numba invalidates a cached function only
when its own source file changes, so without the key a release that changes ``sample.py``,
whose functions are inlined into other modules' kernels, would keep running the old code.
The package's own ``__pycache__`` is never used: a shared install is read-only.

The location is handed to numba (``numba.config.CACHE_DIR``) only while an aobake kernel is
being defined, which is when numba fixes a function's cache path, so the caller's own numba
functions are not moved. Time spent compiling aobake kernels is recorded from numba's event
API (``compile_seconds()``, ``compiled_kernels()``); the wall time spent in numba's compiler
at all (compiling, or loading and saving cached kernels) from its compiler lock
(``compiler_seconds()``). ``clock()`` is a timer that stops while any thread is in the
compiler: the bake's stage times and ray rates use it, so a first run's figures are those of
a warm one. Every stage time is taken by ``timed()``, on that clock.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import importlib
import inspect
import os
import pickle
import re
import shutil
import stat
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numba
from numba.core import event

_PACKAGE = __name__.partition(".")[0]

_OPTIONS = {"nogil": True, "fastmath": False, "error_model": "numpy"}


@dataclass(frozen=True)
class CacheLocation:
    """Where compiled kernels are cached, and why there.

    path : the directory, or None when nothing is cached.
    source : ``"NUMBA_CACHE_DIR"``, ``"user"``, ``"temp"`` or ``"none"``.
    rejected : one line per earlier candidate that could not be used, with the reason.
    warnings : one line per cache refused because someone else could have written to it
        (also in ``rejected``), with the fix: to be shown to the user.
    shared : the ``$AOBAKE_SHARED_CACHE`` directory kernels were copied from, else None.
    """

    path: Path | None
    source: str
    rejected: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()
    shared: Path | None = None

    def as_dict(self) -> dict:
        return {"path": None if self.path is None else str(self.path), "source": self.source,
                "rejected": list(self.rejected), "warnings": list(self.warnings),
                "shared": None if self.shared is None else str(self.shared)}


def source_key(package_dir: Path) -> str:
    """16 hex digits of SHA-256 over every ``.py`` file below ``package_dir`` (path and bytes)."""
    digest = hashlib.sha256()
    for path in sorted(package_dir.rglob("*.py"), key=lambda p: p.relative_to(package_dir).as_posix()):
        digest.update(path.relative_to(package_dir).as_posix().encode() + b"\0")
        digest.update(path.read_bytes())
        digest.update(b"\0")
    return digest.hexdigest()[:16]


def user_cache_root() -> Path:
    """The platform's per-user cache directory (raises RuntimeError or KeyError without a home)."""
    if sys.platform == "win32":
        local = os.environ.get("LOCALAPPDATA")
        if not local:
            raise KeyError("LOCALAPPDATA is not set")
        return Path(local)
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches"
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    # The XDG spec says to ignore a relative value.
    return Path(xdg) if os.path.isabs(xdg) else Path.home().absolute() / ".cache"


def writable_dir(directory: Path) -> str | None:
    """Create ``directory`` (each new level private to this user) and prove it writable.

    Returns None when a probe file could be created and removed there, else the reason.
    """
    try:
        # Each missing level 0700 (``mkdir(parents=True)`` makes the parents by the umask).
        for level in [*reversed(directory.parents), directory]:
            if not level.is_dir():
                level.mkdir(mode=0o700, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".aobake-probe.", dir=directory)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        return exc.strerror or str(exc)
    return None


def _temp_root() -> Path:
    """``<temp dir>/aobake-<uid>`` (``untrusted()`` refuses it if another user made it)."""
    base = Path(tempfile.gettempdir())
    if not hasattr(os, "getuid"):  # Windows: the temp dir is already per user
        return base / "aobake"
    return base / f"aobake-{os.getuid()}"


_WRITE_BY_OTHERS = stat.S_IWGRP | stat.S_IWOTH


def _owner(uid: int) -> str:
    try:
        import pwd

        return f"user {pwd.getpwuid(uid).pw_name}"
    except (ImportError, KeyError):
        return f"uid {uid}"


def untrusted(directory: Path, below: bool = True) -> tuple[Path, str] | None:
    """Why numba's pickles under ``directory`` could hold someone else's code, else None.

    Returns (the path at fault, the reason). below : False checks ``directory`` and the
    directories above it only (before aobake creates anything in it).

    Trusted: ``directory`` and everything below it owned by this user or root, no symbolic links
    there, no directory writable by group or others, no file writable by them unless no one
    else can reach it (a directory on its way is closed to group and others); every directory
    above it owned by this user or root and not writable by group or others unless sticky.
    Windows (no POSIX owners) trusts the per-user directories it is given.
    """
    if not hasattr(os, "getuid"):
        return None
    me = os.getuid()
    trusted_owners = (me, 0)
    try:
        real = Path(os.path.realpath(directory))

        def walk_one(path: Path):
            st = os.stat(path)
            if st.st_uid not in trusted_owners:
                return path, f"owned by {_owner(st.st_uid)}"
            if st.st_mode & _WRITE_BY_OTHERS and not st.st_mode & stat.S_ISVTX:
                return path, "writable by group or others"
            return None

        for above in real.parents:
            found = walk_one(above)
            if found:
                return found

        def walk(path: Path, reachable: bool):
            st = os.lstat(path)
            if stat.S_ISLNK(st.st_mode):
                return path, "a symbolic link"
            if st.st_uid not in trusted_owners:
                return path, f"owned by {_owner(st.st_uid)}"
            if stat.S_ISDIR(st.st_mode):
                if st.st_mode & _WRITE_BY_OTHERS:
                    return path, "writable by group or others"
                reachable = reachable and bool(st.st_mode & 0o011)
                with os.scandir(path) as entries:
                    names = sorted(e.name for e in entries)
                for name in names:
                    found = walk(path / name, reachable)
                    if found:
                        return found
                return None
            if not stat.S_ISREG(st.st_mode):
                return path, "not a regular file"
            if reachable and st.st_mode & _WRITE_BY_OTHERS:
                return path, "writable by group or others"
            return None

        return walk(real, True) if below else walk_one(real)
    except OSError as exc:
        return Path(exc.filename or directory), f"cannot be checked ({exc.strerror or exc})"


def _refusal(source: str, path: Path, fault: Path, reason: str) -> str:
    """The one-line warning for a kernel cache someone else could have written to."""
    return (f"aobake: not using the kernel cache {path} ({source}): {fault} is {reason}, and numba's cache "
            f"files are pickles that run code as you; remove it, or make it yours and writable by you alone "
            f"(chown -R $USER {fault}; chmod -R go-w {fault}), or set NUMBA_CACHE_DIR to a directory of your own")


def choose_cache_location(package_dir: Path, version: str) -> CacheLocation:
    """The first usable cache directory in the order of the module docstring."""
    rejected = []
    try:
        leaf = Path("aobake") / f"{version}-{source_key(package_dir)}"
    except OSError as exc:
        return CacheLocation(None, "none", (f"cannot read the package sources ({exc.strerror or exc})",))
    candidates = []
    if os.environ.get("NUMBA_CACHE_DIR"):
        candidates.append(("NUMBA_CACHE_DIR",
                           lambda: Path(os.environ["NUMBA_CACHE_DIR"]).expanduser().absolute() / leaf))
    candidates.append(("user", lambda: user_cache_root() / leaf))
    candidates.append(("temp", lambda: _temp_root() / leaf.name))
    warnings = []
    for source, where in candidates:
        try:
            path = where()
        except OSError as exc:
            rejected.append(f"{source}: {exc.filename}: not usable ({exc.strerror or exc})")
            continue
        except (RuntimeError, KeyError) as exc:  # no home directory
            rejected.append(f"{source}: {exc}")
            continue
        existing = next((p for p in (path, *path.parents) if os.path.lexists(p)), path)
        fault = untrusted(existing, below=False) if existing != path else None
        if fault is not None:  # checked before anything is made in it
            rejected.append(f"{source}: {path}: not trusted ({fault[0]} is {fault[1]})")
            warnings.append(_refusal(source, path, *fault))
            continue
        reason = writable_dir(path)
        if reason is not None:
            rejected.append(f"{source}: {path}: not writable ({reason})")
            continue
        fault = untrusted(path)
        if fault is not None:
            rejected.append(f"{source}: {path}: not trusted ({fault[0]} is {fault[1]})")
            warnings.append(_refusal(source, path, *fault))
            continue
        location = CacheLocation(path, source, tuple(rejected), tuple(warnings))
        return seed_from_shared(location, leaf)
    return CacheLocation(None, "none", tuple(rejected), tuple(warnings))


SHARED_ENV = "AOBAKE_SHARED_CACHE"
#: numba's per-function files: the index ``<base>.nbi`` and its data ``<base>.<n>.nbc``.
_INDEX_SUFFIX = ".nbi"


def seed_from_shared(location: CacheLocation, leaf: Path) -> CacheLocation:
    """Copy into ``location`` the kernels of ``$AOBAKE_SHARED_CACHE/<leaf>`` it lacks.

    A kernel is copied whole (its data files, then its index, each to a temporary name and
    renamed) where this user's cache has no index for it, so numba never mixes the two. The
    shared cache is used only if ``untrusted()`` finds nothing (every file root's or this
    user's, none writable by others); otherwise ``location`` gets a warning and nothing.
    """
    if not os.environ.get(SHARED_ENV) or location.path is None:
        return location
    shared = Path(os.environ[SHARED_ENV]).expanduser().absolute() / leaf
    if not shared.is_dir() or os.path.realpath(shared) == os.path.realpath(location.path):
        return location
    fault = untrusted(shared)
    if fault is not None:
        line = _refusal(SHARED_ENV, shared, *fault)
        return dataclasses.replace(location, rejected=(*location.rejected, f"{SHARED_ENV}: {shared}: not trusted"),
                                   warnings=(*location.warnings, line))
    try:
        for index in sorted(shared.glob(f"*/*{_INDEX_SUFFIX}")):
            target_dir = location.path / index.parent.name
            if (target_dir / index.name).exists():
                continue
            target_dir.mkdir(mode=0o700, exist_ok=True)
            base = re.escape(index.name[: -len(_INDEX_SUFFIX)])
            data = [p for p in index.parent.iterdir() if re.fullmatch(base + r"\.\d+\.nbc", p.name)]
            for source in [*sorted(data), index]:
                fd, tmp = tempfile.mkstemp(prefix=f".{source.name}.", dir=target_dir)
                try:
                    with os.fdopen(fd, "wb") as out, open(source, "rb") as src:
                        shutil.copyfileobj(src, out)
                    os.replace(tmp, target_dir / source.name)
                except BaseException:
                    os.unlink(tmp)
                    raise
    except OSError as exc:
        return dataclasses.replace(location, rejected=(
            *location.rejected, f"{SHARED_ENV}: {shared}: not copied ({exc.strerror or exc})"))
    return dataclasses.replace(location, shared=shared)


def _package_dir_and_version() -> tuple[Path, str]:
    package = importlib.import_module(_PACKAGE)
    return Path(package.__file__).resolve().parent, package.__version__


_LOCATION = choose_cache_location(*_package_dir_and_version())
_DEFINE_LOCK = threading.Lock()
_KERNELS: list = []


def cache_location() -> CacheLocation:
    """Where this process caches compiled kernels (decided at import)."""
    return _LOCATION


def _define(func, **options):
    """A numba dispatcher for ``func``, cached in ``_LOCATION`` where numba accepts it."""
    if _LOCATION.path is not None:
        with _DEFINE_LOCK:
            _private_subdir(func)
            saved = numba.config.CACHE_DIR
            numba.config.CACHE_DIR = str(_LOCATION.path)
            try:
                dispatcher = numba.njit(cache=True, **_OPTIONS, **options)(func)
            except RuntimeError:
                # "no locator available": numba refused the directory after all (e.g. a
                # source file it cannot stat). Compiling without a cache still works.
                dispatcher = None
            finally:
                numba.config.CACHE_DIR = saved
        if dispatcher is not None:
            _KERNELS.append(dispatcher)
            return dispatcher
    dispatcher = numba.njit(cache=False, **_OPTIONS, **options)(func)
    _KERNELS.append(dispatcher)
    return dispatcher


def _private_subdir(func) -> None:
    """Make numba's directory for ``func``'s module 0700 before numba makes it by the umask
    (a group-writable one would make the next run refuse the cache)."""
    from numba.core.caching import UserProvidedCacheLocator

    try:
        source = inspect.getfile(func)
    except TypeError:
        return
    if os.path.exists(source):
        with contextlib.suppress(OSError):  # numba then finds no locator: compiled without a cache
            (_LOCATION.path / UserProvidedCacheLocator.get_suitable_cache_subpath(source)).mkdir(mode=0o700,
                                                                                                exist_ok=True)


def njit(func):
    """Decorator: an aobake kernel (compiled on first call, cached as described above)."""
    return _define(func)


def njit_inline(func):
    """Decorator: a kernel that numba inlines into the kernels calling it."""
    return _define(func, inline="always")


def kernels() -> list:
    """Every aobake dispatcher defined so far in this process."""
    return list(_KERNELS)


def has_machine_code(dispatcher) -> bool:
    """True if calling ``dispatcher`` needs no compilation: compiled in this process, or an
    entry for this numba version and source file in its on-disk cache (not checked: the
    argument types and the CPU, which numba also keys on)."""
    if dispatcher.overloads:
        return True
    cache = dispatcher._cache
    if not hasattr(cache, "_cache_file"):  # NullCache: caching is off
        return False
    try:
        return bool(cache._cache_file._load_index())
    except (OSError, EOFError, ValueError, TypeError, AttributeError, pickle.UnpicklingError):
        return False  # a damaged or foreign index: numba would recompile too


def _kernel_name(data) -> str | None:
    """``module.function`` of the aobake kernel a compile event is about, else None (the
    listener sees every numba compilation of the process, and must never raise)."""
    func = getattr(data.get("dispatcher") if isinstance(data, dict) else None, "py_func", None)
    module = getattr(func, "__module__", None) or ""
    if module.partition(".")[0] != _PACKAGE:
        return None
    return f"{module}.{func.__qualname__}"


class _CompileRecorder(event.Listener):
    """Seconds numba spends compiling aobake kernels, per kernel and in total.

    numba compiles one function at a time (under its global compiler lock), and compiling a
    kernel compiles the kernels it calls inside it: a stack turns the nested events into
    exclusive times, so the per-kernel figures add up to the total.
    """

    def __init__(self):
        self.stack = []
        self.seconds = {}
        self.count = 0
        self.first_compile_hooks = []

    def on_start(self, ev):
        name = _kernel_name(ev.data)
        if name is not None and self.first_compile_hooks:
            hooks, self.first_compile_hooks = self.first_compile_hooks, []
            for hook in hooks:
                hook()
        self.stack.append([name, time.perf_counter(), 0.0])

    def on_end(self, ev):
        name, t0, nested = self.stack.pop()
        spent = time.perf_counter() - t0
        if name is None:
            # Not ours (the caller's own function, or numba's): pass our nested time up.
            spent = nested
        else:
            self.seconds[name] = self.seconds.get(name, 0.0) + spent - nested
            self.count += 1
        if self.stack:
            self.stack[-1][2] += spent


_RECORDER = _CompileRecorder()
event.register("numba:compile", _RECORDER)


def compile_seconds() -> float:
    """Seconds this process has spent compiling aobake kernels so far (0.0: all from cache)."""
    return sum(_RECORDER.seconds.values())


def compile_count() -> int:
    """How many times this process has compiled an aobake kernel (one kernel may compile for
    several argument types)."""
    return _RECORDER.count


def compiled_kernels() -> dict[str, float]:
    """``module.function`` -> seconds spent compiling it (exclusive of the kernels it calls)."""
    return dict(_RECORDER.seconds)


class _CompilerTime(event.Listener):
    """Wall seconds during which at least one thread is inside numba's compiler.

    numba takes its global compiler lock (a re-entrant lock; every acquisition, nested ones
    too, is a ``numba:compiler_lock`` event) around each first call of a kernel signature:
    to compile it, or to load it from the cache and to save it there. The time counted is the
    union over threads, since a thread waiting for the lock waits on the compiling one (the
    bake's threads run the same kernels), and it includes the time of an interval still open.
    """

    def __init__(self):
        self.lock = threading.Lock()
        self.depth: dict[int, int] = {}
        self.closed = 0.0
        self.since = 0.0

    def on_start(self, ev):
        tid = threading.get_ident()
        with self.lock:
            depth = self.depth.get(tid, 0)
            if depth == 0 and not self.depth:
                self.since = time.perf_counter()
            self.depth[tid] = depth + 1

    def on_end(self, ev):
        tid = threading.get_ident()
        with self.lock:
            depth = self.depth.get(tid, 0) - 1
            if depth > 0:
                self.depth[tid] = depth
                return
            self.depth.pop(tid, None)
            if not self.depth:
                self.closed += time.perf_counter() - self.since

    def seconds(self) -> float:
        with self.lock:
            return self.closed + (time.perf_counter() - self.since if self.depth else 0.0)

    def busy(self) -> bool:
        with self.lock:
            return bool(self.depth)


_COMPILER_TIME = _CompilerTime()
event.register("numba:compiler_lock", _COMPILER_TIME)


def compiler_seconds() -> float:
    """Wall seconds this process has spent in numba's compiler so far: compiling kernels
    (``compile_seconds()``), loading them from the cache and saving them there."""
    return _COMPILER_TIME.seconds()


def in_compiler() -> bool:
    """True while some thread is in numba's compiler (compiling, or loading from the cache)."""
    return _COMPILER_TIME.busy()


def clock() -> float:
    """Seconds from an arbitrary start that stand still while numba compiles or loads kernels
    (``perf_counter()`` less ``compiler_seconds()``): differences are the work's own time."""
    return time.perf_counter() - _COMPILER_TIME.seconds()


_OPEN = threading.local()


@contextlib.contextmanager
def timed(timings: dict[str, float], key: str) -> Iterator[None]:
    """``with timed(timings, "stage"):`` adds the block's seconds on ``clock()`` (numba's
    compiling and cache loading left out) to ``timings["stage"]`` (0.0 when absent).

    The stages of one dict are disjoint: a block timed into the same dict inside this one
    (in the same thread) counts in its own key only, so each stage's figure is its own work,
    measured, never found by subtracting the others, and one dict's stages add up to at most
    the wall time. A block timed into another dict (a breakdown of this stage, such as the
    unwrap's) counts in both. A block must not span a ``yield``: a generator's caller would
    interleave its own blocks with it.
    """
    stack: list[list] = _OPEN.__dict__.setdefault("stack", [])
    frame = [timings, 0.0]  # the dict, and the seconds of the blocks of that dict inside this one
    stack.append(frame)
    start = clock()
    try:
        yield
    finally:
        spent = clock() - start
        stack.pop()
        timings[key] = timings.get(key, 0.0) + (spent - frame[1])
        for outer in reversed(stack):
            if outer[0] is timings:
                outer[1] += spent
                break


def on_first_compile(hook) -> None:
    """Call ``hook()`` once, just before this process first compiles an aobake kernel."""
    _RECORDER.first_compile_hooks.append(hook)


def external_function(name: str, args: int):
    """A C function ``void name(void*, ...)`` with ``args`` pointer arguments, callable from
    kernels. Only declared: the symbol is resolved when a kernel calling it is compiled or
    loaded from the cache, in a library passed to ``link_library`` first."""
    from numba import types

    return types.ExternalFunction(name, types.void(*(types.voidptr,) * args))


def link_library(path: str) -> None:
    """Make a shared library's symbols available to kernels (``external_function``)."""
    import llvmlite.binding as llvm  # numba's own dependency

    llvm.load_library_permanently(path)
