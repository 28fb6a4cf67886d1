"""The compiled paths dense meshes take (issue 26): each against the numpy code it stands in
for, bit for bit, on small arrays with the size threshold lowered to zero.

``geometry.KERNEL_ROWS`` sends arrays of that many rows or more through numba kernels
(``face_normals``, ``unit_or_zero``, ``outward_normals``, ``used_bounds``); the loader
takes a part without rotation by adding its offset; the occluders of one group take the
mesh's own arrays. None of this may change a bake's bytes, so the oracle here is always the
numpy expression the code had before.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import trimesh

from aobake import embree, geometry
from aobake.geometry import MeshData
from aobake.trace import LocalFrame


def _bits(a):
    a = np.ascontiguousarray(a)
    return a.view(np.uint8)


def same_bits(a, b) -> bool:
    """Equal shape, dtype and every bit (NaN payloads and signs of zero included)."""
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(_bits(a), _bits(b))


@pytest.fixture
def kernels(monkeypatch):
    """Every array, however small, through the compiled paths."""
    monkeypatch.setattr(geometry, "KERNEL_ROWS", 0)


def _awkward(rng, n):
    """(n, 3) float64 over 40 orders of magnitude, with signed zeros, tiny and huge rows."""
    v = rng.standard_normal((n, 3)) * np.exp(rng.uniform(-45, 45, (n, 1)))
    v[rng.random((n, 3)) < 0.05] = 0.0
    v[rng.random((n, 3)) < 0.05] = -0.0
    return v


def _numpy_face_normals(positions, faces):
    tri = positions[faces]
    return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])


def test_face_normals_kernel_is_numpys_cross_product(kernels):
    rng = np.random.default_rng(11)
    positions = _awkward(rng, 500)
    faces = rng.integers(-500, 500, (4000, 3))  # negative indices count from the end, as in numpy
    faces[:7] = faces[:7, :1]  # degenerate: one vertex three times
    with np.errstate(all="ignore"):
        want = _numpy_face_normals(positions, faces)
    assert same_bits(geometry.face_normals(positions, faces), want)
    # int32 faces and a non-contiguous position array give the same.
    wide = np.repeat(positions, 2, axis=0)[::2]
    assert same_bits(geometry.face_normals(wide, faces.astype(np.int32)), want)
    with pytest.raises(IndexError):
        geometry.face_normals(positions, np.array([[0, 1, 500]]))
    assert geometry.face_normals(positions, np.zeros((0, 3), np.int64)).shape == (0, 3)


def test_unit_or_zero_kernel_is_numpys(kernels, monkeypatch):
    rng = np.random.default_rng(12)
    v = _awkward(rng, 20000)
    v = np.vstack([v, [[0.0, 0.0, 0.0], [-0.0, 0.0, -0.0], [np.inf, 0, 0], [np.nan, 1, 1], [1e-310, 0, 0],
                       [1e200, 1e200, 0.0], [3e-160, 3e-160, 3e-160], [-1.0, -0.0, 2.0]]])
    got = geometry.unit_or_zero(v)
    monkeypatch.setattr(geometry, "KERNEL_ROWS", 1 << 62)
    assert same_bits(got, geometry.unit_or_zero(v))
    assert same_bits(geometry.unit_or_zero(v[:5].tolist()), geometry.unit_or_zero(v[:5]))


def test_outward_normals_kernel_is_numpys(kernels):
    rng = np.random.default_rng(13)
    n, m = 3000, 20000
    positions = rng.standard_normal((n, 3))
    faces = rng.integers(0, n, (m, 3))
    normals = geometry.unit_or_zero(rng.standard_normal((n, 3)))
    # Normals at right angles to some faces (dot exactly zero) and zero face normals.
    fn = geometry.unit_or_zero(geometry.face_normals(positions, faces))
    fn[:50] = 0.0
    normals[faces[50:60, 0]] = 0.0
    mesh = MeshData(positions, faces, normals, None, np.zeros(m, np.int32))
    mean = normals[faces].sum(axis=1)
    want = np.where(np.einsum("ij,ij->i", fn, mean)[:, None] < 0.0, -fn, fn)
    got = geometry.outward_normals(mesh, fn)
    assert same_bits(got, want)
    assert (np.einsum("ij,ij->i", got, fn) < 0).any()  # some faces do turn


def test_used_bounds_are_numpys_min_and_max_of_the_used_vertices(kernels):
    rng = np.random.default_rng(14)
    positions = rng.standard_normal((1000, 3)) + 5.0
    positions[::7] = 1e9  # unused vertices far away must not count
    faces = rng.integers(0, 1000, (800, 3))
    faces = faces[np.all(faces % 7 != 0, axis=1)]
    used = positions[geometry.used_vertices(faces, len(positions))]
    lo, hi = geometry.used_bounds(positions, faces)
    assert same_bits(lo, used.min(axis=0)) and same_bits(hi, used.max(axis=0))
    # Bounds on a signed zero (a flat mesh in z = 0 with some -0.0) and NaN: numpy's answer.
    flat = positions.copy()
    flat[:, 2] = np.where(rng.random(len(flat)) < 0.5, 0.0, -0.0)
    used = flat[geometry.used_vertices(faces, len(flat))]
    lo, hi = geometry.used_bounds(flat, faces)
    assert same_bits(lo, used.min(axis=0)) and same_bits(hi, used.max(axis=0))
    flat[faces[3, 1], 0] = np.nan
    lo, hi = geometry.used_bounds(flat, faces)
    assert np.isnan(lo[0]) and np.isnan(hi[0])


def test_frame_of_several_meshes_is_the_frame_of_their_stacked_vertices(kernels):
    rng = np.random.default_rng(15)

    def mesh(n, shift):
        p = rng.standard_normal((n, 3)) + shift
        f = rng.integers(0, n - 1, (2 * n, 3))  # the last vertex unused
        p[-1] = 1e6
        return MeshData(p, f, p, None, np.zeros(len(f), np.int32))

    meshes = [mesh(300, 0.0), None, mesh(200, [3.0, -1.0, 0.5])]
    stacked = np.vstack([m.positions[geometry.used_vertices(m.faces, len(m.positions))] for m in meshes if m])
    want, got = LocalFrame.fit(stacked), LocalFrame.fit_meshes(meshes)
    assert same_bits(got.centre, want.centre) and got.scale == want.scale
    # A bound on zero in one mesh: the stacked answer, whichever zero numpy keeps.
    meshes[0].positions[:, 1] = np.abs(meshes[0].positions[:, 1])
    meshes[0].positions[meshes[0].faces[0, 0], 1] = -0.0
    meshes[2].positions[:, 1] = np.abs(meshes[2].positions[:, 1]) + 1.0
    stacked = np.vstack([m.positions[geometry.used_vertices(m.faces, len(m.positions))] for m in meshes if m])
    want, got = LocalFrame.fit(stacked), LocalFrame.fit_meshes(meshes)
    assert same_bits(got.centre, want.centre) and got.scale == want.scale


def test_to_local_rounds_as_the_expression():
    rng = np.random.default_rng(16)
    p = _awkward(rng, 1000)
    frame = LocalFrame(centre=np.array([0.3, -1e-7, 2e5]), scale=2.0**-17)
    assert same_bits(frame.to_local(p), (p - frame.centre) * frame.scale)
    assert same_bits(frame.to_local(p[:1].astype(np.float32)), (p[:1].astype(np.float32) - frame.centre) * frame.scale)


def test_smooth_normals_do_not_depend_on_threads_or_chunks(monkeypatch):
    sphere = trimesh.creation.icosphere(subdivisions=4)
    rng = np.random.default_rng(17)
    positions = np.asarray(sphere.vertices) * (1 + 0.05 * rng.standard_normal((len(sphere.vertices), 1)))
    faces = np.asarray(sphere.faces)
    # Seams: every face's first corner on a copy of its vertex.
    positions = np.vstack([positions, positions[faces[:, 0]]])
    faces = faces.copy()
    faces[:, 0] = len(sphere.vertices) + np.arange(len(faces))
    one = geometry.smooth_normals(positions, faces, threads=1)
    monkeypatch.setattr(geometry, "SMOOTH_NORMALS_CHUNK", 97)
    assert same_bits(geometry.smooth_normals(positions, faces, threads=3), one)
    assert same_bits(geometry.smooth_normals(positions, faces, threads=1), one)


def test_a_part_without_rotation_gets_the_bits_of_the_matrix_product():
    """The loader adds the offset of a part whose rotation and scale are the identity; the
    product with the identity gives the same bits (signed zeros become 0.0 in both)."""
    from aobake.formats.meshes import mesh_from_trimesh

    values = [-0.0, 0.0, -1.5, 2.0, 1e-310, -3e300]
    rows = np.array(list(itertools.product(values, repeat=3)))
    faces = np.arange(len(rows) - len(rows) % 3).reshape(-1, 3)
    for offset in ([0.0, 0.0, 0.0], [-0.0, 0.0, -0.0], [1.0, -0.0, 1e-300]):
        m = np.eye(4)
        m[:3, 3] = offset
        scene = trimesh.Scene()
        scene.add_geometry(trimesh.Trimesh(rows, faces, process=False), transform=m)
        got = mesh_from_trimesh(scene).positions
        with np.errstate(all="ignore"):
            want = rows @ m[:3, :3].T + m[:3, 3]
        assert same_bits(got, want), offset


def test_a_loaded_ply_takes_trimeshs_faces_and_matches_the_copying_path(tmp_path):
    from aobake.formats.meshes import load_mesh, mesh_from_trimesh

    sphere = trimesh.creation.icosphere(subdivisions=3)
    path = tmp_path / "ball.ply"
    sphere.export(path)
    loaded = load_mesh(path)
    copied = mesh_from_trimesh(trimesh.load(path, process=False), name="ball")
    for key in ("positions", "faces", "normals", "part"):
        assert same_bits(getattr(loaded, key), getattr(copied, key)), key
    assert loaded.faces.dtype == np.int64 and loaded.faces.flags.c_contiguous
    # A mesh given in memory is never aliased: the caller may go on editing it.
    mine = trimesh.Trimesh(sphere.vertices, sphere.faces, process=False)
    data = mesh_from_trimesh(mine)
    assert not np.shares_memory(data.faces, mine.faces) and not np.shares_memory(data.positions, mine.vertices)


def test_one_group_of_occluders_shares_the_meshs_faces_and_skips_front_normals():
    import aobake.methods.rays.occluders as occ
    from aobake.settings import BakeSettings

    sphere = trimesh.creation.icosphere(subdivisions=2)
    p, f = np.asarray(sphere.vertices, np.float64), np.asarray(sphere.faces, np.int64)
    mesh = MeshData(p, f, geometry.smooth_normals(p, f), None, np.zeros(len(f), np.int32))
    o = occ.Occluders.of_mesh(mesh, BakeSettings().occlusion)
    scene, tracer = o.single
    assert np.shares_memory(tracer.faces, mesh.faces) and tracer.front_normals is None
    culled = occ.Occluders.of_mesh(mesh, BakeSettings(ignore_backfaces=True).occlusion)
    assert same_bits(culled.single[1].front_normals,
                     geometry.outward_normals(mesh, geometry.unit_or_zero(geometry.face_normals(
                         LocalFrame.fit(p).to_local(p), f))))


@pytest.mark.skipif(not embree.availability().packets, reason="Embree packets not available here")
@pytest.mark.parametrize("quality", [embree.QUALITY_LOW, embree.QUALITY_MEDIUM, embree.QUALITY_HIGH])
@pytest.mark.parametrize("compact", [False, True])
def test_every_build_quality_gives_the_same_answers(quality, compact, monkeypatch):
    """Occlusion and nearest hits on a bumpy sphere's rays: the BVH changes, the answers not."""
    sphere = trimesh.creation.icosphere(subdivisions=4)
    rng = np.random.default_rng(18)
    v = (np.asarray(sphere.vertices) * (1 + 0.1 * rng.standard_normal((len(sphere.vertices), 1)))).astype(np.float32)
    f = np.asarray(sphere.faces, np.uint32)
    k = 20000
    o = rng.uniform(-1.2, 1.2, (k, 3)).astype(np.float32)
    d = rng.normal(size=(k, 3))
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    tmax = rng.uniform(0.05, 2.0, k).astype(np.float32)
    reference = embree.PacketScene(v, f)
    monkeypatch.setattr(embree, "COMPACT", compact)
    scene = embree.PacketScene(v, f, quality=quality)
    assert np.array_equal(scene.occluded(o, d, tmax), reference.occluded(o, d, tmax))
    for a, b in zip(scene.intersect(o, d, tmax), reference.intersect(o, d, tmax)):
        assert same_bits(a, b)
