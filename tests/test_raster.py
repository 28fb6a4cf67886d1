"""UV rasterisation: coverage, barycentrics, the row/v convention, border texels."""

import numpy as np

from aobake.core.raster import rasterize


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
    # Inside texels bake their centre; border texels the nearest triangle point (< half a diagonal).
    assert np.all(d < np.sqrt(0.5) + 1e-9)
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
