"""The ray-traced bake of the texels: per tile, band by band, one pass (or the adaptive
pilot and its fresh pass), every band's texels traced against the ``Occluders``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from aobake._jit import clock, timed
from aobake.core.bands import (
    ESTIMATES,
    BakeInput,
    Bands,
    TexelValues,
    TileImages,
    kept_tiles,
    layout_warnings,
    tile_progress,
)
from aobake.core.denoise import chart_edge, denoise_images, edge_rays
from aobake.core.project import Projector
from aobake.core.raster import TexelSet
from aobake.core.report import standard_error_summary, texture_report
from aobake.core.result import BakeResult, TileBake
from aobake.core.shading import Surface
from aobake.geometry import face_normals, rms, unit_or_zero
from aobake.maps import MAPS, needs_ao_rays
from aobake.methods.rays import adaptive as ad
from aobake.methods.rays import surface_maps
from aobake.methods.rays import validation as vl
from aobake.methods.rays.accumulate import (
    TexelBake,
    bake_texels,
    calibrated_error,
    net_exponent,
    net_variance_factor,
    replicate_exponent,
)
from aobake.methods.rays.bounce import prepare_bounce
from aobake.methods.rays.occluders import Occluders
from aobake.methods.rays.surface_maps import inside_scene, normal_source, texel_maps
from aobake.settings import BakeSettings, Denoising, OcclusionRules
from aobake.trace import LocalFrame, Tracer


def bake_rays(inp: BakeInput) -> BakeResult:
    """The rays method after the raster stage: build the scene(s), trace every tile, report.

    Each stage adds its own seconds to ``inp.timings`` (``_jit.timed``); those run inside
    another (rasterising and projecting the bands, padding and denoising the tiles) count
    in their own key only.
    """
    settings, timings = inp.settings, inp.timings
    inp.progress("build", 0, 0)
    with timed(timings, "build"):
        scene = _build(inp)
    bounce_info = None
    if settings.bounces:
        with timed(timings, "bounce_prepass"):
            bounce_info = prepare_bounce(inp.high if inp.high is not None else inp.mesh, scene.occluders,
                                         settings.indirect_light, settings.sampling, settings.thread_count)
    surface = None
    if settings.needs_tangents:
        inp.progress("tangents", 0, 0)
        with timed(timings, "tangents"):
            # MikkTSpace works in float32: give it the re-centred, rescaled positions too.
            surface = Surface(inp.mesh, settings.normal_mapping, settings.output, scene.local)

    inp.progress("trace", 0, 0)
    # A denoised map is measured on a validation sample (validation.py); a raw one needs none.
    validate = settings.denoised and "ao" in settings.maps
    with timed(timings, "trace"):
        runs = _trace_tiles(inp, scene, surface, validate)
    if surface_maps.wanted(settings.maps):
        timings.setdefault("surface_maps", 0.0)  # timed inside the trace (RayTile), when any texel had them
    baked, runs = _finish_tiles(inp, runs)
    validation = None
    if validate:
        inp.progress("validate", 0, 0)
        with timed(timings, "validate"):
            # The rays each texel got (an adaptive bake's mean, rays known without tracing counted).
            spent = sum(r.rays_traced + r.rays_known for r in runs)
            validation = validate_tiles(baked, [r.tile_images.picker for r in runs], scene.occluders, surface, settings,
                                        kind="denoised", samples=spent / max(sum(b.texel_count for b in baked), 1),
                                        bake_rays=spent)
    timings["total"] = time.perf_counter() - inp.t_start
    report = _report(inp, scene, runs, baked, validation, surface, bounce_info)
    return BakeResult.of_tiles(baked, report, settings, inp.mesh, unwrapped=inp.unwrapped, source_suffix=inp.suffix,
                               timings=timings)


@dataclass
class _Scene:
    """What the rays are traced against, built once per bake (``_build``).

    frame : the local frame of the low, high and cage meshes.  local : (n, 3) float64 low
    positions in it.  occluders : the occluding scene(s).  projector : high-to-low, or None.
    degenerate_faces : low faces with no normal (zero area).
    """

    frame: LocalFrame
    local: np.ndarray
    occluders: Occluders
    projector: Projector | None
    degenerate_faces: int


def _build(inp: BakeInput) -> _Scene:
    """The local frame, the occluders and (``--high``) the projector."""
    data, high, cage, settings = inp.mesh, inp.high, inp.cage, inp.settings
    # Bounds of the vertices faces use: isolated vertices must not stretch the frame. Low,
    # high and cage meshes share one frame, so they meet in the same float32 coordinates.
    frame = LocalFrame.fit_meshes((data, high, cage))
    local = frame.to_local(data.positions)
    fn = unit_or_zero(face_normals(local, data.faces))
    degenerate_faces = int(np.count_nonzero(~np.any(fn != 0.0, axis=1)))
    projector = None
    if high is None:
        occluders = Occluders(data, local, fn, frame, settings.occlusion)
    else:
        high_local = frame.to_local(high.positions)
        occluders = Occluders(high, high_local, unit_or_zero(face_normals(high_local, high.faces)), frame,
                              settings.occlusion)
        projector = Projector(data, local, high, high_local, cage, frame, settings, inp.timings)
        if not settings.match_names and len(occluders.groups) == 1:
            # The projection's one group is every high face, the occluders' scene's own
            # triangles (and front normals): one Embree scene of a dense high mesh, not two.
            projector.tracers[""] = next(iter(occluders.groups.values()))[1]
    return _Scene(frame, local, occluders, projector, degenerate_faces)


def _trace_tiles(inp: BakeInput, scene: _Scene, surface: Surface | None, validate: bool) -> list[RayTile]:
    """Every tile traced band by band, its errors calibrated on the whole tile; ``validate``
    keeps a validation sample's texels as they are traced."""
    data, settings, projector = inp.mesh, inp.settings, scene.projector
    # An adaptive bake's rays are known only afterwards: pick for the most it may trace,
    # validate_tiles keeps what the rays it did trace pay for.
    spp = settings.max_samples if settings.adaptive else settings.sample_count
    pickers = (vl.pickers(data, inp.tiles, settings.shape, settings.seed, spp) if validate
               else [None] * len(inp.tiles))
    runs: list[RayTile] = []
    for i, tile in enumerate(inp.tiles):
        images = TileImages(settings.shape, settings, pickers[i])
        # A denoised map traces more rays at chart edges (denoise.edge_rays); an adaptive
        # bake places its rays by the measured variance instead.
        bands = Bands(data, tile, settings.sampling, images,
                      transform=projector.apply if projector is not None else None,
                      progress=tile_progress(inp.progress, i, len(inp.tiles)), passes=2 if settings.adaptive else 1,
                      edges=settings.denoised and not settings.adaptive, timings=inp.timings)
        run = RayTile(scene.occluders, settings, surface, images, maps_from=(inp.high, data, scene.frame.scale),
                      timings=inp.timings)
        run.bake(bands)
        # The error estimate's convergence rate is measured on the whole image: each UDIM
        # tile's errors are those of a bake of that tile alone.
        run.calibration = calibrate(images, settings.estimator)
        images.set_error({prefix: run.calibration[prefix + "factor"] for prefix in ESTIMATES})
        runs.append(run)
    return runs


def _finish_tiles(inp: BakeInput, runs: list[RayTile]) -> tuple[list[TileBake], list[RayTile]]:
    """Each tile denoised (``denoise``) and padded (``pad``); the tiles kept (``kept_tiles``)
    and their runs."""
    baked: list[TileBake] = []
    for tile, run in zip(inp.tiles, runs):
        if inp.settings.denoised:
            inp.progress("denoise", 0, 0)
            with timed(inp.timings, "denoise"):
                run.denoised = denoise_tile(run.tile_images, inp.mesh, tile, inp.settings)
        baked.append(run.tile_images.finish(tile.udim, inp.timings, run.adaptive_summary()))
    kept = kept_tiles(baked)
    return kept, [r for b, r in zip(baked, runs) if any(b is k for k in kept)]


def _report(inp: BakeInput, scene: _Scene, runs: list[RayTile], baked: list[TileBake], validation: dict | None,
            surface: Surface | None, bounce_info: dict | None) -> dict:
    """The rays method's report (``texture_report``'s header and footer around its own)."""
    data, settings, timings, projector, occluders = inp.mesh, inp.settings, inp.timings, scene.projector, \
        scene.occluders
    missed = sum(int(b.missed_count) for b in runs)
    warnings = layout_warnings(data, inp.tile_warnings, inp.tiles, sum(r.overlapped for r in runs),
                               ("degenerate_faces", scene.degenerate_faces), ("projection_misses", missed),
                               ("projection_ambiguous", projector.ambiguous_texels if projector is not None else 0))
    rays_traced = sum(r.rays_traced for r in runs)
    thread_seconds: dict[str, float] = {}
    for r in runs:
        for key, value in r.thread_seconds.items():
            thread_seconds[key] = thread_seconds.get(key, 0.0) + value
    se = np.concatenate([b.error[b.mask] for b in baked])
    error = standard_error_summary(se) if needs_ao_rays(settings.maps) else {"not_traced": AO_NOT_TRACED}
    if validation is not None:
        error = validation.pop("error")
        error["before_denoising"] = standard_error_summary(se)
    trace_s = timings["trace"]
    report = texture_report(inp, "rays", baked, {
        "samples_per_texel": None if settings.adaptive else settings.sample_count,
        "estimator": settings.estimator,
        "replicates": settings.replicate_count if settings.estimator == "replicates" else None,
        "sampler": settings.sampler,
        **occluders.tracer_report,
        "rays_traced": int(rays_traced),
        "rays_known_without_tracing": int(sum(r.rays_known for r in runs)),
        "mrays_per_s": round(rays_traced / trace_s / 1e6, 3) if trace_s > 0 else None,
    }, error=error, warnings=warnings, thread_seconds=thread_seconds)
    if settings.denoised:
        report["denoise"] = denoise_summary([r.denoised for r in runs if r.denoised is not None], settings.denoising,
                                            settings.maps)
        plans = [r.edge_rays for r in runs if r.edge_rays is not None]
        if plans:
            report["denoise"]["rays_per_texel"] = plans[0] if len(plans) == 1 else {"tiles": plans}
        if validation is not None:
            report["validation"] = {**validation,
                                    "share_of_bake_rays": round(validation["rays_traced"] / max(rays_traced, 1), 4)}
    # The rate gamma of var ~ n^-gamma the error estimate was scaled with, per image.
    if inp.tiles[0].udim is not None:
        report["udim_tiles"] = [{"udim": b.udim, "texels": int(b.texel_count),
                                 "ao_estimated_rmse": rms(b.error[b.mask]),
                                 "variance_exponent": round(r.calibration["gamma"], 3)} for b, r in zip(baked, runs)]
    else:
        report["variance_exponent"] = round(runs[0].calibration["gamma"], 3)
    if occluders.ground is not None:
        report["ground_height"] = occluders.ground_height
    if projector is not None:
        report["projection"] = projector.summary(missed)
    report.update(surface_map_report(baked, runs, settings, surface))
    if bounce_info is not None:
        ind = np.concatenate([b.indirect_error[b.mask] for b in baked if b.indirect_error is not None])
        report["bounce"] = {**bounce_info, "indirect_estimated_rmse": rms(ind)}
    adaptive = [b.adaptive for b in baked if b.adaptive is not None]
    if adaptive:
        report["adaptive"] = adaptive[0] if len(adaptive) == 1 else {"tiles": adaptive}
    return report


def surface_map_report(baked: list[TileBake], runs: list["RayTile"], settings: BakeSettings, surface) -> dict:
    """The report's entries of the normal, height and thickness maps asked for."""
    out = {}
    maps = settings.maps
    if "normal" in maps or "object-normal" in maps:
        out["normal_maps"] = {"source": normal_source(settings.high_to_low, settings.normal_mapping),
                              "convention": settings.output_convention,
                              "tangents": surface.source if surface is not None else None}
    if "height" in maps:
        values = np.concatenate([b.images["height"][b.mask] for b in baked]).astype(np.float64)
        lo, hi = (float(values.min()), float(values.max())) if len(values) else (0.0, 0.0)
        out["height_map"] = {"range": [lo, hi], "units": "scene",
                         "encoding": "EXR: the distance itself; 8/16-bit: (height - lo) / (hi - lo) with "
                                     "[lo, hi] = range (0.5 where the range is empty)"}
    if "thickness" in maps:
        se = np.concatenate([b.thickness_error[b.mask] for b in baked if b.thickness_error is not None])
        out["thickness_map"] = {"distance": settings.thickness_distance, "samples_per_texel": settings.sample_count,
                            "seconds": round(sum(r.thickness_s for r in runs), 4),
                            "estimated_rmse": rms(se),
                            "variance_exponent": round(runs[0].calibration["thickness_gamma"], 3)}
    return out


#: The report's AO error when no map asked for needs the AO's rays.
AO_NOT_TRACED = "no AO ray was traced: none of the maps asked for comes from them"


#: Why a denoised bake writes no per-texel error map.
ERROR_MAP_NOTE = ("not written: the filter trades noise for bias, so a denoised texel's error is not known texel by "
                  "texel; the validation sample measures the map's RMSE and bias (report 'error')")


def denoise_tile(images: TileImages, mesh, tile, settings: BakeSettings) -> dict:
    """Filter one tile's noisy maps in place (``core/denoise.py``); the maps only a raw bake
    writes (``MapSpec.raw_only``: the error map) are dropped."""
    if images.surface is None:  # kept only where settings.denoised
        raise ValueError("denoise_tile: the tile's TileImages kept no surface record (not a denoised bake)")
    figures = denoise_images(images.images, images.mask, images.surface, mesh, tile.offset, settings=settings,
                             error=images.error)
    for name in [k for k in images.images if MAPS[k].raw_only]:
        images.images.pop(name)
    return figures


def denoise_summary(figures: list[dict], denoising: Denoising, maps: tuple[str, ...]) -> dict:
    """The report's ``denoise``: the filter and the tiles' figures (``denoise_tile``) summed;
    a note on the error map where ``maps`` (those asked for) hold it."""
    out: dict[str, Any]
    if denoising.filter == "oidn":
        from aobake.core.denoise import oidn_version

        out = {"filter": "Open Image Denoise RTLightmap (quality high)", "oidn": oidn_version()}
    else:
        from aobake.core import atrous

        out = {"filter": atrous.DESCRIPTION, "guide_seconds": round(sum(f["guide_seconds"] for f in figures), 4),
               "filter_seconds": round(sum(f["filter_seconds"] for f in figures), 4)}
    out.update({"maps": figures[0]["maps"] if figures else [],
                "gutter_texels_across_seams": sum(f["gutter_texels_across_seams"] for f in figures),
                "gutter_texels_padded": sum(f["gutter_texels_padded"] for f in figures)})
    if "error" in maps:
        out["error_map"] = ERROR_MAP_NOTE
    return out


def validate_tiles(baked: list[TileBake], pickers: list, occluders: Occluders, surface, settings: BakeSettings, *,
                   kind: str, samples: float, bake_rays: int) -> dict:
    """Trace the validation texels each tile's ``validation.Picker`` kept and measure the AO
    map on them; ``kind`` names what the map is for the report. ``samples`` (the bake's rays
    per texel) sets how many texels are kept, ``bake_rays`` caps the validation rays
    (``validation.next_batch``)."""
    t = clock()
    vsettings = dataclasses.replace(settings, seed=vl.validation_seed(settings.seed))
    tracer = RayTile(occluders, vsettings, surface, None)
    expected = sum(b.texel_count for b in baked)
    keep = vl.target_texels(expected, samples)
    sets, values, edge = [], [], []
    for b, picker in zip(baked, pickers):
        on_edge = chart_edge(b.mask).reshape(-1)
        share = max(1, round(keep * b.texel_count / max(expected, 1)))
        kept = vl.trimmed(picker.sets, share, vsettings.seed)
        if not kept:
            continue
        # One set per tile: its rays then fill chunks for every thread (each band's few
        # texels made one chunk each, traced on one thread: 3.9 against 7.4 Mrays/s).
        texels = TexelSet.joined(kept)
        sets.append(texels)
        values.append(b.images["ao"].reshape(-1)[texels.index])
        edge.append(on_edge[texels.index])

    def cat(xs, dt):
        return np.concatenate(xs) if xs else np.zeros(0, dt)

    def trace(rays: int, stream: int) -> tuple[np.ndarray, np.ndarray]:
        # Independent replicates of REPLICATE_RAYS rays: their spread is an unbiased variance
        # of the mean, which the MSE subtracts (a net's rescaled spread is not, texel by texel).
        parts = [tracer._bake(texels, None, samples=rays, want_bent=False, want_indirect=False,
                              estimator="replicates", replicates=rays // vl.REPLICATE_RAYS, stream=stream)
                 for texels in sets]
        return cat([p.ao for p in parts], np.float32).astype(np.float64), cat([p.spread for p in parts], float)

    map_values = cat(values, np.float32).astype(np.float64)
    rays = vl.MIN_SAMPLES
    ao, var = trace(rays, 0)
    while vl.next_batch(map_values - ao, var, rays, tracer.rays_traced, bake_rays):
        # One more batch as large as all so far, on sequences numbered after theirs.
        more_ao, more_var = trace(rays, rays // vl.REPLICATE_RAYS)
        ao, var, rays = (ao + more_ao) / 2, (var + more_var) / 4, 2 * rays
    error = vl.error_report(map_values, ao, np.sqrt(var), cat(edge, bool), kind=kind)
    return {"error": error, "texels": len(ao), "samples_per_texel": rays,
            "rays_traced": int(tracer.rays_traced), "seed": vsettings.seed,
            "seconds": round(clock() - t, 4)}


def calibrate(images: TileImages, estimator: str) -> dict:
    """The factor that turns each texel's spread into its variance, for the AO and the
    indirect light, from the rate measured on the whole image (``accumulate``)."""
    out = {}
    for key in ESTIMATES:
        s, c = images.spread_sum(key + "spread"), images.spread_sum(key + "coarse")
        if estimator == "net":
            gamma = net_exponent(s, c)
            out[key + "factor"], out[key + "gamma"] = net_variance_factor(gamma), gamma
        else:
            out[key + "factor"], out[key + "gamma"] = 1.0, replicate_exponent(s, c)
    return out


def _spread_pair(prefix: str, spread: np.ndarray | None, coarse: np.ndarray | None) -> dict[str, np.ndarray]:
    """One estimate's two entries of ``TexelValues.spreads``; the ray kernels fill both
    (``TexelBake``'s None is for results that carry no spread)."""
    if spread is None or coarse is None:
        raise ValueError(f"the rays gave no {prefix}spread")
    return {prefix + "spread": spread, prefix + "coarse": coarse}


class RayTile:
    """Trace one tile's texels, band by band, into its ``TileImages``; counts rays.

    maps_from : (high mesh or None, low mesh, the local frame's scale) for the maps that come
    from the surface and the projection (``surface_maps``), or None (the validation sample's).
    timings : the bake's stage times, where the surface maps' seconds go (``_jit.timed``: out
    of the trace's, inside which they run), or None.
    """

    def __init__(self, occluders: Occluders, settings: BakeSettings, surface: Surface | None,
                 images: TileImages | None, maps_from: tuple | None = None, timings: dict[str, float] | None = None):
        self.occluders, self.settings, self.surface, self.images = occluders, settings, surface, images
        self.maps_from = maps_from
        # A bake without surface maps keeps no stage for them (a throwaway dict: the trace
        # still counts the call, which returns at once).
        self._maps_timings: dict[str, float] = (timings if timings is not None and surface_maps.wanted(settings.maps)
                                                else {})
        #: Seconds of the thickness rays (traced: inside the trace's time; the thickness map's report).
        self.thickness_s = 0.0
        self.want_bent = "bent" in settings.maps
        #: The thickness rays' groups (``surface_maps.inside_scene`` of each), when asked for.
        self.inside = None
        if maps_from is not None and "thickness" in settings.maps:
            distance = float(settings.thickness_distance)  # scene units (BakeSettings.with_model_distances)
            self.inside = {p: (inside_scene(scene, distance, maps_from[2]),
                               _unculled(occluders, p, tracer, settings.occlusion))
                           for p, (scene, tracer) in occluders.groups.items()}
        self.rays_traced = 0
        self.rays_known = 0
        self.thread_seconds: dict[str, float] = {}
        self.overlapped = 0
        self.missed_count = 0
        self._plan: dict | None = None
        self.calibration: dict = {}
        self.denoised: dict | None = None
        #: Rays per texel inside the charts and at their edges, when they differ (denoising).
        self.edge_rays: dict | None = None

    @property
    def tile_images(self) -> TileImages:
        """``images``: every pass but the validation sample's (which calls ``_bake`` alone) has them."""
        if self.images is None:
            raise ValueError("RayTile: the validation sample's tracer keeps no images to bake into")
        return self.images

    def bake(self, bands: Bands) -> None:
        """Run the pass(es): the spreads go into ``images``, the errors follow once the whole
        map is baked (``calibrate``)."""
        s, images = self.settings, self.tile_images
        if not needs_ao_rays(s.maps):
            # No map asked for comes from the AO's rays (normal, height, thickness only).
            for texels, report in bands(0):
                images.store(texels, self._values(texels, None))
                if report is not None:
                    report(texels.count, texels.count)
        elif not s.adaptive:
            interior = edge = s.sample_count
            if bands.edges:
                edge_texels, texels_in_all = bands.edge_share()
                interior, edge = edge_rays(s.sample_count, edge_texels, texels_in_all, s.denoiser)
                self.edge_rays = {"interior": interior, "chart_edge": edge, "chart_edge_texels": edge_texels}
            for texels, report in bands(0):
                samples = np.where(bands.on_edge(texels), edge, interior) if bands.edges else s.sample_count
                result = self._bake(texels, report, samples=samples, want_bent=self.want_bent)
                images.store(texels, self._values(texels, result))
        else:
            self._bake_adaptive(bands)
        self.overlapped = images.overlapped
        self.missed_count = int(images.missed.sum())

    def _values(self, texels: TexelSet, result: TexelBake | None) -> TexelValues:
        """The band's values of every map asked for: the AO rays' (``result``, None when no
        map needs them; bent normals already in the output space: the chunk hook rewrote
        them), the surface's and the thickness rays'."""
        maps: dict[str, np.ndarray] = {}
        spreads: dict[str, np.ndarray] = {}
        if result is not None:
            maps["ao"] = result.ao
            spreads = _spread_pair("", result.spread, result.coarse)
        if result is not None and result.bent is not None:
            maps["bent"] = result.bent
        if result is not None and result.indirect is not None:
            maps["indirect"] = result.indirect
            spreads.update(_spread_pair("indirect_", result.indirect_spread, result.indirect_coarse))
        if self.maps_from is not None:
            with timed(self._maps_timings, "surface_maps"):
                high, low, _ = self.maps_from
                maps.update(texel_maps(texels, self.settings.maps, self.settings.output, self.surface, high, low))
        if self.inside is not None:
            t = clock()
            inner = self._bake(texels, None, samples=self.settings.sample_count, want_bent=False, want_indirect=False,
                               groups=self.inside, shade=False)
            self.thickness_s += clock() - t
            maps["thickness"] = inner.ao
            spreads.update(_spread_pair("thickness_", inner.spread, inner.coarse))
        return TexelValues(maps, spreads)

    def _bake(self, texels: TexelSet, report, groups=None, **kw) -> TexelBake:
        """Bake a band's texels, group by group of occluders (``groups``, default the
        occluders'); results in ``texels`` order."""
        s = self.settings
        kw = {"estimator": s.estimator, "replicates": s.replicate_count, **kw}
        groups = self.occluders.groups if groups is None else groups
        if len(groups) == 1:
            (scene, tracer), = groups.values()
            return self._bake_group(texels, scene, tracer, report, **kw)
        part = self.occluders.part_of_face[texels.face]
        k = texels.count
        parts: list[tuple[np.ndarray, TexelBake]] = []
        samples = kw.pop("samples")
        for p, (scene, tracer) in groups.items():
            sel = np.flatnonzero(part == p)
            if not len(sel):
                continue
            sub = texels.subset(sel)
            n = samples if np.ndim(samples) == 0 else np.asarray(samples)[sel]
            # Progress per group is not meaningful enough to show: report band totals only.
            parts.append((sel, self._bake_group(sub, scene, tracer, None, samples=n, **kw)))
        if report is not None:
            report(k, k)
        return _merged(parts, k)

    def _bake_group(self, texels: TexelSet, scene, tracer, report, shade: bool = True, **kw) -> TexelBake:
        """shade : spread the rays around the shading normals and write the bent normals in
        the output space (the chunk hook); off for the thickness rays."""
        s = self.settings
        hook = None
        if self.surface is not None and shade:
            surface = self.surface

            # Frames come from the texel's own (low) surface point, also when it bakes a high one.
            fface = texels.face if texels.frame_face is None else texels.frame_face
            fbary = texels.bary if texels.frame_bary is None else texels.frame_bary

            def hook(lo, hi):
                # Without a normal map the frames only serve the few texels whose tangent
                # is degenerate: bent_output builds them for those alone.
                frames = surface.frames(fface[lo:hi], fbary[lo:hi]) if surface.tilts else None
                shading = surface.shading_normals(fface[lo:hi], fbary[lo:hi], frames)
                return shading, (lambda bent: surface.bent_output(bent, frames, fface[lo:hi], fbary[lo:hi]))

        result = bake_texels(texels.index, texels.face, texels.bary, scene, tracer, seed=s.seed,
                             threads=s.thread_count, random_points=s.sampler == "random", chunk_hook=hook,
                             progress=report, positions=texels.positions, **kw)
        self.rays_traced += result.rays_traced
        self.rays_known += result.rays_known
        for key, value in result.timings.items():
            self.thread_seconds[key] = self.thread_seconds.get(key, 0.0) + value
        return result

    def _bake_adaptive(self, bands: Bands) -> None:
        """Pilot everywhere, plan from the whole pilot, then the fresh pass (adaptive.py)."""
        s, images = self.settings, self.tile_images
        h, w = images.shape
        net = s.estimator == "net"
        pilot_rays = ad.PILOT_REPLICATES * ad.PILOT_POINTS
        pilot_ao = np.zeros((h, w), np.float32)
        pilot_spread = np.zeros((h, w))
        pilot_coarse = np.zeros((h, w))
        for texels, report in bands(0):
            pilot = self._bake(texels, report, samples=pilot_rays, replicates=ad.PILOT_REPLICATES,
                               want_bent=False, want_indirect=False)
            pilot_ao.reshape(-1)[texels.index] = pilot.ao
            pilot_spread.reshape(-1)[texels.index] = pilot.spread
            pilot_coarse.reshape(-1)[texels.index] = pilot.coarse
        mask = images.mask
        se, gamma = calibrated_error(pilot_spread[mask], pilot_coarse[mask], s.estimator)
        pilot_se = np.zeros((h, w), np.float32)
        pilot_se[mask] = se
        # A net of R blocks of M points has the variance the plan gives R replicates of M.
        replicates = ad.PILOT_REPLICATES if net else max(2, s.replicates)
        per_texel = s.target_error is not None
        target = s.target_error if per_texel else s.target_rmse
        if target is None:  # s.adaptive: BakeSettings sets one of the two
            raise ValueError("an adaptive bake without a target error or target RMSE")
        variance = ad.pilot_variance_image(pilot_ao, pilot_se, mask, conservative=per_texel)
        planner = ad.plan if per_texel else ad.plan_rmse
        fresh_rays = np.zeros((h, w), np.int64)
        fresh_rays[mask] = planner(variance[mask], target, s.max_samples, replicates, gamma)
        for texels, report in bands(1):
            # Sequences numbered after the pilot's: the fresh rays are independent of the plan.
            fresh = self._bake(texels, report, samples=fresh_rays.reshape(-1)[texels.index], replicates=replicates,
                               stream=1 if net else ad.PILOT_REPLICATES, want_bent=self.want_bent)
            images.store(texels, self._values(texels, fresh))
        self._plan = {"fresh_rays": fresh_rays, "pilot_se": pilot_se, "gamma": gamma, "pilot_rays": pilot_rays,
                      "target": target}

    def adaptive_summary(self) -> dict | None:
        """The adaptive plan's figures, once the errors are set (None without a target)."""
        if self._plan is None:
            return None
        s, images, p = self.settings, self.tile_images, self._plan
        mask = images.mask
        k = images.texel_count
        se = images.error[mask].astype(np.float64)
        achieved = math.sqrt(float(np.mean(se * se))) if k else 0.0
        pilot_rays = p["pilot_rays"]
        total_rays = int(p["fresh_rays"].sum()) + pilot_rays * k
        uniform_spp = ad.uniform_equivalent(p["pilot_se"][mask], pilot_rays, p["gamma"], achieved)
        uniform_rays = uniform_spp * k
        return {
            "target_error": s.target_error,
            "target_rmse": s.target_rmse,
            "max_samples": s.max_samples,
            "pilot_samples_per_texel": pilot_rays,
            "mean_samples_per_texel": round(total_rays / k, 2) if k else 0.0,
            "texels_at_max_samples": int(np.count_nonzero(p["fresh_rays"][mask] + pilot_rays >= s.max_samples)),
            "texels_below_target": int(np.count_nonzero(se <= p["target"])),
            "achieved_rmse": achieved,
            "variance_exponent": round(p["gamma"], 3),
            "uniform_samples_per_texel": round(uniform_spp, 1),
            "rays_saved_vs_uniform": int(round(uniform_rays - total_rays)),
            "ray_ratio_uniform_over_adaptive": round(uniform_rays / total_rays, 3) if total_rays else None,
        }


def _unculled(occluders: Occluders, part: int, tracer: Tracer, rules: OcclusionRules) -> Tracer:
    """A tracer of group ``part`` that counts every hit: the group's own, unless it culls
    back faces (``rules.ignore_backfaces``), which every hit from inside would be."""
    if not rules.ignore_backfaces:
        return tracer
    scene = occluders.groups[part][0]
    return Tracer(scene.positions, scene.faces[np.flatnonzero(occluders.part_of_face == part)], None)


def _merged(parts: list[tuple[np.ndarray, TexelBake]], k: int) -> TexelBake:
    """One ``TexelBake`` of k texels from the groups' (texel indices, result) parts: every
    per-texel array of the results, put back in texel order; the counts summed."""
    # No texels (no group holds one): empty arrays, the spreads included (``_spread_pair``).
    first = parts[0][1] if parts else TexelBake(np.zeros(0, np.float32), np.zeros(0, np.float32), None,
                                                np.zeros(0), np.zeros(0))
    out: dict[str, Any] = {}
    for f in dataclasses.fields(TexelBake):
        v = getattr(first, f.name)
        if isinstance(v, np.ndarray):
            merged = np.empty((k, *v.shape[1:]), v.dtype)
            for sel, result in parts:
                merged[sel] = getattr(result, f.name)
            out[f.name] = merged
        elif isinstance(v, dict):
            out[f.name] = {key: sum(r.timings.get(key, 0.0) for _, r in parts) for key in v}
        elif v is None:
            out[f.name] = None
        else:
            out[f.name] = sum(getattr(r, f.name) for _, r in parts)
    return TexelBake(**out)
