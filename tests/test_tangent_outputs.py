"""Tangent-space outputs, normal maps tilting the hemisphere, and the files engines read."""

import json
import math
import struct

import numpy as np
import pytest
from click.testing import CliRunner
from scenes import _mesh, grid_plane, plane_under_sphere, z_mean_bias

import aobake
from aobake.cli import main
from aobake.formats.png import read_png, write_png


def _constant_normal_map(path, n, size=8):
    write_png(path, np.broadcast_to(np.asarray(n) * 0.5 + 0.5, (size, size, 3)).copy(), bits=16)
    return path


def test_unoccluded_flat_surface_is_exactly_001_in_tangent_space():
    res = aobake.bake(_mesh([grid_plane(1.0)]), res=16, samples=8)
    assert np.all(res.images["bent"][res.mask] == np.array([0, 0, 1], np.float32))


@pytest.mark.parametrize("theta_deg", [20.0, 50.0])
def test_tilted_normal_map_on_open_plane_matches_sky_view_factor(tmp_path, theta_deg):
    """A constant normal map tilts the normal by theta; the plane itself still bounds the
    rays. The cosine lobe about the tilted normal keeps (1 + cos theta) / 2 of its weight
    above the plane (the sky-view factor of a tilted surface), so A = (1 + cos theta) / 2.
    Rays below the plane count as blocked without being traced."""
    t = math.radians(theta_deg)
    nmap = _constant_normal_map(tmp_path / "n.png", (math.sin(t), 0.0, math.cos(t)))
    res = aobake.bake(_mesh([grid_plane(1.0)]), res=32, samples=64, normal_map=nmap, padding=0,
                      maps=("ao", "bent", "error"))
    ao = res.images["ao"][res.mask]
    truth = (1 + math.cos(t)) / 2
    assert abs(z_mean_bias(ao, np.full(ao.shape, truth), res.error[res.mask])) < 4.0
    assert res.report["rays_traced"] == 0  # answers known from the geometry alone
    # Unoccluded directions lean towards the tilt, and stay above the plane.
    bent = res.images["bent"][res.mask]
    assert np.all(bent[:, 0] > 0) and np.all(bent[:, 2] > 0)


def test_normal_map_with_occluder(tmp_path):
    """Tilting towards a sphere above the plane occludes more."""
    mesh = plane_under_sphere(r=1.0, h=2.0, half=4.0, subdivisions=3)
    t = math.radians(30)
    flat_map = aobake.bake(mesh, res=16, samples=64, padding=0,
                          normal_map=_constant_normal_map(tmp_path / "a.png", (0.0, 0.0, 1.0)))
    plain = aobake.bake(mesh, res=16, samples=64, padding=0)
    # A flat map changes nothing but the 16-bit code's 1e-5 rad tilt: a ray or two flips.
    assert np.mean(flat_map.images["ao"] != plain.images["ao"]) < 0.05
    left = aobake.bake(mesh, res=16, samples=64, padding=0,
                       normal_map=_constant_normal_map(tmp_path / "b.png", (-math.sin(t), 0.0, math.cos(t))))
    # Texels right of the sphere (x > 0) tilting left (towards it) see more of it.
    h, w = plain.mask.shape
    right_half = np.zeros_like(plain.mask)
    right_half[:, w // 2 + 2:] = True
    assert left.images["ao"][right_half].mean() < plain.images["ao"][right_half].mean()


def test_detail_map_blends(tmp_path):
    t = math.radians(25)
    base = _constant_normal_map(tmp_path / "base.png", (math.sin(t), 0.0, math.cos(t)))
    flat = _constant_normal_map(tmp_path / "flat.png", (0.0, 0.0, 1.0))
    mesh = _mesh([grid_plane(1.0)])
    only = aobake.bake(mesh, res=8, samples=16, normal_map=base)
    for blend in ("basis", "rnm"):
        both = aobake.bake(mesh, res=8, samples=16, normal_map=base, detail_normal_map=flat, detail_blend=blend)
        assert np.allclose(both.images["ao"], only.images["ao"])
    with pytest.raises(aobake.SettingsError):
        aobake.BakeSettings(detail_normal_map=str(flat))


def test_directx_flips_green_only(spot_path):
    gl = aobake.bake(spot_path, res=32, samples=8)
    dx = aobake.bake(spot_path, res=32, samples=8, normal_convention="directx")
    a, b = gl.images["bent"][gl.mask], dx.images["bent"][dx.mask]
    assert np.array_equal(a[:, [0, 2]], b[:, [0, 2]]) and np.array_equal(a[:, 1], -b[:, 1])


def test_tangent_and_object_space_describe_the_same_vectors(spot_path):
    """The tangent-space bent map, decoded as the MikkTSpace pixel shader decodes a normal
    map, normalize(x t + y b + z n) with the interpolated (unnormalised) corner tangent and
    normal and b = sign n x t, is the object-space bent map."""
    from aobake.core.raster import rasterize
    from aobake.core.shading import Surface

    # Raw bakes: the filter takes the tangent-space vectors' taps from their own chart only.
    obj = aobake.bake(spot_path, res=32, samples=8, bent_space="object", padding=0, denoise="off")
    tan = aobake.bake(spot_path, res=32, samples=8, padding=0, denoise="off")
    surface = Surface(obj.mesh, obj.settings.normal_mapping, obj.settings.output)
    ts = rasterize(obj.mesh.uv, obj.mesh.faces, (32, 32))
    t = np.einsum("kc,kcd->kd", ts.bary, surface.tangents[ts.face])
    n = np.einsum("kc,kcd->kd", ts.bary, obj.mesh.normals[obj.mesh.faces[ts.face]])
    sign = surface.signs[ts.face, np.argmax(ts.bary, axis=1)]
    b = sign[:, None] * np.cross(n, t)
    enc = tan.images["bent"].reshape(-1, 3)[ts.index].astype(float)
    decoded = enc[:, :1] * t + enc[:, 1:2] * b + enc[:, 2:3] * n
    decoded /= np.linalg.norm(decoded, axis=1, keepdims=True)
    assert np.allclose(decoded, obj.images["bent"].reshape(-1, 3)[ts.index], atol=2e-5)


def test_bent_cone_alpha(tmp_path):
    res = aobake.bake(plane_under_sphere(subdivisions=3), res=16, samples=32, bent_cone=True, padding=0)
    bent = res.images["bent"]
    assert bent.shape == (16, 16, 4)
    alpha = bent[..., 3][res.mask] * (math.pi / 2)
    assert np.allclose(np.sin(alpha) ** 2, res.images["ao"][res.mask], atol=1e-5)
    paths = res.save(tmp_path)
    from aobake.formats.exr import read_exr

    ch, hdr = read_exr(paths["bent"])
    assert sorted(ch) == ["A", "B", "G", "R"] and hdr["aobake:space"] == "tangent"


@pytest.mark.parametrize("fmt, bits", [("png8", 8), ("png16", 16)])
def test_png_outputs_round_trip(tmp_path, spot_path, fmt, bits):
    res = aobake.bake(spot_path, res=32, samples=8, format=fmt, maps=("ao", "bent"))
    paths = res.save(tmp_path)
    assert paths["ao"].suffix == ".png" and paths["bent"].suffix == ".png"
    ao = read_png(paths["ao"])
    step = 1 / (2**bits - 1)
    assert np.max(np.abs(ao - res.images["ao"])) <= step / 2 + 1e-6
    bent = read_png(paths["bent"]) * 2 - 1
    assert np.max(np.abs(bent - res.images["bent"])) <= step + 1e-6
    flat = res.images["bent"][res.mask]
    flat_texels = np.all(flat == [0, 0, 1], axis=1)
    if flat_texels.any():
        codes = np.rint(read_png(paths["bent"])[res.mask][flat_texels] * (2**bits - 1))
        assert np.all(codes == [2 ** (bits - 1), 2 ** (bits - 1), 2**bits - 1])


@pytest.mark.parametrize("target, channel, channels", [("gltf-orm", 0, 3), ("unreal-orm", 0, 3),
                                                       ("unity-urp", 1, 4), ("hdrp-mask", 1, 4)])
def test_pack_targets_put_ao_where_engines_read_it(tmp_path, spot_path, target, channel, channels):
    res = aobake.bake(spot_path, res=32, samples=8, pack=target, maps=("ao",))
    packed = read_png(res.save(tmp_path)["pack"])
    assert packed.shape == (32, 32, channels)
    assert np.max(np.abs(packed[..., channel] - res.images["ao"])) <= 0.5 / 255 + 1e-6


def test_pack_merges_a_roughness_map(tmp_path, spot_path):
    rough = tmp_path / "rough.png"
    write_png(rough, np.full((32, 32), 0.25), bits=8)
    res = aobake.bake(spot_path, res=32, samples=4, pack="gltf-orm", roughness_map=rough, maps=("ao",))
    packed = read_png(res.save(tmp_path)["pack"])
    assert np.allclose(packed[..., 1], 64 / 255) and np.allclose(packed[..., 2], 0.0)


def _glb_json(path):
    data = path.read_bytes()
    magic, version, length = struct.unpack("<4sII", data[:12])
    assert magic == b"glTF" and version == 2 and length == len(data)
    size, kind = struct.unpack("<I4s", data[12:20])
    assert kind == b"JSON"
    return json.loads(data[20:20 + size])


def test_gltf_output_binds_occlusion_and_keeps_uvs(tmp_path, spot_path):
    import trimesh

    glb = tmp_path / "spot_ao.glb"
    res = aobake.bake(spot_path, res=32, samples=8, gltf=glb)
    res.save(tmp_path)
    doc = _glb_json(glb)  # a second reader: the container and JSON as the spec lays them out
    material = doc["materials"][doc["meshes"][0]["primitives"][0]["material"]]
    tex = doc["textures"][material["occlusionTexture"]["index"]]
    assert doc["images"][tex["source"]]["mimeType"] == "image/png"
    assert "TEXCOORD_0" in doc["meshes"][0]["primitives"][0]["attributes"]
    scene = trimesh.load_scene(glb, process=False)
    (mesh,) = scene.geometry.values()
    assert mesh.visual.material.occlusionTexture is not None
    assert np.allclose(mesh.visual.uv, res.mesh.uv, atol=1e-6)
    occlusion = np.asarray(mesh.visual.material.occlusionTexture.convert("RGB"))[..., 0]
    assert np.max(np.abs(occlusion / 255.0 - res.images["ao"])) <= 0.5 / 255 + 1e-6


def test_compose_normals_command(tmp_path):
    t = math.radians(20)
    base = _constant_normal_map(tmp_path / "base.png", (math.sin(t), 0.0, math.cos(t)))
    detail = _constant_normal_map(tmp_path / "detail.png", (0.0, math.sin(t), math.cos(t)))
    out = tmp_path / "combined.png"
    r = CliRunner().invoke(main, ["compose-normals", str(base), str(detail), "--tiling", "4", "--method", "rnm",
                                  "-o", str(out)], prog_name="aobake")
    assert r.exit_code == 0, r.output
    n = read_png(out) * 2 - 1
    from aobake.core.normalmap import detail_rnm

    expected = detail_rnm(np.array([[math.sin(t), 0, math.cos(t)]]), np.array([[0, math.sin(t), math.cos(t)]]))[0]
    assert np.allclose(n.reshape(-1, 3), expected, atol=2e-4)
    bad = CliRunner().invoke(main, ["compose-normals", str(base), str(detail), "-o", str(tmp_path / "x.jpg")])
    assert bad.exit_code == 2


def test_missing_normal_map_is_one_line(tmp_path, spot_path):
    r = CliRunner().invoke(main, [str(spot_path), "--res", "8", "--normal-map", str(tmp_path / "nope.png"),
                                  "--out-dir", str(tmp_path)], prog_name="aobake")
    assert r.exit_code == 1 and "normal map not found" in r.stderr


def _validator():
    import os
    import shutil
    from pathlib import Path

    here = Path(__file__).resolve().parent
    path = os.environ.get("AOBAKE_GLTF_VALIDATOR") or str(here.parent / ".ci" / "node" / "node_modules" / "gltf-validator")
    if shutil.which("node") is None or not Path(path).is_dir():
        pytest.skip("the Khronos glTF-Validator is not installed (.ci/run installs it with npm)")
    return path, here / "gltf_validate.js"


def test_gltf_output_passes_the_khronos_validator(tmp_path, spot_path):
    import subprocess

    validator, script = _validator()
    glb = tmp_path / "spot.glb"
    aobake.bake(spot_path, res=32, samples=4, gltf=glb, maps=("ao",)).save(tmp_path)
    out = subprocess.run(["node", str(script), validator, str(glb)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert report["errors"] == 0 and report["warnings"] == 0, report


SUZANNE = __import__("pathlib").Path(__file__).resolve().parents[1].parent / "shared" / "meshes" / "suzanne_gltf" / "Suzanne.gltf"


def test_gltf_tangents_are_read_and_used():
    """Suzanne.gltf stores TANGENT: the bake uses it (v flipped to aobake's v-up space)."""
    if not SUZANNE.exists():
        pytest.skip("shared meshes not available")
    from aobake.core.shading import Surface
    from aobake.formats.meshes import load_mesh
    from aobake.mesh.tangents import mikktspace

    mesh = load_mesh(SUZANNE)
    assert mesh.tangents is not None and mesh.tangents.shape == (len(mesh.positions), 4)
    # Against the file read independently: the glTF JSON and buffer, accessor by accessor.
    doc = json.loads(SUZANNE.read_text())
    acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["TANGENT"]]
    view = doc["bufferViews"][acc["bufferView"]]
    blob = (SUZANNE.parent / doc["buffers"][view["buffer"]]["uri"]).read_bytes()
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    raw = np.frombuffer(blob, np.float32, count=4 * acc["count"], offset=start).reshape(-1, 4)
    assert np.allclose(mesh.tangents[:, :3], raw[:, :3], atol=1e-6)
    assert np.array_equal(mesh.tangents[:, 3], -raw[:, 3])
    s = aobake.BakeSettings(res=32)
    surface = Surface(mesh, s.normal_mapping, s.output)
    assert surface.source == "file"
    # The flipped sign agrees with MikkTSpace computed on aobake's own (v-up) UVs.
    _, signs = mikktspace(mesh.positions, mesh.normals, mesh.uv, mesh.faces)
    assert np.mean(surface.signs == signs) > 0.99
    unwrapped = aobake.bake(SUZANNE, res=32, samples=2, unwrap=True)
    assert unwrapped.mesh.tangents is None  # new UVs: the file's tangents no longer apply


@pytest.mark.parametrize("convention", ["opengl", "directx"])
def test_compiled_decoder_tangent_space_is_the_numpy_path_bit_for_bit(convention):
    """The bake's compiled tangent-space finish (``decoder_tangent_space_at``) against the
    numpy functions it replaced, on random corner frames with singular ones (zero tangents,
    tangents along the normal), barycentric ties and vectors along the decoded normal (the
    flat snap): every bit equal, signed zeros included. And against the shader itself: the
    stored vector decodes to the input direction, normalize(x t + y b + z n) = v."""
    from aobake.core.frames import decoder_tangent_space_at, texel_frames, to_decoder_tangent_space

    rng = np.random.default_rng(7)
    m, k = 300, 50_000
    tang, nrm = rng.normal(size=(m, 3, 3)), rng.normal(size=(m, 3, 3))
    tang[:10] = 0.0
    nrm[10:20] = 2.0 * tang[10:20]
    signs = np.where(rng.random((m, 3)) < 0.3, -1.0, 1.0)
    face = rng.integers(0, m, k)
    bary = rng.random((k, 3))
    bary /= bary.sum(axis=1, keepdims=True)
    bary[:500] = (0.5, 0.5, 0.0)
    v = rng.normal(size=(k, 3))
    t = np.einsum("kc,kcd->kd", bary, tang[face])
    n = np.einsum("kc,kcd->kd", bary, nrm[face])
    v[500:1500] = n[500:1500]
    v = (v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32).astype(np.float64)
    sign = np.where(signs[face, np.argmax(bary, axis=1)] < 0, -1.0, 1.0)
    frames = texel_frames(tang, signs, nrm, face, bary)
    asked = []

    def fallback(rows):
        asked.append(rows)
        return tuple(a[rows] for a in frames)

    want = to_decoder_tangent_space(v, t, n, sign, convention, fallback=frames)
    got = decoder_tangent_space_at(v, tang, signs, nrm, face, bary, convention, fallback)
    assert np.array_equal(got.view(np.uint64), want.view(np.uint64))
    singular = np.flatnonzero(np.isin(face, np.arange(20)))
    assert len(asked) == 1 and np.array_equal(asked[0], singular)
    regular = np.setdiff1d(np.arange(k), singular)
    y = -got[:, 1:2] if convention == "directx" else got[:, 1:2]
    decoded = got[:, :1] * t + y * (sign[:, None] * np.cross(n, t)) + got[:, 2:3] * n
    decoded /= np.linalg.norm(decoded, axis=1, keepdims=True)
    assert np.max(np.abs(decoded[regular] - v[regular])) < 1e-6
