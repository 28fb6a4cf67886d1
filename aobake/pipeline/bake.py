"""The bake, stage by stage: load -> uv -> raster -> (sample, trace, accumulate) -> pad -> write.

``bake()`` is the whole product as one call; the CLI only parses flags into it.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from aobake._version import __version__
from aobake.errors import InputError, OutputError
from aobake.geometry import MeshData, face_normals, unit_or_zero
from aobake.settings import BakeSettings

#: Value of background texels (neither baked nor padded): no occlusion, no direction.
BACKGROUND_AO = 1.0


@dataclass
class BakeResult:
    """What a bake produced.

    images : dict
        ``"ao"`` (H, W) float32; ``"bent"`` (H, W, 3) float32 unit vectors, in MikkTSpace
        tangent space unless ``bent_space="object"``, (H, W, 4) with the cone aperture as
        alpha when ``bent_cone``; ``"error"`` (H, W) float32 standard error of the AO. Only
        the maps asked for.
    mask : (H, W) bool
        Texels baked from the surface (before padding).
    filled : (H, W) bool
        Texels holding data after padding.
    error : (H, W) float32
        Per-texel standard error of the AO on the baked texels (always computed: the report
        needs it); the same array as ``images["error"]`` when that map is asked for.
    report : dict
        Counts, timings and error estimates (also written as ``<stem>_bake.json``).
    tiles : list of TileBake
        One per output image set: the UDIM tiles in order when the UVs span several
        (``images``, ``mask``... are then the first tile's), else the one layout.
    """

    images: dict
    mask: np.ndarray
    filled: np.ndarray
    error: np.ndarray
    report: dict
    settings: BakeSettings
    mesh: MeshData
    unwrapped: bool = False
    source_suffix: str = ".obj"
    timings: dict = field(default_factory=dict)
    tiles: list = field(default_factory=list)
    #: ``per_vertex`` bakes: the ``pervertex.VertexBake`` (ao, bent, error per vertex).
    vertex: object = None

    def save(self, out_dir: str | os.PathLike | None = None, stem: str | None = None) -> dict[str, Path]:
        """Write the maps asked for, the unwrapped mesh (if any) and ``<stem>_bake.json``.

        Defaults: ``out_dir`` beside the source mesh (else the working directory), ``stem``
        the mesh's file stem. Returns map name -> path written.
        """
        from aobake.files import check_writable_dir
        from aobake.formats.exr import write_exr, write_json

        if out_dir is None:
            out_dir = Path(self.mesh.source).parent if self.mesh.source else Path.cwd()
        out_dir = check_writable_dir(out_dir)
        stem = stem or self.mesh.name
        if self.settings.gltf is not None and len(self.tiles) > 1:
            # Refused before anything is written.
            raise OutputError(f"{self.settings.gltf}: --gltf binds one occlusion texture, but the UVs span "
                              f"{len(self.tiles)} UDIM tiles; bake without --gltf, or move the UVs into one tile")
        t0 = time.perf_counter()
        attrs = {"aobake:version": __version__, "aobake:settings": _settings_json(self.settings)}
        s = self.settings
        from aobake.mesh.udim import output_name

        paths: dict[str, Path] = {}
        if self.vertex is not None:
            from aobake.formats.meshes import export_vertex_bake

            meta = {"aobake:version": __version__, "aobake:settings": s.to_dict()}
            for ext in ("ply", "glb"):
                path = out_dir / output_name(s.name, None, stem=stem, map="vertex", ext=ext)
                export_vertex_bake(self.mesh, self.vertex.ao, self.vertex.bent, path, meta)
                paths[f"vertex_{ext}"] = path
        ext = "exr" if s.format == "exr" else "png"
        tiles = [] if self.vertex is not None else (
            self.tiles or [TileBake(None, self.images, self.mask, self.filled, self.error)])
        for tile in tiles:
            # Keys: the map name, and ".<udim>" after it for UDIM tiles.
            suffix = "" if tile.udim is None else f".{tile.udim}"
            tile_attrs = attrs if tile.udim is None else {**attrs, "aobake:udim": str(tile.udim)}
            for name, img in tile.images.items():
                path = out_dir / output_name(s.name, tile.udim, stem=stem, map=name, ext=ext)
                if s.format == "exr":
                    key = "Y" if img.ndim == 2 else ("RGBA" if img.shape[2] == 4 else "RGB")
                    extra = {"aobake:map": name}
                    if name == "bent":
                        extra.update({"aobake:space": s.bent_space, "aobake:convention": s.normal_convention})
                    write_exr(path, {key: img}, {**tile_attrs, **extra}, half=not s.float32)
                else:
                    from aobake.core.encode import write_png

                    write_png(path, _png_values(name, img), bits=16 if s.format == "png16" else 8,
                              text={**tile_attrs, "aobake:map": name})
                paths[name + suffix] = path
            if s.pack is not None:
                paths["pack" + suffix] = self._save_pack(out_dir, stem, tile)
        if self.unwrapped:
            from aobake.formats.meshes import export_mesh

            suffix = ".glb" if self.source_suffix in (".gltf", ".glb") else ".obj"
            path = out_dir / f"{stem}_unwrapped{suffix}"
            export_mesh(self.mesh, path)
            paths["mesh"] = path
        if s.gltf is not None:
            paths["gltf"] = self._save_gltf(Path(s.gltf))
        self.timings["write"] = time.perf_counter() - t0
        self.report["timings_s"]["write"] = round(self.timings["write"], 4)
        self.report["outputs"] = {k: str(v) for k, v in paths.items()}
        path = out_dir / f"{stem}_bake.json"
        write_json(path, self.report)
        paths["report"] = path
        return paths


    def _ao_for_export(self, images=None) -> np.ndarray:
        images = self.images if images is None else images
        if "ao" in images:
            return images["ao"]
        raise OutputError("--pack and --gltf need the AO map: include ao in --maps")

    def _save_pack(self, out_dir: Path, stem: str, tile: "TileBake") -> Path:
        from aobake.core.encode import pack, read_png, write_png
        from aobake.mesh.udim import output_name

        s = self.settings
        extra = {}
        for key, source in (("roughness", s.roughness_map), ("metallic", s.metallic_map)):
            if source is not None and tile.udim is not None and "{udim}" in source:
                source = source.replace("{udim}", str(tile.udim))  # one map per tile
            if source is not None:
                img = read_png(source) if str(source).lower().endswith(".png") else _read_grey(source)
                img = img if img.ndim == 2 else img[..., 0]
                if img.shape != self.mask.shape:
                    raise InputError(f"{source}: {key} map is {img.shape[1]}x{img.shape[0]}, the bake is "
                                     f"{self.mask.shape[1]}x{self.mask.shape[0]}; resize it or change --res")
                extra[key] = img
        packed = pack(self._ao_for_export(tile.images), s.pack, **extra)
        path = out_dir / output_name(s.name, tile.udim, stem=stem, map=s.pack, ext="png")
        write_png(path, np.clip(packed, 0.0, 1.0), bits=16 if s.format == "png16" else 8,
                  text={"aobake:version": __version__, "aobake:settings": _settings_json(s),
                        "aobake:pack": s.pack})
        return path

    def _save_gltf(self, path: Path) -> Path:
        from aobake.files import check_writable_dir
        from aobake.formats.meshes import export_gltf_with_occlusion

        check_writable_dir(path.parent)
        ao8 = np.clip(np.rint(self._ao_for_export() * 255.0), 0, 255).astype(np.uint8)
        export_gltf_with_occlusion(self.mesh, ao8, path, extras={"aobake:version": __version__,
                                                                 "aobake:settings": self.settings.to_dict()})
        return path


def _png_values(name: str, img: np.ndarray) -> np.ndarray:
    """Map values to [0, 1] for PNG: AO and error as they are, vectors as n * 0.5 + 0.5."""
    if name == "bent":
        out = img.astype(np.float64).copy()
        out[..., :3] = out[..., :3] * 0.5 + 0.5
        return np.clip(out, 0.0, 1.0)
    return np.clip(img.astype(np.float64), 0.0, 1.0)


def _read_grey(path) -> np.ndarray:
    from PIL import Image

    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("L"), dtype=np.float64) / 255.0
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: cannot read the map ({exc}); use PNG or TGA") from exc


def bake(mesh, settings: BakeSettings | None = None, *, progress=None, **kwargs) -> BakeResult:
    """Bake ambient occlusion and bent normals for a mesh.

    mesh : path, ``trimesh.Trimesh``/``trimesh.Scene``, or ``MeshData``.
    settings : a ``BakeSettings``; or pass its fields as keyword arguments
        (``res=1024, samples=128, maps=("ao",)``...).
    progress : callable(done, total) or None; ``done / total`` is the fraction of the
        tracing work done.

    Raises ``AobakeError`` subclasses for bad input; returns a ``BakeResult`` (nothing is
    written until ``result.save()``).
    """
    if settings is None:
        settings = BakeSettings(**kwargs)
    elif kwargs:
        settings = dataclasses.replace(settings, **kwargs)
    timings: dict[str, float] = {}
    t_start = time.perf_counter()

    t = time.perf_counter()
    data, suffix = _as_mesh_data(mesh)
    data = _check_finite(data)
    high = cage = None
    if settings.high is not None:
        from aobake.formats.meshes import load_mesh

        high = _check_finite(load_mesh(settings.high))
        if settings.cage is not None:
            cage = _check_finite(load_mesh(settings.cage))
    timings["load"] = time.perf_counter() - t

    if settings.per_vertex:
        return _bake_per_vertex(data, settings, timings, t_start, suffix)

    t = time.perf_counter()
    unwrapped = False
    from aobake.mesh.uv import needs_unwrap

    if needs_unwrap(data, settings.unwrap):
        from aobake.mesh.uv import unwrap

        pad = settings.padding if settings.padding is not None else 4
        data = unwrap(data, settings.res, max(1, min(pad, 16)))
        unwrapped = True
    timings["uv"] = time.perf_counter() - t

    h = w = settings.res
    t = time.perf_counter()
    from aobake.core.raster import prepare
    from aobake.mesh.udim import layout

    tiles, tile_warnings = layout(data.uv, data.faces, settings.name)
    f = settings.supersample_factor
    for tile in tiles:
        if tile.faces is None:
            tile.prepared = prepare(data.uv, data.faces, (f * h, f * w))
        else:
            # The tile's faces only, moved onto [0, 1)^2; texels map back to mesh faces.
            tile.prepared = prepare(data.uv - tile.offset, data.faces[tile.faces], (f * h, f * w))
    timings["raster"] = time.perf_counter() - t

    if settings.method == "disks":
        # Bunnell's disks (disks.py): no Embree scene, no rays; the same tiles and outputs.
        from aobake.methods.disks import bake_tiles

        return bake_tiles(data, tiles, tile_warnings, settings, progress=progress, timings=timings, t_start=t_start,
                          unwrapped=unwrapped, suffix=suffix)

    t = time.perf_counter()
    from aobake.trace import LocalFrame

    # Bounds of the vertices faces use: isolated vertices must not stretch the frame. Low,
    # high and cage meshes share one frame, so they meet in the same float32 coordinates.
    frame = LocalFrame.fit(np.vstack([m.positions[np.unique(m.faces)] for m in (data, high, cage) if m is not None]))
    local = frame.to_local(data.positions)
    fn = unit_or_zero(face_normals(local, data.faces))
    degenerate_faces = int(np.count_nonzero(~np.any(fn != 0.0, axis=1)))
    projector = None
    if high is None:
        occluders = _Occluders(data, local, fn, frame, settings)
    else:
        high_local = frame.to_local(high.positions)
        occluders = _Occluders(high, high_local, unit_or_zero(face_normals(high_local, high.faces)), frame, settings)
        projector = _Projector(data, local, high, high_local, cage, frame, settings)
    timings["build"] = time.perf_counter() - t
    bounce_info = None
    if settings.bounces:
        t = time.perf_counter()
        bounce_info = _prepare_bounce(high if high is not None else data, occluders, settings)
        timings["bounce_prepass"] = time.perf_counter() - t

    surface = None
    if settings.needs_tangents:
        t = time.perf_counter()
        from aobake.core.shading import Surface

        # MikkTSpace works in float32: give it the re-centred, rescaled positions too.
        surface = Surface(data, settings, local)
        timings["tangents"] = time.perf_counter() - t

    t = time.perf_counter()
    from aobake.core.dilate import pad

    baked: list[TileBake] = []
    pad_s = raster_s = 0.0
    for i, tile in enumerate(tiles):
        tile_progress = None
        if progress is not None:
            def tile_progress(done, total, i=i):
                progress(i * total + done, len(tiles) * total)

        banded = _BandedBake(data, tile.prepared, occluders, settings, tile_progress, surface, projector,
                             face_map=tile.faces)
        adaptive = banded.run()
        raster_s += banded.raster_s
        t_pad = time.perf_counter()
        chart = banded.mask
        if projector is not None and banded.missed.any():
            # Texels whose projection missed take their nearest baked neighbour's values,
            # however far (padding only reaches a few texels), before the charts are padded.
            chart = banded.mask | banded.missed
            _fill_from_neighbours(banded.images, banded.mask, banded.missed)
        filled = pad(banded.images, chart, settings.padding)
        pad_s += time.perf_counter() - t_pad
        baked.append(TileBake(tile.udim, banded.images, banded.mask, filled, banded.error, banded, adaptive))
    # UDIM tiles with no texels are not written (at least one result stays, for the report).
    baked = [b for b in baked if b.udim is None or b.bake.texel_count] or baked[:1]
    timings["raster"] += raster_s
    project_s = projector.seconds if projector is not None else 0.0
    if projector is not None:
        timings["project"] = project_s
    timings["trace"] = time.perf_counter() - t - raster_s - project_s - pad_s
    timings["pad"] = pad_s
    timings["total"] = time.perf_counter() - t_start

    warnings = {**data.warnings, **tile_warnings}
    stats = tiles[0].prepared[2]
    missed = sum(int(b.bake.missed.sum()) for b in baked)
    for key, value in (("overlapping_uv_texels", sum(b.bake.overlapped for b in baked)),
                       ("degenerate_uv_faces", sum(t.prepared[2]["degenerate_uv_faces"] for t in tiles)),
                       ("faces_with_uv_outside_0_1", stats["outside_unit_faces"] if tiles[0].udim is None else 0),
                       ("degenerate_faces", degenerate_faces),
                       ("projection_misses", missed)):
        if value:
            warnings[key] = value
    report = _report(data, settings, [b.bake for b in baked], timings, warnings, unwrapped)
    if tiles[0].udim is not None:
        report["udim_tiles"] = [{"udim": b.udim, "texels": int(b.bake.texel_count),
                                 "ao_estimated_rmse": _rmse(b.error[b.mask])} for b in baked]
    if occluders.ground is not None:
        report["ground_height"] = occluders.ground_height
    if projector is not None:
        report["projection"] = projector.summary(missed)
    if bounce_info is not None:
        ind = np.concatenate([b.bake.indirect_error[b.mask].astype(np.float64) for b in baked])
        report["bounce"] = {**bounce_info, "indirect_estimated_rmse": _rmse(ind)}
    adaptive = [b.adaptive for b in baked if b.adaptive is not None]
    if adaptive:
        report["adaptive"] = adaptive[0] if len(adaptive) == 1 else {"tiles": adaptive}
    first = baked[0]
    return BakeResult(images=first.images, mask=first.mask, filled=first.filled, error=first.error, report=report,
                      settings=settings, mesh=data, unwrapped=unwrapped, source_suffix=suffix,
                      timings=timings, tiles=baked)


def _bake_per_vertex(data: MeshData, settings: BakeSettings, timings: dict, t_start: float, suffix: str):
    """``per_vertex``: AO and bent normals fitted to the vertices (``pervertex.py``); no UVs."""
    from aobake.methods.rays.pervertex import bake_vertices
    from aobake.trace import LocalFrame

    t = time.perf_counter()
    frame = LocalFrame.fit(data.positions[np.unique(data.faces)])
    local = frame.to_local(data.positions)
    fn = unit_or_zero(face_normals(local, data.faces))
    occluders = _Occluders(data, local, fn, frame, settings)
    (scene, tracer), = occluders.groups.values()
    timings["build"] = time.perf_counter() - t
    t = time.perf_counter()
    vb = bake_vertices(data, scene, tracer, samples=settings.samples, replicates=settings.replicate_count,
                       seed=settings.seed, threads=settings.thread_count, method=settings.vertex_fit)
    timings["trace"] = vb.timings["trace_s"]
    timings["fit"] = vb.timings["fit_s"] + vb.timings["points_s"]
    timings["total"] = time.perf_counter() - t_start
    se = vb.error.astype(np.float64)
    trace_s = timings["trace"]
    report = {
        "aobake_version": __version__,
        "method": "rays",
        "input": data.source,
        "triangles": int(data.face_count),
        "vertices": int(len(data.positions)),
        "per_vertex": {"fit": vb.method, "surface_points": int(vb.sample_count),
                       "points_per_unit_area": vb.per_area, "fit_residual_rms": vb.residual_rms,
                       "sample_noise_rms": vb.noise_rms},
        "samples_per_point": settings.samples,
        "replicates": settings.replicate_count,
        "rays_traced": int(vb.rays_traced),
        "rays_known_without_tracing": int(vb.rays_known),
        "mrays_per_s": round(vb.rays_traced / trace_s / 1e6, 3) if trace_s > 0 else None,
        "threads": settings.thread_count,
        "timings_s": {k: round(v, 4) for k, v in timings.items()},
        "error": {
            # The fitted values' Monte Carlo standard error (pervertex.py propagates it).
            "ao_mean_standard_error": float(se.mean()) if len(se) else 0.0,
            "ao_p95_standard_error": float(np.percentile(se, 95)) if len(se) else 0.0,
            "ao_estimated_rmse": _rmse(se),
        },
        "warnings": dict(data.warnings),
        "settings": settings.to_dict(),
    }
    if occluders.ground is not None:
        report["ground_height"] = occluders.ground_height
    h = w = 0
    empty = np.zeros((h, w), bool)
    return BakeResult(images={}, mask=empty, filled=empty, error=np.zeros((h, w), np.float32), report=report,
                      settings=settings, mesh=data, source_suffix=suffix, timings=timings, vertex=vb)


#: ``albedo_map`` value that takes the reflectance from the mesh file's own materials.
MATERIAL_ALBEDO = "material"

#: Rays per surface point of the per-vertex AO pre-pass that one bounce reads at its hits.
BOUNCE_PREPASS_SAMPLES = 64


def _prepare_bounce(mesh: MeshData, occluders: "_Occluders", settings: BakeSettings) -> dict:
    """Per-vertex AO of the occluder mesh (``pervertex``), then ``RayScene.bounce``."""
    from aobake.methods.rays.accumulate import Bounce
    from aobake.methods.rays.pervertex import bake_vertices

    (scene, tracer), = occluders.groups.values()
    vb = bake_vertices(mesh, scene, tracer, samples=BOUNCE_PREPASS_SAMPLES, replicates=4,
                       seed=settings.seed ^ 0x5EED, threads=settings.thread_count)
    image = parts = None
    if settings.albedo_map is not None:
        if mesh.uv is None:
            raise InputError(f"{settings.albedo_map}: --albedo-map needs UVs on {mesh.source or mesh.name}; "
                             "use --albedo instead")
        if settings.albedo_map == MATERIAL_ALBEDO:
            if mesh.source is None:
                raise InputError("--albedo-map material reads the mesh file's materials; bake from a file")
            from aobake.formats.meshes import material_albedo

            parts = material_albedo(mesh.source)
        else:
            image = _read_albedo(settings.albedo_map)
    scene.bounce = Bounce(vertex_ao=vb.ao.astype(np.float64), albedo=settings.albedo, albedo_image=image,
                          uv=mesh.uv, part_albedo=parts, face_part=mesh.part)
    return {"albedo": settings.albedo, "albedo_map": settings.albedo_map,
            "prepass_samples_per_point": BOUNCE_PREPASS_SAMPLES, "prepass_surface_points": int(vb.sample_count),
            # The hits read this per-vertex AO; its own error is not in the indirect map's.
            "prepass_ao_rmse": _rmse(vb.error), "prepass_rays": int(vb.rays_traced)}


def _read_albedo(path) -> np.ndarray:
    """(H, W) float64 linear reflectance: the luminance of a PNG/JPEG's linearised colour,
    or an EXR's values as they are."""
    if str(path).lower().endswith(".exr"):
        from aobake.formats.exr import read_exr

        channels, _ = read_exr(path)
        img = next(iter(channels.values())).astype(np.float64)
        return img if img.ndim == 2 else img[..., :3] @ np.array([0.2126, 0.7152, 0.0722])
    from PIL import Image

    try:
        with Image.open(path) as im:
            rgb = np.asarray(im.convert("RGB"), dtype=np.float64) / 255.0
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: cannot read the albedo map ({exc}); use PNG, JPEG or EXR") from exc
    linear = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)  # sRGB -> linear
    return linear @ np.array([0.2126, 0.7152, 0.0722])


def _rmse(se: np.ndarray) -> float:
    se = se.astype(np.float64)
    return float(math.sqrt(np.mean(se * se))) if len(se) else 0.0


@dataclass
class TileBake:
    """One output image set: a UDIM tile (``udim``) or the whole layout (``udim`` None).

    images, mask, filled, error : as in ``BakeResult``.
    """

    udim: int | None
    images: dict
    mask: np.ndarray
    filled: np.ndarray
    error: np.ndarray
    bake: "_BandedBake" = field(repr=False, default=None)
    adaptive: dict | None = None


def outward_normals(mesh: MeshData, fn: np.ndarray) -> np.ndarray:
    """(m, 3) unit geometric normals ``fn`` turned to the side the vertex normals face: what
    "front" means for ``--ignore-backfaces``."""
    mean_normal = mesh.normals[mesh.faces].sum(axis=1)
    return np.where(np.einsum("ij,ij->i", fn, mean_normal)[:, None] < 0.0, -fn, fn)


class _Occluders:
    """What the rays can hit: the Embree scene(s) and the occlusion rules (``RayScene``).

    With ``self_occlusion="same-part"`` each part gets its own Embree scene and scene bounds,
    and the texels of a part trace only against it (``groups``); otherwise one group.
    """

    def __init__(self, data: MeshData, local: np.ndarray, fn: np.ndarray, frame, settings: BakeSettings):
        from aobake.methods.rays.accumulate import RayScene
        from aobake.trace import Tracer

        s = settings
        front = outward_normals(data, fn)
        self.ground = None
        self.ground_height = None
        if s.ground_plane:
            axis = 1 if s.up == "y" else 2
            used = data.positions[np.unique(data.faces)]
            height = float(used[:, axis].min()) if s.ground_height is None else s.ground_height
            self.ground_height = height
            up = np.zeros(3)
            up[axis] = 1.0
            self.ground = np.array([*up, (height - frame.centre[axis]) * frame.scale])
        spread = math.sin(math.radians(s.spread_angle) / 2.0) if s.spread_angle < 180.0 else 1.0
        self.part_of_face = data.part if s.self_occlusion == "same-part" else np.zeros(len(data.faces), np.int32)
        self.groups: dict[int, tuple] = {}
        for p in np.unique(self.part_of_face):
            faces_p = np.flatnonzero(self.part_of_face == p)
            tracer = Tracer(local, data.faces[faces_p], front[faces_p] if s.ignore_backfaces else None)
            used = local[np.unique(data.faces[faces_p])]
            scene = RayScene(local, data.faces, data.normals, fn, used.min(axis=0), used.max(axis=0),
                             s.max_distance * frame.scale, falloff=s.falloff, cull_backfaces=s.ignore_backfaces,
                             ground=self.ground, spread=spread)
            self.groups[int(p)] = (scene, tracer)


class _Projector:
    """High-to-low: moves each band's low texels onto the high mesh (``project.py``)."""

    def __init__(self, low: MeshData, low_local, high: MeshData, high_local, cage: MeshData | None, frame,
                 settings: BakeSettings):
        s = settings
        used = low.positions[np.unique(low.faces)]
        diagonal = float(np.linalg.norm(used.max(axis=0) - used.min(axis=0)))
        self.front = s.cage_front if s.cage_front is not None else DEFAULT_CAGE_FRACTION * diagonal
        self.rear = s.cage_rear if s.cage_rear is not None else self.front
        self.low, self.low_local, self.high, self.high_local = low, low_local, high, high_local
        self.cage = cage
        self.cage_local = frame.to_local(cage.positions) if cage is not None else None
        self.scale = frame.scale
        self.settings = settings
        self.seconds = 0.0
        self.counts: dict = {}
        self.tracers: dict = {}  # Embree scenes of the projection groups, built once per bake
        self.high_front = None
        if s.ignore_backfaces:
            self.high_front = outward_normals(high, unit_or_zero(face_normals(high_local, high.faces)))

    def apply(self, texels):
        """(texels on the high mesh, linear indices of the texels that missed)."""
        import dataclasses as dc

        from aobake.core.project import project

        t = time.perf_counter()
        low, high, s = self.low, self.high, self.settings
        if texels.positions is None:
            face, bary = texels.face, texels.bary
        else:
            face, bary = texels.positions[1], texels.positions[2]
        proj = project(self.low_local, low.normals, low.faces, face, bary, self.high_local, high.faces,
                       front=self.front * self.scale, rear=self.rear * self.scale, cage_local=self.cage_local,
                       cage_faces=None if self.cage is None else self.cage.faces,
                       cage_name=s.cage or "cage", low_part=low.part, high_part=high.part,
                       low_part_names=low.part_names, high_part_names=high.part_names,
                       match_names=s.match_names, threads=s.thread_count, tracers=self.tracers,
                       high_front=self.high_front)
        self._add_counts(proj.counts)
        if texels.positions is None:
            hit = proj.hit
            out = dc.replace(texels, index=texels.index[hit], face=proj.face[hit], bary=proj.bary[hit],
                             frame_face=texels.face[hit], frame_bary=texels.bary[hit])
        else:
            # A texel keeps the points that hit; it misses when none does.
            start = texels.positions[0]
            owner = np.repeat(np.arange(texels.count), np.diff(start))
            keep = proj.hit
            counts = np.bincount(owner[keep], minlength=texels.count)
            hit = counts > 0
            new_start = np.concatenate([[0], np.cumsum(counts[hit])]).astype(np.int64)
            pf, pb = proj.face[keep], proj.bary[keep]
            out = dc.replace(texels, index=texels.index[hit], face=pf[new_start[:-1]], bary=pb[new_start[:-1]],
                             positions=(new_start, pf, pb), frame_face=texels.face[hit], frame_bary=texels.bary[hit])
        self.seconds += time.perf_counter() - t
        return out, texels.index[~hit]

    def _add_counts(self, counts: dict) -> None:
        for key in ("texels", "hits", "misses"):
            self.counts[key] = self.counts.get(key, 0) + int(counts.get(key, 0))
        groups = self.counts.setdefault("groups", {})
        for g in counts.get("groups", []):
            entry = groups.setdefault(g["name"], {**g, "texels": 0, "misses": 0})
            entry["texels"] += g["texels"]
            entry["misses"] += g["misses"]

    def summary(self, missed_texels: int) -> dict:
        s = self.settings
        return {
            "high": s.high, "high_triangles": int(self.high.face_count), "cage": s.cage,
            "cage_front": self.front, "cage_rear": self.rear, "match_names": s.match_names,
            # Points (several per texel when supersampling) and texels with no point on the high mesh.
            "points": self.counts.get("texels", 0), "points_missed": self.counts.get("misses", 0),
            "texels_missed": missed_texels,
            "groups": list(self.counts.get("groups", {}).values()),
        }


#: Default reach of the high-to-low rays in front of and behind the low surface, as a
#: fraction of the low mesh's bounding-box diagonal.
DEFAULT_CAGE_FRACTION = 0.02


def _fill_from_neighbours(images: dict, baked: np.ndarray, holes: np.ndarray) -> None:
    """Give every ``holes`` texel the values of its nearest ``baked`` texel, in place."""
    from aobake.core.dilate import pad

    keep = ~(baked | holes)
    saved = {name: img[keep].copy() for name, img in images.items()}
    pad(images, baked, None)
    for name, img in images.items():
        img[keep] = saved[name]


#: Texels per band: the image is rasterised and traced in bands of rows this large, so the
#: per-texel working set (about 100 bytes a texel) stays near 0.5 GB at any resolution.
BAND_TEXELS = 1 << 22


class _BandedBake:
    """Rasterise and trace the image band by band into full-size output images."""

    def __init__(self, data, prepared, occluders: _Occluders, settings: BakeSettings, progress, surface=None,
                 projector: _Projector | None = None, face_map: np.ndarray | None = None):
        """face_map : (m',) int64 mesh face of each face ``prepared`` holds (a UDIM tile's
        subset), or None when it holds them all."""
        self.data, self.prepared, self.occluders = data, prepared, occluders
        self.projector = projector
        self.face_map = face_map
        self.surface = surface
        self.settings = settings
        self.progress = progress
        h = w = settings.res
        self.shape = (h, w)
        # Supersampled bands hold that many more points per texel: keep their memory flat.
        rows = max(1, BAND_TEXELS // (w * settings.supersample))
        self.bands = [(r0, min(h, r0 + rows)) for r0 in range(0, h, rows)]
        self.want_bent = "bent" in settings.maps
        self.mask = np.zeros((h, w), bool)
        self.missed = np.zeros((h, w), bool)  # high-to-low texels whose projection missed
        self.error = np.zeros((h, w), np.float32)
        self.images: dict[str, np.ndarray] = {}
        if "ao" in settings.maps:
            self.images["ao"] = np.full((h, w), BACKGROUND_AO, np.float32)
        if self.want_bent:
            self.images["bent"] = np.zeros((h, w, 4 if settings.bent_cone else 3), np.float32)
        if "error" in settings.maps:
            self.images["error"] = self.error  # shares the array; padding fills it too
        # One-bounce light and its standard error (``bounces``).
        self.indirect_error = np.zeros((h, w), np.float32)
        if "indirect" in settings.maps:
            self.images["indirect"] = np.zeros((h, w), np.float32)
        self.rays_traced = 0
        self.rays_known = 0
        self.thread_seconds: dict[str, float] = {}
        self.raster_s = 0.0
        self.overlapped = 0
        self.passes = 2 if settings.adaptive else 1
        self.texel_count = 0

    # -- helpers -------------------------------------------------------------------------
    def _texel_bands(self, pass_index: int):
        from aobake.core.raster import rasterize, rasterize_supersampled

        h = self.shape[0]
        f = self.settings.supersample_factor
        for r0, r1 in self.bands:
            t = time.perf_counter()
            if f > 1:
                texels = rasterize_supersampled(self.data.uv, self.data.faces, self.shape, f, (r0, r1),
                                                prepared_fine=self.prepared)
            else:
                texels = rasterize(self.data.uv, self.data.faces, self.shape, rows=(r0, r1), prepared=self.prepared)
            if self.face_map is not None:
                texels = _map_faces(texels, self.face_map)
            self.raster_s += time.perf_counter() - t
            if self.projector is not None:
                texels, missed = self.projector.apply(texels)
                if pass_index == 0:
                    self.missed.reshape(-1)[missed] = True
            if pass_index == 0:
                self.overlapped += texels.overlapped
                self.texel_count += texels.count
                self.mask.reshape(-1)[texels.index] = True
            report = None
            if self.progress is not None:
                span = r1 - r0
                base = pass_index * h + r0

                def report(done, total, base=base, span=span):
                    self.progress(int(1000 * (base + span * done / max(total, 1))), 1000 * h * self.passes)

            yield texels, report

    def _bake(self, texels, report, **kw):
        """Bake a band's texels, group by group of occluders; results in ``texels`` order."""
        groups = self.occluders.groups
        if len(groups) == 1:
            (scene, tracer), = groups.values()
            return self._bake_group(texels, scene, tracer, report, **kw)
        from aobake.methods.rays.accumulate import TexelBake

        part = self.occluders.part_of_face[texels.face]
        k = texels.count
        want_bent = kw["want_bent"]
        out = TexelBake(np.empty(k, np.float32), np.empty(k, np.float32),
                        np.empty((k, 3), np.float32) if want_bent else None,
                        half_error=np.empty(k) if kw.get("want_half_error") else None)
        samples = kw.pop("samples")
        for p, (scene, tracer) in groups.items():
            sel = np.flatnonzero(part == p)
            if not len(sel):
                continue
            sub = _select(texels, sel)
            n = samples if np.ndim(samples) == 0 else np.asarray(samples)[sel]
            # Progress per group is not meaningful enough to show: report band totals only.
            result = self._bake_group(sub, scene, tracer, None, samples=n, **kw)
            out.ao[sel], out.error[sel] = result.ao, result.error
            if want_bent:
                out.bent[sel] = result.bent
            if out.half_error is not None:
                out.half_error[sel] = result.half_error
        if report is not None:
            report(k, k)
        return out

    def _bake_group(self, texels, scene, tracer, report, **kw):
        from aobake.methods.rays.accumulate import bake_texels

        s = self.settings
        hook = None
        if self.surface is not None:
            surface = self.surface

            # Frames come from the texel's own (low) surface point, also when it bakes a high one.
            fface = texels.face if texels.frame_face is None else texels.frame_face
            fbary = texels.bary if texels.frame_bary is None else texels.frame_bary

            def hook(lo, hi):
                frames = surface.frames(fface[lo:hi], fbary[lo:hi])
                shading = surface.shading_normals(fface[lo:hi], fbary[lo:hi], frames)
                return shading, (lambda bent: surface.bent_output(bent, frames))

        result = bake_texels(texels.index, texels.face, texels.bary, scene, tracer, seed=s.seed,
                             threads=s.thread_count, random_points=s.sampler == "random", chunk_hook=hook,
                             progress=report, positions=texels.positions, **kw)
        self.rays_traced += result.rays_traced
        self.rays_known += result.rays_known
        for key, value in result.timings.items():
            self.thread_seconds[key] = self.thread_seconds.get(key, 0.0) + value
        return result

    def _store(self, texels, result):
        flat = texels.index
        self.error.reshape(-1)[flat] = result.error
        if "ao" in self.images:
            self.images["ao"].reshape(-1)[flat] = result.ao
        if result.indirect is not None and "indirect" in self.images:
            self.images["indirect"].reshape(-1)[flat] = result.indirect
            self.indirect_error.reshape(-1)[flat] = result.indirect_error
        if self.want_bent:
            bent = self.images["bent"].reshape(self.shape[0] * self.shape[1], -1)
            bent[flat, :3] = result.bent  # already in the output space (the chunk hook)
            if self.settings.bent_cone:
                from aobake.core.shading import cone_aperture

                bent[flat, 3] = cone_aperture(result.ao)

    # -- the passes ------------------------------------------------------------------------
    def run(self) -> dict | None:
        s = self.settings
        if not s.adaptive:
            for texels, report in self._texel_bands(0):
                result = self._bake(texels, report, samples=s.samples, replicates=s.replicate_count,
                                    want_bent=self.want_bent)
                self._store(texels, result)
            return None
        return self._run_adaptive()

    def _run_adaptive(self) -> dict:
        """Pilot everywhere, plan from the whole pilot, then the fresh pass (adaptive.py)."""
        from aobake.methods.rays import adaptive as ad

        s = self.settings
        h, w = self.shape
        pilot_rays = ad.PILOT_REPLICATES * ad.PILOT_POINTS
        pilot_ao = np.zeros((h, w), np.float32)
        pilot_se = np.zeros((h, w), np.float32)
        full_var = half_var = 0.0
        for texels, report in self._texel_bands(0):
            pilot = self._bake(texels, report, samples=pilot_rays, replicates=ad.PILOT_REPLICATES,
                               want_bent=False, want_half_error=True, want_indirect=False)
            pilot_ao.reshape(-1)[texels.index] = pilot.ao
            pilot_se.reshape(-1)[texels.index] = pilot.error
            full_var += float(np.sum(pilot.error.astype(np.float64) ** 2))
            half_var += float(np.sum(pilot.half_error ** 2))
        gamma = ad.convergence_exponent_from_sums(full_var, half_var)
        replicates = max(2, s.replicates)
        per_texel = s.target_error is not None
        target = s.target_error if per_texel else s.target_rmse
        variance = ad.pilot_variance_image(pilot_ao, pilot_se, self.mask, conservative=per_texel)
        planner = ad.plan if per_texel else ad.plan_rmse
        fresh_rays = np.zeros((h, w), np.int64)
        fresh_rays[self.mask] = planner(variance[self.mask], target, s.max_samples, replicates, gamma)
        for texels, report in self._texel_bands(1):
            # Replicate numbers after the pilot's: the fresh rays are independent of the plan.
            fresh = self._bake(texels, report, samples=fresh_rays.reshape(-1)[texels.index],
                               replicates=replicates, stream=ad.PILOT_REPLICATES, want_bent=self.want_bent)
            self._store(texels, fresh)
        k = self.texel_count
        se = self.error[self.mask].astype(np.float64)
        achieved = math.sqrt(float(np.mean(se * se))) if k else 0.0
        total_rays = int(fresh_rays.sum()) + pilot_rays * k
        uniform_spp = ad.uniform_equivalent(pilot_se[self.mask], pilot_rays, gamma, achieved)
        uniform_rays = uniform_spp * k
        return {
            "target_error": s.target_error,
            "target_rmse": s.target_rmse,
            "max_samples": s.max_samples,
            "pilot_samples_per_texel": pilot_rays,
            "mean_samples_per_texel": round(total_rays / k, 2) if k else 0.0,
            "texels_at_max_samples": int(np.count_nonzero(fresh_rays[self.mask] + pilot_rays >= s.max_samples)),
            "texels_below_target": int(np.count_nonzero(se <= target)),
            "achieved_rmse": achieved,
            "variance_exponent": round(gamma, 3),
            "uniform_samples_per_texel": round(uniform_spp, 1),
            "rays_saved_vs_uniform": int(round(uniform_rays - total_rays)),
            "ray_ratio_uniform_over_adaptive": round(uniform_rays / total_rays, 3) if total_rays else None,
        }


def _map_faces(texels, face_map: np.ndarray):
    positions = texels.positions
    if positions is not None:
        positions = (positions[0], face_map[positions[1]], positions[2])
    return dataclasses.replace(texels, face=face_map[texels.face], positions=positions)


def _select(texels, sel: np.ndarray):
    """The texels ``sel`` (ascending indices into ``texels``), their surface points with them."""
    positions = None
    if texels.positions is not None:
        start, face, bary = texels.positions
        counts = start[sel + 1] - start[sel]
        points = np.repeat(start[sel] - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts) + np.arange(counts.sum())
        positions = (np.concatenate([[0], np.cumsum(counts)]).astype(np.int64), face[points], bary[points])
    frames = {}
    if texels.frame_face is not None:
        frames = {"frame_face": texels.frame_face[sel], "frame_bary": texels.frame_bary[sel]}
    return dataclasses.replace(texels, index=texels.index[sel], face=texels.face[sel], bary=texels.bary[sel],
                               positions=positions, **frames)


def _as_mesh_data(mesh) -> tuple[MeshData, str]:
    if isinstance(mesh, MeshData):
        return mesh, ".obj"
    if isinstance(mesh, (str, os.PathLike)):
        from aobake.formats.meshes import load_mesh

        return load_mesh(mesh), Path(mesh).suffix.lower()
    from aobake.formats.meshes import mesh_from_trimesh

    return mesh_from_trimesh(mesh), ".obj"


def _check_finite(data: MeshData) -> MeshData:
    """Refuse faces on non-finite vertices; drop (with a warning) unused non-finite ones."""
    bad = ~np.isfinite(data.positions).all(axis=1)
    if not bad.any():
        return data
    bad_faces = np.any(bad[data.faces], axis=1)
    if bad_faces.any():
        n = int(bad.sum())
        raise InputError(f"{data.source or data.name}: {n} {'vertex has' if n == 1 else 'vertices have'} non-finite "
                         f"(NaN/inf) positions, used by {int(bad_faces.sum())} faces; fix or remove them in the source file")
    # Unused: harmless once they can no longer poison bounds or frames.
    positions = data.positions.copy()
    positions[bad] = positions[data.faces[0, 0]]
    warnings = {**data.warnings, "non_finite_unused_vertices": int(bad.sum())}
    return dataclasses.replace(data, positions=positions, warnings=warnings)


def _settings_json(settings: BakeSettings) -> str:
    import json

    return json.dumps(settings.to_dict(), sort_keys=True)


def _report(data: MeshData, settings: BakeSettings, bakes: list, timings: dict,
            warnings: dict, unwrapped: bool) -> dict:
    se = np.concatenate([b.error[b.mask].astype(np.float64) for b in bakes])
    trace_s = timings["trace"]
    rays_traced = sum(b.rays_traced for b in bakes)
    thread_seconds: dict[str, float] = {}
    for b in bakes:
        for key, value in b.thread_seconds.items():
            thread_seconds[key] = thread_seconds.get(key, 0.0) + value
    return {
        "aobake_version": __version__,
        "method": "rays",
        "input": data.source,
        "triangles": int(data.face_count),
        "vertices": int(len(data.positions)),
        "unwrapped": unwrapped,
        "resolution": [settings.res, settings.res],
        "texels_baked": int(sum(b.texel_count for b in bakes)),
        "samples_per_texel": None if settings.adaptive else settings.samples,
        "replicates": settings.replicate_count,
        "sampler": settings.sampler,
        "rays_traced": int(rays_traced),
        "rays_known_without_tracing": int(sum(b.rays_known for b in bakes)),
        "mrays_per_s": round(rays_traced / trace_s / 1e6, 3) if trace_s > 0 else None,
        "threads": settings.thread_count,
        "timings_s": {k: round(v, 4) for k, v in timings.items()},
        "thread_seconds": {k: round(v, 4) for k, v in thread_seconds.items()},
        "error": {
            "ao_mean_standard_error": float(se.mean()) if len(se) else 0.0,
            "ao_p95_standard_error": float(np.percentile(se, 95)) if len(se) else 0.0,
            "ao_estimated_rmse": float(math.sqrt(np.mean(se * se))) if len(se) else 0.0,
        },
        "warnings": warnings,
        "settings": settings.to_dict(),
    }


def summary(report: dict) -> str:
    """A few human lines for stderr."""
    if report.get("method") == "disks":
        from aobake.methods.disks import summary as disk_summary

        return disk_summary(report)
    t = report["timings_s"]
    e = report["error"]
    adaptive = report.get("adaptive")
    if adaptive and "tiles" in adaptive:
        adaptive = adaptive["tiles"][0]  # UDIM: the first tile's plan stands for the others
    if "per_vertex" in report:
        pv = report["per_vertex"]
        spp = (f"{report['vertices']:,} vertices fitted ({pv['fit']}) from {pv['surface_points']:,} surface points, "
               f"{report['samples_per_point']} samples each")
    elif adaptive:
        goal = (f"texel error {adaptive['target_error']:g}" if adaptive["target_error"] is not None
                else f"map RMSE {adaptive['target_rmse']:g}")
        spp = f"adaptive to {goal} ({adaptive['mean_samples_per_texel']:.1f} samples per texel on average)"
    else:
        spp = f"{report['samples_per_texel']} samples"
    where = ("" if "per_vertex" in report else
             f"{report['texels_baked']:,} texels at {report['resolution'][0]}x{report['resolution'][1]}, ")
    if report.get("udim_tiles"):
        where += f"in {len(report['udim_tiles'])} UDIM tiles, "
    lines = [
        f"aobake: {report['input']}: {report['triangles']:,} triangles, {where}{spp}",
        f"  rays traced {report['rays_traced']:,} (+{report['rays_known_without_tracing']:,} known without tracing), "
        f"{report['mrays_per_s']} Mrays/s on {report['threads']} threads",
        "  time " + ", ".join(f"{k} {v:.2f}s" for k, v in t.items()),
        f"  AO error: estimated RMSE {e['ao_estimated_rmse']:.4f}, mean std. error {e['ao_mean_standard_error']:.4f}, "
        f"95th percentile {e['ao_p95_standard_error']:.4f}",
    ]
    if adaptive:
        lines.append(f"  adaptive: {adaptive['texels_below_target']:,} of {report['texels_baked']:,} texels below target, "
                     f"{adaptive['texels_at_max_samples']:,} at --max-samples; a uniform bake of the same RMSE would need "
                     f"~{adaptive['uniform_samples_per_texel']:.0f} samples per texel "
                     f"({adaptive['ray_ratio_uniform_over_adaptive']}x the rays)")
    if report.get("bounce"):
        b = report["bounce"]
        lines.append(f"  one bounce (albedo {b['albedo_map'] or b['albedo']}): indirect estimated RMSE "
                     f"{b['indirect_estimated_rmse']:.4f}, plus the per-vertex AO pre-pass's {b['prepass_ao_rmse']:.4f}"
                     " at the hits")
    if report["warnings"]:
        lines.append("  warnings: " + ", ".join(f"{k} {v}" for k, v in report["warnings"].items()))
    return "\n".join(lines)
