"""UV rasterisation: coverage, barycentrics, the row/v convention, border texels."""

import numpy as np

from aobake.core.raster import BORDER_INSET, rasterize


def _quad(u0, v0, u1, v1):
    uv = np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]], float)
    return uv, np.array([[0, 1, 2], [0, 2, 3]])


def test_lower_half_uvs_fill_lower_half_of_image():
    uv, f = _quad(0, 0, 1, 0.5)
    ts = rasterize(uv, f, (16, 16))
    m = ts.mask()
    assert m[8:].all() and not m[:8].any()  # row 0 is the top of the image, v = 1


def test_left_top_quadrant():
    uv, f = _quad(0, 0.5, 0.5, 1)
    m = rasterize(uv, f, (8, 8)).mask()
    assert m[:4, :4].all() and m.sum() == 16


def test_barycentrics_reproduce_texel_centres():
    rng = np.random.default_rng(0)
    uv = rng.random((3, 2)) * 0.8 + 0.1
    f = np.array([[0, 1, 2]])
    h = w = 64
    ts = rasterize(uv, f, (h, w))
    assert np.all(ts.bary >= 0) and np.allclose(ts.bary.sum(1), 1)
    p = ts.bary @ uv
    rows, cols = ts.index // w, ts.index % w
    centre = np.stack([(cols + 0.5) / w, 1 - (rows + 0.5) / h], -1)
    d = np.linalg.norm(p - centre, axis=1) * w
    # Inside texels bake their centre; border texels the nearest triangle point (< half a
    # diagonal), moved BORDER_INSET of the way to the centroid, strictly inside the face.
    reach = np.linalg.norm(uv - uv.mean(0), axis=1).max() * w
    assert np.all(d < np.sqrt(0.5) + BORDER_INSET * reach + 1e-9)
    border = d > 1e-9
    assert np.all(ts.bary[border] >= BORDER_INSET / 3 * (1 - 1e-9))
    e1, e2 = uv[1] - uv[0], uv[2] - uv[0]
    area = 0.5 * abs(e1[0] * e2[1] - e1[1] * e2[0]) * h * w
    inside = np.sum(d < 1e-9)
    assert abs(inside - area) < 2 * 3 * w  # centres inside ~ area, up to the perimeter
    assert ts.count > area  # border texels are baked too


def test_every_partly_covered_texel_is_baked():
    """Brute force: a texel overlaps the triangle iff a dense grid of points in it hits it."""
    uv = np.array([[0.13, 0.21], [0.71, 0.33], [0.37, 0.86]])
    f = np.array([[0, 1, 2]])
    n = 32
    m = rasterize(uv, f, (n, n)).mask()
    s = (np.arange(16) + 0.5) / 16
    tri = uv * n
    a, b, c = tri
    for r in range(n):
        for col in range(n):
            x = col + s[:, None] * np.ones(16)
            y = (n - r - 1) + s[None, :] * np.ones((16, 1))  # v-up texel square
            p = np.stack([x.ravel(), y.ravel()], -1)
            def edge(p0, p1):
                return (p1[0] - p0[0]) * (p[:, 1] - p0[1]) - (p1[1] - p0[1]) * (p[:, 0] - p0[0])
            e = np.stack([edge(a, b), edge(b, c), edge(c, a)])
            hit = (np.all(e > 0, axis=0) | np.all(e < 0, axis=0)).any()
            if hit:
                assert m[r, col], (r, col)


def test_overlap_and_degenerate_counts():
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]], float)
    f = np.array([[0, 1, 2], [0, 1, 2], [4, 4, 4]])
    ts = rasterize(uv, f, (8, 8))
    assert ts.degenerate_uv_faces == 1
    assert ts.overlapped > 0
    assert np.all(ts.face == 0)  # the lower face index wins, deterministically


def test_mirrored_uvs_rasterise_the_same():
    uv, f = _quad(0.1, 0.1, 0.6, 0.7)
    a = rasterize(uv, f, (32, 32))
    b = rasterize(uv, f[:, ::-1].copy(), (32, 32))
    assert np.array_equal(a.index, b.index)


def test_uvs_outside_unit_square_wrap():
    uv, f = _quad(1.0, 0.0, 1.5, 1.0)  # the right half of the next tile
    ts = rasterize(uv, f, (8, 8))
    m = ts.mask()
    assert m[:, :4].all() and not m[:, 5:].any()
    assert ts.outside_unit_faces == 2


def test_bands_partition_the_image():
    """Rasterising band by band gives exactly the texels (and barycentrics) of one pass."""
    rng = np.random.default_rng(4)
    uv = rng.random((30, 2)) * 1.4 - 0.2  # some outside [0, 1]: wrapping must agree too
    f = rng.integers(0, 30, size=(20, 3))
    whole = rasterize(uv, f, (37, 29))
    parts = [rasterize(uv, f, (37, 29), rows=(r0, min(37, r0 + 5))) for r0 in range(0, 37, 5)]
    assert np.array_equal(np.concatenate([p.index for p in parts]), whole.index)
    assert np.array_equal(np.concatenate([p.face for p in parts]), whole.face)
    assert np.allclose(np.concatenate([p.bary for p in parts]), whole.bary)
    assert sum(p.overlapped for p in parts) == whole.overlapped


# --- Overlap counts against brute force (issue 25) ------------------------------------------
# The oracles below decide "texel centre inside triangle" themselves, in UV space (float64 for
# generic layouts, exact rationals for ones whose edges run through texel centres), never with
# the rasteriser's edge functions.


def _orient(a, b, p):
    """Twice the signed area of (a, b, p), broadcast over p (..., 2)."""
    return (b[0] - a[0]) * (p[..., 1] - a[1]) - (b[1] - a[1]) * (p[..., 0] - a[0])


def _strictly_inside(tri, p):
    """(…) bool: p strictly inside the UV triangle ``tri`` (3, 2), either winding, and the
    smallest |edge function| (to check that no point lies near an edge)."""
    e = np.stack([_orient(tri[0], tri[1], p), _orient(tri[1], tri[2], p), _orient(tri[2], tri[0], p)])
    return (e > 0).all(axis=0) | (e < 0).all(axis=0), np.abs(e).min()


def _faces_containing(uv, faces, p, wraps=2):
    """(…) int: how many faces hold p strictly inside, a face counting once however many of
    its repeats (UV shifted by whole tiles, up to ``wraps`` either way) hold it."""
    count = np.zeros(p.shape[:-1], int)
    margin = np.inf
    for f in faces:
        tri = uv[f]
        hit = np.zeros(p.shape[:-1], bool)
        for i in range(-wraps, wraps + 1):
            for j in range(-wraps, wraps + 1):
                inside, m = _strictly_inside(tri - [i, j], p)
                hit |= inside
                margin = min(margin, m)
        count += hit
    return count, margin


def _centres(h, w, factor=1):
    """(h·factor, w·factor, 2) UV positions of the centres of a raster ``factor`` times finer."""
    r, c = np.mgrid[0:factor * h, 0:factor * w]
    return np.stack([(c + 0.5) / (factor * w), 1.0 - (r + 0.5) / (factor * h)], axis=-1)


def _random_layout(seed, n, lo, hi):
    rng = np.random.default_rng(seed)
    uv = rng.uniform(lo, hi, size=(3 * n, 2))
    return uv, np.arange(3 * n).reshape(n, 3)


def test_overlapping_texels_are_counted_once_each_against_brute_force():
    """Forty random triangles stacked up to many deep, some wrapping past [0, 1], on a
    non-square map: the count is the texels whose centre two or more faces hold (each texel
    once, a wrapped face once), never more than the texels there are, and the same band by
    band. (The old count added one per extra face: 1,246,448 on beast's 65,536-texel map.)"""
    h, w = 24, 40
    uv, faces = _random_layout(7, 40, -0.3, 1.3)
    count, margin = _faces_containing(uv, faces, _centres(h, w))
    assert margin > 1e-9  # no centre near an edge: the float64 oracle is exact here
    expected = int((count >= 2).sum())
    assert (count >= 3).sum() > 100  # deep stacks, where counting events overcounts
    ts = rasterize(uv, faces, (h, w))
    assert ts.overlapped == expected
    assert ts.overlapped <= ts.count <= h * w
    bands = [rasterize(uv, faces, (h, w), rows=(r0, min(h, r0 + 7))) for r0 in range(0, h, 7)]
    assert sum(b.overlapped for b in bands) == expected


def test_supersampled_overlap_counts_output_texels_against_brute_force():
    """With 3 x 3 points a texel, a texel overlaps where any of its points lies inside two
    faces: counted once per output texel, not as overlapping points / 9 (which undercounts
    texels only partly overlapped)."""
    from aobake.core.raster import rasterize_supersampled

    h, w, factor = 20, 16, 3
    uv, faces = _random_layout(11, 6, 0.05, 0.95)
    count, margin = _faces_containing(uv, faces, _centres(h, w, factor), wraps=0)
    assert margin > 1e-9
    fine = (count >= 2).reshape(h, factor, w, factor)
    expected = int(fine.any(axis=(1, 3)).sum())
    assert expected > 0 and fine.sum() < 0.9 * factor**2 * expected  # many texels only partly overlapped
    ts = rasterize_supersampled(uv, faces, (h, w), factor, (0, h))
    assert ts.overlapped == expected
    bands = [rasterize_supersampled(uv, faces, (h, w), factor, (r0, min(h, r0 + 6))) for r0 in range(0, h, 6)]
    assert sum(b.overlapped for b in bands) == expected


def _lattice_uv(points, h, w):
    """UVs of points given in texel-centre coordinates (x = column, y = row)."""
    p = np.asarray(points, float)
    return np.stack([(p[:, 0] + 0.5) / w, 1.0 - (p[:, 1] + 0.5) / h], axis=1)


def _exact_overlaps(uv, faces, h, w):
    """Texels whose centre lies inside two different faces (closed), strictly inside at least
    one, decided in exact rational arithmetic on the float UVs."""
    from fractions import Fraction

    out = np.zeros((h, w), bool)
    tris = [[(Fraction(uv[v, 0]), Fraction(uv[v, 1])) for v in f] for f in faces]
    for r in range(h):
        for c in range(w):
            p = (Fraction(2 * c + 1, 2 * w), 1 - Fraction(2 * r + 1, 2 * h))
            closed = strict = 0
            for a, b, q in tris:
                e = [(y[0] - x[0]) * (p[1] - x[1]) - (y[1] - x[1]) * (p[0] - x[0]) for x, y in ((a, b), (b, q), (q, a))]
                if all(v >= 0 for v in e) or all(v <= 0 for v in e):
                    closed += 1
                    strict += all(v > 0 for v in e) or all(v < 0 for v in e)
            out[r, c] = closed >= 2 and strict >= 1
    return out


def test_centres_on_edges_count_only_where_another_face_holds_them_inside():
    """Edges running exactly through texel centres: a quad's diagonal and a fan of five faces
    round a vertex on a centre share their edges and overlap nowhere (0 texels); a face whose
    edge runs along a row of centres inside a larger face overlaps it there too, not only
    where both hold a centre strictly inside. Ground truth: exact rationals."""
    h = w = 16
    pts = [(1, 1), (6, 1), (6, 6), (1, 6),  # quad split along the diagonal 0-2
           (10, 4), (13, 4), (12, 7), (9, 7), (7, 4), (10, 1),  # fan round vertex 4
           (8, 9), (15, 9), (8, 15), (9, 10), (13, 10), (11, 12)]  # big face, and one on row 10
    uv = _lattice_uv(pts, h, w)
    shared = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7], [4, 7, 8], [4, 8, 9], [4, 9, 5]])
    assert rasterize(uv, shared, (h, w)).overlapped == 0
    assert not _exact_overlaps(uv, shared, h, w).any()
    # Clockwise and counter-clockwise faces alike; the small face's upper edge is row 10.
    faces = np.concatenate([shared, [[10, 11, 12], [13, 15, 14]]])
    expected = _exact_overlaps(uv, faces, h, w)
    assert expected[10, 9:14].all()  # on the small face's edge, strictly inside the big one
    ts = rasterize(uv, faces, (h, w))
    assert ts.overlapped == expected.sum()


def test_shared_edges_through_centres_with_inexact_corners_overlap_nowhere():
    """930 quads, each split along a diagonal that passes through a texel centre but whose
    ends (and so UVs, on a 271 x 281 map) float cannot hold exactly: rounding must never give
    that centre to both faces as one's interior. A rule that evaluates each face's edge from
    its own corner with no tolerance reports 4 to 6 such texels on these layouts; the edge
    function is evaluated the same way from either face, so there are none."""
    rng = np.random.default_rng(0)
    cells, size = (30, 31), 9
    h, w = cells[0] * size + 1, cells[1] * size + 2
    pts, faces = [], []
    for i in range(cells[0]):
        for j in range(cells[1]):
            centre = np.array([j * size + size // 2, i * size + size // 2])
            d = rng.integers(-2, 3, size=2)
            d = d if d.any() else np.array([1, 1])
            t0, t1 = rng.uniform(0.3, 1.2, 2)
            a, b = centre - t0 * d, centre + t1 * d  # the diagonal, through the centre
            side = np.array([-d[1], d[0]]) / np.hypot(*d)
            k = len(pts)
            pts += [a, b, (a + b) / 2 + side * rng.uniform(0.5, 2), (a + b) / 2 - side * rng.uniform(0.5, 2)]
            faces += [[k, k + 1, k + 2], [k + 1, k, k + 3]]
    uv = _lattice_uv(pts, h, w)
    ts = rasterize(uv, np.array(faces), (h, w))
    assert ts.count > 4 * len(faces)
    assert ts.overlapped == 0
