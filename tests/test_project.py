"""High-to-low projection (aobake.project) against answers known without the code.

The low mesh is mostly the plane z = 0 of ``scenes.grid_plane`` baked at res x res: texel
(r, c) bakes the point x = (2 (c + 0.5) / res - 1) half, y = (2 (1 - (r + 0.5) / res) - 1) half
(the image convention), and its projection along -z must land on the high surface above or
below that point.
"""

from __future__ import annotations

import numpy as np
import pytest
from scenes import grid_plane, icosphere

from aobake.core.project import Cage, Parts, pair_key, project
from aobake.core.raster import rasterize
from aobake.errors import InputError
from aobake.trace import LocalFrame

RES = 64
HALF = 1.0
# Gaussian bump of the high-poly height field.
AMP, SIGMA = 0.5, 0.3


def bump(x, y):
    return AMP * np.exp(-(x * x + y * y) / (2 * SIGMA * SIGMA))


def grid(x0, x1, y0, y1, n, height=lambda x, y: np.zeros_like(x)):
    """Height field z = height(x, y) over [x0, x1] x [y0, y1], n x n cells, facing +z."""
    x, y = np.meshgrid(np.linspace(x0, x1, n + 1), np.linspace(y0, y1, n + 1), indexing="xy")
    v = np.stack([x, y, height(x, y)], -1).reshape(-1, 3)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return v, f.astype(np.int64)


def low_plane():
    """The low plane, its texels and each texel's analytic point (k, 3)."""
    v, f, uv, n = grid_plane(HALF, n=8)
    texels = rasterize(uv, f.astype(np.int64), (RES, RES))
    rows, cols = np.divmod(texels.index, RES)
    u = (cols + 0.5) / RES
    vv = 1.0 - (rows + 0.5) / RES
    truth = np.stack([(2 * u - 1) * HALF, (2 * vv - 1) * HALF, np.zeros_like(u)], -1)
    return v, f.astype(np.int64), n, texels, truth


def run(low, high, **kw):
    v, f, n, texels = low[:4]
    hv, hf = high
    kw.setdefault("front", 1.0)
    kw.setdefault("rear", 0.5)
    return project(v, n, f, texels.face, texels.bary, hv, hf, **kw)


def test_height_field_hits_lie_on_the_surface_above_each_texel():
    low = low_plane()
    truth = low[4]
    cells = 240
    high = grid(-1.1, 1.1, -1.1, 1.1, cells, bump)
    p = run(low, high)
    assert p.hit.all() and p.misses == 0 and p.counts["texels"] == len(truth)
    pts = p.points(*high)
    # Linear interpolation on a triangle of diameter d is within (M / 2) d^2 of the function,
    # M the largest Hessian norm (AMP / SIGMA^2 for the Gaussian, at its top); d = h sqrt 2.
    h = 2.2 / cells
    bound = AMP / SIGMA ** 2 * h * h + 1e-5
    f_true = bump(truth[:, 0], truth[:, 1])
    np.testing.assert_allclose(pts[:, :2], truth[:, :2], atol=1e-5)
    assert np.abs(pts[:, 2] - f_true).max() <= bound
    assert np.abs(p.distance - f_true).max() <= bound
    # The interpolation error is not vacuous: the bound is about 0.1 % of the bump.
    assert bound < 2e-3 * AMP
    assert np.all(p.bary >= 0) and np.allclose(p.bary.sum(1), 1.0)
    assert p.face.dtype == np.int64 and p.bary.dtype == np.float64


def test_zero_low_normals_fall_back_to_face_normals_and_coincident_meshes_hit():
    low = low_plane()
    v, f, n, texels, truth = low
    high = grid(-1.1, 1.1, -1.1, 1.1, 60, bump)
    ref = run(low, high)
    zero = run((v, f, np.zeros_like(n), texels), high)
    np.testing.assert_array_equal(zero.face, ref.face)
    np.testing.assert_allclose(zero.distance, ref.distance, atol=1e-6)
    # The high mesh is the low mesh: with no room in front or behind, every texel still
    # finds it (at distance ~0), and no NaN appears anywhere.
    same = run(low, (v, f), front=0.0, rear=0.0)
    assert same.hit.all()
    assert np.abs(same.distance).max() < 1e-6
    np.testing.assert_allclose(same.points(v, f), truth, atol=1e-6)
    # A face of zero area with zero normals gives no ray: a miss, not a NaN.
    bad_v = np.vstack([v, [[0.0, 0.0, 0.0]] * 3])
    bad_f = np.vstack([f, [[len(v), len(v) + 1, len(v) + 2]]])
    bad_n = np.vstack([n, np.zeros((3, 3))])
    p = project(bad_v, bad_n, bad_f, np.array([len(f), 0]), np.array([[1 / 3] * 3, [1 / 3] * 3]), *high,
                front=1.0, rear=1.0)
    assert p.hit.tolist() == [False, True] and p.face[0] == -1
    assert np.all(np.isfinite(p.distance)) and np.all(np.isfinite(p.bary))


def _sphere_texels(faces, k=3000, seed=1):
    rng = np.random.default_rng(seed)
    tf = rng.integers(0, len(faces), k).astype(np.int64)
    tb = rng.dirichlet([1.0, 1.0, 1.0], k)
    return tf, tb


def test_cage_pushed_out_by_d_matches_cage_distance_d():
    v, f, _, n = icosphere(1.0, (0.0, 0.0, 0.0), subdivisions=2)
    f = f.astype(np.int64)
    hv, hf, _, _ = icosphere(1.04, (0.0, 0.0, 0.0), subdivisions=4)
    hf = hf.astype(np.int64)
    tf, tb = _sphere_texels(f)
    d = 0.1
    by_distance = project(v, n, f, tf, tb, hv, hf, front=d, rear=0.1)
    cage = v + d * n
    by_cage = project(v, n, f, tf, tb, hv, hf, front=0.0, rear=0.1, cage=Cage(cage))
    assert by_distance.hit.all() and by_cage.hit.all()
    np.testing.assert_allclose(by_cage.points(hv, hf), by_distance.points(hv, hf), atol=1e-5)
    np.testing.assert_allclose(by_cage.distance, by_distance.distance, atol=1e-5)
    # The hits lie on the high sphere's triangles, 0.04 (less the faceting) outside.
    r = np.linalg.norm(by_cage.points(hv, hf), axis=1)
    assert np.all((r > 1.0) & (r <= 1.04 + 1e-6))
    # A cage stored with its vertices split per corner (exported without UVs, say) is the same
    # cage: the same triangles in the same order.
    split = project(v, n, f, tf, tb, hv, hf, front=0.0, rear=0.1,
                    cage=Cage(cage[f].reshape(-1, 3), np.arange(3 * len(f)).reshape(-1, 3)))
    np.testing.assert_array_equal(split.face, by_cage.face)
    np.testing.assert_allclose(split.distance, by_cage.distance, atol=1e-12)


def test_half_covering_high_mesh_misses_exactly_the_other_half():
    low = low_plane()
    truth = low[4]
    high = grid(-1.2, 0.0, -1.2, 1.2, 12, lambda x, y: np.full_like(x, 0.1))
    p = run(low, high)
    np.testing.assert_array_equal(p.hit, truth[:, 0] < 0)
    assert p.misses == RES * RES // 2 == p.counts["groups"][0]["misses"]
    assert np.all(p.face[~p.hit] == -1) and np.all(p.bary[~p.hit] == 0) and np.all(p.distance[~p.hit] == 0)
    np.testing.assert_allclose(p.distance[p.hit], 0.1, atol=1e-6)


@pytest.mark.parametrize("height, front, rear, hit", [
    (0.3, 0.25, 1.0, False), (0.3, 0.35, 0.0, True),
    (-0.3, 1.0, 0.25, False), (-0.3, 0.0, 0.35, True),
])
def test_front_and_rear_limit_the_search(height, front, rear, hit):
    low = low_plane()
    high = grid(-1.2, 1.2, -1.2, 1.2, 4, lambda x, y: np.full_like(x, height))
    p = run(low, high, front=front, rear=rear)
    assert np.all(p.hit == hit)
    if hit:
        np.testing.assert_allclose(p.distance, height, atol=1e-6)


def test_with_a_cage_the_search_starts_at_the_cage():
    low = low_plane()
    v, f, n, texels = low[:4]
    cage = v + 0.2 * n
    for height, hit in ((0.3, False), (0.15, True), (-0.3, False), (-0.15, True)):
        high = grid(-1.2, 1.2, -1.2, 1.2, 4, lambda x, y: np.full_like(x, height))
        # FRONT plays no part where there is a cage.
        p = run(low, high, front=5.0, rear=0.2, cage=Cage(cage))
        assert np.all(p.hit == hit), height
        if hit:
            np.testing.assert_allclose(p.distance, height, atol=1e-6)


def test_pair_key_rule():
    assert pair_key("Wheel_Low.001") == ("wheel", "low")
    assert pair_key("wheel_high_1") == ("wheel", "high")
    assert pair_key("wheel_hi.obj") == ("wheel", "high")
    assert pair_key("Body_LO") == ("body", "low")
    assert pair_key("part_12_low") == ("part_12", "low")
    assert pair_key("sword_low.obj_2") == ("sword", "low")
    for unmatched in ("wheel", "wheel_2", "lowpoly", "_low", "wheel_low_b", "", "geometry_0"):
        assert pair_key(unmatched) is None, unmatched


def _parts(*parts):
    """Concatenate (v, f) parts; returns positions, faces, part (m,) int32."""
    vs, fs, ps, off = [], [], [], 0
    for i, (v, f) in enumerate(parts):
        vs.append(v)
        fs.append(f + off)
        ps.append(np.full(len(f), i, np.int32))
        off += len(v)
    return np.vstack(vs), np.vstack(fs), np.concatenate(ps)


def test_match_names_keeps_each_low_part_on_its_own_high_part():
    flat = lambda z: (lambda x, y: np.full_like(x, z))  # noqa: E731
    lv, lf, lp = _parts(grid(-1, 0, -1, 1, 4), grid(0, 1, -1, 1, 4), grid(-1, 1, 1.5, 2, 4))
    ln = np.tile([0.0, 0.0, 1.0], (len(lv), 1))
    low_names = ("a_low.001", "B_Lo", "plate")
    # a_high reaches over b_low's half and sits above b_high there; b_high reaches under a_low.
    high_parts = [grid(-1, 0.5, -1, 1, 6, flat(0.2)), grid(-0.5, 1, -1, 1, 6, flat(0.1)),
                  grid(-1, 1, 1.5, 2, 2, flat(0.05)), grid(-3, 3, -3, 3, 2, flat(0.4))]
    hv, hf, hp = _parts(*high_parts)
    high_names = ("A_high_1", "b_hi.obj", "floor", "orphan_high")
    rng = np.random.default_rng(3)
    tf = rng.integers(0, len(lf), 4000).astype(np.int64)
    tb = rng.dirichlet([1.0, 1.0, 1.0], len(tf))
    part = lp[tf]

    def parts(high_part, match):
        return Parts(lp, high_part, low_names, high_names, match=match)

    p = project(lv, ln, lf, tf, tb, hv, hf, front=1.0, rear=0.5, parts=parts(hp, True))
    assert p.hit.all()
    hit_part = hp[p.face]
    # Each pair only sees its partner; the unpaired plate sees the unpaired high parts (the
    # nearer of which, floor at 0.05, covers it, under orphan_high at 0.4).
    np.testing.assert_array_equal(hit_part[part == 0], 0)
    np.testing.assert_array_equal(hit_part[part == 1], 1)
    np.testing.assert_array_equal(hit_part[part == 2], 2)
    np.testing.assert_allclose(p.distance[part == 0], 0.2, atol=1e-6)
    np.testing.assert_allclose(p.distance[part == 1], 0.1, atol=1e-6)
    groups = {g["name"]: g for g in p.counts["groups"]}
    assert set(groups) == {"a", "b", ""}
    assert groups["a"]["low_parts"] == ["a_low.001"] and groups["a"]["high_parts"] == ["A_high_1"]
    assert groups[""]["high_parts"] == ["floor", "orphan_high"]
    assert [groups[s]["texels"] for s in ("a", "b", "")] == [int(np.sum(part == i)) for i in range(3)]

    # Without matching, the a texels over b_high (x > -0.5) land on it: it is the nearer
    # surface (0.1 against a_high's 0.2).
    x = np.einsum("kc,kc->k", tb, lv[lf[tf], 0])
    over_b = (part == 0) & (x > -0.5)
    assert over_b.sum() > 300
    few = hp < 3
    unmatched = project(lv, ln, lf, tf, tb, hv, hf[few], front=1.0, rear=0.5, parts=parts(hp[few], False))
    np.testing.assert_array_equal(hp[few][unmatched.face[over_b]], 1)
    np.testing.assert_array_equal(hp[few][unmatched.face[(part == 0) & ~over_b]], 0)
    np.testing.assert_array_equal(hp[few][unmatched.face[part == 1]], 1)

    # With no unpaired high part left, the plate's texels miss, and are counted.
    keep = hp < 2
    p = project(lv, ln, lf, tf, tb, hv, hf[keep], front=1.0, rear=0.5, parts=parts(hp[keep], True))
    np.testing.assert_array_equal(p.hit, part != 2)
    groups = {g["name"]: g for g in p.counts["groups"]}
    assert groups[""]["misses"] == groups[""]["texels"] == p.misses == int(np.sum(part == 2))
    assert groups["a"]["misses"] == groups["b"]["misses"] == 0


def test_cage_with_other_topology_is_an_input_error():
    v, f, _, n = icosphere(1.0, (0.0, 0.0, 0.0), subdivisions=1)
    f = f.astype(np.int64)
    hv, hf, _, _ = icosphere(1.05, (0.0, 0.0, 0.0), subdivisions=1)
    tf, tb = _sphere_texels(f, 10)
    name = "robot_cage.obj"
    cage = v * 1.1
    cases = [Cage(cage[:-1], name=name),  # a vertex fewer
             Cage(cage, f[:-1], name=name),  # a triangle fewer
             Cage(cage, np.roll(f, 1, axis=0), name=name),  # triangles re-ordered
             Cage(cage, f[:, [1, 0, 2]], name=name)]  # corners swapped
    for case in cases:
        with pytest.raises(InputError) as info:
            project(v, n, f, tf, tb, hv, hf.astype(np.int64), front=0.1, rear=0.1, cage=case)
        msg = str(info.value)
        assert msg.startswith("robot_cage.obj: ") and "\n" not in msg


def test_tiny_and_far_from_the_origin_gives_the_unit_scale_hits():
    v, f, n, texels, truth = low_plane()
    hv, hf = grid(-1.1, 1.1, -1.1, 1.1, 120, bump)

    def bake_at(scale, offset):
        wv, whv = v * scale + offset, hv * scale + offset
        frame = LocalFrame.fit(np.vstack([wv, whv]))  # one frame over low and high, as the pipeline fits
        p = project(frame.to_local(wv), n, f, texels.face, texels.bary, frame.to_local(whv), hf,
                    front=1.0 * scale * frame.scale, rear=0.5 * scale * frame.scale)
        world = p.points(frame.to_local(whv), hf) / frame.scale + frame.centre
        return p, (world - offset) / scale, p.distance / (frame.scale * scale)

    unit, unit_pts, unit_d = bake_at(1.0, 0.0)
    tiny, tiny_pts, tiny_d = bake_at(1e-4, 1e5)
    assert unit.hit.all() and tiny.hit.all()
    np.testing.assert_allclose(tiny_pts, unit_pts, atol=2e-5)
    np.testing.assert_allclose(tiny_d, unit_d, atol=2e-5)
    np.testing.assert_allclose(unit_pts[:, :2], truth[:, :2], atol=2e-5)


@pytest.mark.parametrize("below, ambiguous", [(-0.15, True), (-0.25, False), (None, False)])
def test_nearest_surface_wins_and_a_near_second_one_is_ambiguous(below, ambiguous):
    """High planes at z = 0.1 and z = below: every texel bakes the nearer (0.1 in front), and
    is ambiguous exactly when the other lies within twice that distance (issue 25)."""
    low = low_plane()
    parts = [grid(-1.1, 1.1, -1.1, 1.1, 4, lambda x, y: np.full_like(x, 0.1))]
    if below is not None:
        parts.append(grid(-1.1, 1.1, -1.1, 1.1, 4, lambda x, y: np.full_like(x, below)))
    hv = np.concatenate([v for v, _ in parts])
    hf = np.concatenate([parts[0][1]] + [f + len(parts[0][0]) for _, f in parts[1:]])
    p = run(low, (hv, hf))
    assert p.hit.all()
    np.testing.assert_allclose(p.points(hv, hf)[:, 2], 0.1, atol=1e-6)
    np.testing.assert_allclose(p.distance, 0.1, atol=1e-6)
    assert p.ambiguous.all() if ambiguous else not p.ambiguous.any()
    assert p.counts["ambiguous"] == (len(p.hit) if ambiguous else 0)


def test_a_surface_beyond_the_nearest_on_the_same_side_is_ambiguous():
    """Planes at z = -0.1 and z = -0.15, both behind: the nearer wins, and the one beyond it
    within twice its distance makes the choice ambiguous; at z = -0.3 it does not."""
    low = low_plane()
    for far, expect in ((-0.15, True), (-0.3, False)):
        a = grid(-1.1, 1.1, -1.1, 1.1, 4, lambda x, y: np.full_like(x, -0.1))
        b = grid(-1.1, 1.1, -1.1, 1.1, 4, lambda x, y, z=far: np.full_like(x, z))
        hv = np.concatenate([a[0], b[0]])
        hf = np.concatenate([a[1], b[1] + len(a[0])])
        p = run(low, (hv, hf))
        np.testing.assert_allclose(p.distance, -0.1, atol=1e-6)
        assert p.ambiguous.all() if expect else not p.ambiguous.any()
