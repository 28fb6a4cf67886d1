"""Writing files so that nothing is ever lost: temporary name, then an atomic rename."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

from aobake.errors import OutputError


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside ``path``; on success rename it onto ``path``.

    The temporary file lives in the same directory (so the rename is atomic on POSIX and
    Windows) and is removed if the body raises, including on KeyboardInterrupt, so an
    interrupted bake leaves neither a half-written file nor a clobbered earlier output.
    """
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write here ({exc.strerror}); choose another --out-dir") from exc
    os.close(fd)
    # mkstemp creates the file 0600; outputs get the usual permissions (0666 less umask).
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write ({exc.strerror}); check the disk and permissions") from exc
    finally:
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


def write_json(path: str | os.PathLike, data: dict) -> None:
    """Write ``data`` as indented JSON (keys in their order), atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(data, fh, indent=2, sort_keys=False)
            fh.write("\n")
