"""UV layout: keep the artist's UVs, or unwrap with xatlas into exactly one width x height atlas.

xatlas is imported only here and only when a mesh is actually unwrapped.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from aobake._jit import timed
from aobake.errors import UVError
from aobake.geometry import MeshData

#: Below this share of the texture covered by charts, the summary says how to get more.
LOW_COVERAGE = 0.40
#: A square texture's first pack aims the charts' own area at this share of the texture
#: (most layouts fit at once; a pack that spills is shrunk).
FIRST_FILL = 0.55
#: Otherwise the resolution of the pack that comes with computing the charts (only their
#: shapes are kept).
FIRST_PACK = 256
#: Textures of at least twice this side search for their scale on a half-resolution proxy.
PROXY_MIN = 512
#: The share of the proxy the charts' own area fills at the first try (above what xatlas
#: packs with gutters, so the first try spills and the spill sets the shrink).
FIRST_TRY = 0.7
#: After a pack that spills, the next aims the charts' footprint at this share of what the
#: first atlas held (a full atlas has holes the last charts could not use), and is at most
#: SETTLE_SHRINK of its scale.
SETTLE_ROOM = 0.97
SETTLE_SHRINK = 0.99
#: After a settled pack that fits and covers less than LOW_COVERAGE, one try between it and
#: the smallest scale that spilled, where that is more than this ratio larger.
SETTLE_BETWEEN = 1.02
#: After a shrink that fits, one try this much larger (the shrink often overshoots); also
#: at full resolution when the layout covers less than LOW_COVERAGE.
GROW = 1.07


def needs_unwrap(mesh: MeshData, force: bool) -> bool:
    return force or mesh.uv is None


def coverage(uv: np.ndarray, faces: np.ndarray) -> tuple[float, int]:
    """(share of the unit square the UV triangles cover, faces with zero UV area).
    uv : (n, 2) float64.  faces : (m, 3) int64. Coincident UV triangles (a duplicated face
    given its original's UVs) count once; other overlaps twice (an unwrap has none)."""
    t = uv[faces]
    area = _areas(t)
    # Each triangle's corners in (u, v) order, so coincident triangles compare equal.
    order = np.lexsort((t[..., 1], t[..., 0]), axis=-1)
    canonical = np.take_along_axis(t, order[..., None], axis=1).reshape(len(t), 6)
    _, once = np.unique(canonical, axis=0, return_index=True)
    return float(area[once].sum()), int(np.count_nonzero(area == 0.0))


def _areas(t: np.ndarray) -> np.ndarray:
    """(m,) float64 areas of the 2-D triangles ``t`` (m, 3, 2)."""
    return 0.5 * np.abs((t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
                        - (t[:, 2, 0] - t[:, 0, 0]) * (t[:, 1, 1] - t[:, 0, 1]))


def unwrap(mesh: MeshData, res: int | tuple[int, int], padding: int, progress=None,
           timings: dict[str, float] | None = None) -> MeshData:
    """Return a copy of ``mesh`` with a fresh xatlas layout for a ``res`` x ``res`` texture, or
    a ``(width, height)`` one.

    Computing the charts is the slow part on a dense mesh (tens of seconds for 60k
    triangles), packing them the slow part on a small one (a 2048² pack costs several times
    the charting of a 15k-triangle mesh), and the Python binding cannot re-pack charts it
    computed. So a square texture is packed with the charting, at the density that makes the
    charts' area ``FIRST_FILL`` of the texture; most layouts fit there, in xatlas's own time.
    Charts that spill into a second atlas say how much spilled: the charts are re-packed as a
    UV mesh (``add_uv_mesh``) shrunk by that share (``_shrink``). Where that does not fit
    either, and for a non-square texture (whose first pack only gives the charts' shapes), the
    scale is searched for on a half-resolution proxy of the atlas (a quarter of a full pack's
    time; its gutters and texel rounding are proportionally wider, so a scale that fits the
    proxy fits the texture), then packed once at full resolution.

    ``PackOptions.resolution`` alone does not bound the atlas size in xatlas; it is exact only
    when ``texels_per_unit`` is set as well, and then charts may spill into several atlases
    (docs/conventions.md (c)). The mesh's connected pieces are charted as separate xatlas
    meshes (``piece_groups``), a piece of more than ``MAX_PIECE_FACES`` faces cut into
    blocks of at most ``BLOCK_FACES`` (xatlas's charting of one mesh takes time growing much
    faster than its faces: its chart merging compares every chart with every other after
    each merge); a mesh of hundreds of pieces that meet at their edges (UV seams of the
    file, or a vertex per face corner) is welded by position for the charting, so xatlas is
    not forced to cut a chart at every old seam. A mesh of more than ``BATCH_FACES`` faces
    is charted in batches of groups (``_chart_in_batches``), every chart at the direct
    pack's density, and its charts are packed together at that density; where that spills,
    the next scale is the one at which all the charts' texels with their gutters take the
    room that the first atlas's charts took (``settle``). Before any re-pack, charts of a
    few faces are joined to a neighbouring chart where they fit against it
    (``join_small_charts``): a noisy scan's hundreds of one- and two-face charts each cost a
    gutter all round. Faces xatlas leaves uncharted
    get charts of their own (``chart_missed_faces``), and so do faces of a chart that
    overlaps itself (``split_overlapping_charts``). Charts are ``gap`` = res/256 texels
    apart (2 to ``padding``; less when the texture is too small for that: the gap used is in
    ``warnings["unwrap_padding"]`` then). xatlas sees the mesh centred and about 1 across,
    so the layout is the same at any scale and position. Face order is preserved; each
    output vertex is one of the mesh's vertices (its normal kept) with one new UV.

    A non-square texture: xatlas packs only into squares, so the charts (in texels, square
    texels) are squeezed by S/W along u and S/H along v, S = min(W, H), packed into an S x S
    atlas without rotating them (a rotation of a squeezed chart would shear it once
    stretched back), and the atlas is stretched back to W x H: every chart keeps its shape in
    texels, and gutters are at least the square's (wider along the long side).

    progress : callable(stage, done, total) or None, called as the unwrap goes: "charting"
        with the faces charted so far of all (after each batch: xatlas's generate holds
        Python while it runs, so nothing can report from inside it), "checking" (the
        repairs of what xatlas gave, 0 then 1 of 1), then "packing" with the re-packs made
        and that number plus one while another runs, ending with done == total.
    timings : a dict the stages add their seconds to (``_jit.timed``): ``"charting"``,
        ``"checking"``, ``"packing"`` and ``"layout"`` (the UVs put on the mesh), or None.
    """
    report = progress if progress is not None else _no_report
    width, height = (res, res) if isinstance(res, int) else res
    side = min(width, height)  # the side of the square xatlas packs into
    label = mesh.source or mesh.name
    gap = _gap(padding, side)
    seconds: dict[str, float] = {} if timings is None else timings
    try:
        with timed(seconds, "charting"):
            charted = _chart(mesh, width, height, gap, report)
        with timed(seconds, "checking"):
            checked = _check(charted, label, report)
        with timed(seconds, "packing"):
            layout, gap, packs = _pack(charted, checked, label, width, height, gap, report)
    except (RuntimeError, ValueError) as exc:
        raise UVError(f"{label}: xatlas could not unwrap the mesh ({exc})") from exc
    report("packing", max(packs, 1), max(packs, 1))
    with timed(seconds, "layout"):
        return _laid_out(mesh, charted.chart_input, layout, side, padding, gap, checked)


def _no_report(stage: str, done: int, total: int) -> None:
    pass


def _gap(padding: int, side: int) -> int:
    """Texels between charts: in proportion to the texture (2 texels at 512², 4 at 1024², 8
    at 2048²), at most the bake's padding: thousands of charts of a dense scan cannot each
    afford 16 texels."""
    return max(1, min(padding, max(2, side // 256)))


def _pack_options(resolution: int, pad: int, texels_per_unit: float, rotate: bool):
    """xatlas's ``PackOptions``; ``rotate`` False keeps every chart as it is turned (a
    squeezed chart rotated would shear once stretched back)."""
    import xatlas

    pack = xatlas.PackOptions()
    pack.resolution = resolution
    pack.padding = pad
    pack.bilinear = True
    pack.texels_per_unit = texels_per_unit
    if not rotate:
        pack.rotate_charts = False
        pack.rotate_charts_to_axis = False
    return pack


@dataclasses.dataclass
class _Charted:
    """The charting's result (``_chart``), in texels of its first layout.

    chart_input : what xatlas charted.  positions : (n, 3) float64 as xatlas saw them
    (centred, about 1 across).  vmap : (k,) layout vertex -> chart-input vertex.  faces :
    (m, 3) layout faces.  uv_texels : (k, 2) float64.  side, squeeze (2,) float64 (chart
    texels -> square-atlas texels; (1, 1) for a square texture), rotate (a square texture):
    the square xatlas packs into.  area3 : the 3-D area xatlas charted.  direct : the pack
    made with the charting at the final density (a square texture charted in one call),
    else None.
    """

    chart_input: _ChartInput
    positions: np.ndarray
    vmap: np.ndarray
    faces: np.ndarray
    uv_texels: np.ndarray
    side: int
    squeeze: np.ndarray
    rotate: bool
    area3: float
    direct: _DirectPack | None = None


@dataclasses.dataclass
class _DirectPack:
    """The pack made with the charting: atlas (xatlas's ``Atlas``), uv1 (k, 2) float64 its
    normalised UVs, atlas_of_face (m,) int64 the atlas each face landed in."""

    atlas: Any
    uv1: np.ndarray
    atlas_of_face: np.ndarray


def _chart(mesh: MeshData, width: int, height: int, gap: int, report) -> _Charted:
    """xatlas's charts of the mesh: in one call (a square texture's packed at once at the
    density that makes them cover ``FIRST_FILL``), or in batches (``_chart_in_batches``)."""
    import xatlas

    side = min(width, height)
    squeeze = np.array([side / width, side / height])
    rotate = width == height
    chart_input = _chart_input(mesh)
    positions, faces, normals = chart_input.positions, chart_input.faces, chart_input.normals
    # xatlas works in float32 and its tolerances are absolute: a mesh 1e-5 across, or one
    # 1e5 from the origin, would not chart. The layout does not depend on where the mesh
    # is or how large it is, so xatlas gets it centred and about 1 across: the box of the
    # vertices the faces use (an isolated vertex far away must not shrink the rest).
    used = positions[np.unique(faces)]
    low, high = used.min(axis=0, initial=np.inf), used.max(axis=0, initial=-np.inf)
    size = float(np.max(high - low)) if len(used) else 0.0
    if size > 0.0 and np.isfinite(size):
        positions = (positions - (low + high) / 2.0) / size
    # One xatlas mesh per group of connected pieces (a large piece cut into blocks):
    # xatlas charts its meshes in parallel, its time grows much faster than a mesh's
    # faces, and no chart can cross from one piece to another anyway.
    groups = piece_groups(positions, faces)
    batches = _batches(groups)
    # A square texture is packed at once at the density that makes the charts cover
    # FIRST_FILL of it (xatlas's charts keep their surface area). A squeezed layout
    # keeps only the charts' shapes from this pack, so it is made small and cheap.
    area3 = float(np.linalg.norm(np.cross(positions[faces[:, 1]] - positions[faces[:, 0]],
                                          positions[faces[:, 2]] - positions[faces[:, 0]]), axis=1).sum() / 2)
    density = math.sqrt(FIRST_FILL * side * side / area3) if area3 > 0.0 else 0.0
    direct = rotate and area3 > 0.0 and len(batches) == 1
    if len(batches) > 1:
        # A mesh too large to chart in one call (which holds Python, so nothing could say
        # how far it got): in batches, progress reported after each, every chart at the
        # direct pack's density (a smaller one inflates small charts: xatlas rounds them
        # up towards a texel), to be packed together below.
        vmap, faces1, uv_texels = _chart_in_batches(
            positions, faces, normals, groups, batches,
            _pack_options(0, 1, density if density > 0.0 else 1.0, rotate), report)
        return _Charted(chart_input, positions, vmap, faces1, uv_texels, side, squeeze, rotate, area3)
    report("charting", 0, len(faces))
    charts = xatlas.Atlas()
    for faces_g, vertices_g in groups:
        local = np.searchsorted(vertices_g, faces[faces_g])
        charts.add_mesh(positions[vertices_g].astype(np.float32), local.astype(np.uint32),
                        normals[vertices_g].astype(np.float32))
    charts.generate(pack_options=_pack_options(side, gap // 2, density, rotate) if direct
                    else _pack_options(FIRST_PACK, 1, 0.0, rotate))
    report("charting", len(faces), len(faces))
    vmap, faces1, uv1, atlas_of_face = _merge_meshes(charts, groups, len(faces))
    # Chart UVs in texels of that first layout.
    uv_texels = np.asarray(uv1, dtype=np.float64) * (charts.width, charts.height)
    return _Charted(chart_input, positions, vmap, faces1, uv_texels, side, squeeze, rotate, area3,
                    _DirectPack(charts, uv1, atlas_of_face) if direct else None)


@dataclasses.dataclass
class _Checked:
    """The charts repaired (``_check``): vmap (k,) int64, faces (m, 3) int64, uv_texels
    (k, 2) float64, area1 (m,) float64 each face's area in texels; keep_direct: the direct
    pack is kept as it is; uncharted, joined, cut: faces charted alone, small charts joined
    to a neighbour, faces cut from overlapping charts."""

    vmap: np.ndarray
    faces: np.ndarray
    uv_texels: np.ndarray
    area1: np.ndarray
    keep_direct: bool
    uncharted: int
    joined: int
    cut: int


def _check(charted: _Charted, label: str, report) -> _Checked:
    """What xatlas gave, repaired: faces left uncharted get charts of their own, small
    charts join a neighbour (before a re-pack), charts that overlap themselves are cut."""
    report("checking", 0, 1)
    positions = charted.positions
    vmap1, faces1, uv_texels, uncharted = chart_missed_faces(positions, np.asarray(charted.vmap, np.int64),
                                                             np.asarray(charted.faces, np.int64), charted.uv_texels)
    # The direct pack is kept where it holds every chart and nothing was repaired;
    # otherwise the charts are re-packed, and small ones joined to their neighbours first.
    direct = charted.direct
    keep_direct = (direct is not None and not uncharted and direct.atlas.atlas_count == 1
                   and max(direct.atlas.width, direct.atlas.height) <= charted.side)
    joined = 0
    if not keep_direct:
        vmap1, faces1, uv_texels, joined = join_small_charts(positions, vmap1, faces1, uv_texels)
    # xatlas's charts are not always one-to-one: a chart whose boundary winds back over
    # itself covers some texels twice (beetle, beast), at every resolution and padding,
    # since the packer only moves whole charts. Cut such faces out before the pack.
    vmap1, faces1, uv_texels, cut = split_overlapping_charts(vmap1, faces1, uv_texels)
    area1 = _areas(uv_texels[faces1])
    report("checking", 1, 1)
    if not area1.sum() > 0.0:
        # Nothing to pack: every face degenerate, or slivers thinner than float32 resolves.
        raise UVError(f"{label}: no face has an area to unwrap (all are degenerate "
                      "or too thin); repair the mesh, or give it UVs")
    return _Checked(vmap1, faces1, uv_texels, area1, keep_direct, uncharted, joined, cut)


def _pack(charted: _Charted, checked: _Checked, label: str, width: int, height: int, gap: int,
          report) -> tuple[tuple, int, int]:
    """(layout (atlas width, atlas height, (m, 3) indices, (k, 2) UVs of the square atlas),
    the gap used, the re-packs made): the direct pack where it was kept, else the charts
    re-packed (``_Packer``)."""
    side, direct = charted.side, charted.direct
    if direct is not None and checked.keep_direct and not checked.cut:
        return (direct.atlas.width, direct.atlas.height, checked.faces, direct.uv1), gap, 0
    packer = _Packer(label, width, height, charted.squeeze, charted.rotate, checked.uv_texels, checked.faces,
                     checked.area1, gap, report)
    area1 = checked.area1
    atlas = None
    if direct is not None:
        # A direct pack that spilled is shrunk by what spilled and packed again at
        # full resolution: one more pack, most of the time.
        spilled = float(area1[direct.atlas_of_face > 0].sum() / area1.sum())
        atlas, scale = packer.fit(_shrink(max(spilled, 0.01)), side, gap, grow=False, tries=2)
    elif charted.rotate and charted.area3 > 0.0:
        # Charted in batches, at the direct pack's density: packed together at that
        # density, as the direct pack would, and if that spills, settled from what
        # its first atlas kept.
        faces_kept: list[np.ndarray] = []
        atlas, spilled = packer.pack(1.0, side, gap, faces_kept)
        scale = 1.0
        if spilled:
            atlas, scale = packer.settle(scale, faces_kept[0], gap, tries=3)
    if atlas is None:
        atlas, scale, gap = packer.search(gap)
    spilled_above = [at for at, g in packer.full_spills if g == gap and at > scale]
    if min(spilled_above, default=math.inf) > GROW * scale and _fill(atlas, side) < LOW_COVERAGE:
        # The proxy's wider gutters may leave room: one try larger, only where the
        # texture is poorly covered, since a full-resolution pack costs the most
        # (and not where a pack at full resolution spilled below that size).
        grown, spilled = packer.pack(GROW * scale, side, gap)
        if not spilled:
            atlas = grown
    _, indices, uvs = atlas[0]
    return (atlas.width, atlas.height, indices, uvs), gap, packer.packs_made


class _Packer:
    """The re-packs of one layout's charts as a UV mesh (``add_uv_mesh``), and the searches
    for the scale at which they fit one atlas (``unwrap``'s docstring).

    uv_texels : (k, 2) float64 chart UVs in texels of the first layout.  faces : (m, 3)
    int64.  area1 : (m,) float64 face areas in those texels.  squeeze : (2,) float64.
    gap : the texels between charts the search starts from.
    """

    def __init__(self, label: str, width: int, height: int, squeeze: np.ndarray, rotate: bool,
                 uv_texels: np.ndarray, faces: np.ndarray, area1: np.ndarray, gap: int, report):
        self.label, self.width, self.height = label, width, height
        self.side = min(width, height)
        self.squeeze, self.rotate = squeeze, rotate
        self.uv_texels, self.faces, self.area1 = uv_texels, faces, area1
        self.report = report
        # The search runs on a half-resolution proxy where its gutters stay at least as wide.
        self.proxy = self.side // 2 if self.side >= 2 * PROXY_MIN else self.side
        # How far a chart's texels reach beyond its UV shape in a pack (``_footprint``): half of
        # the 2 * (gap // 2) + 1 texels between charts, and the rounding of its raster.
        self.reach = gap // 2 + 1.0
        self.packs_made = 0  # re-packs so far, for the progress report
        self.full_spills: list[tuple[float, int]] = []  # (scale, gap) of the full-resolution packs that spilled
        self._sizes: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def pack(self, scale: float, resolution: int, gap: int, kept: list | None = None):
        """(atlas, share of the chart area that spilled out of the first atlas) for the
        charts re-packed at ``scale`` resolution texels per first-layout texel; ``kept``, if
        given, gets the (m,) bool faces in the first atlas appended (all of them if none
        spilled)."""
        import xatlas

        self.report("packing", self.packs_made, self.packs_made + 1)
        atlas = xatlas.Atlas()
        atlas.add_uv_mesh((self.uv_texels * scale * self.squeeze).astype(np.float32),
                          np.asarray(self.faces, np.uint32))
        # xatlas leaves 2 * padding + 1 texels between charts.
        atlas.generate(pack_options=_pack_options(resolution, gap // 2, 1.0, self.rotate))
        self.packs_made += 1
        if atlas.atlas_count == 1 and atlas.width <= resolution and atlas.height <= resolution:
            if kept is not None:
                kept.append(np.ones(len(self.faces), bool))
            return atlas, 0.0
        which, _ = atlas.get_mesh_vertex_assignment(0)
        _, indices, _ = atlas[0]
        out = np.asarray(which)[np.asarray(indices, np.int64)].max(axis=1) > 0
        if kept is not None:
            kept.append(~out)
        if resolution == self.side:
            self.full_spills.append((scale, gap))
        return atlas, max(float(self.area1[out].sum() / self.area1.sum()), 0.01)

    def fit(self, scale: float, resolution: int, gap: int, grow: bool, tries: int = 24):
        """The first atlas at ``scale`` or below that holds every chart, and its scale; (None,
        scale) when ``tries`` packs do not fit. Each try shrinks by the share that spilled
        out of the last (``_shrink``); with ``grow``, one try GROW larger (when that is still
        below the last scale that spilled) is kept if it fits."""
        spilled_at = None
        for _ in range(tries):
            atlas, spilled = self.pack(scale, resolution, gap)
            if not spilled:
                break
            spilled_at = scale
            scale *= _shrink(spilled)
        else:
            return None, scale
        if grow and spilled_at is not None and spilled_at > GROW * scale:
            grown, spilled = self.pack(GROW * scale, resolution, gap)
            if not spilled:
                return grown, GROW * scale
        return atlas, scale

    def settle(self, scale: float, inside: np.ndarray, gap: int, tries: int):
        """After a full-resolution pack at ``scale`` that kept only faces ``inside`` ((m,)
        bool) in its first atlas: (the first atlas that holds every chart, its scale), or
        (None, scale) after ``tries`` more packs that spill. The texels the kept charts
        take (``_footprint``, gutters counted) are the room the atlas has; the next scale
        makes every chart take that (``_scale_for``), and at least SETTLE_SHRINK less."""
        chart, chart_area, chart_boundary = self.sizes()
        side, reach = self.side, self.reach
        for _ in range(tries):
            kept = np.ones(len(chart_area), bool)
            kept[chart[~inside]] = False
            room = SETTLE_ROOM * _footprint(chart_area[kept], chart_boundary[kept], scale, reach)
            scale = min(_scale_for(chart_area, chart_boundary, room, reach), SETTLE_SHRINK * scale)
            if not scale > 0.0:
                break
            faces_kept: list[np.ndarray] = []
            atlas, spilled = self.pack(scale, side, gap, faces_kept)
            if not spilled:
                # Halfway (geometrically) to the smallest scale that spilled, once, where
                # that is more than SETTLE_BETWEEN larger (the room estimate is cautious) and
                # the texture is poorly covered, as for GROW.
                above = min(at for at, g in self.full_spills if g == gap and at > scale)
                if above > SETTLE_BETWEEN * scale and _fill(atlas, side) < LOW_COVERAGE:
                    between = math.sqrt(scale * above)
                    larger, spilled = self.pack(between, side, gap)
                    if not spilled:
                        return larger, between
                return atlas, scale
            inside = faces_kept[0]
        return None, scale

    def sizes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``_chart_sizes`` of the layout to pack, computed once."""
        if self._sizes is None:
            self._sizes = _chart_sizes(self.uv_texels, self.faces)
        return self._sizes

    def search(self, gap: int):
        """(atlas, scale, gap): the scale searched for on the proxy, then one full pack."""
        side, proxy, squeeze = self.side, self.proxy, self.squeeze
        # From a chart area of FIRST_TRY of the proxy, which spills: the spill sets the shrink.
        squeezed_area = float(self.area1.sum()) * squeeze[0] * squeeze[1]
        scale = math.sqrt(FIRST_TRY * proxy * proxy / max(squeezed_area, 1e-300))
        while True:
            # The proxy's gap rounded up: its gutters at least as wide as the texture's.
            atlas, scale = self.fit(scale, proxy, -(-gap * proxy // side), grow=True)
            if atlas is not None:
                break
            if gap <= 1:
                raise UVError(f"{self.label}: could not fit the charts into one {self.width}x{self.height} "
                              "atlas; raise --res")
            # Small textures cannot afford wide gutters: halve the gap.
            gap //= 2
        if proxy != side:
            atlas, scale = self.fit(scale * side / proxy, side, gap, grow=False)
            if atlas is None:
                raise UVError(f"{self.label}: could not fit the charts into one {self.width}x{self.height} "
                              "atlas; raise --res")
        return atlas, scale, gap


def _laid_out(mesh: MeshData, chart_input: _ChartInput, layout: tuple, side: int, padding: int, gap: int,
              checked: _Checked) -> MeshData:
    """``mesh`` with the packed ``layout``'s UVs, one output vertex per (layout vertex, mesh
    vertex) pair, and the unwrap's warnings."""
    # The packed atlas is at most side x side; rescale so one UV unit is exactly the texture
    # (for a non-square one, this also stretches the squeezed charts back).
    atlas_width, atlas_height, indices, uvs = layout
    uv = np.asarray(uvs, dtype=np.float64)
    uv[:, 0] *= atlas_width / side
    uv[:, 1] *= atlas_height / side
    # xatlas's v runs down the image; MeshData's runs up.
    uv[:, 1] = 1.0 - uv[:, 1]
    # One output vertex per (layout vertex, mesh vertex) pair that a face corner uses: the
    # welded charting may have put two mesh vertices (a hard edge's two normals) on one
    # layout vertex. Sorted, so deterministic.
    corners = chart_input.corners(indices).reshape(-1)
    pairs, new_faces = np.unique(np.stack([corners, mesh.faces.reshape(-1)], axis=1), axis=0, return_inverse=True)
    uv = park_flat_faces(uv[pairs[:, 0]], new_faces.reshape(-1, 3), mesh.positions[mesh.faces])
    if not (np.all(np.isfinite(uv)) and uv.min() >= 0.0 and uv.max() <= 1.0):
        # Never bake a layout that leaves the texture (xatlas can leave a stray face at 4e12
        # texels; chart_missed_faces and park_flat_faces repair the ones known).
        raise UVError(f"{mesh.source or mesh.name}: xatlas gave UVs outside the texture; "
                      "unwrap in a DCC tool and bake with those UVs")
    warnings = dict(mesh.warnings)
    if gap != _gap(padding, side):
        warnings["unwrap_padding"] = gap
    if checked.uncharted:
        warnings["unwrap_faces_charted_alone"] = checked.uncharted
    if checked.cut:
        warnings["unwrap_faces_cut_from_overlapping_charts"] = checked.cut
    return dataclasses.replace(
        mesh,
        warnings=warnings,
        tangents=None,  # the file's tangents belong to the file's UVs
        positions=mesh.positions[pairs[:, 1]],
        normals=mesh.normals[pairs[:, 1]],
        faces=new_faces.reshape(-1, 3).astype(np.int64),
        uv=uv,
    )


def park_flat_faces(uv: np.ndarray, faces: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """``uv`` with the faces of no area in 3-D that lie wholly outside the texture collapsed
    onto its corner (0, 0).

    xatlas's re-pack leaves a face of no area where it lay: ogre's four collinear faces stay
    at u = 2.2e12 texels in a 512² unwrap (at 1024² the first pack is kept and they are
    inside). Nothing of such a face bakes, and at one point it still has no UV area. Only
    vertices used by such faces alone move; any other UV outside the texture is left for
    the caller to refuse.

    uv : (k, 2) float64.  faces : (m, 3) int64 into uv.  corners : (m, 3, 3) float64 the
    faces' positions. Returns a copy where anything moved.
    """
    outside = ~(np.isfinite(uv).all(axis=1) & (uv >= 0.0).all(axis=1) & (uv <= 1.0).all(axis=1))
    if not outside.any():
        return uv
    flat = np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1) == 0.0
    parked = flat & outside[faces].all(axis=1)
    # A face moves only whole, and only where no other face uses its vertices.
    used_otherwise = np.zeros(len(uv), bool)
    used_otherwise[faces[~parked].reshape(-1)] = True
    parked &= ~used_otherwise[faces].any(axis=1)
    if not parked.any():
        return uv
    move = np.zeros(len(uv), bool)
    move[faces[parked].reshape(-1)] = True
    uv = uv.copy()
    uv[move] = 0.0
    return uv


def chart_missed_faces(positions: np.ndarray, vmap: np.ndarray, faces: np.ndarray,
                       uv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Give every face that xatlas left without a chart a chart of its own.

    xatlas now and then leaves a face of a scan uncharted, with all three UVs on one point,
    although the triangle has an area (13 of the stanford bunny's 69,451 faces, none of them
    degenerate, duplicated or on a non-manifold edge). Such a face would bake nothing. Here
    it gets three vertices of its own, laid flat with its true shape at the layout's median
    density (texels per unit length), to the right of the layout. The re-pack that follows
    places it like any other chart. Faces of zero area in 3-D keep their zero UV area:
    there is nothing of them to bake.

    positions : (n, 3) float64 mesh positions.  vmap : (k,) int64 layout vertex -> mesh
    vertex.  faces : (m, 3) int64 into the layout's vertices.  uv : (k, 2) float64 layout
    UVs in texels. Returns (vmap, faces, uv, faces charted here); inputs are not modified.
    """
    p = positions[vmap[faces]]
    area3 = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    area2 = _areas(uv[faces])
    missed = np.flatnonzero((area2 == 0.0) & (area3 > 0.0))
    charted = (area2 > 0.0) & (area3 > 0.0)
    if not len(missed) or not charted.any():
        return vmap, faces, uv, 0
    density = math.sqrt(float(np.median(area2[charted] / area3[charted])))
    a = p[missed, 1] - p[missed, 0]
    b = p[missed, 2] - p[missed, 0]
    la = np.linalg.norm(a, axis=1)
    la_safe = np.where(la > 0, la, 1.0)
    # The triangle in its own plane: p0 at the origin, p1 on the u axis.
    flat = np.zeros((len(missed), 3, 2))
    flat[:, 1, 0] = la
    flat[:, 2, 0] = np.einsum("ij,ij->i", a, b) / la_safe
    flat[:, 2, 1] = 2.0 * area3[missed] / la_safe
    flat *= density
    # The missed faces' own UVs do not count: xatlas may leave them anywhere (at u = 4e12
    # texels in a 1024² pack of the bunny, where float32 would flatten them again).
    vmap, faces, uv = _charts_of_their_own(vmap, faces, uv, missed, flat, uv[faces[charted]][:, :, 0].max())
    return vmap, faces, uv, len(missed)


def join_small_charts(positions: np.ndarray, vmap: np.ndarray, faces: np.ndarray,
                      uv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Join charts of at most ``SMALL_CHART`` faces to a neighbouring larger chart where that
    adds no overlap.

    xatlas leaves many tiny charts on a noisy scan (the relief scan: 369 of one face and 699
    of two among its 1,897 in blocks), and each costs its gutter all round in the pack,
    several times its own area. A small chart sharing a mesh edge with a chart of more than
    ``SMALL_CHART`` faces is moved as it is, turned and scaled (a similarity, so its shape
    stays; mirrored first where xatlas laid it out the other way round, so it takes the
    other chart's winding) to lay its copy of that edge on the other chart's, its two vertices
    welded to the other chart's, and it joins that chart where none of its UV triangles
    overlaps one of the chart's (``overlapping_pairs``; of two small charts joining the same
    chart that overlap each other, the first joins), and where the moved chart's texels per
    unit length are within ``JOIN_SCALE`` of the layout's median, so the density stays even.
    Each small chart tries its shared edges longest first, one a round, for ``JOIN_ROUNDS``
    rounds.

    positions : (n, 3) float64 mesh positions.  vmap : (k,) int64 layout vertex -> mesh
    vertex.  faces : (m, 3) int64 into the layout's vertices.  uv : (k, 2) float64 layout
    UVs in texels. Returns (vmap, faces, uv, faces in charts that joined); inputs are not
    modified.
    """
    corners3 = vmap[faces]
    p = positions[corners3]
    area3 = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    area2 = _areas(uv[faces])
    laid = (area2 > 0.0) & (area3 > 0.0)
    if not laid.any():
        return vmap, faces, uv, 0
    density = math.sqrt(float(np.median(area2[laid] / area3[laid])))  # texels per unit length
    # Mesh edges shared by two faces, as half-edges (face * 3 + j: corner j to j + 1).
    a = corners3.reshape(-1)
    b = corners3[:, [1, 2, 0]].reshape(-1)
    key = np.minimum(a, b) * (int(corners3.max(initial=0)) + 1) + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    same = key[order][1:] == key[order][:-1]
    he_f = np.concatenate([order[:-1][same], order[1:][same]])
    he_g = np.concatenate([order[1:][same], order[:-1][same]])
    edge3 = positions[b] - positions[a]
    tried = np.zeros(len(he_f), bool)
    uv, faces = uv.copy(), faces.copy()
    joined_faces = 0
    for _ in range(JOIN_ROUNDS):
        chart = _pieces(faces, len(uv))
        size = np.bincount(chart)
        t = uv[faces]
        signed = ((t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
                  - (t[:, 2, 0] - t[:, 0, 0]) * (t[:, 1, 1] - t[:, 0, 1]))
        f, g = he_f // 3, he_g // 3
        ok = (~tried & (size[chart[f]] <= SMALL_CHART) & (size[chart[g]] > SMALL_CHART)
              & (signed[f] != 0.0) & (signed[g] != 0.0))
        cand = np.flatnonzero(ok)
        if not len(cand):
            break
        # One edge per small chart this round: its longest untried one (ties: first).
        source = chart[f[cand]]
        longest = np.lexsort((-np.einsum("ij,ij->i", edge3[he_f[cand]], edge3[he_f[cand]]), source))
        first_of = np.ones(len(longest), bool)
        first_of[1:] = source[longest][1:] != source[longest][:-1]
        cand = cand[longest[first_of]]
        tried[cand] = True
        f, g = he_f[cand] // 3, he_g[cand] // 3
        jf, jg = he_f[cand] % 3, he_g[cand] % 3
        # The layout vertices of the edge's two ends in each chart.
        fs, fe = faces[f, jf], faces[f, (jf + 1) % 3]
        opposite = corners3[g, (jg + 1) % 3] == corners3[f, jf]
        gs = faces[g, np.where(opposite, (jg + 1) % 3, jg)]
        ge = faces[g, np.where(opposite, jg, (jg + 1) % 3)]
        # The similarity z * x + w (complex) taking the small chart's edge onto the other's;
        # a chart wound the other way in UV (xatlas may mirror a chart) is mirrored first
        # (x conjugated), so it takes the winding of the chart it joins.
        mirror = np.sign(signed[f]) != np.sign(signed[g])
        cs, ce = uv[fs, 0] + 1j * uv[fs, 1], uv[fe, 0] + 1j * uv[fe, 1]
        cs, ce = np.where(mirror, np.conj(cs), cs), np.where(mirror, np.conj(ce), ce)
        us, ue = uv[gs, 0] + 1j * uv[gs, 1], uv[ge, 0] + 1j * uv[ge, 1]
        span = ce - cs
        fine = (np.abs(span) > 0) & (np.abs(ue - us) > 0)
        z = np.where(fine, (ue - us) / np.where(fine, span, 1.0), 1.0)
        w = us - z * cs
        source = chart[f]
        # The moved chart's texels per unit length near the layout's (xatlas rounds small
        # charts up, so a factor below 1 often brings one back to it).
        uv_area = np.bincount(chart, _areas(t), minlength=len(size))[source] * np.abs(z) ** 2
        own = np.sqrt(uv_area / np.maximum(np.bincount(chart, area3, minlength=len(size))[source], 1e-300))
        fine &= (own <= JOIN_SCALE * density) & (own >= density / JOIN_SCALE)
        if not fine.any():
            continue
        # Every face of each small chart, moved.
        move = np.full(len(size), -1, np.int64)
        move[source[fine]] = np.flatnonzero(fine)
        member = np.flatnonzero(move[chart] >= 0)
        which = move[chart[member]]
        x = t[member, :, 0] + 1j * t[member, :, 1]
        x = np.where(mirror[which, None], np.conj(x), x)
        x = z[which, None] * x + w[which, None]
        # The welded corners exactly on the other chart's (the overlap test relies on shared
        # corners being the same numbers).
        corner = faces[member]
        x = np.where(corner == fs[which, None], us[which, None], x)
        x = np.where(corner == fe[which, None], ue[which, None], x)
        moved = np.stack([x.real, x.imag], axis=-1)
        # The far side of the edge, no overlap with the chart joined: tested against its
        # faces and the other small charts joining it.
        target = chart[g]
        # Only the chart's faces near the charts joining it can meet them: those whose boxes
        # meet the box of everything joining that chart.
        box_lo = np.full((len(size), 2), np.inf)
        box_hi = np.full((len(size), 2), -np.inf)
        np.minimum.at(box_lo, target[which], moved.min(axis=1))
        np.maximum.at(box_hi, target[which], moved.max(axis=1))
        near = ((t.min(axis=1) < box_hi[chart]) & (t.max(axis=1) > box_lo[chart])).all(axis=1)
        host = np.flatnonzero(near & (_areas(t) > 0))
        tris = np.concatenate([t[host], moved])
        group = np.concatenate([chart[host], target[which]])
        owner = np.concatenate([np.full(len(host), -1), which])
        pairs = overlapping_pairs(tris, group, owner >= 0)
        lo, hi = owner[pairs[:, 0]], owner[pairs[:, 1]]
        reject = np.zeros(len(cand), bool)
        reject[lo[(lo >= 0) & (hi < 0)]] = True  # overlaps the chart it joins
        reject[hi[(hi >= 0) & (lo < 0)]] = True
        both = (lo >= 0) & (hi >= 0) & (lo != hi)
        reject[np.maximum(lo[both], hi[both])] = True  # of two small charts, the first joins
        fine &= ~reject
        if not fine.any():
            continue
        keep = fine[which]
        member, moved = member[keep], moved[keep]
        uv[faces[member].reshape(-1)] = moved.reshape(-1, 2)
        # The edge's two vertices welded to the other chart's.
        weld = np.arange(len(uv))
        weld[fs[fine]] = gs[fine]
        weld[fe[fine]] = ge[fine]
        faces = weld[faces]
        joined_faces += len(member)
    if joined_faces:
        # Layout vertices no face uses any more (the welded ones) are dropped.
        used, inverse = np.unique(faces, return_inverse=True)
        faces, uv, vmap = inverse.reshape(-1, 3), uv[used], vmap[used]
    return vmap, faces, uv, joined_faces


#: Charts of at most this many faces are joined to a neighbour (``join_small_charts``).
SMALL_CHART = 8
#: Rounds of ``join_small_charts``, and how far a joined chart's texels per unit length may
#: be from the layout's median (a ratio).
JOIN_ROUNDS = 3
JOIN_SCALE = 1.25


def _charts_of_their_own(vmap: np.ndarray, faces: np.ndarray, uv: np.ndarray, which: np.ndarray,
                         triangles: np.ndarray, right: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Faces ``which`` moved onto three vertices each, with UV triangles ``triangles``
    ((k, 3, 2) texels, any position), side by side right of u = ``right`` a texel apart, so
    none touches another or the layout: the re-pack (``add_uv_mesh``) welds UVs by position
    into its charts, so a face left on its chart's UVs would stay in that chart."""
    flat = triangles.copy()
    width = flat[:, :, 0].max(axis=1) - flat[:, :, 0].min(axis=1)
    offset = right + 2.0 + np.concatenate([[0.0], np.cumsum(width[:-1] + 1.0)]) - flat[:, :, 0].min(axis=1)
    flat[:, :, 0] += offset[:, None]
    new = len(uv) + np.arange(3 * len(which)).reshape(-1, 3)
    faces = faces.copy()
    old = faces[which]
    faces[which] = new
    return np.concatenate([vmap, vmap[old].reshape(-1)]), faces, np.concatenate([uv, flat.reshape(-1, 2)])


def split_overlapping_charts(vmap: np.ndarray, faces: np.ndarray,
                             uv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Give a chart of their own to faces whose UV triangle overlaps another of its chart.

    xatlas's parametrisation of a chart is not always one-to-one: beetle's chart of 173 faces
    folds one face's interior over another's, with every face wound the same way (no flipped
    triangle, so xatlas keeps the chart), and beast's does the same. Such a chart covers
    texels twice in every pack. Here the interiors are tested exactly (``overlapping_pairs``)
    and the fewest faces that leave no overlap (greedily: the face in most overlapping pairs,
    the smaller on a tie) are moved to the right of the layout with their UV shape, to be
    packed as charts of one face. Charts are the faces sharing layout vertices (xatlas gives
    each chart vertices of its own); overlaps between charts are the packer's business.

    vmap : (k,) int64 layout vertex -> mesh vertex.  faces : (m, 3) int64 into the layout's
    vertices.  uv : (k, 2) float64 layout UVs in texels. Returns (vmap, faces, uv, faces
    moved); inputs are not modified.
    """
    t = uv[faces]
    area = _areas(t)
    usable = np.flatnonzero(area > 0.0)
    if len(usable) < 2:
        return vmap, faces, uv, 0
    chart = _pieces(faces, len(uv))
    pairs = usable[overlapping_pairs(t[usable], chart[usable])]
    if not len(pairs):
        return vmap, faces, uv, 0
    picked: list[int] = []
    while len(pairs):
        count = np.bincount(pairs.reshape(-1), minlength=len(faces))
        most = np.flatnonzero(count == count.max())
        worst = int(most[np.argmin(area[most])])
        picked.append(worst)
        pairs = pairs[(pairs != worst).all(axis=1)]
    moved = np.sort(np.asarray(picked, np.int64))
    vmap, faces, uv = _charts_of_their_own(vmap, faces, uv, moved, t[moved], t[usable][:, :, 0].max())
    return vmap, faces, uv, len(moved)


def overlapping_pairs(t: np.ndarray, group: np.ndarray, only: np.ndarray | None = None) -> np.ndarray:
    """(p, 2) int64 pairs i < j of 2-D triangles of the same ``group`` whose interiors overlap
    (with ``only``, a (m,) bool mask: just the pairs with one of those in them).

    t : (m, 3, 2) float64, of nonzero area.  group : (m,) int64.
    Candidates share a cell of a grid about one triangle across; each is decided exactly by
    the separating-axis test over the six edge normals. Each edge's projections are taken
    from its first corner, so the two corners of an edge project to exactly 0 and triangles
    that share an edge or a vertex (a chart's neighbours) never count as overlapping through
    rounding. Triangles more than ``LONG_SLIVER`` cells long (the fan of a scan's flat base,
    hundreds of cells each) are paired with every triangle on a grid of their own size
    instead: on the small grid their boxes filled whole regions of it (the relief scan's
    873 fan faces made 73% of its entries and 31 M candidates).
    """
    m = len(t)
    if m < 2:
        return np.zeros((0, 2), np.int64)
    lo, hi = t.min(axis=1), t.max(axis=1)
    extent = (hi - lo).max(axis=1)
    # Cells two triangles across: fewer entries, and few more candidates (ogre's 124k faces:
    # 0.34M entries, 0.56M candidates whose boxes meet).
    cell = 2.0 * float(np.median(extent))
    if not (cell > 0.0 and np.isfinite(cell)):
        return np.zeros((0, 2), np.int64)
    long = extent > LONG_SLIVER * cell
    i, j = _cell_candidates(lo, hi, group, np.flatnonzero(~long), cell,
                            None if only is None else np.flatnonzero(only & ~long))
    if long.any():
        slivers = np.flatnonzero(long)
        i2, j2 = _cell_candidates(lo, hi, group, np.arange(m), 2.0 * float(np.median(extent[slivers])), slivers)
        if only is not None:
            i2, j2 = i2[only[i2] | only[j2]], j2[only[i2] | only[j2]]
        i, j = np.concatenate([i, i2]), np.concatenate([j, j2])
    meet = np.ones(len(i), bool)
    for axis in range(2):  # one coordinate at a time: row gathers of (m, 2) arrays are slow
        low, high = np.ascontiguousarray(lo[:, axis]), np.ascontiguousarray(hi[:, axis])
        meet &= np.maximum(low[i], low[j]) < np.minimum(high[i], high[j])
    i, j = np.minimum(i[meet], j[meet]), np.maximum(i[meet], j[meet])
    for side in range(2):
        for e in range(3):
            # Pairs this edge's normal separates are dropped before the next axis: most
            # candidates are neighbours, which the first axes already part.
            tri = t[i] if side == 0 else t[j]
            p0, p1 = tri[:, e], tri[:, (e + 1) % 3]
            d = p1 - p0
            n = np.stack([-d[:, 1], d[:, 0]], axis=1)
            # Two products and a sum, no einsum: the products of an edge's own corners then
            # cancel exactly (an einsum may fuse or reorder them).
            qa, qb = t[i] - p0[:, None], t[j] - p0[:, None]
            pa = qa[..., 0] * n[:, None, 0] + qa[..., 1] * n[:, None, 1]
            pb = qb[..., 0] * n[:, None, 0] + qb[..., 1] * n[:, None, 1]
            overlap = np.minimum(pa.max(axis=1), pb.max(axis=1)) - np.maximum(pa.min(axis=1), pb.min(axis=1))
            # Overlaps under 1e-12 of an edge length are rounding, not area.
            apart = overlap <= 1e-12 * (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
            i, j = i[~apart], j[~apart]
    pairs = np.stack([i, j], axis=1).astype(np.int64)
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


#: A triangle whose box is more than this many of ``overlapping_pairs``'s cells long is
#: paired on a grid of its own.
LONG_SLIVER = 8.0


def _cell_candidates(lo: np.ndarray, hi: np.ndarray, group: np.ndarray, members: np.ndarray, cell: float,
                     firsts: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(i, j) int64 candidate pairs among triangles ``members`` (indices into the (m, 2) box
    corners ``lo``, ``hi``) of one ``group`` whose boxes share a cell of side ``cell``, each
    unordered pair once; with ``firsts``, only pairs with a member of ``firsts`` (itself a
    subset of ``members``). Cells grow (doubling) until the entries are about 16 per member.
    """
    while True:
        c_lo = np.floor(lo[members] / cell).astype(np.int64)
        span = np.floor(hi[members] / cell).astype(np.int64) - c_lo + 1
        cells = span.prod(axis=1)
        # Long slivers cross many cells: coarser cells keep the grid near m entries.
        if cells.sum() <= 16 * len(members) + 1024:
            break
        cell *= 2.0
    entry = np.repeat(np.arange(len(members)), cells)
    k = np.arange(len(entry)) - np.repeat(np.cumsum(cells) - cells, cells)
    cx = c_lo[entry, 0] + k % span[entry, 0]
    cy = c_lo[entry, 1] + k // span[entry, 0]
    owner = members[entry]
    order = np.lexsort((owner, cy, cx, group[owner]))
    owner, cx, cy, entry = owner[order], cx[order], cy[order], entry[order]
    g = group[owner]
    new_cell = np.ones(len(owner), bool)
    new_cell[1:] = (cx[1:] != cx[:-1]) | (cy[1:] != cy[:-1]) | (g[1:] != g[:-1])
    start = np.flatnonzero(new_cell)
    length = np.diff(np.append(start, len(owner)))
    cell_of = np.repeat(np.arange(len(start)), length)
    if firsts is None:
        # Every entry paired with the later entries of its cell.
        later = np.repeat(length, length) - (np.arange(len(owner)) - np.repeat(start, length)) - 1
        a = np.repeat(np.arange(len(owner)), later)
        b = a + 1 + (np.arange(len(a)) - np.repeat(np.cumsum(later) - later, later))
    else:
        # Every entry of ``firsts`` paired with every other entry of its cell; a pair of two
        # of ``firsts`` is met twice, and kept once (the lower index first).
        is_first = np.zeros(len(lo), bool)
        is_first[firsts] = True
        of_firsts = np.flatnonzero(is_first[owner])
        others = length[cell_of[of_firsts]]
        a = np.repeat(of_firsts, others)
        b = np.repeat(start[cell_of[of_firsts]], others) + (np.arange(len(a)) - np.repeat(np.cumsum(others) - others,
                                                                                          others))
        keep = (owner[a] != owner[b]) & ~(is_first[owner[b]] & (owner[b] < owner[a]))
        a, b = a[keep], b[keep]
    i, j = owner[a], owner[b]
    # Each pair once: in the cell of the low corner of the two boxes' overlap (floor is
    # monotonic, so that cell is the larger of the two boxes' first cells).
    first = np.zeros((len(lo), 2), np.int64)
    first[members] = c_lo
    c_x, c_y = np.ascontiguousarray(first[:, 0]), np.ascontiguousarray(first[:, 1])
    home = (np.maximum(c_x[i], c_x[j]) == cx[a]) & (np.maximum(c_y[i], c_y[j]) == cy[a])
    return i[home], j[home]


#: At most this many xatlas meshes: pieces are grouped, largest first, so that a triangle
#: soup of 100,000 pieces does not become 100,000 meshes (more where a piece is cut into
#: blocks: one mesh per BLOCK_FACES faces).
MAX_MESHES = 16
#: Pieces joined by vertex indices are used while there are at most this many of them;
#: beyond that the mesh is split at every face or so (a per-face OBJ), and pieces are
#: joined by vertex positions instead.
MAX_INDEX_PIECES = 64
#: A piece of more faces than this is charted in blocks of at most BLOCK_FACES faces, each
#: its own xatlas mesh. xatlas's time to chart one mesh grows much faster than its faces: a
#: 97k-face scan in one piece (tests/scan_meshes.py, 3,800 charts) takes 31.9 s, and cut
#: into 2, 4, 8 blocks 13.7, 7.4, 5.3 s, on one core, with as many charts (3,834, 3,799,
#: 3,799). A cut is a seam that xatlas's charts would not all have had, so pieces up to
#: this size (the rocker arm's 20k faces, 43 charts, 53 in two blocks) stay whole.
MAX_PIECE_FACES = 32768
BLOCK_FACES = 16384
#: Meshes of more faces than this are charted in batches of about this many (several xatlas
#: meshes each, charted in parallel), with progress reported between: xatlas's generate
#: holds Python for its whole run.
BATCH_FACES = 65536


def _pieces(faces: np.ndarray, vertex_count: int) -> np.ndarray:
    """(m,) int64 label of the connected piece of each face: faces sharing a vertex."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    m = len(faces)
    # Faces and vertices as the nodes of one graph, a face joined to its corners.
    graph = coo_matrix((np.ones(3 * m), (np.repeat(np.arange(m), 3), m + faces.reshape(-1))),
                       shape=(m + vertex_count,) * 2)
    return connected_components(graph, directed=False)[1][:m]


def piece_groups(positions: np.ndarray, faces: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The mesh's connected pieces, those of more than ``MAX_PIECE_FACES`` faces cut into
    blocks (``_blocks``), in groups of about equal face counts: [(face indices, sorted vertex
    indices)] per group, each (k,) int64. At most ``MAX_MESHES`` groups, or one per
    ``BLOCK_FACES`` faces where that is more; two blocks of one piece never share a group
    (xatlas would join them again at their shared vertices).

    Pieces are joined by shared vertex indices: where the source split its vertices (the
    seams of the UVs it had), xatlas then charts each side on its own, which is much faster
    on a dense mesh (beast: 64,618 faces in 20 pieces, 11 s of charting in one mesh, 4 s in
    pieces) and keeps charts to seams an artist chose. A mesh split into more than
    ``MAX_INDEX_PIECES`` such pieces (every face on its own vertices, as some exporters
    write) is joined by vertex positions instead. Deterministic.
    """
    m = len(faces)
    if m == 0:
        return [(np.zeros(0, np.int64), np.zeros(0, np.int64))]
    label = _pieces(faces, len(positions))
    if label.max() + 1 > MAX_INDEX_PIECES:
        _, weld = np.unique(positions, axis=0, return_inverse=True)
        weld = weld.reshape(-1)
        label = _pieces(weld[faces], int(weld.max()) + 1)
    sizes = np.bincount(label)
    # Units to group: the pieces, a large one replaced by its blocks; ``parent`` is the
    # piece a unit came from.
    unit = label.copy()
    parents = list(range(len(sizes)))
    for big in np.flatnonzero(sizes > MAX_PIECE_FACES):
        members = np.flatnonzero(label == big)
        blocks = _blocks(positions[faces[members]].mean(axis=1), -(-len(members) // BLOCK_FACES))
        unit[members[blocks > 0]] = len(parents) + blocks[blocks > 0] - 1
        parents += [int(big)] * int(blocks.max())
    parent = np.asarray(parents)
    sizes = np.bincount(unit, minlength=len(parent))
    units = np.flatnonzero(sizes)
    count = min(max(MAX_MESHES, -(-m // BLOCK_FACES)), len(units))
    # Largest unit first into the group with the fewest faces so far (ties: lowest index),
    # among the groups holding no other block of its piece.
    load = np.zeros(count, np.int64)
    holds: list[set[int]] = [set() for _ in range(count)]
    group_of = np.zeros(len(sizes), np.int64)
    cut = np.bincount(parent, minlength=len(parent)) > 1  # pieces cut into blocks
    for u in units[np.argsort(-sizes[units], kind="stable")]:
        piece = int(parent[u])
        if cut[piece]:
            g = min((g for g in range(count) if piece not in holds[g]), key=lambda g: (load[g], g))
            holds[g].add(piece)
        else:
            g = int(np.argmin(load))
        group_of[u] = g
        load[g] += sizes[u]
    face_group = group_of[unit]
    return [(np.flatnonzero(face_group == g), np.unique(faces[face_group == g])) for g in range(count)]


def _blocks(centres: np.ndarray, count: int) -> np.ndarray:
    """(n,) int64 block 0 .. count - 1 of each face, from the (n, 3) face centres: ``count``
    blocks of equal size to within a face, by cutting across the longest side of the
    centres' box at the rank that splits the blocks in two, again in each part."""
    block = np.zeros(len(centres), np.int64)

    def cut(index: np.ndarray, first: int, k: int) -> None:
        if k == 1:
            block[index] = first
            return
        c = centres[index]
        axis = int(np.argmax(c.max(axis=0) - c.min(axis=0)))
        order = index[np.argsort(c[:, axis], kind="stable")]
        left = k // 2
        at = len(order) * left // k
        cut(order[:at], first, left)
        cut(order[at:], first + left, k - left)

    cut(np.arange(len(centres)), 0, max(1, count))
    return block


def _batches(groups: list) -> list[list[int]]:
    """The groups (``piece_groups``) in consecutive batches, as many as the mesh has
    ``BATCH_FACES`` faces (rounded up) and of about equal faces: one batch when it has no
    more faces than that."""
    sizes = np.array([len(faces_g) for faces_g, _ in groups])
    count = max(1, -(-int(sizes.sum()) // BATCH_FACES))
    # A group goes to the batch its middle face falls in.
    middle = np.cumsum(sizes) - sizes / 2.0
    batch = np.minimum((middle * count / max(sizes.sum(), 1)).astype(np.int64), count - 1)
    return [np.flatnonzero(batch == b).tolist() for b in range(count) if np.any(batch == b)]


def _chart_in_batches(positions: np.ndarray, faces: np.ndarray, normals: np.ndarray, groups: list,
                      batches: list, pack_options, report) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vmap, faces, uv) of the charts of every batch of groups, each batch one xatlas
    generate with ``pack_options`` (``report``: "charting", faces done, faces), one layout
    in texels of that pack: each batch's charts to the right of the last batch's, a few
    texels clear (the re-pack joins charts that share UV points).

    vmap : (k,) int64 layout vertex -> mesh vertex.  faces : (m, 3) int64 into the layout's
    vertices, in the mesh's face order.  uv : (k, 2) float64 texels.
    """
    import xatlas

    vmaps, uvs = [], []
    out = np.zeros((len(faces), 3), np.int64)
    vertices, right, done = 0, 0.0, 0
    report("charting", 0, len(faces))
    for batch in batches:
        chosen = [groups[g] for g in batch]
        atlas = xatlas.Atlas()
        for faces_g, vertices_g in chosen:
            local = np.searchsorted(vertices_g, faces[faces_g])
            atlas.add_mesh(positions[vertices_g].astype(np.float32), local.astype(np.uint32),
                           normals[vertices_g].astype(np.float32))
        atlas.generate(pack_options=pack_options)
        vmap, faces_b, uv, _ = _merge_meshes(atlas, chosen, len(faces))
        uv = uv * (atlas.width, atlas.height)
        uv[:, 0] += right - uv[:, 0].min(initial=0.0)
        right = float(uv[:, 0].max(initial=right)) + 4.0
        rows = np.concatenate([faces_g for faces_g, _ in chosen])
        out[rows] = faces_b[rows] + vertices
        vmaps.append(vmap)
        uvs.append(uv)
        vertices += len(uv)
        done += len(rows)
        report("charting", done, len(faces))
    return np.concatenate(vmaps), out, np.concatenate(uvs)


def _shrink(spilled: float) -> float:
    """The scale factor for the next pack after one that spilled share ``spilled`` of the
    chart area out of its first atlas. Gutters and the packer's own waste make a spill of
    share p need more than a 1 - p smaller area: the side shrinks by p (at least 4%)."""
    return min(0.96, 0.98 * (1.0 - min(spilled, 0.5)))


def _chart_sizes(uv: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(chart of each face (m,) int64, area (c,), boundary length (c,)) of a layout's charts:
    faces sharing layout vertices (xatlas gives each chart vertices of its own), areas and
    lengths in the units of ``uv`` (k, 2) float64; faces (m, 3) int64."""
    chart = _pieces(faces, len(uv))
    count = int(chart.max(initial=-1)) + 1
    area = np.bincount(chart, _areas(uv[faces]), minlength=count)
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, first, uses = np.unique(edges[:, 0] * len(uv) + edges[:, 1], return_index=True, return_counts=True)
    once = first[uses == 1]  # an edge of one face only: on its chart's boundary
    length = np.linalg.norm(uv[edges[once, 1]] - uv[edges[once, 0]], axis=1)
    return chart, area, np.bincount(np.tile(chart, 3)[once], length, minlength=count)


def _footprint(area: np.ndarray, boundary: np.ndarray, scale: float, reach: float) -> float:
    """Texels the charts take in a pack at ``scale``: each chart's area grown by ``reach``
    texels all round (its gutter and its raster's rounding), area + boundary * reach +
    pi * reach^2, summed."""
    return float(area.sum() * scale * scale + boundary.sum() * scale * reach + len(area) * math.pi * reach * reach)


def _scale_for(area: np.ndarray, boundary: np.ndarray, room: float, reach: float) -> float:
    """The scale at which ``_footprint`` is ``room`` texels; 0.0 where even charts of no size
    would not leave it."""
    a, b, c = float(area.sum()), float(boundary.sum()) * reach, len(area) * math.pi * reach * reach - room
    if c >= 0.0 or a <= 0.0:
        return 0.0
    return (-b + math.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)


def _fill(atlas, side: int) -> float:
    """The share of a side x side texture that ``atlas``'s one layout covers."""
    _, indices, uvs = atlas[0]
    uv = np.asarray(uvs, dtype=np.float64) * (atlas.width / side, atlas.height / side)
    return coverage(uv, np.asarray(indices, dtype=np.int64))[0]


@dataclasses.dataclass
class _ChartInput:
    """What xatlas charts, and how it maps back to the mesh's faces.

    positions, normals : (n, 3) float64.  faces : (k, 3) int64, the kept faces, turned where
    ``flip`` says.  keep : (m,) bool, faces given to xatlas.  original : (m,) int64, for each
    face the kept face it duplicates (itself if kept).  flip : (m,) bool, faces whose corner
    order was reversed for xatlas.  welded : (m, 3) int64, the mesh's faces on vertices
    welded by position.
    """

    positions: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    keep: np.ndarray
    original: np.ndarray
    flip: np.ndarray
    welded: np.ndarray

    def corners(self, indices: np.ndarray) -> np.ndarray:
        """(m, 3) int64 layout vertex of every corner of the mesh's faces, in the mesh's own
        corner order, from the layout's (k, 3) ``indices`` of the kept faces. A duplicate
        face takes the layout vertices of its original at the same welded vertices."""
        kept = np.asarray(indices, np.int64).reshape(-1, 3).copy()
        turned = self.flip[self.keep]
        kept[turned] = kept[turned][:, ::-1]
        out = np.empty((len(self.keep), 3), np.int64)
        out[self.keep] = kept
        dup = np.flatnonzero(~self.keep)
        if len(dup):
            orig = self.original[dup]
            # Corner j of the duplicate is the corner of its original on the same vertex.
            at = np.argmax(self.welded[orig][:, None, :] == self.welded[dup][:, :, None], axis=2)
            out[dup] = out[orig[:, None], at]
        return out


def _chart_input(mesh: MeshData) -> _ChartInput:
    """The mesh as xatlas should chart it, so that a defect does not shred the layout.

    - Hundreds of pieces: when its vertex indices split the mesh into more than
      ``MAX_INDEX_PIECES`` pieces (the DamagedHelmet: 942, split at its own UV seams; blub
      and Suzanne: a vertex per face corner), it is welded by position, with the normals
      averaged. Welded, xatlas may grow a chart across an old seam (the helmet: 662 charts
      instead of 847). A two-sided card's front and back then share vertices; xatlas charts
      them apart (tested).
    - Faces wound against their neighbours: turned for the charting (``consistent_flips``).
      xatlas cuts a chart wherever the winding flips: spot with every other face turned
      covered 3% of the texture.
    - Coincident duplicated faces (the same vertices in the same cyclic order): charted once;
      the copy gets the same UVs, as if the file had given it them (the lower face index
      then owns the texels). A face and its reverse are two sides, and charted apart. Charted twice they
      made non-manifold edges everywhere, and spot doubled covered 4%.
    """
    from aobake.mesh.orientation import consistent_flips

    unique, weld = np.unique(mesh.positions, axis=0, return_inverse=True)
    weld = weld.reshape(-1)
    welded = weld[mesh.faces]
    # A duplicate is the same three vertices in the same cyclic order: a face and its
    # reverse are a two-sided card's two sides, which see different hemispheres.
    lowest = np.argmin(welded, axis=1)
    cyclic = np.take_along_axis(welded, (lowest[:, None] + np.arange(3)) % 3, axis=1)
    _, first, group = np.unique(cyclic, axis=0, return_index=True, return_inverse=True)
    original = first[group.reshape(-1)]
    keep = original == np.arange(len(welded))
    flip = np.zeros(len(welded), bool)
    flip[keep] = consistent_flips(welded[keep])
    if _pieces(mesh.faces, len(mesh.positions)).max(initial=0) + 1 <= MAX_INDEX_PIECES:
        positions, faces, normals = mesh.positions, mesh.faces, mesh.normals
    else:
        positions, faces = unique, welded
        normals = np.zeros_like(positions)
        np.add.at(normals, weld, mesh.normals)
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        # Opposite normals at one point (a card's two sides) sum to nothing: xatlas then uses
        # the faces' own.
        normals = np.divide(normals, length, out=np.zeros_like(normals), where=length > 1e-12)
    faces = faces[keep]
    turned = flip[keep]
    faces[turned] = faces[turned][:, ::-1]
    return _ChartInput(positions, faces, normals, keep, original, flip, welded)


def _merge_meshes(atlas, groups: list, face_count: int):
    """One (vmapping, indices, uvs, atlas of each face) over all of ``atlas``'s meshes
    (``piece_groups``): vertex mapping into the whole mesh, faces in the mesh's own order.

    Where xatlas spread the charts over several atlases, the UVs of each atlas are
    normalised on their own; placing atlas i at u offset i keeps charts apart for the
    re-pack, which only needs their shapes.
    """
    vmaps, uvs = [], []
    faces = np.zeros((face_count, 3), np.int64)
    atlas_of_face = np.zeros(face_count, np.int64)
    offset = 0
    for i, (faces_g, vertices_g) in enumerate(groups):
        vmapping, indices, uv = atlas[i]
        uv = np.asarray(uv, dtype=np.float64).copy()
        if atlas.atlas_count > 1:
            which, _ = atlas.get_mesh_vertex_assignment(i)
            uv[:, 0] += np.asarray(which, dtype=np.float64)
            corners = np.asarray(indices, np.int64).reshape(-1, 3)
            atlas_of_face[faces_g] = np.asarray(which, np.int64)[corners].max(axis=1)
        vmaps.append(vertices_g[np.asarray(vmapping, dtype=np.int64)])
        faces[faces_g] = np.asarray(indices, dtype=np.int64).reshape(-1, 3) + offset
        uvs.append(uv)
        offset += len(uv)
    return np.concatenate(vmaps), faces, np.concatenate(uvs), atlas_of_face
