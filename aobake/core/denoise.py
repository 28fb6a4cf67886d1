"""Texture-space denoising: Open Image Denoise's lightmap filter, made aware of UV seams.

A filter that works on the image blends each chart's edge texels with what lies beside them
in the texture: the gutter, which ordinary padding fills with copies of the edge itself, so
the edge's noise looks like structure and survives (on spot at 512², 16 rays, the chart-edge
texels kept 3x the interior's error). Before filtering, each gutter texel within
``SEAM_RINGS`` of a chart is given the value of the surface that lies across the seam: its
texel position, carried off the chart along the face it pads from, lands on a point in 3-D
near the edge's neighbour on the other side; the nearest baked texel to that point supplies
the value (docs/accuracy.md, "Denoising"). Only baked texels are written back; the gutter is
padded afterwards from the filtered values, as in any bake.

``pyoidn`` (the optional ``denoise`` extra) is imported here and nowhere else.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aobake._jit import clock
from aobake.core import atrous
from aobake.core.atrous import SurfaceGuide, filter_tile, gutter_rings, texel_geometry
from aobake.core.dilate import pad
from aobake.errors import SettingsError
from aobake.geometry import MeshData
from aobake.maps import MAPS
from aobake.settings import BakeSettings

#: Gutter rings given the value across the seam; beyond them the gutter keeps nearest-texel
#: padding. On spot (512², 16 rays) 4, 8 and 16 rings gave the same edge error (0.0130 to
#: 0.0133); 8 leaves room for filters wider than the gutters meshes usually have.
SEAM_RINGS = 8

#: A carried-off point whose nearest baked texel is farther than this many of its own step
#: lengths (plus one texel) found no surface across the seam (an open boundary, a corner the
#: extension overshoots): it keeps nearest-texel padding.
SEAM_SLACK = 2.0

INSTALL_HINT = "pip install 'aobake[denoise]'"

#: Texels within this many texels (chessboard) of a texel outside the chart are chart-edge:
#: the filter, which sees the gutter beside them, removes the least of their noise.
EDGE_TEXELS = 2

#: A denoised bake gives each chart-edge texel this many times ``samples`` (an interior texel
#: keeps ``samples``). The filter cuts the interior's error 6x but the edge's only 3x, and a
#: gutter filled with the noise-free truth still left edges at 1.9x the interior's error: what
#: is left comes from the filter near a boundary, and shrinks with the edge's own noise. On
#: spot (512², 16 rays, seeds 3-5; docs/accuracy.md, "More rays at chart edges") edges went
#: from 2.08x to 1.48x the interior's error, and the map's RMSE from 0.0074 to 0.0067 with
#: 20% more rays, where 19 rays at every texel give 0.0071 and 2.06x. Taking the edge's rays
#: from the interior instead (13 inside, 40 at the edges; at 421ea3e) gave 1.43x but 0.0076:
#: the interior lost more than the edges gained.
EDGE_RAYS = 3

#: The built-in filter's chart-edge texels get this many times ``samples`` instead: its
#: edges keep a narrower noise scale (``atrous.SIGMA_EDGE``), and more rays pay for the noise
#: that leaves. 16 rays, FAST_EDGE_RAYS 1 to 4 (bench_filter_tuning): spot (1024²) edges
#: 0.0143, 0.0084, 0.0072, 0.0067 against an interior of 0.0046 (1.46x at 4), the map
#: 0.0056, 0.0049, 0.0048, 0.0047; bob (512²) edges 0.0161, 0.0080, 0.0063, 0.0052 against
#: 0.0043. The DamagedHelmet's edges, 29% of its texels, are held at EDGE_EXTRA from 2 on.
FAST_EDGE_RAYS = 4

#: The built-in filter's chart-edge texels skip its last (widest) pass: much of their error is
#: the blur of what changes along a seam, and the edge's extra rays make up the noise a
#: narrower kernel leaves. Spot at 1024², 16 rays: edges 0.0094 -> 0.0067, the map 0.0050 ->
#: 0.0047 (benchmarks/bench_filter_tuning.py).
EDGE_PASSES = 1

#: ... but the edges add at most this share to the map's rays: where edge texels are a large
#: share (small images, many small charts) they get fewer than EDGE_RAYS times. Spot at 128²
#: (35% edge texels): 16 inside and 28 at the edges, RMSE 0.0140 against 0.0151 for 20 rays
#: everywhere.
EDGE_EXTRA = 0.25


def edge_distance(mask: np.ndarray) -> np.ndarray:
    """(H, W) int32: each texel's chessboard distance in texels to the nearest texel of the
    image that is not baked (0 there); H + W everywhere when every texel is baked."""
    from scipy import ndimage

    if mask.all():
        return np.full(mask.shape, sum(mask.shape), np.int32)
    return ndimage.distance_transform_cdt(mask, metric="chessboard").astype(np.int32, copy=False)


def chart_edge(mask: np.ndarray, distance: np.ndarray | None = None) -> np.ndarray:
    """(H, W) bool: baked texels within ``EDGE_TEXELS`` of a texel that is not baked (or of
    the image's border). distance : ``edge_distance(mask)`` where the caller has it.

    One distance transform, where an erosion by a (2 EDGE_TEXELS + 1)² square took twice as
    long and the guide's own search of the same distances (``pad``) three times."""
    e = EDGE_TEXELS
    near = (edge_distance(mask) if distance is None else distance) <= e
    near[:e] = near[near.shape[0] - e:] = True
    near[:, :e] = near[:, near.shape[1] - e:] = True
    return mask & near


def edge_rays(samples: int, edge_texels: int, texels: int, denoiser: str) -> tuple[int, int]:
    """(interior, chart-edge) rays per texel: ``samples`` inside, ``EDGE_RAYS`` (the built-in
    filter: ``FAST_EDGE_RAYS``) times as many at the edges, fewer where that would add more
    than ``EDGE_EXTRA`` to the map's rays."""
    factor = FAST_EDGE_RAYS if denoiser == "fast" else EDGE_RAYS
    share = edge_texels / max(texels, 1)
    extra = factor - 1.0 if share == 0 else min(factor - 1.0, EDGE_EXTRA / share)
    return samples, round(samples * (1.0 + extra))


def require() -> None:
    """Raise a one-line ``SettingsError`` naming the extra when pyoidn is not installed."""
    try:
        import pyoidn  # noqa: F401
    except ImportError as e:
        raise SettingsError(f"--denoise needs Open Image Denoise (pyoidn), which is not installed: {INSTALL_HINT}"
                            ) from e


def oidn_version() -> str:
    """The installed pyoidn's version (its OIDN library shares the major.minor)."""
    from importlib.metadata import version

    return version("pyoidn")


@dataclass
class SurfaceRecord:
    """Where each baked texel of a tile lies on the (low) mesh, for the seam fill.

    face : (H, W) int32 mesh face, -1 where nothing was baked.  bary : (H, W, 3) float32.
    """

    face: np.ndarray
    bary: np.ndarray

    @classmethod
    def empty(cls, shape: tuple[int, int]) -> "SurfaceRecord":
        h, w = shape
        return cls(np.full((h, w), -1, np.int32), np.zeros((h, w, 3), np.float32))

    def store(self, index: np.ndarray, face: np.ndarray, bary: np.ndarray) -> None:
        self.face.reshape(-1)[index] = face
        self.bary.reshape(-1, 3)[index] = bary


def denoise_images(images: dict, mask: np.ndarray, surface: SurfaceRecord, mesh: MeshData, uv_offset: np.ndarray,
                   *, settings: BakeSettings, error: np.ndarray | None = None) -> dict:
    """Filter the noisy maps of one tile in place, on the baked texels ``mask`` (H, W) bool,
    with the filter ``BakeSettings.denoiser`` names.

    images : the tile's maps, float32; those whose declaration says ``denoise``
        (``aobake/maps.py``) are filtered: scalars clipped to [0, ``upper``], vectors made unit
        again (a bent cone's aperture then follows from the filtered AO).
    mesh : the low mesh whose UVs made the tile; uv_offset : (2,) the tile's UV offset.
    error : (H, W) float32 the AO's per-texel standard error (the built-in filter's guide).
    Returns figures for the report.
    """
    if settings.denoiser == "fast":
        return _fast(images, mask, surface, mesh, uv_offset, settings, error)
    return _oidn(images, mask, surface, mesh, uv_offset, settings)


def _fast(images, mask, surface, mesh, uv_offset, settings, error) -> dict:
    """The built-in filter (``core/atrous.py``): every noisy map in one run, weighted by the
    AO's noise and the surface's geometry."""
    t = clock()
    guide = surface_guide(mask, surface, mesh, uv_offset, threads=settings.thread_count)
    guide_s = clock() - t
    baked = guide.baked
    noisy = [name for name in images if MAPS[name].denoise]
    if "ao" not in noisy or error is None:
        raise ValueError("the built-in filter is guided by the AO map and its standard error")
    ao = images["ao"].reshape(-1)[baked].astype(np.float32)
    variance = np.square(error.reshape(-1)[baked].astype(np.float32))
    scalars = [n for n in noisy if n != "ao" and not MAPS[n].vector]
    vectors = [n for n in noisy if MAPS[n].vector]
    if len(scalars) > 1 or len(vectors) > 1:
        raise ValueError(f"the built-in filter takes the AO, one more scalar and one vector map, not {noisy}")
    scalar = images[scalars[0]].reshape(-1)[baked].astype(np.float32) if scalars else None
    vector = None
    if vectors:
        img = images[vectors[0]]
        vector = np.ascontiguousarray(img.reshape(-1, img.shape[-1])[baked, :3], np.float32)
    passes = atrous.PASSES
    edge = chart_edge(mask, guide.edge_distance).reshape(-1)[baked]
    last_pass = np.where(edge, np.int8(passes - EDGE_PASSES), np.int8(passes))
    filter_s = filter_tile(guide, ao, variance, scalar=scalar, vector=vector,
                           vector_on_chart=bool(vectors) and MAPS[vectors[0]].space_of(settings) == "tangent",
                           samples=settings.sample_count, threads=settings.thread_count, last_pass=last_pass)
    images["ao"].reshape(-1)[baked] = np.clip(ao, 0.0, MAPS["ao"].upper)
    if scalars:
        spec = MAPS[scalars[0]]
        images[scalars[0]].reshape(-1)[baked] = np.clip(scalar, 0.0, spec.upper if spec.upper is not None else np.inf)
    if vectors:
        rows = images[vectors[0]].reshape(-1, images[vectors[0]].shape[-1])
        length = np.linalg.norm(vector, axis=1, keepdims=True)
        rows[baked, :3] = np.where(length > 1e-6, vector / np.maximum(length, 1e-12), rows[baked, :3])
        if rows.shape[1] == 4:
            from aobake.core.shading import cone_aperture

            rows[baked, 3] = cone_aperture(images["ao"].reshape(-1)[baked])
    return {"maps": ["ao", *scalars, *vectors], "gutter_texels_across_seams": guide.matched,
            "gutter_texels_padded": guide.unmatched, "seconds": round(clock() - t, 4),
            "guide_seconds": round(guide_s, 4), "filter_seconds": round(filter_s, 4)}


def _oidn(images, mask, surface, mesh, uv_offset, settings) -> dict:
    """Open Image Denoise's lightmap filter, each map on its own, the gutter filled from
    across the seams (``SeamFill``)."""
    import pyoidn

    t = clock()
    fill = SeamFill(mask, surface, mesh, uv_offset, threads=settings.thread_count)
    device = pyoidn.Device()
    if settings.thread_count:
        device.set_int("numThreads", int(settings.thread_count))
    device.commit()
    noisy = [name for name in images if MAPS[name].denoise]
    try:
        done = []
        for name in sorted(noisy, key=lambda n: MAPS[n].vector):  # scalars first: a cone needs the AO
            spec, img = MAPS[name], images[name]
            if not spec.vector:
                out = _run(pyoidn, device, _grey_to_rgb(fill(img)), directional=False)[..., 0]
                img[mask] = np.clip(out[mask], 0.0, spec.upper)
                done.append(name)
                continue
            vec = np.ascontiguousarray(img[..., :3])
            # Tangent-space vectors change frame across a seam (the tangents follow each chart's
            # UVs): values from the other side would not be comparable, so the gutter is padded.
            filled = fill(vec) if spec.space_of(settings) == "object" else fill.nearest(vec)
            out = _run(pyoidn, device, np.ascontiguousarray(filled, np.float32), directional=True)
            length = np.linalg.norm(out, axis=-1, keepdims=True)
            unit = np.where(length > 1e-6, out / np.maximum(length, 1e-12), vec)
            img[mask, :3] = unit[mask]
            if img.shape[-1] == 4 and "ao" in images:
                from aobake.core.shading import cone_aperture

                img[mask, 3] = cone_aperture(images["ao"][mask])
            done.append(name)
    finally:
        device.release()
    return {"maps": done, "gutter_texels_across_seams": fill.matched, "gutter_texels_padded": fill.unmatched,
            "seconds": round(clock() - t, 4)}


def _grey_to_rgb(img: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.repeat(img[..., None], 3, axis=2), np.float32)


def _run(pyoidn, device, rgb: np.ndarray, *, directional: bool) -> np.ndarray:
    """One RTLightmap filter run: (H, W, 3) float32 in, the filtered (H, W, 3) out."""
    out = np.empty_like(rgb)
    flt = pyoidn.Filter(device, pyoidn.OIDN_FILTER_TYPE_RT_LIGHTMAP)
    try:
        flt.set_image(pyoidn.OIDN_IMAGE_COLOR, rgb, pyoidn.OIDN_FORMAT_FLOAT3)
        flt.set_image(pyoidn.OIDN_IMAGE_OUTPUT, out, pyoidn.OIDN_FORMAT_FLOAT3)
        flt.set_bool("directional", directional)
        flt.set_quality(pyoidn.OIDN_QUALITY_HIGH)
        flt.commit()
        flt.execute()
        message = device.get_error()
        if message:
            raise RuntimeError(f"Open Image Denoise failed: {message}")
    finally:
        flt.release()
    return out


class SeamFill:
    """The filter's input for one tile: each map with its gutter filled from across the seams.

    Built once per tile (the matching depends only on the layout); ``fill(img)`` returns a
    copy of ``img`` with the gutter filled, ``nearest(img)`` one with nearest-texel padding.
    """

    def __init__(self, mask: np.ndarray, surface: SurfaceRecord, mesh: MeshData, uv_offset: np.ndarray, *,
                 threads: int = 0, rings: int | None = None, position: np.ndarray | None = None,
                 depth: int | None = None, distance: np.ndarray | None = None):
        from scipy.spatial import cKDTree

        h, w = mask.shape
        rings = SEAM_RINGS if rings is None else rings
        self.mask, self.shape = mask, (h, w)
        baked = np.flatnonzero(mask.reshape(-1))
        # Positions about the mesh's centre: a mesh far from the origin keeps its precision.
        centre = mesh.positions.mean(axis=0) if len(mesh.positions) else np.zeros(3)
        corners = mesh.positions[mesh.faces] - centre  # (m, 3, 3)
        # position: the baked texels' (K, 3) points about the same centre, where the caller
        # has them (the built-in filter's guide).
        if position is None:
            face = surface.face.reshape(-1)[baked].astype(np.int64)
            bary = surface.bary.reshape(-1, 3)[baked].astype(np.float64)
            position = np.einsum("kj,kjd->kd", bary, corners[face])
        pos = position
        self.baked = baked
        # Each gutter texel within ``rings``, and the baked texel nearest-texel padding gives it.
        src = np.full(h * w, -1, np.int64)
        src[baked] = baked
        src_img = {"s": src.reshape(h, w)}
        filled = pad(src_img, mask, rings)
        gutter = np.flatnonzero(filled.reshape(-1) & ~mask.reshape(-1))
        source = src_img["s"].reshape(-1)[gutter]
        self.matched = self.unmatched = 0
        self.gutter = gutter[:0]
        self.across = baked[:0]
        #: (g,) indices into ``baked`` of the texels across the seam.
        self.across_k = baked[:0]
        if not len(gutter) or not len(baked):
            return
        f = surface.face.reshape(-1)[source].astype(np.int64)
        # The gutter texel's centre in the continuous texel coordinates of raster.py.
        x, y = (gutter % w).astype(np.float64), (gutter // w).astype(np.float64)
        uv = mesh.uv[mesh.faces[f]] - uv_offset  # (g, 3, 2)
        tx, ty = uv[..., 0] * w - 0.5, (1.0 - uv[..., 1]) * h - 0.5
        # Wrapped UVs (raster.py): move the gutter texel into the copy of the texture its
        # face lies in, as the raster moves a texel's centre (the DamagedHelmet's v runs
        # over [-1, 0]: without this no gutter texel of it found the surface across).
        x = x + w * np.floor((tx.mean(axis=1) - x) / w + 0.5)
        y = y + h * np.floor((ty.mean(axis=1) - y) / h + 0.5)
        det = (ty[:, 1] - ty[:, 2]) * (tx[:, 0] - tx[:, 2]) + (tx[:, 2] - tx[:, 1]) * (ty[:, 0] - ty[:, 2])
        ok = np.abs(det) > 1e-12
        det = np.where(ok, det, 1.0)
        l0 = ((ty[:, 1] - ty[:, 2]) * (x - tx[:, 2]) + (tx[:, 2] - tx[:, 1]) * (y - ty[:, 2])) / det
        l1 = ((ty[:, 2] - ty[:, 0]) * (x - tx[:, 2]) + (tx[:, 0] - tx[:, 2]) * (y - ty[:, 2])) / det
        # The barycentrics extrapolate the face's UV -> 3-D map past its edge.
        point = np.einsum("kj,kjd->kd", np.stack([l0, l1, 1.0 - l0 - l1], axis=1), corners[f])
        # The face's texel size in 3-D: sqrt(3-D area / area in texels).
        area3 = 0.5 * np.linalg.norm(np.cross(corners[f, 1] - corners[f, 0], corners[f, 2] - corners[f, 0]), axis=1)
        texel = np.sqrt(area3 / np.maximum(0.5 * np.abs(det), 1e-30))
        step = np.hypot((gutter % w) - source % w, (gutter // w) - source // w)
        # An unbalanced tree builds in a third of the time at 2048² and finds the same nearest
        # texels; the query's threads do not change its answer.
        # depth: only baked texels within that many rings of the background can be matched
        # (a smaller tree; a gutter ring's point lands about as deep across the seam).
        # distance: ``edge_distance(mask)`` where the caller has it.
        candidates = None
        if depth is not None:
            near = (edge_distance(mask) if distance is None else distance) <= depth
            candidates = np.flatnonzero(near.reshape(-1)[baked])
        tree = cKDTree(pos if candidates is None else pos[candidates], balanced_tree=False, compact_nodes=False)
        dist, nearest = tree.query(point, workers=threads or -1)
        if candidates is not None:
            nearest = candidates[np.minimum(nearest, len(candidates) - 1)]
        ok &= np.isfinite(dist) & (dist <= SEAM_SLACK * step * texel + texel)
        self.gutter, self.across, self.across_k = gutter[ok], baked[nearest[ok]], nearest[ok]
        self.matched, self.unmatched = int(ok.sum()), int((~ok).sum())

    def nearest(self, img: np.ndarray) -> np.ndarray:
        """``img`` with its whole background padded from the nearest baked texel."""
        out = {"i": np.array(img, np.float32, copy=True)}
        pad(out, self.mask, None)
        return out["i"]

    def __call__(self, img: np.ndarray) -> np.ndarray:
        out = self.nearest(img)
        h, w = self.shape
        flat = out.reshape(h * w, -1)
        flat[self.gutter] = np.asarray(img).reshape(h * w, -1)[self.across]
        return out


def surface_guide(mask: np.ndarray, surface: SurfaceRecord, mesh: MeshData, uv_offset: np.ndarray, *,
                  threads: int = 0):
    """The fast filter's ``atrous.SurfaceGuide`` of one tile: its baked texels' geometry, and
    for each gutter slot the passes read (``atrous.gutter_rings``, with this filter's chart
    edges) the texel across the seam."""
    h, w = mask.shape
    baked = np.flatnonzero(mask.reshape(-1))
    centre = mesh.positions.mean(axis=0) if len(mesh.positions) else np.zeros(3)
    geometry = texel_geometry(mesh, surface.face, surface.bary, baked, (h, w), uv_offset, centre, threads=threads)
    rings = gutter_rings(EDGE_TEXELS, EDGE_PASSES)
    distance = edge_distance(mask)
    # depth: the 18 rings the whole reach (8) gave before the rings were cut to what the
    # passes read, so that every gutter texel still finds the texel it found then.
    fill = SeamFill(mask, surface, mesh, uv_offset, threads=threads, rings=rings, position=geometry[:, :3],
                    depth=2 * atrous.reach() + 2, distance=distance)
    ref = np.full(h * w, -1, np.int32)
    ref[baked] = np.arange(len(baked), dtype=np.int32)
    ref[fill.gutter] = -2 - fill.across_k.astype(np.int32)
    guide = SurfaceGuide((h, w), baked, ref, geometry)
    guide.matched, guide.unmatched = fill.matched, fill.unmatched
    #: (H, W) int32 ``edge_distance(mask)``, for the chart edges.
    guide.edge_distance = distance
    return guide
