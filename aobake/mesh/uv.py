"""UV layout: keep the artist's UVs, or unwrap with xatlas into exactly one width x height atlas.

xatlas is imported only here and only when a mesh is actually unwrapped.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from aobake.errors import UVError
from aobake.geometry import MeshData


#: Below this share of the texture covered by charts, the summary says how to get more.
LOW_COVERAGE = 0.40
#: Below this coverage the unwrap grows the charts (each try costs a re-pack).
GROW_BELOW = 0.45


def needs_unwrap(mesh: MeshData, force: bool) -> bool:
    return force or mesh.uv is None


def coverage(uv: np.ndarray, faces: np.ndarray) -> tuple[float, int]:
    """(share of the unit square the UV triangles cover, faces with zero UV area).
    uv : (n, 2) float64.  faces : (m, 3) int64. Overlaps count twice (an atlas has none)."""
    t = uv[faces]
    area2 = np.abs((t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
                   - (t[:, 2, 0] - t[:, 0, 0]) * (t[:, 1, 1] - t[:, 0, 1]))
    return float(area2.sum() / 2.0), int(np.count_nonzero(area2 == 0.0))


def unwrap(mesh: MeshData, res: int | tuple[int, int], padding: int) -> MeshData:
    """Return a copy of ``mesh`` with a fresh xatlas layout for a ``res`` x ``res`` texture, or
    a ``(width, height)`` one.

    ``PackOptions.resolution`` alone does not bound the atlas size in xatlas; it is exact only
    when ``texels_per_unit`` is set as well, and then charts may spill into several atlases
    (docs/conventions.md (c)). Computing the charts is the slow part (tens of seconds for
    60k triangles), and the Python binding cannot re-pack charts it computed, so the charts
    are computed once and then re-packed as a UV mesh (``add_uv_mesh``, about a second),
    shrinking their scale until they fit one ``res`` x ``res`` atlas, then, when they cover
    less than ``GROW_BELOW`` of it, growing it (a bisection) while they still fit. The
    mesh's connected pieces are charted as separate xatlas meshes (``piece_groups``), and
    faces xatlas leaves uncharted get charts of their own (``chart_missed_faces``). Charts
    are res/256 texels apart (2 to ``padding``; less when the texture is too small for that:
    the gutter used is in ``warnings["unwrap_padding"]`` then). Face order is preserved;
    seam vertices are duplicated.

    A non-square texture: xatlas packs only into squares, so the charts (in texels, square
    texels) are squeezed by S/W along u and S/H along v, S = min(W, H), packed into an S x S
    atlas without rotating them (a rotation of a squeezed chart would shear it once
    stretched back), and the atlas is stretched back to W x H: every chart keeps its shape in
    texels, and gutters are at least the square's (wider along the long side).
    """
    import xatlas

    width, height = (res, res) if isinstance(res, int) else res
    res = min(width, height)  # the side of the square xatlas packs into
    # Chart texels -> square-atlas texels; (1, 1) for a square texture.
    squeeze = np.array([res / width, res / height])

    def options(pad: int, texels_per_unit: float, rotate: bool = True):
        pack = xatlas.PackOptions()
        pack.resolution = res
        pack.padding = pad
        pack.bilinear = True
        pack.texels_per_unit = texels_per_unit
        if not rotate:
            pack.rotate_charts = False
            pack.rotate_charts_to_axis = False
        return pack

    def pack(scale: float, pad: int):
        """The charts re-packed at ``scale`` texels per first-layout texel, or None if they
        do not fit one res x res atlas."""
        atlas = xatlas.Atlas()
        atlas.add_uv_mesh((uv_texels * scale * squeeze).astype(np.float32), np.asarray(faces1, np.uint32))
        atlas.generate(pack_options=options(pad, 1.0, rotate=width == height))
        return atlas if atlas.atlas_count == 1 and atlas.width <= res and atlas.height <= res else None

    # Gutters in proportion to the texture (2 texels at 512², 4 at 1024², 8 at 2048²), at most
    # the bake's padding: thousands of charts of a dense scan cannot each afford 8 texels.
    gutter = max(1, min(padding, max(2, res // 256)))
    try:
        charts = xatlas.Atlas()
        # One xatlas mesh per group of connected pieces: xatlas charts its meshes in
        # parallel, and no chart can cross from one piece to another anyway.
        groups = piece_groups(mesh.positions, mesh.faces)
        for faces_g, vertices_g in groups:
            local = np.searchsorted(vertices_g, mesh.faces[faces_g])
            charts.add_mesh(mesh.positions[vertices_g].astype(np.float32), local.astype(np.uint32),
                            mesh.normals[vertices_g].astype(np.float32))
        charts.generate(pack_options=options(gutter, 0.0))
        vmap1, faces1, uv1 = _merge_meshes(charts, groups, len(mesh.faces))
        # Chart UVs in texels of that first, unconstrained layout.
        uv_texels = np.asarray(uv1, dtype=np.float64) * (charts.width, charts.height)
        vmap1, faces1, uv_texels, uncharted = chart_missed_faces(mesh.positions, np.asarray(vmap1, np.int64),
                                                                 np.asarray(faces1, np.int64), uv_texels)
        start = min(width / max(charts.width, 1), height / max(charts.height, 1))
        pad = gutter
        while True:
            scale = start
            for _ in range(24):
                atlas = pack(scale, pad)
                if atlas is not None:
                    break
                scale *= 0.95
            else:
                if pad <= 1:
                    raise UVError(f"{mesh.source or mesh.name}: could not fit the charts into one {width}x{height} "
                                  "atlas; raise --res")
                # Small textures cannot afford wide gutters: halve the padding.
                pad //= 2
                continue
            break
        # The first layout's density is xatlas's guess. Where it leaves much of the texture
        # empty (many small charts: a dense scan), grow the charts while they still fit; the
        # gutters stay fixed in texels, so larger charts waste less of the texture. Each try
        # is a re-pack, so a layout that already fills the texture is kept as it is.
        low, high = scale, scale * 2.5
        for _ in range(6):
            if _fill(atlas, res) >= GROW_BELOW:
                break
            mid = math.sqrt(low * high)
            grown = pack(mid, pad)
            if grown is None:
                high = mid
            else:
                low, atlas = mid, grown
        vmap2, indices, uvs = atlas[0]
    except (RuntimeError, ValueError) as exc:
        raise UVError(f"{mesh.source or mesh.name}: xatlas could not unwrap the mesh ({exc})") from exc

    # The packed atlas is at most res x res; rescale so one UV unit is exactly the texture
    # (for a non-square one, this also stretches the squeezed charts back).
    uv = np.asarray(uvs, dtype=np.float64)
    uv[:, 0] *= atlas.width / res
    uv[:, 1] *= atlas.height / res
    # xatlas's v runs down the image; MeshData's runs up.
    uv[:, 1] = 1.0 - uv[:, 1]
    vmapping = np.asarray(vmap1, dtype=np.int64)[np.asarray(vmap2, dtype=np.int64)]
    warnings = dict(mesh.warnings)
    if pad != gutter:
        warnings["unwrap_padding"] = pad
    if uncharted:
        warnings["unwrap_faces_charted_alone"] = uncharted
    return dataclasses.replace(
        mesh,
        warnings=warnings,
        tangents=None,  # the file's tangents belong to the file's UVs
        positions=mesh.positions[vmapping],
        normals=mesh.normals[vmapping],
        faces=np.asarray(indices, dtype=np.int64),
        uv=uv,
    )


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
    t = uv[faces]
    area2 = 0.5 * np.abs((t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
                         - (t[:, 2, 0] - t[:, 0, 0]) * (t[:, 1, 1] - t[:, 0, 1]))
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
    # Side by side to the right of the layout, a texel apart, so none overlaps another.
    width = flat[:, :, 0].max(axis=1) - flat[:, :, 0].min(axis=1)
    offset = uv[:, 0].max() + 2.0 + np.concatenate([[0.0], np.cumsum(width[:-1] + 1.0)]) - flat[:, :, 0].min(axis=1)
    flat[:, :, 0] += offset[:, None]
    new = len(uv) + np.arange(3 * len(missed)).reshape(-1, 3)
    faces = faces.copy()
    old = faces[missed]
    faces[missed] = new
    return (np.concatenate([vmap, vmap[old].reshape(-1)]), faces,
            np.concatenate([uv, flat.reshape(-1, 2)]), len(missed))


def _fill(atlas, res: int) -> float:
    """The share of a res x res texture that ``atlas``'s one layout covers."""
    _, indices, uvs = atlas[0]
    uv = np.asarray(uvs, dtype=np.float64) * (atlas.width / res, atlas.height / res)
    return coverage(uv, np.asarray(indices, dtype=np.int64))[0]


#: At most this many xatlas meshes: pieces are grouped, largest first, so that a triangle
#: soup of 100,000 pieces does not become 100,000 meshes.
MAX_MESHES = 16
#: Pieces joined by vertex indices are used while there are at most this many of them;
#: beyond that the mesh is split at every face or so (a per-face OBJ), and pieces are
#: joined by vertex positions instead.
MAX_INDEX_PIECES = 64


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
    """The mesh's connected pieces in at most ``MAX_MESHES`` groups of about equal face
    counts: [(face indices, sorted vertex indices)] per group, each (k,) int64.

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
    pieces = np.flatnonzero(sizes)
    count = min(MAX_MESHES, len(pieces))
    # Largest piece first into the group with the fewest faces so far (ties: lowest index).
    load = np.zeros(count, np.int64)
    group_of = np.zeros(len(sizes), np.int64)
    for piece in pieces[np.argsort(-sizes[pieces], kind="stable")]:
        g = int(np.argmin(load))
        group_of[piece] = g
        load[g] += sizes[piece]
    face_group = group_of[label]
    return [(np.flatnonzero(face_group == g), np.unique(faces[face_group == g])) for g in range(count)]


def _merge_meshes(atlas, groups: list, face_count: int):
    """One (vmapping, indices, uvs) over all of ``atlas``'s meshes (``piece_groups``): vertex
    mapping into the whole mesh, faces in the mesh's own order.

    Where xatlas spread the charts over several atlases, the UVs of each atlas are
    normalised on their own; placing atlas i at u offset i keeps charts apart for the
    re-pack, which only needs their shapes.
    """
    vmaps, uvs = [], []
    faces = np.zeros((face_count, 3), np.int64)
    offset = 0
    for i, (faces_g, vertices_g) in enumerate(groups):
        vmapping, indices, uv = atlas[i]
        uv = np.asarray(uv, dtype=np.float64).copy()
        if atlas.atlas_count > 1:
            which, _ = atlas.get_mesh_vertex_assignment(i)
            uv[:, 0] += np.asarray(which, dtype=np.float64)
        vmaps.append(vertices_g[np.asarray(vmapping, dtype=np.int64)])
        faces[faces_g] = np.asarray(indices, dtype=np.int64).reshape(-1, 3) + offset
        uvs.append(uv)
        offset += len(uv)
    return np.concatenate(vmaps), faces, np.concatenate(uvs)
