"""The band loop every method bakes through: rasterise a tile's rows band by band, hand each
band's texels to the method, store its values into full-size images, then pad.

A band holds at most ``BAND_TEXELS`` texels (times the supersampling points), so the
per-texel working set stays flat at any resolution; results do not depend on the band size
(each texel's samples are keyed by its own index).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from aobake._jit import timed
from aobake.core.denoise import EDGE_TEXELS, SurfaceRecord, chart_edge
from aobake.core.dilate import pad
from aobake.core.raster import (
    Prepared,
    TexelSet,
    prepare,
    rasterize,
    rasterize_supersampled,
)
from aobake.core.result import TileBake
from aobake.core.shading import cone_aperture
from aobake.geometry import MeshData
from aobake.maps import MAPS
from aobake.mesh.udim import Tile
from aobake.mesh.uv import coverage
from aobake.settings import BakeSettings, Sampling

#: Texels per band: the image is rasterised and traced in bands of rows this large, so the
#: per-texel working set (about 100 bytes a texel) stays near 26 MB at any resolution: a
#: 2048² map in 16 bands, which cost no measurable trace time, kept the 6 M-triangle
#: high-to-low bake's peak 0.25 GB lower than one band of 4 M texels (issue 26).
BAND_TEXELS = 1 << 18


@dataclass
class RasterTile:
    """A UV tile with its layout prepared for rasterising (``raster.prepare``).

    faces : (m',) int64 mesh face of each face ``prepared`` holds (a UDIM tile's subset),
    or None when it holds them all.
    """

    udim: int | None
    faces: np.ndarray | None
    prepared: Prepared
    #: (2,) float64 UV offset that moves the tile onto [0, 1)^2.
    offset: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))

    def expected_texels(self, mesh: MeshData, shape: tuple[int, int]) -> float:
        """About how many texels of an (H, W) image the tile bakes: its faces' UV area times H W."""
        faces = mesh.faces if self.faces is None else mesh.faces[self.faces]
        return coverage(mesh.uv_layout, faces)[0] * shape[0] * shape[1]


def raster_tiles(mesh: MeshData, tiles: list[Tile], shape: tuple[int, int], sampling: Sampling) -> list[RasterTile]:
    """Prepare every tile's UV triangles once, at the raster resolution: the maps' (H, W)
    ``shape`` times ``sampling``'s supersampling factor."""
    f = sampling.supersample_factor
    fine = (f * shape[0], f * shape[1])
    out = []
    for tile in tiles:
        offset = np.asarray(tile.offset, float)
        if tile.faces is None:
            out.append(RasterTile(None, None, prepare(mesh.uv_layout, mesh.faces, fine), offset))
        else:
            # The tile's faces only, moved onto [0, 1)^2; texels map back to mesh faces.
            prepared = prepare(mesh.uv_layout - tile.offset, mesh.faces[tile.faces], fine)
            out.append(RasterTile(tile.udim, tile.faces, prepared, offset))
    return out


@dataclass
class BakeInput:
    """What every method gets from the stages before it: the mesh with its UVs, the tiles
    rasterised, and the bake so far.

    high, cage : the high-to-low meshes, or None.  tile_warnings : the UDIM layout's.
    suffix : the input file's suffix (the unwrapped mesh is written in its kind).
    timings : seconds per stage so far, added to in place.  t_start : ``perf_counter`` at
    the start of the bake.  progress : callable(stage, done, total), as ``aobake.bake``'s.
    """

    mesh: MeshData
    settings: BakeSettings
    tiles: list[RasterTile]
    tile_warnings: dict
    high: MeshData | None
    cage: MeshData | None
    unwrapped: bool
    suffix: str
    timings: dict
    t_start: float
    progress: Callable[[str, int, int], None]


@dataclass
class TexelValues:
    """What a method computed for a band's texels, aligned with ``TexelSet.index``.

    maps : map name (``aobake/maps.py``) -> (k,) or (k, c) float values in the map's output
        space: those of the maps asked for that the method computes, and ``"ao"`` always (a
        bent cone's aperture follows from it).
    spreads : (k,) float64 spreads of the estimates (``accumulate.TexelBake``): ``"spread"``
        and ``"coarse"`` of the AO, and the same names after ``"indirect_"`` and
        ``"thickness_"`` for those maps; the standard errors follow from them once the whole
        map is baked (``TileImages.set_error``). Empty where a method has no Monte Carlo error.
    """

    maps: dict[str, np.ndarray]
    spreads: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)


#: The estimates with a standard error, by the prefix of their spreads' names: AO's error is
#: ``TileImages.error`` (and the ``error`` map), the others' are in ``TileImages.errors``.
ESTIMATES = {"": "ao", "indirect_": "indirect", "thickness_": "thickness"}


class TileImages:
    """One tile's output images, filled band by band; ``mask`` marks the texels baked.

    Each map asked for is allocated as its declaration says (``aobake/maps.py``): its
    channels, filled with its background. picker : a ``validation.Picker`` that keeps the
    validation texels as they are stored, or None.  ``surface`` records where each texel lies
    on the low mesh when denoising.
    """

    def __init__(self, shape: tuple[int, int], settings: BakeSettings, picker=None):
        h, w = shape
        self.shape = shape
        self.settings = settings
        self.mask = np.zeros((h, w), bool)
        self.missed = np.zeros((h, w), bool)  # high-to-low texels whose projection missed
        self.error = np.zeros((h, w), np.float32)
        #: (H, W) float32 standard errors of the other estimates (``ESTIMATES``) of the maps asked for.
        self.errors = {m: np.zeros((h, w), np.float32) for m in ESTIMATES.values() if m != "ao" and m in settings.maps}
        self.images: dict[str, np.ndarray] = {}
        for name in settings.maps:
            spec = MAPS[name]
            if name == "error":
                self.images[name] = self.error  # shares the array; padding fills it too
                continue
            c = spec.channels_of(settings)
            self.images[name] = np.empty((h, w) if c == 1 else (h, w, c), np.float32)
            self.images[name][...] = spec.background_of(settings) if c > 1 else spec.background[0]
        self.texel_count = 0
        self.overlapped = 0
        #: (H, W) float32 spreads of the estimates (``TexelValues``), where a method gives them:
        #: float32 halves their memory at 16k² (their sums are taken in float64).
        self.spreads: dict[str, np.ndarray] = {}
        self.picker = picker
        self.surface = SurfaceRecord.empty((h, w)) if settings.denoised else None

    def store(self, texels: TexelSet, values: TexelValues) -> None:
        flat = texels.index
        if self.picker is not None:
            self.picker.take(texels)
        if self.surface is not None:
            # The texel's own point on the low mesh, whose UVs laid out the tile.
            if texels.frame_face is not None and texels.frame_bary is not None:
                self.surface.store(flat, texels.frame_face, texels.frame_bary)
            else:
                self.surface.store(flat, texels.face, texels.bary)
        for name, v in values.spreads.items():
            self.spreads.setdefault(name, np.zeros(self.shape, np.float32)).reshape(-1)[flat] = v
        n = self.shape[0] * self.shape[1]
        for name, v in values.maps.items():
            img = self.images.get(name)
            if img is None or name == "error":
                continue
            if img.ndim == 2:
                img.reshape(-1)[flat] = v
                continue
            rows = img.reshape(n, -1)
            rows[flat, :3] = v
            if rows.shape[1] == 4:  # MapSpec.cone: the aperture the AO gives
                rows[flat, 3] = cone_aperture(values.maps["ao"])

    def spread_sum(self, name: str) -> float:
        """Sum of spread ``name`` over the baked texels, in texel order (any band size gives
        the same float)."""
        v = self.spreads.get(name)
        return float(v[self.mask].sum(dtype=np.float64)) if v is not None else 0.0

    def set_error(self, factors: dict[str, float]) -> None:
        """The standard errors from the spreads: sqrt(spread x factor), with ``factors``
        (prefix of ``ESTIMATES`` -> factor) from the rate measured on the whole map
        (``accumulate.net_variance_factor``)."""
        m = self.mask
        for prefix, name in ESTIMATES.items():
            spread = self.spreads.get(prefix + "spread")
            out = self.error if name == "ao" else self.errors.get(name)
            if spread is not None and out is not None:
                out[m] = np.sqrt(spread[m].astype(np.float64) * factors[prefix])

    def finish(self, udim: int | None, timings: dict[str, float], adaptive: dict | None = None) -> TileBake:
        """Pad the charts (texels whose projection missed first take their nearest baked
        neighbour's values, however far), its seconds added to ``timings["pad"]``; returns the tile.

        An object-space vector map is padded over its whole background, whatever ``padding``
        says: it has no flat normal to fall back on (``MapSpec.pads_whole_background``). Its first
        ``padding`` rings are the same either way (the search fills ring by ring), and
        ``filled`` stays the padding's, as for the other maps.
        """
        with timed(timings, "pad"):
            chart = self.mask
            if self.missed.any():
                chart = self.mask | self.missed
                _fill_from_neighbours(self.images, self.mask, self.missed)
            filled = pad(self.images, chart, self.settings.padding)
            whole = {k: v for k, v in self.images.items() if MAPS[k].pads_whole_background(self.settings)}
            if whole and not filled.all():
                pad(whole, chart, None)
        return TileBake(udim, self.images, self.mask, filled, self.error, self.texel_count,
                        self.errors.get("indirect"), adaptive, self.errors.get("thickness"))


#: progress(done, total) of one band's work, or None.
BandProgress = Callable[[int, int], None] | None


class Bands:
    """Rasterise one tile band by band, once per pass over it.

    sampling : the bake's (its supersampling points per texel). images : the tile's
        ``TileImages``, whose (H, W) shape the bands cut into rows.
    transform : callable(texels) -> (texels, missed (j,) int64 linear indices) or None; moves
        the texels before they are baked (high-to-low projection). The first pass records
        every rasterised texel in ``TileImages.mask`` and the missed ones in ``TileImages.missed``.
    progress : callable(done, total) for the whole tile over ``passes`` passes, or None.
    edges : find each band's chart-edge texels (``denoise.chart_edge`` of the tile's whole
        coverage) for ``on_edge``; each band is then rasterised with ``EDGE_TEXELS`` rows
        either side.
    timings : the dict the rasterising adds its seconds to, as ``"raster"`` (``_jit.timed``:
        the bake's own, so that the stage the bands are baked in leaves them out); default a
        dict of its own.
    """

    def __init__(self, mesh: MeshData, tile: RasterTile, sampling: Sampling, images: TileImages, *,
                 transform=None, progress=None, passes: int = 1, edges: bool = False,
                 timings: dict[str, float] | None = None):
        self.mesh, self.tile, self.sampling, self.images = mesh, tile, sampling, images
        self.edges = edges
        #: (j,) int64 ascending: the chart-edge texels of the band last yielded (``edges``).
        self.band_edges = np.zeros(0, np.int64)
        # The only band, with its chart-edge texels, kept by edge_share for the bake; and every
        # band's chart-edge texels, so the bake's pass does not find them again.
        self._kept: tuple[TexelSet, np.ndarray] | None = None
        self._edges: dict[tuple[int, int], np.ndarray] = {}
        self.transform = transform
        self.progress = progress
        self.passes = passes
        h, w = self.shape = images.shape
        # Supersampled bands hold that many more points per texel: keep their memory flat.
        rows = max(1, BAND_TEXELS // (w * sampling.supersample))
        self.rows = [(r0, min(h, r0 + rows)) for r0 in range(0, h, rows)]
        self.timings: dict[str, float] = {} if timings is None else timings

    def _rasterise(self, r0: int, r1: int) -> TexelSet:
        f = self.sampling.supersample_factor
        uv, faces, prepared = self.mesh.uv_layout, self.mesh.faces, self.tile.prepared
        if f > 1:
            texels = rasterize_supersampled(uv, faces, self.shape, f, (r0, r1), prepared_fine=prepared)
        else:
            texels = rasterize(uv, faces, self.shape, rows=(r0, r1), prepared=prepared)
        return texels if self.tile.faces is None else texels.on_faces(self.tile.faces)

    def _band(self, r0: int, r1: int) -> tuple[TexelSet, np.ndarray]:
        """The band's texels and (``edges``) its chart-edge texels' indices."""
        if self._kept is not None:
            return self._kept
        with timed(self.timings, "raster"):
            return self._rasterised_band(r0, r1)

    def _rasterised_band(self, r0: int, r1: int) -> tuple[TexelSet, np.ndarray]:
        texels = self._rasterise(r0, r1)
        edge = self._edges.get((r0, r1), self.band_edges[:0])
        if self.edges and (r0, r1) not in self._edges:
            # The coverage of EDGE_TEXELS rows either side decides the band's own edge texels.
            h, w = self.shape
            a0, a1 = max(0, r0 - EDGE_TEXELS), min(h, r1 + EDGE_TEXELS)
            covered = np.zeros((a1 - a0) * w, bool)
            covered[texels.index - a0 * w] = True
            for lo, hi in ((a0, r0), (r1, a1)):
                if hi > lo:
                    covered[self._rasterise(lo, hi).index - a0 * w] = True
            edge = np.flatnonzero(chart_edge(covered.reshape(a1 - a0, w))[r0 - a0:r1 - a0]) + r0 * w
            self._edges[(r0, r1)] = edge
        return texels, edge

    def edge_share(self) -> tuple[int, int]:
        """(chart-edge texels, texels) of the whole tile, by rasterising it ahead of the bake
        (``edges``). A tile of one band keeps its raster for the bake, so only larger images
        rasterise twice; their bands' edge texels are kept (8 bytes each) and not found again."""
        edge = total = 0
        for r0, r1 in self.rows:
            texels, band_edges = self._band(r0, r1)
            edge, total = edge + len(band_edges), total + texels.count
            if len(self.rows) == 1:
                self._kept = texels, band_edges
        return edge, total

    def on_edge(self, texels: TexelSet) -> np.ndarray:
        """(k,) bool: which of ``texels`` (of the band last yielded) are chart-edge texels."""
        if not len(self.band_edges):
            return np.zeros(texels.count, bool)
        pos = np.minimum(np.searchsorted(self.band_edges, texels.index), len(self.band_edges) - 1)
        return self.band_edges[pos] == texels.index

    def __call__(self, pass_index: int = 0) -> Iterator[tuple[TexelSet, BandProgress]]:
        """(texels, progress of this band) for each band of the tile."""
        h = self.shape[0]
        for r0, r1 in self.rows:
            texels, self.band_edges = self._band(r0, r1)
            if self.transform is not None:
                texels, missed = self.transform(texels)
                if pass_index == 0:
                    self.images.missed.reshape(-1)[missed] = True
            if pass_index == 0:
                self.images.overlapped += texels.overlapped
                self.images.texel_count += texels.count
                self.images.mask.reshape(-1)[texels.index] = True
            report = None
            if self.progress is not None:
                span = r1 - r0
                base = pass_index * h + r0

                def report(done, total, base=base, span=span):
                    self.progress(int(1000 * (base + span * done / max(total, 1))), 1000 * h * self.passes)

            yield texels, report


def tile_progress(progress, i: int, n: int, stage: str = "trace"):
    """The progress(done, total) callback of tile ``i`` of ``n``: ``progress(stage, ...)``
    on the whole bake's scale."""

    def report(done, total):
        progress(stage, i * total + done, n * total)

    return report


def kept_tiles(tiles: list[TileBake]) -> list[TileBake]:
    """UDIM tiles with no texels are not written (at least one result stays, for the report)."""
    return [b for b in tiles if b.udim is None or b.texel_count] or tiles[:1]


def layout_warnings(mesh: MeshData, tile_warnings: dict, tiles: list[RasterTile], overlapped: int,
                    *extra: tuple[str, int]) -> dict:
    """The report's warnings: the mesh's, the UDIM layout's, the raster's, then ``extra``
    (name, count) pairs; counts of zero are left out."""
    warnings = {**mesh.warnings, **tile_warnings}
    first = tiles[0].prepared
    for key, value in (("overlapping_uv_texels", overlapped),
                       ("degenerate_uv_faces", sum(t.prepared.degenerate_uv_faces for t in tiles)),
                       ("faces_with_uv_outside_0_1", first.outside_unit_faces if tiles[0].udim is None else 0),
                       *extra):
        if value:
            warnings[key] = value
    return warnings


def _fill_from_neighbours(images: dict, baked: np.ndarray, holes: np.ndarray) -> None:
    """Give every ``holes`` texel the values of its nearest ``baked`` texel, in place."""
    keep = ~(baked | holes)
    saved = {name: img[keep].copy() for name, img in images.items()}
    pad(images, baked, None)
    for name, img in images.items():
        img[keep] = saved[name]
