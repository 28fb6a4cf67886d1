"""FBX input (the ``fbx`` extra, ``aobake/formats/fbx.py``).

The binary files in tests/data/fbx were exported once by Blender 5.0.1 (PyPI ``bpy``), with
the OBJ of the same objects beside them, by ``tests/data/fbx/make_fbx.py``. Blender cannot
write ASCII FBX, so ``ascii_quad.fbx`` is written by hand from the FBX 7.4 ASCII layout and
is checked against the numbers it holds. Ground truth is Blender's (the OBJ, its
triangulation, its tangents) or the file's own numbers, never aobake's.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial import cKDTree

import aobake
from aobake.cli import main
from aobake.errors import InputError
from aobake.formats.meshes import load_mesh
from aobake.geometry import face_normals
from aobake.mesh.tangents import mikktspace

DATA = Path(__file__).parent / "data" / "fbx"
Z_LIMIT = 4.0

pytest.importorskip("ufbx")


def _areas(mesh):
    return 0.5 * np.linalg.norm(face_normals(mesh.positions, mesh.faces), axis=1)


@pytest.mark.parametrize("fbx, obj, uv_set", [("plane_sphere.fbx", "plane_sphere.obj", 0),
                                              ("plane_sphere_zup_m.fbx", "plane_sphere.obj", 0),
                                              ("plane_sphere.fbx", "plane_sphere_lightmap.obj", 1),
                                              ("plane_sphere.fbx", "plane_sphere_lightmap.obj", "lightmap")])
def test_fbx_corners_match_the_obj_blender_exported_beside_it(fbx, obj, uv_set):
    """Positions (node transforms, cm and Z-up converted to metres and Y up), UVs of the
    chosen layer and normals, corner by corner; names; the same vertices and area."""
    f = load_mesh(DATA / fbx, uv_set)
    o = load_mesh(DATA / obj)
    assert sorted(f.part_names) == sorted(o.part_names) == ["ball", "ground"]
    assert len(f.positions) == len(o.positions) and len(f.faces) == len(o.faces)
    # The OBJ holds 6 decimals: every FBX vertex has an OBJ vertex within that rounding.
    dist, j = cKDTree(np.hstack([o.positions, o.uv])).query(np.hstack([f.positions, f.uv]))
    assert dist.max() < 2e-6
    assert np.abs(f.normals - o.normals[j]).max() < 1e-4  # the OBJ writes normals with 4 decimals
    assert len(np.unique(j)) == len(j)
    np.testing.assert_allclose(_areas(f).sum(), _areas(o).sum(), rtol=1e-6)
    # Each part is the same named object.
    for name in ("ball", "ground"):
        fi, oi = f.part_names.index(name), o.part_names.index(name)
        np.testing.assert_allclose(_areas(f)[f.part == fi].sum(), _areas(o)[o.part == oi].sum(), rtol=1e-6)


@pytest.mark.parametrize("uv_set, obj", [(0, "plane_sphere.obj"), ("lightmap", "plane_sphere_lightmap.obj")])
def test_the_same_ao_from_the_fbx_as_from_the_obj(uv_set, obj):
    """Independent seeds: the mean difference is within the two bakes' reported errors."""
    kw = {"res": 64, "samples": 64, "maps": ("ao", "error"), "padding": 0, "threads": 2}
    a = aobake.bake(DATA / "plane_sphere.fbx", uv_set=uv_set, seed=1, **kw)
    b = aobake.bake(DATA / obj, seed=2, **kw)
    np.testing.assert_array_equal(a.mask, b.mask)
    m = a.mask
    diff = a.images["ao"][m].astype(np.float64) - b.images["ao"][m]
    var = np.sum(a.images["error"][m].astype(np.float64) ** 2 + b.images["error"][m].astype(np.float64) ** 2)
    assert abs(diff.sum() / np.sqrt(var)) < Z_LIMIT
    assert a.report["warnings"] == b.report["warnings"] == {}


def test_uv_set_by_number_and_by_name_bake_the_same_bytes():
    kw = {"res": 32, "samples": 16, "maps": ("ao",), "padding": 0, "threads": 1}
    by_number = aobake.bake(DATA / "plane_sphere.fbx", uv_set=1, **kw)
    by_name = aobake.bake(DATA / "plane_sphere.fbx", uv_set="lightmap", **kw)
    np.testing.assert_array_equal(by_number.images["ao"], by_name.images["ao"])
    first = aobake.bake(DATA / "plane_sphere.fbx", **kw)
    assert not np.array_equal(first.mask, by_number.mask)


@pytest.mark.parametrize("uv_set", [0, 1])
def test_file_tangents_are_blenders_mikktspace_of_that_layer(uv_set):
    """Blender writes MikkTSpace tangents of every UV layer; read and transformed right,
    they agree with aobake's own MikkTSpace port on the same triangles. Blender works on the
    quads, the port on their triangles: up to 2.5 degrees apart (measured) on the sphere."""
    m = load_mesh(DATA / "plane_sphere.fbx", uv_set)
    assert m.tangents is not None
    tangent, sign = mikktspace(m.positions, m.normals, m.uv, m.faces)
    file_t = m.tangents[m.faces.reshape(-1)]
    t = tangent.reshape(-1, 3)
    cos = np.einsum("ij,ij->i", t, file_t[:, :3]) / np.linalg.norm(file_t[:, :3], axis=1)
    assert np.degrees(np.arccos(np.clip(cos.min(), -1, 1))) < 3.0
    assert np.median(np.degrees(np.arccos(np.clip(cos, -1, 1)))) < 0.1
    assert np.array_equal(sign.reshape(-1), file_t[:, 3])


def test_ngons_and_quads_are_triangulated_as_blender_does():
    """A concave L hexagon and a non-planar quad, against Blender's own triangulation."""
    f = load_mesh(DATA / "ngon.fbx")
    o = load_mesh(DATA / "ngon_tri.obj")

    def triangles(mesh, name):
        tri = np.round(mesh.positions[mesh.faces[mesh.part == mesh.part_names.index(name)]], 5) + 0.0
        return sorted(tuple(sorted(map(tuple, t))) for t in tri)

    # The quad's split decides its surface: both take the shorter diagonal.
    assert triangles(f, "tri_quad") == triangles(o, "tri_quad")
    # An ngon has many right triangulations (Blender's "beauty" is one): 4 triangles, all
    # facing up (+Y after the axis conversion), none folded, covering exactly its area.
    ell = f.faces[f.part == f.part_names.index("ell")]
    blender = o.faces[o.part == o.part_names.index("ell")]
    n = face_normals(f.positions, ell)
    assert len(ell) == len(blender) == 4 and np.all(n[:, 1] > 0)
    np.testing.assert_allclose(0.5 * n[:, 1].sum(), 3.0)
    np.testing.assert_allclose(0.5 * np.linalg.norm(face_normals(o.positions, blender), axis=1).sum(), 3.0)


def test_match_names_pairs_fbx_objects_by_their_names():
    r = aobake.bake(DATA / "pair_low.fbx", high=DATA / "pair_high.fbx", match_names=True, res=32, samples=8,
                    maps=("ao",), threads=2, padding=0)
    groups = {g["name"]: g for g in r.report["projection"]["groups"]}
    assert groups["crate"]["low_parts"] == ["crate_low"] and groups["crate"]["high_parts"] == ["crate_high"]
    assert groups["drum"]["low_parts"] == ["drum_low"] and groups["drum"]["high_parts"] == ["drum_high"]


def test_ascii_fbx_written_by_hand():
    """The file's own numbers: a quad scaled 2 and moved (1, 2, 3), metres, Y up."""
    expected = np.array([[0, 0, 0], [1, 0, 0], [1, 0, -1], [0, 0, -1]], float) * 2 + [1, 2, 3]
    for uv_set, uv in ((0, [[0.125, 0.125], [0.875, 0.125], [0.875, 0.875], [0.125, 0.875]]),
                       ("lightmap", [[0.5, 0.5], [1, 0.5], [1, 1], [0.5, 1]])):
        m = load_mesh(DATA / "ascii_quad.fbx", uv_set)
        assert m.part_names == ("panel",)
        np.testing.assert_allclose(m.positions[m.faces].reshape(-1, 3)[[0, 1, 2, 5]], expected)
        np.testing.assert_allclose(m.uv[m.faces].reshape(-1, 2)[[0, 1, 2, 5]], uv)
        np.testing.assert_allclose(m.normals, [[0, 1, 0]] * 4)
    # Nothing occludes a lone quad: AO is exactly 1.
    r = aobake.bake(DATA / "ascii_quad.fbx", res=16, samples=16, maps=("ao",), padding=0, threads=1)
    assert r.mask.sum() > 0 and np.all(r.images["ao"][r.mask] == 1.0)


def test_unreadable_fbx_and_missing_uv_sets_are_one_line_errors(tmp_path):
    broken = tmp_path / "broken.fbx"
    broken.write_bytes((DATA / "plane_sphere.fbx").read_bytes()[:3000])
    with pytest.raises(InputError, match="cannot read as FBX"):
        load_mesh(broken)
    with pytest.raises(InputError, match="no UV set 2; choose 0 to 1 or a name"):
        load_mesh(DATA / "plane_sphere.fbx", 2)
    with pytest.raises(InputError, match="no UV set named 'atlas'.*'UVMap', 'lightmap'"):
        load_mesh(DATA / "plane_sphere.fbx", "atlas")
    with pytest.raises(InputError, match="holds one UV set"):
        load_mesh(DATA / "plane_sphere.obj", "lightmap")


def test_without_the_extra_a_fbx_gets_one_line_naming_it(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "ufbx", None)  # import ufbx now raises ImportError
    with pytest.raises(InputError, match=r"plane_sphere\.fbx: reading FBX needs the ufbx loader: "
                                         r"pip install 'aobake\[fbx\]'"):
        load_mesh(DATA / "plane_sphere.fbx")
    r = CliRunner().invoke(main, [str(DATA / "plane_sphere.fbx"), "--res", "8", "--out-dir", str(tmp_path)])
    assert r.exit_code == 1
    line = f"Error: {DATA / 'plane_sphere.fbx'}: reading FBX needs the ufbx loader: pip install 'aobake[fbx]'"
    assert r.stderr.strip().splitlines() == [line]
    assert "Traceback" not in r.output


def test_cli_uv_set_name_and_range():
    r = CliRunner().invoke(main, [str(DATA / "plane_sphere.fbx"), "--uv-set", "8"])
    assert r.exit_code == 2 and "0<=x<=7" in r.stderr
    r = CliRunner().invoke(main, [str(DATA / "plane_sphere.fbx"), "--uv-set", "atlas", "--res", "8"])
    assert r.exit_code == 1 and "no UV set named 'atlas'" in r.stderr


def test_ufbx_reference_counts_hold_in_a_long_run():
    """ufbx 0.0.5 hands out list elements without a reference (formats/fbx.py); without the
    fix this crashes (SIGSEGV) within a few loads, in a garbage collection or at exit.
    Many loads, collections, and an error that ends the program, in a child process."""
    script = textwrap.dedent(f"""
        import gc
        from aobake.errors import InputError
        from aobake.formats.fbx import load_fbx
        for r in range(6):
            for name in ("plane_sphere", "pair_low", "pair_high", "ngon", "plane_sphere_zup_m", "ascii_quad"):
                load_fbx({str(DATA)!r} + "/" + name + ".fbx")
                if r % 2:
                    gc.collect()
            try:
                load_fbx({str(DATA)!r} + "/pair_low.fbx", 3)
            except InputError:
                pass
        load_fbx({str(DATA)!r} + "/pair_low.fbx", "missing")
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=False)
    assert out.returncode == 1, out.stderr[-2000:]
    assert out.stderr.strip().splitlines()[-1].startswith("aobake.errors.InputError:")
