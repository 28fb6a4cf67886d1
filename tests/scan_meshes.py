"""Scan-like test meshes without UVs, made here (no downloads), deterministic per seed.

- ``thin_limbs``: one closed, watertight piece, a body with dozens of thin branching limbs
  (fingers on fingers), noisy like a scan. None of the shared meshes is of that kind, and it
  is the kind whose unwrap is slow: thousands of small charts in one xatlas mesh.
- ``relief``: a bumpy height field (a carved panel, a terrain scan) closed into a solid
  slab: top, four walls and a bottom, one piece.

Both are returned as ``(positions (n, 3) float64, faces (m, 3) int64)``, faces wound
outward. ``thin_limbs`` is the zero set of a field sampled on a grid, extracted by marching
tetrahedra (six tetrahedra per cube, all sharing the cube's main diagonal, so neighbouring
cubes agree on every face): the piecewise-linear zero set of a field with no zero at a grid
point is a closed 2-manifold, and it is welded by construction (a vertex per grid edge it
crosses). The largest connected piece is kept, so the mesh is one piece whatever the noise.

    python tests/scan_meshes.py thin_limbs out.ply [--faces 100000]
"""

from __future__ import annotations

import numpy as np

# Kuhn's six tetrahedra of the unit cube, corners numbered by bits (x=1, y=2, z=4): each
# runs 0 -> one axis -> two axes -> 7 along a permutation of the axes.
_TETS = np.array([[0, 1 << a, (1 << a) | (1 << b), 7]
                  for a, b in ((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))], np.int64)


def thin_limbs(faces: int = 100_000, seed: int = 0, limbs: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """A closed one-piece "creature": an ellipsoid body about 0.44 across with ``limbs`` limbs
    that bend, taper and fork twice (two fingers each time: 7 branches a limb), about
    ``faces`` triangles, a noisy surface.

    The grid spacing h follows from ``faces`` (the surface area over the triangles marching
    tetrahedra makes per h², ``TRIANGLES_PER_CELL_AREA``). Limbs are at least ``TIP_CELLS``
    cells in radius, so no limb is thinner than the grid resolves: a small mesh gets
    thicker limbs, not holes (at 100k triangles the fingertips are at that bound).
    """
    rng = np.random.default_rng(seed)
    a0, a1, r0_design, r1_design = _skeleton(rng, limbs)
    length = np.linalg.norm(a1 - a0, axis=1)
    p = 1.6  # Knud Thomsen's approximation of an ellipsoid's area
    ab, ac, bc = _BODY[0] * _BODY[1], _BODY[0] * _BODY[2], _BODY[1] * _BODY[2]
    body_area = 4 * np.pi * ((ab ** p + ac ** p + bc ** p) / 3) ** (1 / p)
    r0, r1 = r0_design, r1_design
    for _ in range(8):  # h from the area, the radii at least TIP_CELLS * h, the area again
        area = body_area + float(np.sum(np.pi * (r0 + r1) * length))
        h = float(np.sqrt(TRIANGLES_PER_CELL_AREA * area / faces))
        r0, r1 = np.maximum(r0_design, TIP_CELLS * h), np.maximum(r1_design, TIP_CELLS * h)
    low = np.minimum(np.minimum(a0 - r0[:, None], a1 - r1[:, None]).min(axis=0), -_BODY) - 4 * h
    high = np.maximum(np.maximum(a0 + r0[:, None], a1 + r1[:, None]).max(axis=0), _BODY) + 4 * h
    shape = np.ceil((high - low) / h).astype(np.int64) + 1
    field = _field(low, h, shape, (a0, a1, r0, r1), rng)
    positions, tris = _largest_piece(*_marching_tetrahedra(field, low, h))
    return _scanner_noise(_relaxed(positions, tris), tris, SCAN_NOISE * h, rng), tris


#: The body's semi-axes.
_BODY = np.array([0.22, 0.17, 0.15])
#: Triangles per h² of surface that marching tetrahedra gives on a grid of spacing h (measured
#: on this generator's meshes).
TRIANGLES_PER_CELL_AREA = 8.8
#: The scanner's error along the normal (one standard deviation), in grid cells.
SCAN_NOISE = 0.18
#: Rounds of ``_relaxed``.
RELAX_ROUNDS = 5
#: The least limb radius in grid cells (the tube then always holds grid points along its
#: axis, sqrt(3)/2 cells being the farthest any point is from one, so it never breaks).
TIP_CELLS = 1.5


def _skeleton(rng, limbs: int):
    """(start (k, 3), end (k, 3), start radius (k,), end radius (k,)) of the limb segments:
    each limb leaves the body in a random direction, bends a little per
    segment and tapers; at its end it forks into two thinner ones, twice."""
    a0, a1, r0, r1 = [], [], [], []

    def grow(start, direction, radius, depth):
        p, d, r = start, direction, radius
        for _ in range(3):
            d = d + 0.3 * rng.standard_normal(3)
            d /= np.linalg.norm(d)
            q = p + (0.07 if depth == 0 else 0.045) * d
            a0.append(p), a1.append(q), r0.append(r), r1.append(0.95 * r)
            p, r = q, 0.95 * r
        if depth < 2:
            for _ in range(2):
                side = d + 0.8 * rng.standard_normal(3)
                grow(p, side / np.linalg.norm(side), 0.85 * r, depth + 1)

    for _ in range(limbs):
        d = rng.standard_normal(3)
        d /= np.linalg.norm(d)
        # From just inside the body's surface along d.
        grow(0.9 * d / np.sqrt(np.sum((d / _BODY) ** 2)), d, 0.04, 0)
    return np.array(a0), np.array(a1), np.array(r0), np.array(r1)


def _field(low, h: float, shape, segments, rng) -> np.ndarray:
    """(nx, ny, nz) float32 signed field, negative inside: the ellipsoid body and the
    tapered segments joined by a smooth minimum, plus a bumpy noise of a few cells' size."""
    nx, ny, nz = (int(s) for s in shape)
    xs = low[0] + h * np.arange(nx)
    ys = low[1] + h * np.arange(ny)
    zs = low[2] + h * np.arange(nz)
    X, Y, Z = np.meshgrid(xs, ys, zs, indexing="ij")
    radii = _BODY
    # An ellipsoid's distance, roughly: (|p / radii| - 1) times the smallest radius.
    f = ((np.sqrt((X / radii[0]) ** 2 + (Y / radii[1]) ** 2 + (Z / radii[2]) ** 2) - 1.0) * radii.min()).astype(
        np.float32)
    del X, Y, Z
    a0, a1, r0, r1 = segments
    k = 2.0 * h  # the blend's width at the joints
    for p, q, ra, rb in zip(a0, a1, r0, r1):
        margin = max(ra, rb) + k + 2 * h
        lo = np.maximum(np.floor((np.minimum(p, q) - margin - low) / h).astype(int), 0)
        hi = np.minimum(np.ceil((np.maximum(p, q) + margin - low) / h).astype(int) + 1, shape)
        sub = np.stack(np.meshgrid(xs[lo[0]:hi[0]], ys[lo[1]:hi[1]], zs[lo[2]:hi[2]], indexing="ij"), -1)
        d = q - p
        t = np.clip(((sub - p) @ d) / float(d @ d), 0.0, 1.0)
        dist = np.linalg.norm(sub - (p + t[..., None] * d), axis=-1) - (ra + (rb - ra) * t)
        block = f[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
        blend = np.maximum(k - np.abs(block - dist), 0.0) / k
        f[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = np.minimum(block, dist) - blend * blend * k / 4
    # Scan noise: a coarse random lattice upsampled (a few cells across), a fifth of a cell deep.
    from scipy.ndimage import zoom

    coarse = rng.standard_normal(tuple(max(2, s // 3) for s in shape)).astype(np.float32)
    noise = zoom(coarse, np.array(shape) / np.array(coarse.shape), order=1)[:nx, :ny, :nz]
    f += (0.2 * h) * noise
    # No zero on a grid point: the zero set is then a manifold, and no vertex sits on a corner.
    f[np.abs(f) < 1e-7 * h] = 1e-7 * h
    return f


def _marching_tetrahedra(field: np.ndarray, low, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(positions, faces) of the zero set of the piecewise-linear interpolant of ``field``
    over Kuhn's tetrahedra of each grid cube, welded (a vertex per crossed grid edge) and
    wound with the field's gradient (outward when negative is inside)."""
    nx, ny, nz = field.shape
    inside = field < 0
    # Cubes whose corners do not all agree.
    corners = [inside[dx:nx - 1 + dx, dy:ny - 1 + dy, dz:nz - 1 + dz]
               for dz in (0, 1) for dy in (0, 1) for dx in (0, 1)]
    count = np.sum(corners, axis=0, dtype=np.int8)
    cx, cy, cz = np.nonzero((count > 0) & (count < 8))
    corner_offsets = np.array([[(c >> 0) & 1, (c >> 1) & 1, (c >> 2) & 1] for c in range(8)])
    # (cubes, 6 tets, 4 corners) grid point indices.
    base = np.stack([cx, cy, cz], 1)
    points = base[:, None, None, :] + corner_offsets[_TETS][None]
    flat_index = (points[..., 0] * ny + points[..., 1]) * nz + points[..., 2]
    flat_index = flat_index.reshape(-1, 4)
    values = field.reshape(-1)[flat_index].astype(np.float64)
    neg = values < 0
    n_in = neg.sum(axis=1)
    xyz = points.reshape(-1, 4, 3).astype(np.float64) * h + low

    def cut(i, j, rows):
        """Vertex key and position where edge (i, j) of tetrahedra ``rows`` crosses zero."""
        a, b = flat_index[rows, i], flat_index[rows, j]
        va, vb = values[rows, i], values[rows, j]
        s = va / (va - vb)
        pos = xyz[rows, i] + s[:, None] * (xyz[rows, j] - xyz[rows, i])
        return np.minimum(a, b) * (nx * ny * nz) + np.maximum(a, b), pos

    keys, positions, tri_keys, toward = [], [], [], []
    rows_all = np.arange(len(values))
    # One corner apart (inside alone, or outside alone): a triangle.
    for lone_in in (True, False):
        rows = rows_all[(n_in == 1) if lone_in else (n_in == 3)]
        side = neg[rows] if lone_in else ~neg[rows]
        lone = np.argmax(side, axis=1)
        others = np.sort(np.where(side, 9, np.arange(4)), axis=1)[:, :3]
        tri = []
        for c in range(3):
            key, pos = _cut_rows(cut, lone, others[:, c], rows)
            keys.append(key), positions.append(pos), tri.append(key)
        tri_keys.append(np.stack(tri, 1))
        # From an inside corner to an outside one: the outward side of the triangle's plane.
        step = xyz[rows, others[:, 0]] - xyz[rows, lone]
        toward.append(step if lone_in else -step)
    # Two and two: a quad, in the cyclic order a0 b0 a1 b1 around the tetrahedron.
    rows = rows_all[n_in == 2]
    order = np.argsort(~neg[rows], axis=1, kind="stable")  # the two inside first
    i0, i1, o0, o1 = order.T
    quad = []
    for a, b in ((i0, o0), (i0, o1), (i1, o1), (i1, o0)):
        key, pos = _cut_rows(cut, a, b, rows)
        keys.append(key), positions.append(pos), quad.append(key)
    q = np.stack(quad, 1)
    tri_keys += [q[:, [0, 1, 2]], q[:, [0, 2, 3]]]
    step = xyz[rows, o0] - xyz[rows, i0]
    toward += [step, step]
    unique, first = np.unique(np.concatenate(keys), return_index=True)
    verts = np.concatenate(positions)[first]
    tris = np.searchsorted(unique, np.concatenate(tri_keys))
    # The triangle lies in the zero plane of the tetrahedron's linear field, which separates
    # its inside corners from its outside ones: wound so its normal points outside.
    p = verts[tris]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    turn = np.einsum("ij,ij->i", normal, np.concatenate(toward)) < 0
    tris[turn] = tris[turn][:, ::-1]
    return verts, tris.astype(np.int64)


def _cut_rows(cut, i, j, rows):
    """``cut`` for per-row corner indices ``i``, ``j`` (arrays over ``rows``)."""
    key = np.empty(len(rows), np.int64)
    pos = np.empty((len(rows), 3))
    for a in range(4):
        for b in range(4):
            sel = (i == a) & (j == b)
            if sel.any():
                key[sel], pos[sel] = cut(a, b, rows[sel])
    return key, pos


def _relaxed(positions: np.ndarray, faces: np.ndarray, rounds: int = RELAX_ROUNDS) -> np.ndarray:
    """``positions`` moved ``rounds`` times half-way to their neighbours' mean, along the
    surface only (the move's part along the vertex normal removed): marching tetrahedra's
    slivers (a vertex near a grid point makes faces of almost no area, which xatlas leaves
    uncharted) become the fairly even triangles of a scanner's mesh, on the same surface."""
    n = len(positions)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    degree = np.bincount(edges[:, 0], minlength=n).astype(np.float64)
    p = positions.copy()
    for _ in range(rounds):
        mean = np.zeros_like(p)
        np.add.at(mean, edges[:, 0], p[edges[:, 1]])
        step = mean / degree[:, None] - p
        normal = _vertex_normals(p, faces)
        step -= np.einsum("ij,ij->i", step, normal)[:, None] * normal
        p += 0.5 * step
    return p


def _vertex_normals(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n, 3) unit area-weighted vertex normals (zero where a vertex has no face)."""
    corner = positions[faces]
    face_normal = np.cross(corner[:, 1] - corner[:, 0], corner[:, 2] - corner[:, 0])
    normal = np.zeros_like(positions)
    for c in range(3):
        np.add.at(normal, faces[:, c], face_normal)
    return normal / np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)


def _scanner_noise(positions: np.ndarray, faces: np.ndarray, depth: float, rng) -> np.ndarray:
    """``positions`` each moved along its vertex normal by a normal deviate times ``depth``:
    a scanner's per-point error, which makes the surface's normals noisy at the scale of
    a triangle (and xatlas's charts small, as on a real scan)."""
    normal = _vertex_normals(positions, faces)
    return positions + (depth * rng.standard_normal(len(positions)))[:, None] * normal


def _largest_piece(positions: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The faces of the largest piece (faces sharing an edge or vertex) and only the
    vertices they use."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    m, n = len(faces), len(positions)
    graph = coo_matrix((np.ones(3 * m), (np.repeat(np.arange(m), 3), m + faces.reshape(-1))), shape=(m + n,) * 2)
    label = connected_components(graph, directed=False)[1][:m]
    keep = faces[label == np.argmax(np.bincount(label))]
    used, local = np.unique(keep, return_inverse=True)
    return positions[used], local.reshape(-1, 3).astype(np.int64)


def relief(faces: int = 100_000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A scanned relief closed into a solid: a unit square of bumpy height field (noise of
    three octaves, a relief's depth 0.06 at most) on a slab 0.05 thick, with walls of
    ``WALL_ROWS`` rows and a flat bottom (a fan from its centre), one closed piece of about
    ``faces`` triangles, with a scanner's noise on the top (``RELIEF_NOISE`` of a grid step)."""
    from scipy.ndimage import zoom

    rng = np.random.default_rng(seed)
    # 2 m^2 faces on top (m = n - 1), and 2 WALL_ROWS + 1 per edge of the 4 m around (walls, bottom).
    per_edge = 4 * (2 * WALL_ROWS + 1)
    n = int((-per_edge + np.sqrt(per_edge ** 2 + 8 * faces)) / 4) + 1
    t = np.linspace(0.0, 1.0, n)
    height = np.zeros((n, n))
    for cells, depth in ((4, 0.03), (12, 0.02), (40, 0.01)):
        coarse = rng.standard_normal((cells + 1, cells + 1))
        height += depth * zoom(coarse, n / (cells + 1), order=3)[:n, :n]
    height -= height.min()
    step = 1.0 / (n - 1)
    height += RELIEF_NOISE * step * rng.standard_normal((n, n))
    x, y = np.meshgrid(t, t, indexing="ij")
    top = np.stack([x, y, 0.05 + height], -1).reshape(-1, 3)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    top_faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    # The boundary ring, counter-clockwise seen from above.
    ring = np.concatenate([idx[:-1, 0], idx[-1, :-1], idx[:0:-1, -1], idx[0, :0:-1]])
    k = len(ring)
    positions = [top]
    rows = [ring]
    for r in range(1, WALL_ROWS + 1):
        z = top[ring, 2] * (1.0 - r / WALL_ROWS)
        level = np.column_stack([top[ring, 0], top[ring, 1], z])
        rows.append(len(np.concatenate(positions)) + np.arange(k))
        positions.append(level)
    wall = []
    for upper, lower in zip(rows[:-1], rows[1:]):
        u0, u1 = upper, np.roll(upper, -1)
        l0, l1 = lower, np.roll(lower, -1)
        # Outward: the ring runs counter-clockwise from above, so (u0, l0, l1) faces out.
        wall += [np.stack([u0, l0, l1], 1), np.stack([u0, l1, u1], 1)]
    centre = len(np.concatenate(positions))
    positions.append([[0.5, 0.5, 0.0]])
    bottom = rows[-1]
    fan = np.stack([np.full(k, centre), np.roll(bottom, -1), bottom], 1)
    return np.concatenate(positions).astype(np.float64), np.concatenate([top_faces, *wall, fan]).astype(np.int64)


#: The scanner's error on ``relief``'s top (one standard deviation), in grid steps: 1,260
#: charts at 100k faces (0.18 gave 747 charts and took xatlas 194 s, 0.5 gave 4,379).
RELIEF_NOISE = 0.3
#: Rows of faces up each wall of ``relief``.
WALL_ROWS = 3
