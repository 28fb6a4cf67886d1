"""Meshes without UVs are unwrapped into one res x res atlas, and the mesh is written."""

import numpy as np
import trimesh

import aobake
from aobake.formats.meshes import load_mesh
from aobake.core.raster import rasterize


def test_mesh_without_uvs_is_unwrapped_and_written(tmp_path):
    p = tmp_path / "ico.ply"
    trimesh.creation.icosphere(subdivisions=2).export(p)
    res = aobake.bake(p, res=64, samples=8, padding=2)
    assert res.unwrapped and res.report["unwrapped"]
    uv = res.mesh.uv
    assert uv.min() >= 0 and uv.max() <= 1
    paths = res.save(tmp_path)
    assert paths["mesh"].name == "ico_unwrapped.obj"
    back = load_mesh(paths["mesh"])
    # The written mesh's UVs are the ones baked: same texels.
    assert np.array_equal(rasterize(back.uv, back.faces, (64, 64)).mask(), res.mask)
    # Same surface: every original triangle is still there in the same order.
    orig = load_mesh(p)
    assert np.allclose(back.positions[back.faces], orig.positions[orig.faces], atol=1e-6)


def test_gltf_input_writes_glb(tmp_path):
    p = tmp_path / "box.glb"
    trimesh.creation.box().export(p)  # no material -> no UVs in trimesh
    res = aobake.bake(p, res=32, samples=4)
    assert res.unwrapped
    assert res.save(tmp_path)["mesh"].name == "box_unwrapped.glb"


def test_existing_uvs_are_kept(spot_path):
    res = aobake.bake(spot_path, res=32, samples=4)
    assert not res.unwrapped
    assert np.array_equal(res.mesh.uv, load_mesh(spot_path).uv)


def test_charts_leave_room_for_padding():
    mesh = trimesh.creation.icosphere(subdivisions=2)
    res = aobake.bake(mesh, res=128, samples=4, padding=4)
    assert 0 < res.mask.mean() < 0.9


def test_a_dense_scan_unwraps_into_most_of_the_texture(tmp_path):
    """A noisy 20k-face closed surface without UVs (a scan's kind of mesh): its charts cover
    at least 40% of the texture, and the layout is one atlas, never UDIM tiles."""
    import trimesh

    rng = np.random.default_rng(3)
    s = trimesh.creation.icosphere(subdivisions=5)
    s.vertices *= 1.0 + 0.01 * rng.standard_normal((len(s.vertices), 1))
    path = tmp_path / "scan.ply"
    trimesh.Trimesh(s.vertices, s.faces, process=False).export(path)
    res = aobake.bake(path, res=512, samples=4)
    u = res.report["unwrap"]
    assert u["coverage"] >= 0.40 and not u["low_coverage"], u
    assert len(res.tiles) == 1 and res.tiles[0].udim is None
    assert sorted(p.name for p in res.save(tmp_path).values()) == ["scan_ao.exr", "scan_bake.json", "scan_bent.exr",
                                                                    "scan_unwrapped.obj"]
