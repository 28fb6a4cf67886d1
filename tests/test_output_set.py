"""A save's files are one unit (``files.output_set``): a full disk, an OpenEXR error, SIGINT
or SIGKILL during the write stage, and concurrent saves leave the folder holding one whole
set, the old or the new, and no temporary file.

Which set a folder holds is read from the files themselves: every map's header carries the
settings it was baked with (``aobake:settings``), the report its own ``settings``.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

import aobake
from aobake.cli import main
from aobake.formats.exr import read_exr

REPO = Path(__file__).resolve().parents[1]
SPOT = REPO / "examples" / "spot" / "spot.obj"
BAKE = ["--res", "32", "--samples", "4"]
SET = ["spot_ao.exr", "spot_bake.json", "spot_bent.exr"]


def cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args], prog_name="aobake")


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every entry of ``folder`` (hidden ones included) and its bytes."""
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def seeds(folder: Path, stem: str = "spot") -> set[int]:
    """The seeds the folder's maps and report were made with: one seed for a whole set."""
    report = json.loads((folder / f"{stem}_bake.json").read_text())
    found = {report["settings"]["seed"]}
    for key, path in report["outputs"].items():
        if path.endswith(".exr"):
            _, header = read_exr(path)
            found.add(json.loads(header["aobake:settings"])["seed"])
            assert Path(path).parent == folder, key
    return found


def bake_old_set(folder: Path, *bake) -> dict[str, bytes]:
    r = cli(SPOT, *(bake or BAKE), "--seed", 1, "-q", "--out-dir", folder)
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in folder.iterdir()) == SET
    return snapshot(folder)


def one_line(text: str) -> str:
    lines = [line for line in text.splitlines() if line.strip()]
    assert len(lines) == 1, text
    assert "Traceback" not in text
    return lines[0]


# -- (a) a full disk in the middle of the second file ------------------------------------------


@pytest.fixture
def small_fs(tmp_path):
    """A tmpfs of its own, so that it can be filled (needs root and mount)."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a small tmpfs needs root")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"mount not permitted: {done.stderr.decode().strip()}")
    yield mnt
    subprocess.run(["umount", str(mnt)], check=True)


def test_full_disk_while_writing_the_second_file(small_fs):
    folder = small_fs / "out"
    folder.mkdir()
    bake = ["--res", "128", "--samples", "4"]  # maps of several pages each
    old = bake_old_set(folder, *bake)
    # Leave room for the new AO map (written first) and half the bent-normal map: the disk
    # fills in the middle of the second file. tmpfs counts whole pages.
    st = os.statvfs(small_fs)
    page = st.f_frsize
    pages = lambda n: -(-n // page) * page  # noqa: E731
    room = pages(len(old["spot_ao.exr"])) + page + pages(len(old["spot_bent.exr"])) // 2
    (small_fs / "filler").write_bytes(b"\0" * (st.f_bavail * page - room))

    r = cli(SPOT, *bake, "--seed", 2, "-q", "--out-dir", folder)
    assert r.exit_code == 1
    line = one_line(r.stderr)
    assert line.startswith(f"Error: {folder}: no room to write spot_bent.exr"), line
    assert "free space" in line and "the old files are as they were" in line
    assert snapshot(folder) == old  # byte for byte, and no temporary file


# -- (d) OpenEXR's own error ------------------------------------------------------------------


@pytest.mark.parametrize("words, says", [
    ("No space left on device.", "free space on the disk"),
    ("Input/output error.", "check the disk and permissions"),
])
def test_openexr_error_mid_set_is_one_line(tmp_path, monkeypatch, words, says):
    import OpenEXR

    old = bake_old_set(tmp_path)
    real = OpenEXR.File.write
    calls = []

    def failing(self, path):
        calls.append(path)
        if len(calls) == 1:
            return real(self, path)
        with open(path, "wb") as fh:  # half a file, as OpenEXR leaves it
            fh.write(b"v/1\x01partial")
        raise RuntimeError(f'Failed to write pixel data to image file "{path}". {words}')

    monkeypatch.setattr(OpenEXR.File, "write", failing)
    r = cli(SPOT, *BAKE, "--seed", 2, "-q", "--out-dir", tmp_path)
    assert r.exit_code == 1 and len(calls) == 2
    line = one_line(r.stderr)
    assert "spot_bent.exr" in line and says in line and "the old files are as they were" in line
    assert snapshot(tmp_path) == old


# -- (b) signals during the write stage --------------------------------------------------------

#: Runs the CLI in a child with one hook installed by the test: ``after_first_map`` pauses
#: once the first map is written to its temporary name until a signal comes; ``rename_then``
#: sends the given signal to itself right after the set's first rename (``pause``: waits
#: there for SIGUSR1); ``flock`` writes the marker when it first asks for a folder lock.
CHILD = textwrap.dedent("""
    import os, signal, sys
    from pathlib import Path
    hook, arg, marker = sys.argv[1], sys.argv[2], Path(sys.argv[3])
    import aobake.files as files

    if hook == "flock":  # says when it first asks for a folder lock
        real_flock = files.fcntl.flock
        def flock(fd, op):
            marker.write_text("asking")
            return real_flock(fd, op)
        files.fcntl.flock = flock
    elif hook == "after_first_map":
        import aobake.formats.exr as exr  # the map writers look it up there when they write
        real_write = exr.write_exr
        def write_exr(path, *a, **k):
            real_write(path, *a, **k)
            marker.write_text("written")
            signal.pause()  # until the test's signal
        exr.write_exr = write_exr
    else:
        real_replace = os.replace
        def replace(src, dst):
            global arg
            real_replace(src, dst)
            if Path(src).name.endswith(".tmp") and not Path(dst).name.startswith(files.JOURNAL_PREFIX):
                if arg == "pause":  # mid-commit, holding the lock, until SIGUSR1
                    signal.signal(signal.SIGUSR1, lambda *a: None)
                    marker.write_text("paused")
                    signal.pause()
                    arg = "done"
                elif arg != "done":
                    os.kill(os.getpid(), getattr(signal, arg))
        files.os.replace = replace
    from aobake.cli import main
    main(sys.argv[4:], prog_name="aobake")
""")


def child(hook, arg, marker, *args):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen([sys.executable, "-c", CHILD, hook, arg, str(marker), *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def wait_for(condition, proc, timeout=300.0):
    deadline = time.monotonic() + timeout
    while not condition():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)


@pytest.mark.parametrize("sig, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_while_maps_are_written_keeps_the_old_set(tmp_path, sig, status):
    out = tmp_path / "out"
    out.mkdir()
    old = bake_old_set(out)
    marker = tmp_path / "marker"
    proc = child("after_first_map", "", marker, SPOT, *BAKE, "--seed", 2, "-q", "--out-dir", out)
    wait_for(marker.exists, proc)
    assert any(p.name.endswith(".tmp") for p in out.iterdir())  # the new AO map, not yet in place
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == status, err
    assert "before writing: the old files are as they were" in one_line(err)
    assert snapshot(out) == old


@pytest.mark.parametrize("sig, status", [("SIGINT", 130), ("SIGTERM", 143)])
def test_signal_between_renames_completes_the_new_set(tmp_path, sig, status):
    out = tmp_path / "out"
    out.mkdir()
    old = bake_old_set(out)
    proc = child("rename_then", sig, tmp_path / "unused", SPOT, *BAKE, "--seed", 2, "-q", "--out-dir", out)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == status, err
    assert "after writing: the new set of outputs is complete" in one_line(err)
    assert sorted(p.name for p in out.iterdir()) == SET
    assert seeds(out) == {2}
    assert all(snapshot(out)[name] != old[name] for name in SET)


def test_kill_between_renames_is_completed_by_the_next_save(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    bake_old_set(out)
    proc = child("rename_then", "SIGKILL", tmp_path / "unused", SPOT, *BAKE, "--seed", 2, "-q", "--out-dir", out)
    proc.communicate(timeout=300)
    assert proc.returncode == -signal.SIGKILL
    # Killed after the first rename: the journal is there, and the set is half old, half new.
    journals = [p.name for p in out.iterdir() if p.name.startswith(".aobake-commit-")]
    assert len(journals) == 1
    _, header = read_exr(out / "spot_ao.exr")
    assert json.loads(header["aobake:settings"])["seed"] == 2
    # Any later save into the folder (here under another stem) completes the journaled set.
    aobake.bake(str(SPOT), res=32, samples=4, seed=3).save(out, stem="other")
    names = sorted(p.name for p in out.iterdir())
    assert [n for n in names if not n.startswith("other_")] == SET
    assert seeds(out) == {2}


# -- (c) concurrent saves --------------------------------------------------------------------


@pytest.fixture(scope="module")
def two_results():
    return [aobake.bake(str(SPOT), res=32, samples=4, seed=seed) for seed in (1, 2)]


def test_concurrent_saves_from_threads_leave_one_whole_set(tmp_path, two_results):
    for _ in range(8):
        barrier = threading.Barrier(2)
        errors = []

        def save(result):
            try:
                barrier.wait()
                result.save(tmp_path)
            except BaseException as exc:  # reported below, in the test's thread
                errors.append(exc)

        threads = [threading.Thread(target=save, args=(r,)) for r in two_results]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors
        assert sorted(p.name for p in tmp_path.iterdir()) == SET
        assert len(seeds(tmp_path)) == 1


def test_a_save_waits_for_another_process_mid_commit(tmp_path):
    """Process A stops between two renames of its set, holding the folder's lock; process B
    saves into the folder meanwhile. B's set must land after A's whole set, never between."""
    out = tmp_path / "out"
    out.mkdir()
    bake_old_set(out)
    paused, asking = tmp_path / "paused", tmp_path / "asking"
    a = child("rename_then", "pause", paused, SPOT, *BAKE, "--seed", 2, "-q", "--out-dir", out)
    wait_for(paused.exists, a)
    b = child("flock", "", asking, SPOT, *BAKE, "--seed", 3, "-q", "--out-dir", out)
    wait_for(asking.exists, b)
    a.send_signal(signal.SIGUSR1)
    for proc in (a, b):
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err
    assert sorted(p.name for p in out.iterdir()) == SET
    assert seeds(out) == {3}


SAVER = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    import aobake
    seed, out, rounds = int(sys.argv[1]), sys.argv[2], int(sys.argv[3])
    result = aobake.bake(sys.argv[4], res=32, samples=4, seed=seed)
    Path(out, f"../ready{seed}").write_text("")
    while not all(Path(out, f"../ready{s}").exists() for s in (1, 2)):
        time.sleep(0.01)  # both bakes done: the saves below overlap
    for _ in range(rounds):
        result.save(out)
""")


def test_concurrent_saves_from_processes_leave_one_whole_set(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    procs = [subprocess.Popen([sys.executable, "-c", SAVER, str(seed), str(out), "15", str(SPOT)],
                              stderr=subprocess.PIPE, text=True, env=env) for seed in (1, 2)]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    assert sorted(p.name for p in out.iterdir()) == SET
    assert len(seeds(out)) == 1


def test_interrupt_while_waiting_to_commit_leaves_no_temporary_file(tmp_path, monkeypatch):
    """SIGINT can land after the set's files are written but before its journal: while the
    commit waits for the folder's lock or completes an earlier set (``files._recover``). The
    old files stay and the new set's temporary files go (seen in the batch interrupt test)."""
    from aobake import files

    (tmp_path / "a.txt").write_text("old a")
    calls = []

    def recover(home):
        calls.append(home)
        if len(calls) == 2:  # the first is output_set's own, on entering the block
            raise KeyboardInterrupt

    monkeypatch.setattr(files, "_recover", recover)
    with pytest.raises(KeyboardInterrupt):
        with files.output_set(tmp_path):
            for name in ("a.txt", "b.txt"):
                with files.atomic_path(tmp_path / name) as tmp:
                    Path(tmp).write_text("new")
    assert len(calls) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]
    assert (tmp_path / "a.txt").read_text() == "old a"
