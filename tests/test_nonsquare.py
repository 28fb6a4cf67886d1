"""Non-square maps (``--res WxH``, ``res=(width, height)``): parsing, the texel convention,
analytic AO, an exact identity with a square bake, UDIM tiles, the unwrap and every writer.

Images are (H, W) numpy arrays: ``res=(64, 32)`` bakes arrays of shape (32, 64). Files are
read back with a decoder other than the one that wrote them (libpng and libtiff through
imagecodecs, the EXR and TGA headers parsed here by hand).
"""

import dataclasses
import json
import struct
import tomllib
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from scenes import (
    _mesh,
    grid_plane,
    icosphere,
    plane_under_sphere,
    sphere_over_plane_ao,
    texel_points,
    z_mean_bias,
)

import aobake
from aobake.cli import main
from aobake.core import bands as bands_module
from aobake.core.bands import Bands, TileImages, raster_tiles
from aobake.mesh.udim import layout
from aobake.settings import BakeSettings

Z_LIMIT = 4.0


def run(*args, env=None):
    return CliRunner().invoke(main, [str(a) for a in args], prog_name="aobake", env=env)


# --- the setting and the flag ----------------------------------------------------------------

@pytest.mark.parametrize("given, stored, shape", [
    (2048, 2048, (2048, 2048)), ((64, 32), (64, 32), (32, 64)), ([32, 64], (32, 64), (64, 32)),
    ("64x32", (64, 32), (32, 64)), ("48X48", 48, (48, 48)), ((16, 16), 16, (16, 16)),
    (np.array([8, 4]), (8, 4), (4, 8)),
])
def test_res_forms(given, stored, shape):
    s = BakeSettings(res=given)
    assert s.res == stored and s.shape == shape and (s.width, s.height) == (shape[1], shape[0])
    assert s.to_dict()["res"] == (list(stored) if isinstance(stored, tuple) else stored)
    # Settings from an EXR header (aobake light --ao/--bent) come back the same.
    from aobake.lighting.light import settings_from_dict

    # ... as what the bake ran with: the rays, filter and output defaults it chose are written down.
    assert settings_from_dict(json.loads(json.dumps(s.to_dict()))) == dataclasses.replace(
        s, samples=s.sample_count, denoise=s.denoiser, format=s.file_format, normal_convention=s.output_convention,
        pack=s.pack_target, name=s.name_template())


@pytest.mark.parametrize("bad", [0, (0, 5), (5, 0), (16385, 4), "2048x", "axb", "0x5", (1, 2, 3), (True, 4),
                                 2.5, (2.5, 4), "x5"])
def test_bad_res_is_a_settings_error(bad):
    with pytest.raises(aobake.SettingsError, match="res"):
        BakeSettings(res=bad)


@pytest.mark.parametrize("value, message", [
    ("2048x", "'2048x' is not a texture size: give N (square) or WxH"),
    ("axb", "'axb' is not a texture size"),
    ("1x2x3", "'1x2x3' is not a texture size"),
    ("-4x4", "'-4x4' is not a texture size"),
    ("0x5", "0x5: width 0 is not in the range 1<=x<=16384."),
    ("5x0", "5x0: height 0 is not in the range 1<=x<=16384."),
    ("64x16385", "64x16385: height 16385 is not in the range 1<=x<=16384."),
    ("0", "0 is not in the range 1<=x<=16384."),  # the square form keeps its message
])
def test_bad_res_flag_is_a_usage_error(spot_path, value, message):
    r = run(spot_path, "--res", value, "--samples", 1)
    assert r.exit_code == 2 and message in r.stderr and "Traceback" not in r.output


def test_res_from_config_env_and_print_config(tmp_path, spot_path, monkeypatch):
    for name in ("AOBAKE_CONFIG", "AOBAKE_RES"):
        monkeypatch.delenv(name, raising=False)

    def effective(*args, env=None):
        r = run(*args, "--print-config", env=env)
        assert r.exit_code == 0, r.output
        return tomllib.loads(r.stdout)["res"]

    assert effective("--res", "64x32") == [64, 32]
    assert effective("--res", "64x64") == 64
    assert effective(env={"AOBAKE_RES": "64x32"}) == [64, 32]
    for text in ('res = "128x16"', "res = [128, 16]"):
        cfg = tmp_path / "bake.toml"
        cfg.write_text(text + "\n")
        assert effective("--config", cfg) == [128, 16]
    # --print-config's output is a config file that reads back to the same size.
    r = run("--res", "40x24", "--print-config")
    cfg.write_text(r.stdout)
    assert effective("--config", cfg) == [40, 24]
    cfg.write_text('res = "0x4"\n')
    r = run(spot_path, "--config", cfg)
    assert r.exit_code == 2 and 'res = "0x4": 0x4: width 0 is not in the range' in r.stderr


def test_res_in_batch_manifests_and_options(spot_path):
    from aobake.batch import plan_assets

    for doc, options in (({"defaults": {"res": "64x32"}, "assets": [str(spot_path)]}, {}),
                         ({"assets": [{"mesh": str(spot_path), "res": [64, 32]}]}, {}),
                         ({"assets": [str(spot_path)]}, {"res": (64, 32)})):
        (asset,) = plan_assets(doc, **options)
        assert asset.settings.res == (64, 32)


# --- the texel convention --------------------------------------------------------------------

@pytest.mark.parametrize("res", [(24, 8), (8, 24), (33, 17)])
def test_texel_centres_land_on_the_analytic_surface_points(res, monkeypatch):
    """A plane [-1, 1]^2 whose UVs map it affinely onto part of the texture: every texel
    whose centre (u, v) = ((c + 0.5) / W, 1 - (r + 0.5) / H) lies inside bakes the point
    (x, y) that the affine map sends there, exactly, band by band (bands of 3 rows here)."""
    u0, v0, u1, v1 = 0.125, 0.25, 0.875, 0.9375
    data = _mesh([grid_plane(1.0, n=4, uv_box=(u0, v0, u1, v1))])
    settings = BakeSettings(res=res, padding=0)
    w, h = res
    monkeypatch.setattr(bands_module, "BAND_TEXELS", 3 * w)
    (tile,) = raster_tiles(data, layout(data.uv, data.faces, None)[0], settings.shape, settings.sampling)
    images = TileImages(settings.shape, settings)
    bands = Bands(data, tile, settings.sampling, images)
    assert len(bands.rows) == -(-h // 3)
    index, points = [], []
    for texels, _ in bands():
        index.append(texels.index)
        points.append(np.einsum("kj,kjd->kd", texels.bary, data.positions[data.faces[texels.face]]))
    index, points = np.concatenate(index), np.concatenate(points)
    rows, cols = np.divmod(index, w)
    u, v = (cols + 0.5) / w, 1.0 - (rows + 0.5) / h
    inside = (u > u0) & (u < u1) & (v > v0) & (v < v1)
    x = -1.0 + 2.0 * (u - u0) / (u1 - u0)
    y = -1.0 + 2.0 * (v - v0) / (v1 - v0)
    assert np.allclose(points[inside, :2], np.stack([x, y], -1)[inside], atol=1e-12)
    # Exactly the texels whose centre is inside, plus the border ring the rasteriser adds.
    cc, rr = np.meshgrid(np.arange(w), np.arange(h))
    uu, vv = (cc + 0.5) / w, 1.0 - (rr + 0.5) / h
    expected = (uu > u0) & (uu < u1) & (vv > v0) & (vv < v1)
    assert set(np.flatnonzero(expected)) <= set(index)
    near = (uu > u0 - 1 / w) & (uu < u1 + 1 / w) & (vv > v0 - 1 / h) & (vv < v1 + 1 / h)
    assert set(index) <= set(np.flatnonzero(near))


@pytest.mark.parametrize("res", [(96, 40), (40, 96)])
def test_plane_under_sphere_matches_analytic_ao(res):
    """The closed-form accessibility under a sphere, z-tested with the bake's own errors."""
    result = aobake.bake(plane_under_sphere(), res=res, samples=32, maps=("ao", "error"), padding=0,
                         bent_space="object")
    w, h = res
    assert result.images["ao"].shape == (h, w) and result.mask.sum() == w * h
    pts, rows, cols = texel_points(result, half=4.0)
    truth = sphere_over_plane_ao(np.hypot(pts[:, 0], pts[:, 1]))
    ao, se = result.images["ao"][rows, cols], result.error[rows, cols]
    z = z_mean_bias(ao, truth, se)
    assert abs(z) < Z_LIMIT, z
    ratio = np.sqrt(np.mean(se.astype(float) ** 2) / np.mean((ao - truth) ** 2))
    assert 0.8 < ratio < 1.25, ratio
    assert result.report["resolution"] == [w, h] and (result.report["width"], result.report["height"]) == (w, h)


# --- an exact identity with a square bake ----------------------------------------------------

def _sphere_over_partial_plane(v_of):
    """A plane whose UVs cover part of the texture (v given by ``v_of(v)``), a sphere over it."""
    v, f, uv, n = grid_plane(2.0, n=8, uv_box=(0.125, 0.25, 0.875, 0.75))
    uv = np.column_stack([uv[:, 0], v_of(uv[:, 1])])
    return _mesh([(v, f, uv, n), icosphere(0.7, (0.3, -0.2, 1.2), subdivisions=3)])


@pytest.mark.parametrize("options", [
    {"samples": 16}, {"samples": 8, "supersample": 4}, {"target_rmse": 0.05, "max_samples": 64},
    {"method": "disks", "maps": ("ao", "bent")}, {"samples": 8, "padding": 6},
], ids=["rays", "supersample", "adaptive", "disks", "padding"])
def test_wide_bake_is_the_top_half_of_a_square_bake(options):
    """A 2N x N bake of a mesh equals, bit for bit, rows 0..N-1 of a 2N x 2N bake of the same
    mesh with v' = (1 + v) / 2. Texel (r, c) has its centre at the same u and at
    v' = (1 + v) / 2 in the square, so it bakes the same surface point; its linear index
    r * 2N + c is the same, so it gets the same rays; and every UV is dyadic, so the
    rasteriser sees the same floats. Any use of the width for the height (rows, bands,
    texel offsets, padding, the adaptive plan, the error's calibration) breaks it."""
    n = 24
    options = {"padding": 0, "maps": ("ao", "bent", "error"), **options}
    wide = aobake.bake(_sphere_over_partial_plane(lambda v: v), res=(2 * n, n), bent_space="object", **options)
    square = aobake.bake(_sphere_over_partial_plane(lambda v: (1.0 + v) / 2.0), res=2 * n, bent_space="object",
                         **options)
    assert wide.images["ao"].shape == (n, 2 * n) and wide.images["bent"].shape == (n, 2 * n, 3)
    assert not square.mask[n:].any() and square.mask[:n].sum() == wide.mask.sum() > 0
    assert np.array_equal(wide.mask, square.mask[:n])
    for name in wide.images:
        assert np.array_equal(wide.images[name], square.images[name][:n]), name
    if options.get("padding"):
        assert np.array_equal(wide.filled, square.filled[:n])


@pytest.mark.parametrize("res", [(64, 24), (24, 64)])
def test_high_to_low_matches_the_analytic_ao(res, tmp_path):
    """High-to-low (test_high_to_low's scene): a bare low plane just above the high
    plane-under-sphere bakes the high surface's closed-form AO into its W x H texels."""
    from aobake.formats.meshes import export_mesh

    high = tmp_path / "high.obj"
    export_mesh(plane_under_sphere(subdivisions=4), high)
    low = _mesh([grid_plane(4.0, 8, z=0.05)], "low")
    result = aobake.bake(low, res=res, samples=32, high=str(high), cage_front=0.1, padding=0, maps=("ao", "error"))
    w, h = res
    assert result.images["ao"].shape == (h, w) and result.report["projection"]["texels_missed"] == 0
    pts, rows, cols = texel_points(result, half=4.0)
    truth = sphere_over_plane_ao(np.hypot(pts[:, 0], pts[:, 1]))
    z = z_mean_bias(result.images["ao"][rows, cols], truth, result.error[rows, cols])
    assert abs(z) < Z_LIMIT, z


# --- UDIM tiles ------------------------------------------------------------------------------

def test_udim_tiles_are_width_by_height_and_match_the_analytic_ao(tmp_path):
    """Two planes, in tiles 1001 and 1002, each under its own sphere: every tile is (H, W)
    and agrees with the closed form (a z-test per tile)."""
    parts = []
    for k, cx in enumerate((0.0, 40.0)):
        v, f, uv, n = grid_plane(4.0)
        parts.append((v + [cx, 0, 0], f, uv + [k, 0], n))
        parts.append(icosphere(1.0, (cx, 0.0, 2.0), 4))
    w, h = 48, 20
    result = aobake.bake(_mesh(parts), res=(w, h), samples=32, maps=("ao", "error"), padding=0, format="png16")
    assert [t.udim for t in result.tiles] == [1001, 1002]
    for tile in result.tiles:
        assert tile.images["ao"].shape == (h, w) and tile.mask.sum() == w * h
        pts, rows, cols = texel_points(tile, half=4.0)
        truth = sphere_over_plane_ao(np.hypot(pts[:, 0], pts[:, 1]))  # the other sphere is 40 away:
        truth -= 2.0 / (40.0 ** 2 + 4.0) ** 1.5  # its own (tiny) closed-form share
        z = z_mean_bias(tile.images["ao"][rows, cols], truth, tile.error[rows, cols])
        assert abs(z) < Z_LIMIT, (tile.udim, z)
    import imagecodecs

    paths = result.save(tmp_path, stem="two")
    for udim in (1001, 1002):
        img = imagecodecs.png_decode(Path(paths[f"ao.{udim}"]).read_bytes())
        assert img.shape == (h, w) and img.dtype == np.uint16


# --- outputs, read back by other decoders ------------------------------------------------------

def _exr_data_window(path):
    """(width, height) from an EXR header's dataWindow, parsed from the bytes (OpenEXR spec:
    magic, version, then name\\0type\\0size value attributes up to an empty name)."""
    blob = Path(path).read_bytes()
    assert blob[:4] == b"\x76\x2f\x31\x01"
    i = 8
    while blob[i] != 0:
        name_end = blob.index(b"\0", i)
        type_end = blob.index(b"\0", name_end + 1)
        (size,) = struct.unpack("<i", blob[type_end + 1:type_end + 5])
        value = blob[type_end + 5:type_end + 5 + size]
        if blob[i:name_end] == b"dataWindow":
            x0, y0, x1, y1 = struct.unpack("<iiii", value)
            return x1 - x0 + 1, y1 - y0 + 1
        i = type_end + 5 + size
    raise AssertionError("no dataWindow")


def _read_tga(path):
    """An uncompressed TGA (type 2 or 3) decoded here: (H, W[, C]) uint8, row 0 = top."""
    blob = Path(path).read_bytes()
    id_len, kind, w, h, bits, desc = blob[0], blob[2], *struct.unpack("<HH", blob[12:16]), blob[16], blob[17]
    assert kind in (2, 3)
    c = bits // 8
    px = np.frombuffer(blob, np.uint8, w * h * c, 18 + id_len).reshape(h, w, c)
    if not desc & 0x20:  # origin at the bottom
        px = px[::-1]
    if c >= 3:
        px = px[..., [2, 1, 0, *range(3, c)]]  # BGR(A) -> RGB(A)
    return px[..., 0] if c == 1 else px


@pytest.fixture(scope="module")
def wide_bake():
    w, h = 40, 16
    return aobake.bake(plane_under_sphere(subdivisions=3), res=(w, h), samples=8, maps=("ao", "bent", "error"),
                       padding=2), (w, h)


@pytest.mark.parametrize("fmt", ["exr", "png16", "png8", "tga", "tiff16"])
def test_every_format_writes_height_by_width(wide_bake, fmt, tmp_path):
    import dataclasses

    import imagecodecs

    base, (w, h) = wide_bake
    result = dataclasses.replace(base, settings=dataclasses.replace(base.settings, format=fmt))
    paths = result.save(tmp_path, stem="wide")
    for name in ("ao", "bent"):
        path = Path(paths[name])
        if fmt == "exr":
            assert _exr_data_window(path) == (w, h)
            continue
        decoded = {"tga": _read_tga, "tiff16": lambda p: imagecodecs.tiff_decode(p.read_bytes())}.get(
            fmt, lambda p: imagecodecs.png_decode(p.read_bytes()))(path)
        assert decoded.shape == ((h, w) if name == "ao" else (h, w, 3)), (name, decoded.shape)
        if name == "ao":  # the values too, so the image is not transposed or flipped
            step = 255.0 if decoded.dtype == np.uint8 else 65535.0
            assert np.abs(decoded / step - result.images["ao"]).max() <= 0.5 / step + 1e-6
    report = json.loads(Path(paths["report"]).read_text())
    assert report["resolution"] == [w, h] and report["settings"]["res"] == [w, h]


def test_exr_pixels_are_the_arrays(wide_bake, tmp_path):
    from aobake.formats.exr import read_exr

    result, (w, h) = wide_bake
    paths = result.save(tmp_path, stem="wide")
    channels, _ = read_exr(paths["ao"])
    assert channels["Y"].shape == (h, w)
    assert np.array_equal(channels["Y"], result.images["ao"].astype(np.float16).astype(channels["Y"].dtype))


def test_pack_and_gltf_follow(wide_bake, tmp_path):
    import dataclasses

    import imagecodecs

    from aobake.formats.png import write_png

    base, (w, h) = wide_bake
    rough = tmp_path / "rough.png"
    write_png(rough, np.full((h, w), 0.5))
    settings = dataclasses.replace(base.settings, format="png8", pack="gltf-orm", roughness_map=str(rough),
                                   gltf=str(tmp_path / "wide.glb"))
    paths = dataclasses.replace(base, settings=settings).save(tmp_path, stem="wide")
    orm = imagecodecs.png_decode(Path(paths["pack"]).read_bytes())
    assert orm.shape == (h, w, 3) and np.all(orm[..., 1] == 128)
    # The GLB's one image is the AO, (H, W).
    blob = Path(paths["gltf"]).read_bytes()
    (json_len,) = struct.unpack("<I", blob[12:16])
    doc = json.loads(blob[20:20 + json_len])
    view = doc["bufferViews"][doc["images"][0]["bufferView"]]
    start = 20 + json_len + 8 + view.get("byteOffset", 0)
    png = imagecodecs.png_decode(blob[start:start + view["byteLength"]])
    assert png.shape[:2] == (h, w)
    # A roughness map of the transposed size is refused with both sizes.
    write_png(rough, np.full((w, h), 0.5))
    with pytest.raises(aobake.InputError, match=f"roughness map is {h}x{w}, the bake is {w}x{h}"):
        dataclasses.replace(base, settings=settings).save(tmp_path / "again", stem="wide")


def test_cli_writes_a_non_square_bake(tmp_path, spot_path):
    import imagecodecs

    r = run(spot_path, "--res", "48x24", "--samples", 2, "--format", "tiff16", "--out-dir", tmp_path)
    assert r.exit_code == 0, r.output
    assert "texels at 48x24" in r.stderr
    assert imagecodecs.tiff_decode((tmp_path / "spot_ao.tif").read_bytes()).shape == (24, 48)
    report = json.loads((tmp_path / "spot_bake.json").read_text())
    assert report["resolution"] == [48, 24] and report["width"] == 48 and report["height"] == 24


# --- the unwrap --------------------------------------------------------------------------------

def _anisotropy(data, w, h):
    """Per face, the ratio of the singular values of the map from the triangle (in its own
    plane) to texel coordinates: 1 where texels are square on the surface."""
    p = data.positions[data.faces]
    t = data.uv[data.faces] * [w, h]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    x = e1 / np.linalg.norm(e1, axis=1)[:, None]
    nrm = np.cross(e1, e2)
    y = np.cross(nrm / np.linalg.norm(nrm, axis=1)[:, None], x)
    local = np.stack([np.stack([np.einsum("ij,ij->i", e, x), np.einsum("ij,ij->i", e, y)], -1)
                      for e in (e1, e2)], -1)  # (m, 2, 2): columns e1, e2 in the plane
    tex = np.stack([t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]], -1)
    jac = tex @ np.linalg.inv(local)
    s = np.linalg.svd(jac, compute_uv=False)
    return s[:, 0] / s[:, 1]


@pytest.mark.parametrize("res", [(512, 128), (128, 512)])
def test_unwrap_into_a_non_square_atlas_keeps_texels_square(res, spot_path):
    """The charts are squeezed, packed square and stretched back: on the surface a texel of
    the W x H map is as square as in a square unwrap (a square layout stretched to W x H
    would make texels 4 times longer one way), and the charts stay inside the texture."""
    from aobake.mesh.prepare import as_mesh_data
    from aobake.mesh.uv import unwrap

    data = as_mesh_data(spot_path)[0]
    w, h = res
    mesh = unwrap(data, res, 4)
    assert mesh.uv.min() >= 0.0 and mesh.uv.max() <= 1.0
    mine = np.median(_anisotropy(mesh, w, h))
    ref = np.median(_anisotropy(unwrap(data, 256, 4), 256, 256))
    assert abs(mine - ref) < 0.05 * ref, (mine, ref)


def test_bake_with_unwrap_at_a_non_square_size(spot_path):
    result = aobake.bake(spot_path, res=(64, 32), samples=1, maps=("ao",), unwrap=True)
    assert result.unwrapped and result.images["ao"].shape == (32, 64)
    assert result.report["warnings"].get("overlapping_uv_texels", 0) == 0 and result.mask.sum() > 0


# --- the lighting commands ---------------------------------------------------------------------

def test_light_bakes_a_non_square_map(tmp_path):
    from aobake.lighting.envlight import EnvMap
    from aobake.lighting.light import bake_light, summary

    env = EnvMap(np.ones((8, 16, 3), np.float32))
    result = bake_light(_mesh([grid_plane(1.0)]), env, res=(24, 12), samples=4, reference=False)
    assert result.images["light"].shape == (12, 24, 3)
    assert result.report["resolution"] == [24, 12] and result.report["width"] == 24
    assert "texels at 24x12" in summary(result.report)
