"""Batch bakes: many assets from a manifest or globs, on a local process pool or a Dask cluster.

    >>> from aobake import batch
    >>> result = batch.run("assets.toml", workers=2, skip_existing=True,
    ...                    report="report.jsonl")              # doctest: +SKIP
    >>> result.exit_code, result.summary["assets_per_min"]       # doctest: +SKIP

* Every asset is baked by ``bake_asset`` (a plain function of a picklable ``Job``), in a
  process of a ``ProcessPoolExecutor`` (``spawn`` context: the bake runs threads and numba,
  and forking a process that has threads is unsafe), in this process (``workers=0``), or as a
  task on a Dask distributed cluster (``scheduler=``).
* One failing asset never stops the others: ``bake_asset`` turns every exception into a
  ``failed`` record (the ``AobakeError`` one-liner, or the type and message of anything
  else), and a worker process that dies (a crash, the out-of-memory killer) is replaced; the
  assets that were running in it are retried one at a time, so only the one that kills its
  worker again fails.
* Resumable: after all of an asset's outputs are written, ``<stem>_inputs.json`` records the
  sha256 of the mesh and of every input file the settings name (normal maps, the high mesh,
  a ``.gltf``'s buffers...), the settings, the aobake version, and the outputs' sizes. With
  ``skip_existing`` an asset whose record matches and whose outputs are all there is
  ``skipped``. The record is removed before an asset bakes and written last (atomically), so
  an asset interrupted half-way is baked again.
* Records, one per asset as it finishes, go to the ``progress`` callback and, as JSON lines,
  to ``report``; a final ``summary`` record follows them.

See docs/batch.md for the manifest schema and the cluster setup. Nothing heavy is imported
until a bake runs (dask's ``distributed`` only with a scheduler).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import signal
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from aobake.batch.manifest import Asset, ManifestError, Resolver, plan
from aobake.errors import AobakeError, InputError, OutputError
from aobake.options.flags import path_fields

__all__ = ["run", "execute", "plan_assets", "BatchResult", "Job", "bake_asset", "plan_workers", "cpu_cores",
           "up_to_date", "ManifestError"]

#: Version of the ``<stem>_inputs.json`` layout.
RECORD_FORMAT = 1
#: Environment variables that size other libraries' thread pools in a pool worker.
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


@dataclass(frozen=True)
class Job:
    """What a worker needs to bake one asset (picklable, small)."""

    asset: Asset
    threads: int | None = None  # bake threads when the settings say 0; None: decide on the worker
    skip_existing: bool = False
    path_fields: tuple[str, ...] = ()  # settings fields that name files (hashed when they are inputs)
    host_threads: dict = field(default_factory=dict)  # Dask: host -> task slots on it


@dataclass
class BatchResult:
    """``records``: one dict per asset, in the order they finished; ``summary``: the totals."""

    records: list[dict]
    summary: dict

    @property
    def failed(self) -> list[dict]:
        return [r for r in self.records if r["status"] == "failed"]

    @property
    def exit_code(self) -> int:
        """0 when every asset is ok or skipped, 1 when any failed."""
        return 1 if self.failed else 0

    def __iter__(self):
        return iter(self.records)

    def __len__(self):
        return len(self.records)


# ---------------------------------------------------------------------------------------------
# Entry points


def run(source, *, workers: int | None = None, scheduler=None, skip_existing: bool = False, report=None,
        progress=None, **options) -> BatchResult:
    """Bake every asset of ``source`` and return their records.

    source : a manifest (``.toml``/``.json`` path, or the same structure as a dict), a mesh
        path or glob (``"assets/**/*.glb"``), or a list of mesh paths and globs.
    workers : local worker processes (default: the core count; 0 = bake in this process,
        one asset after another). Each bakes with ``cores // workers`` threads.
    scheduler : a Dask scheduler address (``"tcp://host:8786"``), a ``distributed.Client``
        or a ``LocalCluster``: bake on that cluster instead.
    skip_existing : skip assets whose outputs and ``<stem>_inputs.json`` record are current.
    report : path (or text file object) for the JSON-lines records.
    progress : callable(record, done, total) after each asset.
    options : bake settings for every asset, above the manifest's (as command-line flags
        are): ``res=512, samples=16, max_distance=0.5, maps=["ao"], out_dir="baked"``...
        Keys are the long flag names with underscores; values as in a manifest.

    Raises ``ManifestError`` (a ``SettingsError``) for a manifest or option that cannot be
    used; a problem of one asset is its ``failed`` record instead.
    """
    assets = plan_assets(source, **options)
    return execute(assets, workers=workers, scheduler=scheduler, skip_existing=skip_existing, report=report,
                   progress=progress)


def plan_assets(source, **options) -> list[Asset]:
    """The assets ``run`` would bake (settings resolved, entries with problems flagged)."""
    from aobake.options.config import ConfigError

    resolver = Resolver()
    try:
        resolver.top = resolver.convert(_plain(options), "aobake.batch.run()", Path.cwd())
    except ConfigError as exc:
        raise ManifestError(exc.message) from None
    return plan(source, resolver)


def _plain(options: dict) -> dict:
    out = {}
    for k, v in options.items():
        if isinstance(v, tuple):
            v = list(v)
        if isinstance(v, os.PathLike):
            v = os.fspath(v)
        out[k] = v
    return out


def cpu_cores() -> int:
    """Cores this process may run on (the affinity mask, else the CPU count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def plan_workers(requested: int | None, jobs: int, cores: int | None = None) -> tuple[int, int]:
    """(worker processes, bake threads per worker): ``requested`` (default: the core count),
    never more workers than jobs, and ``cores // workers`` threads so that together they use
    the cores once. ``requested == 0`` means in this process, with every core."""
    cores = cores or cpu_cores()
    if requested == 0:
        return 0, cores
    n = cores if requested is None else requested
    n = max(1, min(n, jobs)) if jobs else max(1, n)
    return n, max(1, cores // n)


def execute(assets: list[Asset], *, workers: int | None = None, scheduler=None, skip_existing: bool = False,
            report=None, progress=None, _worker=None) -> BatchResult:
    """Bake resolved ``assets`` (see ``run``). ``_worker`` replaces ``bake_asset`` (tests)."""
    worker = _worker or bake_asset
    cores = cpu_cores()
    fields = path_fields()
    info: dict = {"cores": cores}
    if scheduler is not None:
        info.update(mode="dask", scheduler=_scheduler_label(scheduler))
    writer = _ReportWriter(report)
    records: list[dict] = []
    total = len(assets)
    t0 = time.perf_counter()
    status = "interrupted"
    stream = None

    def emit(rec: dict) -> None:
        records.append(rec)
        writer.write(rec)
        if progress is not None:
            progress(rec, len(records), total)

    try:
        runnable = []
        for a in assets:
            if a.error is not None:
                emit(_record(a, "failed", error=a.error, error_type="ManifestError"))
            else:
                runnable.append(a)
        if skip_existing:
            # Checked here (the file system is shared), so the workers are sized to what is left.
            current = set()
            for a, rec in _current_assets(runnable, cores):
                if rec is not None:
                    emit(rec)
                    current.add(a.index)
            runnable = [a for a in runnable if a.index not in current]
        if scheduler is None:
            n, threads = plan_workers(workers, len(runnable), cores)
            info.update(mode="in-process" if n == 0 else "process-pool", workers=max(n, 1),
                        threads_per_worker=threads, workers_requested=workers if workers is not None else cores)
        # Largest meshes first (a proxy for the longest bakes), so that a long asset does not
        # start last and leave the other workers idle; records still come as assets finish.
        runnable.sort(key=lambda a: -_size(a.mesh))
        if not runnable:
            stream = iter(())
        elif scheduler is not None:
            jobs = [Job(a, None, skip_existing, fields) for a in runnable]
            stream = _run_dask(jobs, scheduler, worker, info)
        elif info["mode"] == "in-process":
            jobs = [Job(a, cores, skip_existing, fields) for a in runnable]
            stream = (worker(job) for job in jobs)
        else:
            jobs = [Job(a, info["threads_per_worker"], skip_existing, fields) for a in runnable]
            stream = _run_pool(jobs, info["workers"], info["threads_per_worker"], worker)
        for rec in stream:
            emit(rec)
        status = "done"
    finally:
        if stream is not None and hasattr(stream, "close"):
            stream.close()  # stops the workers when the loop was interrupted
        summary = _summary(records, total, time.perf_counter() - t0, info, status)
        writer.write(summary)
        writer.close()
    return BatchResult(records, summary)


# ---------------------------------------------------------------------------------------------
# One asset (runs in a worker)

_BUSY = False  # a pool worker is inside bake_asset (its SIGTERM then interrupts the bake)


def bake_asset(job: Job) -> dict:
    """Bake, save and record one asset; never raises for a bad asset (returns its record)."""
    global _BUSY
    a = job.asset
    t0 = time.perf_counter()
    rec = _record(a, "failed")
    _BUSY = True
    try:
        settings = a.settings
        threads = settings.threads or job.threads or _dask_threads(job.host_threads)
        settings = dataclasses.replace(settings, threads=threads)
        rec["threads"] = threads
        mesh = Path(a.mesh)
        if not mesh.exists():
            raise InputError(f"{mesh}: no such file; check the path")
        old = _read_record(a.record_path)
        t = time.perf_counter()
        inputs = input_hashes(mesh, settings, job.path_fields, exclude=_recorded_outputs(a.record_path, old))
        rec["timings_s"] = {"hash": round(time.perf_counter() - t, 4)}
        if job.skip_existing and old is not None and _current(a.record_path, old, fingerprint(settings, inputs)):
            rec.update(status="skipped", outputs={k: str(_resolve(a.record_path, v["path"]))
                                                  for k, v in old["outputs"].items()})
            return rec
        try:
            a.record_path.unlink()  # from here until the new record is written, the asset is not done
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise OutputError(f"{a.record_path}: cannot remove the old inputs record ({exc.strerror})") from exc

        from aobake.pipeline.bake import bake

        result = bake(mesh, settings)
        paths = {k: str(v) for k, v in result.save(a.out_dir, a.stem).items()}
        written = {os.path.abspath(p) for p in paths.values()}
        inputs = {k: v for k, v in inputs.items() if os.path.abspath(v["path"]) not in written}
        paths["inputs"] = str(a.record_path)
        _write_record(a, settings, inputs, paths)
        rep = result.report
        err = rep.get("error") or {}
        rec.update(status="ok", outputs=paths, rays_traced=int(rep.get("rays_traced") or 0),
                   mrays_per_s=rep.get("mrays_per_s"), ao_estimated_rmse=err.get("ao_estimated_rmse"),
                   ao_p95_standard_error=err.get("ao_p95_standard_error"), texels_baked=rep.get("texels_baked"),
                   triangles=rep.get("triangles"), warnings=rep.get("warnings", {}),
                   timings_s={**rec["timings_s"], **rep.get("timings_s", {})})
        for key in ("adaptive", "udim_tiles", "per_vertex"):
            if key in rep:
                rec[key] = rep[key]
    except AobakeError as exc:
        rec.update(status="failed", error=str(exc), error_type=type(exc).__name__)
    except Exception as exc:  # a bug or an unexpected library error: still only this asset
        import traceback

        first = str(exc).splitlines()[0] if str(exc) else ""
        rec.update(status="failed", error=f"{type(exc).__name__}: {first}".rstrip(": "),
                   error_type=type(exc).__name__, traceback=traceback.format_exc(limit=-6))
    finally:
        _BUSY = False
        rec["seconds"] = round(time.perf_counter() - t0, 4)
        rec["worker"] = _worker_label()
    return rec


def _size(path: str) -> int:
    try:
        return os.stat(path).st_size
    except OSError:
        return 0


def _current_assets(assets: list[Asset], cores: int):
    """(asset, skipped record or None) for each asset, hashing on a few threads."""
    import concurrent.futures as cf

    def check(a: Asset):
        t = time.perf_counter()
        try:
            current = up_to_date(a)
        except OSError:
            current = False  # unreadable now: let the worker say why
        if not current:
            return a, None
        old = _read_record(a.record_path) or {"outputs": {}}
        return a, _record(a, "skipped", timings_s={"hash": round(time.perf_counter() - t, 4)},
                          seconds=round(time.perf_counter() - t, 4),
                          outputs={k: str(_resolve(a.record_path, v["path"])) for k, v in old["outputs"].items()})

    with cf.ThreadPoolExecutor(max_workers=max(1, min(4, cores))) as pool:
        yield from pool.map(check, assets)


def _record(a: Asset, status: str, **extra) -> dict:
    rec = {"record": "asset", "asset": a.name, "index": a.index, "mesh": a.mesh, "status": status,
           "error": None, "out_dir": a.out_dir or None, "stem": a.stem or None, "outputs": {},
           "timings_s": {}, "seconds": 0.0, "rays_traced": 0, "mrays_per_s": None, "ao_estimated_rmse": None,
           "threads": None, "worker": None,
           "settings": a.settings.to_dict() if a.settings is not None else None}
    rec.update(extra)
    return rec


def _worker_label() -> str:
    import socket

    return f"{socket.gethostname()}:{os.getpid()}"


# ---------------------------------------------------------------------------------------------
# Inputs records (--skip-existing)


def sha256_file(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def input_hashes(mesh: Path, settings, path_fields=(), exclude=()) -> dict[str, dict]:
    """role -> {"path", "sha256"} of every input file: the mesh, each settings field in
    ``path_fields`` naming an existing file (not one in ``exclude``, earlier outputs such as
    ``--gltf``), and the external buffers and images of any ``.gltf``/``.glb`` among them."""
    exclude = set(exclude)
    files: dict[str, Path] = {"mesh": Path(mesh)}
    for name in path_fields:
        value = getattr(settings, name, None)
        if isinstance(value, (str, os.PathLike)) and os.path.isfile(value) and os.path.abspath(value) not in exclude:
            files[name] = Path(value)
    for role, path in list(files.items()):
        if path.suffix.lower() in (".gltf", ".glb"):
            for uri, side in _gltf_external_files(path):
                files[f"{role}:{uri}"] = side
    return {role: {"path": str(p), "sha256": sha256_file(p)} for role, p in files.items() if p.is_file()}


def _gltf_external_files(path: Path) -> list[tuple[str, Path]]:
    """(uri, path) of the buffers and images a glTF file references by relative URI."""
    from urllib.parse import unquote

    try:
        data = path.read_bytes()
        if path.suffix.lower() == ".glb":
            if data[:4] != b"glTF" or len(data) < 20:
                return []
            length = int.from_bytes(data[12:16], "little")
            data = data[20:20 + length]
        doc = json.loads(data.decode("utf-8"))
    except (OSError, ValueError):
        return []  # the bake itself will say what is wrong with the file
    out = []
    for kind in ("buffers", "images"):
        for item in doc.get(kind, []) if isinstance(doc, dict) else []:
            uri = item.get("uri") if isinstance(item, dict) else None
            if isinstance(uri, str) and uri and not uri.startswith("data:") and "://" not in uri:
                out.append((unquote(uri), path.parent / unquote(uri)))
    return out


def fingerprint(settings, inputs: dict) -> str:
    """sha256 of what decides an asset's output bytes: the aobake version, the settings
    (an input file's path replaced by its content hash, so a moved tree stays current) and
    the content of every input."""
    from aobake._version import __version__

    d = settings.to_dict()
    for role, info in inputs.items():
        if role in d:
            d[role] = "sha256:" + info["sha256"]
    payload = {"aobake_version": __version__, "settings": d,
               "inputs": {role: info["sha256"] for role, info in sorted(inputs.items()) if role not in d}}
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()


def _read_record(path: Path) -> dict | None:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("format") != RECORD_FORMAT or not isinstance(doc.get("outputs"), dict):
        return None
    return doc


def _resolve(record_path: Path, path: str) -> Path:
    """An output path of a record: relative ones are relative to the record's directory."""
    return Path(path) if os.path.isabs(path) else record_path.parent / path


def _recorded_outputs(record_path: Path, record: dict | None) -> set[str]:
    if not record:
        return set()
    return {os.path.abspath(_resolve(record_path, o["path"])) for o in record["outputs"].values()
            if isinstance(o, dict) and isinstance(o.get("path"), str)}


def _current(record_path: Path, record: dict, fp: str) -> bool:
    """The record matches ``fp`` and every output it lists is there, at its recorded size."""
    if record.get("fingerprint") != fp:
        return False
    for out in record["outputs"].values():
        try:
            if os.stat(_resolve(record_path, out["path"])).st_size != out["bytes"]:
                return False
        except (OSError, KeyError, TypeError):
            return False
    return True


def up_to_date(asset: Asset) -> bool:
    """Whether ``--skip-existing`` would skip ``asset`` now (hashes its inputs here)."""
    if asset.error is not None or not Path(asset.mesh).is_file():
        return False
    old = _read_record(asset.record_path)
    if old is None:
        return False
    inputs = input_hashes(Path(asset.mesh), asset.settings, path_fields(), _recorded_outputs(asset.record_path, old))
    return _current(asset.record_path, old, fingerprint(asset.settings, inputs))


def _write_record(a: Asset, settings, inputs: dict, paths: dict) -> None:
    from aobake._version import __version__
    from aobake.files import atomic_path

    # Paths below the record's directory are stored relative to it: a moved tree stays current.
    outputs = {k: {"path": _relative_to(p, a.record_path.parent), "bytes": os.stat(p).st_size}
               for k, p in paths.items() if k != "inputs"}
    doc = {"format": RECORD_FORMAT, "aobake_version": __version__, "asset": a.name, "mesh": a.mesh,
           "fingerprint": fingerprint(settings, inputs), "inputs": inputs, "settings": settings.to_dict(),
           "outputs": outputs}
    with atomic_path(a.record_path) as tmp:
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(doc, fh, indent=2)
            fh.write("\n")


def _relative_to(path: str, directory: Path) -> str:
    try:
        rel = os.path.relpath(path, directory)
    except ValueError:
        return str(path)
    return str(path) if rel.startswith("..") else Path(rel).as_posix()


# ---------------------------------------------------------------------------------------------
# Local process pool


def _init_worker(threads: int) -> None:
    """Pool worker start: size other libraries' thread pools; SIGINT is the parent's to
    handle, SIGTERM (sent by the parent to stop) interrupts a running bake cleanly."""
    for name in THREAD_ENV:
        os.environ[name] = str(threads)
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def on_term(signum, frame):
        if _BUSY:
            raise KeyboardInterrupt  # atomic writes remove their temporary files
        raise SystemExit(143)

    signal.signal(signal.SIGTERM, on_term)
    warm_up()


def warm_up() -> None:
    """Import the bake's libraries and load its compiled kernels with a tiny bake (two
    textured quads at 8x8, saved to a temporary directory), so that each asset's timings
    are its own, not the worker's start-up. Best effort: a failure here is the bake's to
    report."""
    try:
        import tempfile

        import numpy as np
        import trimesh

        from aobake.pipeline.bake import bake

        v = np.array([[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1], [0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
        f = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7]])
        uv = np.array([[0, 0], [.5, 0], [.5, .5], [0, .5], [.5, .5], [1, .5], [1, 1], [.5, 1]])
        mesh = trimesh.Trimesh(v, f, visual=trimesh.visual.TextureVisuals(uv=uv), process=False)
        result = bake(mesh, res=8, samples=4, threads=1)
        with tempfile.TemporaryDirectory(prefix="aobake-warm-") as tmp:
            result.save(tmp, "warm")
    except Exception:  # noqa: BLE001
        pass


def _run_pool(jobs: list[Job], workers: int, threads: int, worker):
    """Yield records from a spawn-context process pool with at most ``workers`` assets in
    flight. A pool whose worker died is replaced; the assets in flight then are retried one
    at a time, and one that kills its worker again fails."""
    import concurrent.futures as cf
    import multiprocessing
    from concurrent.futures.process import BrokenProcessPool

    context = multiprocessing.get_context("spawn")

    def new_pool():
        return cf.ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_init_worker,
                                      initargs=(threads,))

    pending = deque(jobs)
    suspects: deque[Job] = deque()
    in_flight: dict = {}
    pool = new_pool()
    fresh_pools = 0  # pools replaced in a row without a record coming back
    try:
        while pending or suspects or in_flight:
            broken = False
            try:
                if suspects:
                    if not in_flight:
                        f = pool.submit(worker, suspects[0])
                        in_flight[f] = (suspects.popleft(), True)
                else:
                    while pending and len(in_flight) < workers:
                        f = pool.submit(worker, pending[0])
                        in_flight[f] = (pending.popleft(), False)
            except BrokenProcessPool:
                broken = True
            done = cf.wait(in_flight, return_when=cf.FIRST_COMPLETED)[0] if in_flight and not broken else set()
            for f in done:
                job, alone = in_flight.pop(f)
                try:
                    rec = f.result()
                except BrokenProcessPool:
                    broken = True
                    if alone:
                        fresh_pools = 0
                        yield _died(job)
                    else:
                        suspects.append(job)
                    continue
                except Exception as exc:  # e.g. a job that cannot be pickled
                    rec = _record(job.asset, "failed", error=f"{type(exc).__name__}: {exc}",
                                  error_type=type(exc).__name__)
                fresh_pools = 0
                yield rec
            if broken:
                # Every other future of a broken pool fails too: keep those that finished in
                # time, bake the rest again one at a time.
                for f, (job, alone) in list(in_flight.items()):
                    if f.done() and not f.cancelled() and f.exception() is None:
                        fresh_pools = 0
                        yield f.result()
                    else:
                        suspects.append(job)
                in_flight.clear()
                pool.shutdown(wait=False, cancel_futures=True)
                fresh_pools += 1
                if fresh_pools > 3:
                    for job in [*suspects, *pending]:
                        yield _record(job.asset, "failed", error_type="WorkerDied",
                                      error="the worker processes keep dying before they bake anything; "
                                            "run with --workers 0 to see why")
                    return
                pool = new_pool()
    except BaseException:  # KeyboardInterrupt, SIGTERM, or the consumer closed us
        _stop(pool)
        raise
    pool.shutdown(wait=True)


def _died(job: Job) -> dict:
    return _record(job.asset, "failed", error_type="WorkerDied",
                   error=f"{job.asset.mesh}: the worker process died while baking this asset (a crash, or killed "
                         "by the system, e.g. out of memory); try fewer --workers or a lower --res")


def _stop(pool) -> None:
    """Stop a pool now: no new assets; SIGTERM every worker (a running bake stops and removes
    its temporary files); wait a little; kill what is left."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        if p.is_alive():
            p.terminate()
    deadline = time.monotonic() + 15.0
    for p in processes:
        p.join(max(0.0, deadline - time.monotonic()))
        if p.is_alive():
            p.kill()


# ---------------------------------------------------------------------------------------------
# Dask distributed


def _scheduler_label(scheduler) -> str:
    if isinstance(scheduler, str):
        return scheduler
    return getattr(scheduler, "scheduler_address", None) or type(scheduler).__name__


def _run_dask(jobs: list[Job], scheduler, worker, info: dict):
    try:
        import distributed
    except ImportError:
        raise AobakeError("--scheduler needs dask's distributed: pip install 'aobake[dask]'") from None
    own = not isinstance(scheduler, distributed.Client)
    try:
        client = distributed.Client(scheduler, timeout="20s") if own else scheduler
    except (OSError, TimeoutError) as exc:
        raise AobakeError(f"{_scheduler_label(scheduler)}: cannot reach the Dask scheduler ({exc}); start it "
                          "with `dask scheduler` and check the address") from None
    try:
        try:
            client.wait_for_workers(1, timeout=60)
        except (TimeoutError, OSError):
            raise AobakeError(f"{_scheduler_label(scheduler)}: no Dask worker connected within 60 s; start some "
                              "with `dask worker ADDRESS`") from None
        workers = client.scheduler_info().get("workers", {})
        hosts: dict[str, int] = {}
        for w in workers.values():
            host = _host(w.get("host") or w.get("address", ""))
            hosts[host] = hosts.get(host, 0) + int(w.get("nthreads", 1))
        info.update(workers=len(workers), task_slots=sum(int(w.get("nthreads", 1)) for w in workers.values()),
                    hosts=len(hosts), scheduler=client.scheduler_info().get("address", info["scheduler"]))
        jobs = [dataclasses.replace(j, host_threads=hosts) for j in jobs]
        try:
            client.run(warm_up)  # on every worker, so that each asset's timings are its own
        except Exception:  # noqa: BLE001 - best effort; the tasks report real problems
            pass
        futures = {}
        token = os.urandom(4).hex()
        for job in jobs:
            f = client.submit(worker, job, key=f"aobake-{token}-{job.asset.index}", pure=False)
            futures[f] = job
        try:
            for f in distributed.as_completed(list(futures)):
                job = futures[f]
                try:
                    yield f.result()
                except Exception as exc:  # KilledWorker, a lost connection...
                    yield _record(job.asset, "failed", error=f"{type(exc).__name__}: {exc}",
                                  error_type=type(exc).__name__)
        except BaseException:
            client.cancel(list(futures))  # queued assets stop; running ones finish, atomically
            raise
    finally:
        if own:
            client.close()


def _host(address: str) -> str:
    from urllib.parse import urlparse

    if "://" in address:
        return urlparse(address).hostname or address
    return address.rsplit(":", 1)[0] if address.count(":") == 1 else address


def _dask_threads(host_threads: dict) -> int:
    """Bake threads of a Dask task: this machine's cores shared by the task slots of all the
    workers on it (known when the batch started), else by this worker's own."""
    try:
        from distributed import get_worker

        w = get_worker()
    except (ImportError, ValueError):
        return cpu_cores()
    state = getattr(w, "state", w)
    slots = host_threads.get(_host(w.address)) or getattr(state, "nthreads", None) or 1
    return max(1, cpu_cores() // int(slots))


# ---------------------------------------------------------------------------------------------
# Report and summary


class _ReportWriter:
    def __init__(self, report):
        self.fh = None
        self.own = False
        if report is None:
            return
        if hasattr(report, "write"):
            self.fh = report
            return
        path = Path(report)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.fh = open(path, "w", encoding="utf-8", buffering=1)
        except OSError as exc:
            raise OutputError(f"{path}: cannot write the report ({exc.strerror or exc})") from None
        self.own = True

    def write(self, rec: dict) -> None:
        if self.fh is not None:
            self.fh.write(json.dumps(rec, default=str) + "\n")
            self.fh.flush()

    def close(self) -> None:
        if self.own and self.fh is not None:
            self.fh.close()


def _summary(records: list[dict], total: int, wall: float, info: dict, status: str) -> dict:
    ok = [r for r in records if r["status"] == "ok"]
    rays = sum(int(r.get("rays_traced") or 0) for r in ok)
    return {
        "record": "summary",
        "status": status,
        "assets": total,
        "finished": len(records),
        "ok": len(ok),
        "skipped": sum(r["status"] == "skipped" for r in records),
        "failed": sum(r["status"] == "failed" for r in records),
        "failed_assets": [r["asset"] for r in records if r["status"] == "failed"],
        "wall_s": round(wall, 3),
        "assets_per_min": round(len(ok) / wall * 60.0, 3) if wall > 0 else None,
        "rays_traced": rays,
        "mrays_per_s": round(rays / wall / 1e6, 3) if wall > 0 else None,
        "bake_seconds": round(sum(float(r.get("seconds") or 0.0) for r in ok), 3),
        **info,
    }


def record_line(rec: dict, done: int, total: int) -> str:
    head = f"aobake batch: [{done}/{total}] {rec['status']} {rec['asset']}"
    if rec["status"] == "failed":
        return f"{head}: {rec['error']}"
    if rec["status"] == "skipped":
        return f"{head} (up to date)"
    rmse = rec.get("ao_estimated_rmse")
    return (f"{head} in {rec['seconds']:.2f}s, {rec['mrays_per_s']} Mrays/s on {_threads(rec['threads'])}"
            + (f", estimated RMSE {rmse:.4f}" if rmse is not None else ""))


def summary_line(s: dict) -> str:
    parts = [f"{s['ok']} ok", f"{s['skipped']} skipped", f"{s['failed']} failed"]
    if s["mode"] == "dask":
        where = f"{s.get('workers', '?')} Dask workers ({s.get('task_slots', '?')} task slots) at {s['scheduler']}"
    elif s["mode"] == "in-process":
        where = f"in-process, {_threads(s['threads_per_worker'])}"
    else:
        where = f"{s['workers']} worker{'s' if s['workers'] != 1 else ''} x {_threads(s['threads_per_worker'])}"
    names = s["failed_assets"]
    failed = f" ({', '.join(names[:5])}{', ...' if len(names) > 5 else ''})" if s["failed"] else ""
    rate = f"{s['assets_per_min']} assets/min, {s['mrays_per_s']} Mrays/s" if s["ok"] else "nothing baked"
    return (f"aobake batch: {s['assets']} assets in {s['wall_s']:.1f}s: {', '.join(parts)}{failed}; {rate}; {where}"
            + ("; interrupted" if s["status"] == "interrupted" else ""))


def _threads(n) -> str:
    return f"{n} thread{'' if n == 1 else 's'}"
