"""The bake, stage by stage: load -> uv -> raster -> method (rays or disks) -> result.

``bake()`` is the whole product as one call; the CLI only parses flags into it. Each stage
is a function of named inputs; the methods share the band loop (``core/bands.py``), the
report (``core/report.py``) and the result type (``core/result.py``).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from aobake import _jit, budget, signals
from aobake.core.bands import BakeInput, raster_tiles
from aobake.core.denoise import require as require_denoiser
from aobake.core.result import BakeResult
from aobake.formats.meshes import load_mesh
from aobake.formats.registry import unwrapped_suffix
from aobake.geometry import MeshData
from aobake.mesh.orientation import Orientation, flipped, orientation
from aobake.mesh.prepare import as_mesh_data, check_finite, drop_duplicate_faces
from aobake.mesh.udim import Tile, layout
from aobake.mesh.uv import LOW_COVERAGE, coverage, needs_unwrap, unwrap
from aobake.names import check_outputs
from aobake.settings import BakeSettings, HighToLow


def bake(mesh, settings: BakeSettings | None = None, *, progress=None, **kwargs) -> BakeResult:
    """Bake ambient occlusion and bent normals for a mesh.

    mesh : path, ``trimesh.Trimesh``/``trimesh.Scene``, or ``MeshData``.
    settings : a ``BakeSettings``; or pass its fields as keyword arguments
        (``res=1024, samples=128, maps=("ao",)``...).
    progress : callable(stage, done, total) or None, called from the calling thread as the
        bake goes: ``stage`` is ``"load"``, ``"unwrap charting"`` (``"unwrap checking"``,
        ``"unwrap packing"``), ``"raster"``, ``"trace"``, ``"denoise"``, ``"validate"``
        (``"occlusion"`` for the disks); ``done / total`` is the share of that stage done, and
        ``total`` is 0 for a stage that reports only its start. A callable(done, total) of two
        parameters, as before stages were reported, is called for the tracing only.

    Raises ``AobakeError`` subclasses for bad input; returns a ``BakeResult`` (nothing is
    written until ``BakeResult.save()``).
    """
    if settings is None:
        settings = BakeSettings(**kwargs)
    elif kwargs:
        settings = dataclasses.replace(settings, **kwargs)
    if settings.denoiser == "oidn":
        require_denoiser()  # before any work: a missing extra is a one-line error, not a lost bake
    timings: dict[str, float] = {}
    unwrap_timings: dict[str, float] = {}  # a breakdown of timings["uv"]
    t_start = time.perf_counter()
    before = _jit.compile_seconds(), _jit.compile_count(), _jit.compiler_seconds()
    result, shape = _bake(mesh, settings, progress, timings, t_start, unwrap_timings)
    if settings.relative_distances:
        result.report["relative_distances"] = {
            name: {"given": given, "scene_units": getattr(result.settings, name)}
            for name, given in settings.relative_distances.items()}
    if result.unwrapped:
        covered, flat = coverage(result.mesh.uv_layout, result.mesh.faces)
        result.report["unwrap"] = {"coverage": round(covered, 4), "zero_area_uv_faces": flat,
                                   "seconds": round(timings.get("uv", 0.0), 3), "low_coverage": covered < LOW_COVERAGE,
                                   "stage_seconds": {k: round(v, 3) for k, v in unwrap_timings.items()}}
    if settings.flip_normals or shape.warnings():
        result.report["orientation"] = {"flipped_normals": settings.flip_normals, "shells": shape.shells,
                                        "closed_shells": shape.closed, "inside_out_faces": shape.inside_out[1],
                                        "inconsistent_faces": shape.inconsistent[1], "advice": shape.advice()}
    result.report["compile"] = compile_report(*before)
    return result


def compile_report(compile_s: float, count: int, compiler_s: float) -> dict:
    """The report's ``compile`` entry, from ``_jit``'s figures at the start of the run.

    Compiling happens inside the stages that first call a kernel, but their times and the ray
    rate leave it out (``_jit.clock``): ``seconds`` and ``kernels`` are what this run compiled,
    ``cache_seconds`` the rest of its time in numba's compiler (kernels loaded from the cache,
    and those compiled saved to it); ``timings_s.total`` is the wall time, both included.
    """
    compiled = _jit.compile_seconds() - compile_s
    return {"seconds": round(compiled, 4), "kernels": _jit.compile_count() - count,
            "cache_seconds": round(max(_jit.compiler_seconds() - compiler_s - compiled, 0.0), 4),
            "cache": _jit.cache_location().as_dict()}


def _bake(mesh, settings: BakeSettings, progress, timings: dict[str, float], t_start: float,
          unwrap_timings: dict[str, float]) -> tuple[BakeResult, Orientation]:
    """The stages in order, each adding its seconds to ``timings`` (``_jit.timed``); also the
    mesh's orientation as baked. An unwrap's own stages go to ``unwrap_timings``."""
    progress = _stage_callback(progress)
    progress("load", 0, 0)
    with _jit.timed(timings, "load"):
        data, suffix, high, cage = _load(mesh, settings.uv_set, settings.high_to_low, settings.thread_count)
        data, shape = _orient(data, settings)
    # "5%" distances are of the (low) mesh's bounding-box diagonal: scene units from here on.
    settings = settings.with_model_distances(data.positions[np.unique(data.faces)])
    # Before any work: names the files take (an API caller's mesh object has its name only
    # now), and the memory of a bake of this mesh; UDIM tiles multiply it below.
    check_outputs(settings, data.name, unwrapped_suffix=unwrapped_suffix(suffix))
    label = data.source or data.name
    sizes = dict(faces=len(data.faces), vertices=len(data.positions),
                 high_faces=sum(len(m.faces) for m in (high, cage) if m is not None))
    budget.check(settings, label=label, **sizes)
    if settings.per_vertex:
        from aobake.methods.rays.pervertex import bake_per_vertex

        progress("trace", 0, 0)
        return bake_per_vertex(data, settings, timings, t_start, suffix), shape
    with _jit.timed(timings, "uv"):
        data, unwrapped = _ensure_uv(data, settings, progress, unwrap_timings)
    progress("raster", 0, 0)
    with _jit.timed(timings, "raster"):
        if unwrapped:
            # An unwrap is one width x height atlas: never UDIM tiles, whatever rounding puts on v = 1.
            uv_tiles: list[Tile] = [Tile(None, None, np.zeros(2))]
            tile_warnings: dict = {}
        else:
            uv_tiles, tile_warnings = layout(data.uv_layout, data.faces, settings.name, settings.tiles)
            if len(uv_tiles) > 1:
                budget.check(settings, label=label, **sizes, images=len(uv_tiles))
        tiles = raster_tiles(data, uv_tiles, settings.shape, settings.sampling)
    inp = BakeInput(data, settings, tiles, tile_warnings, high, cage, unwrapped, suffix, timings, t_start, progress)
    if settings.method == "disks":
        # Bunnell's disks: no Embree scene, no rays; the same tiles and outputs.
        from aobake.methods.disks import bake_disks

        return bake_disks(inp), shape
    from aobake.methods.rays.bake import bake_rays

    return bake_rays(inp), shape


def _load(mesh, uv_set: int | str, projection: HighToLow,
          threads: int) -> tuple[MeshData, str, MeshData | None, MeshData | None]:
    """(the mesh, its file suffix, the high mesh or None, the cage mesh or None), checked."""
    data, suffix = as_mesh_data(mesh, uv_set)
    data = drop_duplicate_faces(check_finite(data), threads)
    high = cage = None
    if projection.high is not None:
        high = check_finite(load_mesh(projection.high, threads=threads))
        if projection.cage is not None:
            cage = check_finite(load_mesh(projection.cage, threads=threads))
    return data, suffix, high, cage


def _orient(data: MeshData, settings: BakeSettings) -> tuple[MeshData, Orientation]:
    """The mesh turned inside out if asked, and its shells' orientation as it will bake; shells
    wound inside out or inconsistently become warnings."""
    if settings.flip_normals:
        data = flipped(data)
    shape = dataclasses.replace(orientation(data.positions, data.faces), flipped=settings.flip_normals)
    if shape.warnings():
        data = dataclasses.replace(data, warnings={**data.warnings, **shape.warnings()})
    return data, shape


def _ensure_uv(data: MeshData, settings: BakeSettings, progress, timings: dict[str, float]) -> tuple[MeshData, bool]:
    """The mesh's own UVs, or an xatlas unwrap into one width x height atlas (and True), its
    stages timed into ``timings``."""
    if not needs_unwrap(data, settings.unwrap):
        return data, False
    pad = settings.padding if settings.padding is not None else 4
    return unwrap(data, (settings.width, settings.height), max(1, min(pad, 16)),
                  progress=lambda stage, done, total: progress(f"unwrap {stage}", done, total), timings=timings), True


def _stage_callback(progress):
    """``progress`` as a callable(stage, done, total): a callable(done, total), the API's form
    before stages were reported, hears the tracing only; None hears nothing. Each report
    first raises a signal some library swallowed again (``signals.check``)."""
    report = _reporter(progress)

    def checked(stage: str, done: int, total: int) -> None:
        signals.check()
        report(stage, done, total)

    return checked


def _reporter(progress):
    if progress is None:
        return _silent
    import inspect

    try:
        inspect.signature(progress).bind(None, 0, 0)
    except TypeError:  # takes two arguments (a signature that cannot be read: as it is)
        def tracing(stage: str, done: int, total: int) -> None:
            if stage == "trace" and total:
                progress(done, total)

        return tracing
    except ValueError:
        return progress
    return progress


def _silent(stage: str, done: int, total: int) -> None:
    pass

