"""MikkTSpace tangents (aobake.tangents): Blender's output as the oracle, plus analytic cases.

The oracle is Blender 5.0.1's MikkTSpace on two meshes (shared/reference/mikktspace). The
port follows mikktspace.c, which weights corners by acos where Blender's rewrite uses a
polynomial fast_acosf (error up to 4.5e-5 rad): that alone accounts for the differences
measured, at most 5.6e-4 degrees (suzanne_uv; 7e-6 degrees on spot, whose flat normals give
every corner its own vertex, so no weights enter). The reference meshes have no degenerate
or zero-UV-area triangles, so no corner is excluded; the tests check that this is so.
"""

from pathlib import Path

import numpy as np
import pytest

from aobake.mesh.tangents import _gen_tang_space, _init_tri_info, _thres_cos, mikktspace

REFERENCE = Path(__file__).resolve().parents[1].parent / "shared" / "reference" / "mikktspace"

# Measured worst cases: suzanne_uv 99th percentile 2.0e-4 deg, max 5.6e-4 deg; spot 4.5e-6
# and 6.8e-6. The bounds leave a few times that for platform differences in acos.
P99_DEG = 1e-3
MAX_DEG = 2e-3


def _angle_deg(a, b):
    """Angle between the rows of (..., 3) arrays, in degrees, robust near 0."""
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    half = np.arctan2(np.linalg.norm(a - b, axis=-1), np.linalg.norm(a + b, axis=-1))
    return np.degrees(2.0 * half)


def _load_reference(name):
    path = REFERENCE / f"{name}.npz"
    if not path.exists():
        pytest.skip(f"MikkTSpace reference data missing: {path}")
    d = np.load(path)
    size = d["face_size"]
    assert np.all(size == 3), "the reference meshes are triangulated"
    assert np.array_equal(d["face_start"], 3 * np.arange(size.size))
    # Corner c of face f is row 3f + c: feed one vertex per corner; the port welds by value.
    n = d["position"].shape[0]
    faces = np.arange(n, dtype=np.int64).reshape(-1, 3)
    assert np.array_equal(d["face_index"], np.repeat(np.arange(size.size), 3))
    return d, faces


@pytest.mark.parametrize("name", ["spot", "suzanne_uv"])
def test_matches_blender(name):
    d, faces = _load_reference(name)
    positions = d["position"].astype(np.float64)
    normals = d["normal"].astype(np.float64)  # the normal Blender fed MikkTSpace
    uvs = d["uv"].astype(np.float64)
    tangents, signs = mikktspace(positions, normals, uvs, faces)
    assert tangents.shape == (faces.shape[0], 3, 3) and tangents.dtype == np.float64
    assert signs.shape == faces.shape and signs.dtype == np.float64
    tangents = tangents.reshape(-1, 3)
    signs = signs.reshape(-1)

    # No corner needs excusing: no degenerate triangle (two equal positions) and no
    # zero-UV-area ("group with any") triangle in either mesh.
    cp = positions[faces].astype(np.float32)
    degenerate = (np.all(cp[:, 0] == cp[:, 1], 1) | np.all(cp[:, 0] == cp[:, 2], 1)
                  | np.all(cp[:, 1] == cp[:, 2], 1))
    assert not degenerate.any()
    _, _, _, group_with_any = _init_tri_info(cp, uvs[faces].astype(np.float32))
    assert not group_with_any.any()

    ref_sign = d["bitangent_sign"].astype(np.float64)
    differ = np.flatnonzero(signs != ref_sign)
    assert differ.size == 0, f"sign differs at corners {differ[:20].tolist()} of {differ.size}"

    err = _angle_deg(tangents, d["tangent"].astype(np.float64))
    worst = np.argsort(err)[-5:][::-1]
    assert np.percentile(err, 99) < P99_DEG, f"p99 {np.percentile(err, 99):.2e} deg"
    assert err.max() < MAX_DEG, f"max {err.max():.2e} deg at corners {worst.tolist()}"

    # The frame Blender derives from them: bitangent = sign * cross(normal, tangent).
    bitangent = signs[:, None] * np.cross(normals, tangents)
    assert _angle_deg(bitangent, d["bitangent"].astype(np.float64)).max() < MAX_DEG

    # Unit, and orthogonal to the (normalised) corner normal, to float64 precision.
    n_hat = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    assert np.allclose(np.linalg.norm(tangents, axis=1), 1.0, atol=1e-12)
    assert np.abs(np.sum(tangents * n_hat, axis=1)).max() < 1e-12


# ---------------------------------------------------------------------------------------
# Analytic cases


def _grid(k=4):
    """A flat k x k vertex grid in z = 0 over [0,1]^2: positions (k*k,3), faces (m,3) CCW
    seen from +z, with the diagonals alternating so that no direction is favoured."""
    x, y = np.meshgrid(np.linspace(0, 1, k), np.linspace(0, 1, k))
    positions = np.stack([x.ravel(), y.ravel(), np.zeros(k * k)], 1)
    faces = []
    for i in range(k - 1):
        for j in range(k - 1):
            a, b, c, d = i * k + j, i * k + j + 1, (i + 1) * k + j, (i + 1) * k + j + 1
            faces += [[a, b, d], [a, d, c]] if (i + j) % 2 else [[a, b, c], [b, d, c]]
    return positions, np.array(faces, np.int64)


def _flat_normals(positions):
    return np.tile([0.0, 0.0, 1.0], (positions.shape[0], 1))


def _quad():
    positions = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    return positions, np.array([[0, 1, 2], [0, 2, 3]], np.int64)


def test_flat_quad_uv_aligned_with_x():
    p, f = _quad()
    t, s = mikktspace(p, _flat_normals(p), p[:, :2], f)
    assert np.allclose(t, [1, 0, 0], atol=1e-12)
    assert np.all(s == 1.0)


def test_mirrored_u_flips_sign():
    p, f = _quad()
    uv = np.stack([1.0 - p[:, 0], p[:, 1]], 1)
    t, s = mikktspace(p, _flat_normals(p), uv, f)
    # The tangent follows increasing u (now -x); the bitangent still follows v (+y).
    assert np.allclose(t, [-1, 0, 0], atol=1e-12)
    assert np.all(s == -1.0)
    bitangent = s[..., None] * np.cross([0.0, 0.0, 1.0], t)
    assert np.allclose(bitangent, [0, 1, 0], atol=1e-12)


def test_mirrored_v_flips_sign_keeps_tangent():
    p, f = _quad()
    uv = np.stack([p[:, 0], 1.0 - p[:, 1]], 1)
    t, s = mikktspace(p, _flat_normals(p), uv, f)
    assert np.allclose(t, [1, 0, 0], atol=1e-12)
    assert np.all(s == -1.0)


@pytest.mark.parametrize("deg", [15.0, 90.0, 137.0, -60.0])
def test_rotated_uvs_rotate_tangent(deg):
    p, f = _grid(5)
    th = np.radians(deg)
    rot = np.array([[np.cos(th), np.sin(th)], [-np.sin(th), np.cos(th)]])
    uv = p[:, :2] @ rot.T  # u = cos x + sin y: u grows along (cos, sin)
    t, s = mikktspace(p, _flat_normals(p), uv, f)
    assert np.allclose(t, [np.cos(th), np.sin(th), 0.0], atol=1e-6)
    assert np.all(s == 1.0)


def test_affine_uvs_give_du_direction_and_det_sign():
    rng = np.random.default_rng(1)
    p, f = _grid(4)
    for _ in range(20):
        a = rng.normal(size=(2, 2))
        uv = p[:, :2] @ a.T + rng.normal(size=2)
        t, s = mikktspace(p, _flat_normals(p), uv, f)
        # P = A^-1 (uv - b): dP/du is the first column of A^-1; orientation is sign(det A).
        du = np.linalg.inv(a)[:, 0]
        expect = np.array([du[0], du[1], 0.0]) / np.linalg.norm(du)
        assert np.allclose(t, expect, atol=1e-5)
        assert np.all(s == np.sign(np.linalg.det(a)))


def test_rigid_rotation_rotates_frame():
    rng = np.random.default_rng(2)
    p, f = _grid(5)
    p[:, 2] = 0.3 * np.sin(3 * p[:, 0]) * np.cos(2 * p[:, 1])  # curved, smooth normals
    n = _height_field_normals(p)
    uv = p[:, :2] * [1.0, 2.0] + [0.1, -0.3]
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))  # a rotation, not a reflection
    t0, s0 = mikktspace(p, n, uv, f)
    t1, s1 = mikktspace(p @ q.T, n @ q.T, uv, f)
    assert np.allclose(t1, t0 @ q.T, atol=1e-5)
    assert np.array_equal(s0, s1)


def _height_field_normals(p):
    """Unit normals of z = 0.3 sin(3x) cos(2y) at the points p (n,3)."""
    x, y = p[:, 0], p[:, 1]
    zx = 0.9 * np.cos(3 * x) * np.cos(2 * y)
    zy = -0.6 * np.sin(3 * x) * np.sin(2 * y)
    n = np.stack([-zx, -zy, np.ones_like(x)], 1)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def test_cylinder_tangent_is_circumferential():
    # u = angle / 2pi, v = height. Each triangle's dP/du is a chord; projected into the
    # tangent plane of a vertex normal it is the circumferential direction there exactly.
    k, rows = 24, 4
    phi = np.arange(k + 1) * 2 * np.pi / k  # a seam column: u = 0 and u = 1 are distinct
    z = np.linspace(0, 1, rows)
    pp, zz = np.meshgrid(phi, z)
    positions = np.stack([np.cos(pp).ravel(), np.sin(pp).ravel(), zz.ravel()], 1)
    positions[np.isclose(pp.ravel(), 2 * np.pi)] = positions[np.isclose(pp.ravel(), 0.0)]
    normals = positions * [1, 1, 0]
    uv = np.stack([pp.ravel() / (2 * np.pi), zz.ravel()], 1)
    faces = []
    for i in range(rows - 1):
        for j in range(k):
            a, b = i * (k + 1) + j, i * (k + 1) + j + 1
            faces += [[a, b, b + k + 1], [a, b + k + 1, a + k + 1]]
    faces = np.array(faces, np.int64)
    t, s = mikktspace(positions, normals, uv, faces)
    angle = np.arctan2(positions[faces][..., 1], positions[faces][..., 0])
    expect = np.stack([-np.sin(angle), np.cos(angle), np.zeros_like(angle)], -1)
    assert np.allclose(t, expect, atol=1e-6)
    assert np.all(s == 1.0)


def _du_direction(p3, uv3):
    """dP/du of the affine map of one triangle: p3 (3,3), uv3 (3,2)."""
    m = (p3[1:] - p3[0]).T @ np.linalg.inv((uv3[1:] - uv3[0]).T)
    return m[:, 0] / np.linalg.norm(m[:, 0])


def test_vertex_tangent_is_angle_weighted_mean():
    # A closed planar fan whose triangles map to UV with different Jacobians, all
    # orientation preserving: the centre vertex gets sum(angle_k * t_k), normalised.
    ring = np.radians([0.0, 60.0, 170.0, 250.0])
    positions = np.vstack([[0, 0, 0], np.stack([np.cos(ring), np.sin(ring), 0 * ring], 1)])
    uv = np.vstack([[0, 0], np.stack([1.3 * np.cos(ring + 0.2), 0.8 * np.sin(ring + 0.1)], 1)])
    faces = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1]], np.int64)
    t, s = mikktspace(positions, _flat_normals(positions), uv, faces)
    angles = np.diff(np.append(ring, ring[0] + 2 * np.pi))
    total = sum(a * _du_direction(positions[f], uv[f]) for a, f in zip(angles, faces))
    assert np.allclose(t[:, 0], total / np.linalg.norm(total), atol=1e-6)
    assert np.all(s == 1.0)
    # Each ring vertex averages the two triangles meeting there, by their corner angles.
    tri = [_du_direction(positions[f], uv[f]) for f in faces]
    for k in range(4):
        a, b = (k - 1) % 4, k  # triangles a (ring vertex k+1 at corner 2) and b (at corner 1)
        pa, pb = positions[faces[a]], positions[faces[b]]
        wa = _corner_angle(pa, 2)
        wb = _corner_angle(pb, 1)
        mean = wa * tri[a] + wb * tri[b]
        assert np.allclose(t[a, 2], mean / np.linalg.norm(mean), atol=1e-6)
        assert np.allclose(t[b, 1], t[a, 2], atol=1e-12)


def _corner_angle(p3, i):
    e1, e2 = p3[(i + 1) % 3] - p3[i], p3[(i - 1) % 3] - p3[i]
    return np.arccos(np.dot(e1, e2) / np.linalg.norm(e1) / np.linalg.norm(e2))


def test_uv_seam_separates_tangent_spaces():
    # Two triangles share an edge in space but not in UV: the second is a mirrored island.
    p, f = _quad()
    positions = np.vstack([p, p[[0, 2]]])  # vertices 4, 5 duplicate 0, 2 with other UVs
    uv = np.vstack([p[:, :2], [[1.0, 0.0], [0.0, 1.0]]])
    uv[3] = [1.0, 1.0]  # second island: u = 1 - x
    faces = np.array([[0, 1, 2], [4, 5, 3]], np.int64)
    t, s = mikktspace(positions, _flat_normals(positions), uv, faces)
    assert np.allclose(t[0], [1, 0, 0], atol=1e-12) and np.all(s[0] == 1.0)
    assert np.allclose(t[1], [-1, 0, 0], atol=1e-12) and np.all(s[1] == -1.0)


def test_welding_is_by_value_not_index():
    # One vertex per corner (as Blender exports) gives the same result as shared indices.
    p, f = _grid(4)
    p[:, 2] = 0.3 * np.sin(3 * p[:, 0]) * np.cos(2 * p[:, 1])
    n = _height_field_normals(p)
    uv = p[:, :2] * [1.0, 2.0]
    t0, s0 = mikktspace(p, n, uv, f)
    t1, s1 = mikktspace(p[f].reshape(-1, 3), n[f].reshape(-1, 3), uv[f].reshape(-1, 2),
                        np.arange(f.size).reshape(-1, 3))
    assert np.array_equal(t0, t1) and np.array_equal(s0, s1)


def test_degenerate_triangle_copies_good_corner():
    # DegenEpilogue: a triangle with two equal positions copies, per corner, the tangent of
    # a good corner with the same welded vertex; a corner with none keeps (1,0,0), sign -1.
    p, f = _quad()
    th = np.radians(30.0)
    uv = p[:, :2] @ np.array([[np.cos(th), np.sin(th)], [-np.sin(th), np.cos(th)]]).T
    positions = np.vstack([p, [[5.0, 5.0, 0.0]]])
    uv = np.vstack([uv, [[0.3, 0.3]]])
    faces = np.vstack([f, [[0, 1, 1], [4, 4, 2]]])
    t, s = mikktspace(positions, _flat_normals(positions), uv, faces)
    good = t[0, 0]
    assert np.allclose(good, [np.cos(th), np.sin(th), 0], atol=1e-6)
    assert np.allclose(t[2], good, atol=1e-12) and np.all(s[2] == 1.0)
    assert np.allclose(t[3, :2], [1, 0, 0]) and np.all(s[3, :2] == -1.0)
    assert np.allclose(t[3, 2], t[0, 2], atol=1e-12) and s[3, 2] == 1.0


def test_zero_uv_area_triangle_joins_neighbour_group():
    # A "group with any" triangle (collinear UVs) contributes nothing; its corners on a good
    # neighbour's vertices take that group's tangent space, and its other corner, which no
    # group reaches, keeps the initial (1,0,0) with sign -1.
    p, f = _quad()
    th = np.radians(30.0)
    uv = p[:, :2] @ np.array([[np.cos(th), np.sin(th)], [-np.sin(th), np.cos(th)]]).T
    uv[3] = 0.5 * (uv[0] + uv[2])  # collinear with the shared diagonal: zero UV area
    t, s = mikktspace(p, _flat_normals(p), uv, f)
    expect = [np.cos(th), np.sin(th), 0.0]
    assert np.allclose(t[0], expect, atol=1e-6) and np.all(s[0] == 1.0)
    assert np.allclose(t[1, :2], expect, atol=1e-6) and np.all(s[1, :2] == 1.0)
    assert np.array_equal(t[1, 2], [1.0, 0.0, 0.0]) and s[1, 2] == -1.0


def test_angular_threshold_splits_groups():
    # genTangSpace with a threshold below the angle between two triangles' tangents keeps
    # their corners apart; the default 180 degrees (cos = -1) averages them. Here the
    # tangents are 63 degrees apart (1,0) and (1,2); their bitangents 45 degrees.
    positions = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0]], float)
    uv = np.array([[0, 0], [1, 0], [0, 1], [-1.0, 2.0]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3]], np.int64)
    cp = positions[faces].astype(np.float32)
    cn = np.tile(np.float32([0, 0, 1]), (2, 3, 1))
    ct = uv[faces].astype(np.float32)
    t1 = _du_direction(positions[faces[0]], uv[faces[0]])
    t2 = _du_direction(positions[faces[1]], uv[faces[1]])
    assert np.allclose(t2, np.array([1.0, 2.0, 0.0]) / np.sqrt(5.0))
    assert _thres_cos(180.0) == -1.0
    t_avg, o_avg, _ = _gen_tang_space(cp, cn, ct, _thres_cos(180.0))
    t_split, o_split, _ = _gen_tang_space(cp, cn, ct, _thres_cos(30.0))
    assert not np.allclose(t_avg[0, 0], t1, atol=1e-3)
    assert np.allclose(t_avg[0, 0], t_avg[1, 0]) and np.allclose(t_avg[0, 2], t_avg[1, 1])
    assert np.allclose(t_split[0, 0], t1, atol=1e-6) and np.allclose(t_split[1, 0], t2, atol=1e-6)
    assert o_avg.all() and o_split.all()


def test_empty_and_invalid_input():
    t, s = mikktspace(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 2)), np.zeros((0, 3), int))
    assert t.shape == (0, 3, 3) and s.shape == (0, 3)
    p, f = _quad()
    with pytest.raises(ValueError):
        mikktspace(p, _flat_normals(p), p[:, :2], np.array([[0, 1, 4]]))
    with pytest.raises(ValueError):
        mikktspace(p, _flat_normals(p), p, f)
    with pytest.raises(ValueError):
        mikktspace(p, _flat_normals(p), p[:, :2], np.array([[0, 1, 2, 3]]))


def test_20k_triangle_sphere_gives_finite_unit_frames():
    """A larger mesh with a UV seam and poles (its speed is measured in benchmarks, not here)."""
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=5)
    assert len(mesh.faces) == 20480
    t, s = mikktspace(*_sphere(mesh))
    assert np.all(np.isfinite(t)) and np.all(np.abs(s) == 1.0)


def _sphere(mesh):
    v = mesh.vertices
    uv = np.stack([np.arctan2(v[:, 1], v[:, 0]) / (2 * np.pi) + 0.5,
                   np.arccos(np.clip(v[:, 2], -1, 1)) / np.pi], 1)
    return v, mesh.vertex_normals, uv, mesh.faces


@pytest.mark.filterwarnings("error")
def test_huge_and_infinite_normals_stay_in_their_own_corners_without_warnings():
    """A normal of 1e30 (its square overflows float32) or with an infinite component: numpy
    warned from inside the port, where the C code, without traps, just makes NaN. The other
    corners get the tangents of the same triangle with sane normals."""
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]])
    uv = np.array([[0, 0], [1, 0], [0, 1.0]])
    faces = np.array([[0, 1, 2]])
    sane, _ = mikktspace(pos, np.tile([0, 0, 1.0], (3, 1)), uv, faces)
    wild, _ = mikktspace(pos, np.array([[0, 0, 1e30], [0, 0, 1], [np.inf, 0, 1]]), uv, faces)
    np.testing.assert_array_equal(wild[0, :2], sane[0, :2])
    assert np.isnan(wild[0, 2]).all()
