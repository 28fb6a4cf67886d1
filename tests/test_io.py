"""Outputs on disk: EXR channels, dtype and orientation, atomic writes, determinism."""

import hashlib
import json

import numpy as np
import pytest
from scenes import _mesh, grid_plane, plane_under_sphere

import aobake
from aobake.formats.exr import read_exr


def _quadrant_mesh():
    # A plane whose UVs fill only the top-left quadrant of the texture, under a sphere.
    plane = grid_plane(4.0, uv_box=(0.0, 0.5, 0.5, 1.0))
    from scenes import icosphere

    return _mesh([plane, icosphere(1.0, (0, 0, 2.0), 3)], "quadrant")


def test_exr_round_trip_channels_dtype_orientation(tmp_path):
    res = aobake.bake(_quadrant_mesh(), res=32, samples=16, maps=("ao", "bent", "error"), padding=0)
    paths = res.save(tmp_path)
    ao, hdr = read_exr(paths["ao"])
    assert sorted(ao) == ["Y"] and ao["Y"].dtype == np.float16 and ao["Y"].shape == (32, 32)
    assert hdr["aobake:map"] == "ao"
    assert json.loads(hdr["aobake:settings"])["samples"] == 16
    y = ao["Y"].astype(np.float32)
    # Baked texels are in the top-left quadrant of the file (row 0 = top), background is 1.
    assert np.all(y[16:, :] == 1.0) and np.all(y[:, 16:] == 1.0)
    assert y[:16, :16].min() < 0.9
    assert np.allclose(y, res.images["ao"], atol=1e-3)
    bent, _ = read_exr(paths["bent"])
    assert sorted(bent) == ["B", "G", "R"]
    rgb = np.stack([bent["R"], bent["G"], bent["B"]], -1).astype(np.float32)
    assert np.allclose(rgb, res.images["bent"], atol=2e-3)
    err, _ = read_exr(paths["error"])
    assert np.allclose(err["Y"].astype(np.float32), res.images["error"], atol=1e-3)
    report = json.loads(paths["report"].read_text())
    assert report["texels_baked"] == 16 * 16 and report["rays_traced"] > 0


def test_float32_flag(tmp_path):
    res = aobake.bake(_quadrant_mesh(), res=16, samples=8, maps=("ao",), float32=True)
    ch, _ = read_exr(res.save(tmp_path)["ao"])
    assert ch["Y"].dtype == np.float32
    assert np.array_equal(ch["Y"], res.images["ao"])


def test_only_requested_maps_are_written(tmp_path):
    res = aobake.bake(_quadrant_mesh(), res=16, samples=8, maps=("ao",))
    assert set(res.images) == {"ao"}
    paths = res.save(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["quadrant_ao.exr", "quadrant_bake.json"]
    assert set(paths) == {"ao", "report"}


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_same_seed_same_bytes_any_thread_count(tmp_path, spot_path):
    a = aobake.bake(spot_path, res=64, samples=16, threads=1, seed=5).save(tmp_path / "a")
    b = aobake.bake(spot_path, res=64, samples=16, threads=2, seed=5).save(tmp_path / "b")
    c = aobake.bake(spot_path, res=64, samples=16, threads=2, seed=6).save(tmp_path / "c")
    for name in ("ao", "bent"):
        assert _digest(a[name]) == _digest(b[name])
        assert _digest(a[name]) != _digest(c[name])


def test_chunking_does_not_change_the_result(monkeypatch):
    import aobake.methods.rays.accumulate as acc

    mesh = plane_under_sphere(subdivisions=3)
    ref = aobake.bake(mesh, res=24, samples=32, seed=3)
    monkeypatch.setattr(acc, "RAYS_PER_CHUNK", 1000)
    other = aobake.bake(mesh, res=24, samples=32, seed=3)
    assert np.array_equal(ref.images["ao"], other.images["ao"])
    assert np.array_equal(ref.images["bent"], other.images["bent"])


def test_chunks_cover_every_texel_once_and_shrink_only_at_the_end():
    """``_chunks``: consecutive runs covering every texel once, none over RAYS_PER_CHUNK
    rays (bar a single texel with more); on several threads the last ones shrink to a share
    of the rays left, down to TAIL_CHUNK_RAYS, so the threads end together; on one, none do."""
    import aobake.methods.rays.accumulate as acc

    rng = np.random.default_rng(2)
    samples = rng.integers(16, 129, 60_000)
    samples[100] = 3 * acc.RAYS_PER_CHUNK
    for threads in (1, 2, 8):
        bounds = acc._chunks(samples, threads)
        assert bounds[0][0] == 0 and bounds[-1][1] == len(samples)
        assert all(a[1] == b[0] and a[0] < a[1] for a, b in zip(bounds, bounds[1:]))
        rays = np.array([samples[lo:hi].sum() for lo, hi in bounds])
        single = np.array([hi - lo == 1 for lo, hi in bounds])
        assert np.all((rays <= acc.RAYS_PER_CHUNK) | single)
        left = samples.sum() - np.concatenate([[0], np.cumsum(rays)[:-1]])
        if threads == 1:
            assert np.all(rays[:-1] > acc.RAYS_PER_CHUNK - samples.max())
        else:
            cap = np.maximum(acc.TAIL_CHUNK_RAYS, left // (2 * threads))
            assert np.all((rays <= cap) | single)
            assert rays[-2] <= acc.TAIL_CHUNK_RAYS < acc.RAYS_PER_CHUNK


def test_failed_write_keeps_earlier_output(tmp_path, monkeypatch):
    res = aobake.bake(_quadrant_mesh(), res=16, samples=8, maps=("ao",))
    path = res.save(tmp_path)["ao"]
    before = path.read_bytes()

    import OpenEXR

    def interrupted(self, path):
        with open(path, "wb") as fh:  # half a file, then Ctrl-C
            fh.write(b"v/1\x01partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(OpenEXR.File, "write", interrupted)
    with pytest.raises(KeyboardInterrupt):
        res.save(tmp_path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["quadrant_ao.exr", "quadrant_bake.json"]


def test_padding_fills_around_charts():
    mesh = _quadrant_mesh()
    none = aobake.bake(mesh, res=32, samples=8, padding=0)
    some = aobake.bake(mesh, res=32, samples=8, padding=3)
    full = aobake.bake(mesh, res=32, samples=8, padding=None)
    assert none.filled.sum() == 256
    assert some.filled[:19, :19].all() and not some.filled[20:, :].any()
    assert full.filled.all()
    # Padded texels copy a baked neighbour: every padded value occurs among baked values.
    baked = set(np.unique(some.images["ao"][some.mask]))
    assert set(np.unique(some.images["ao"][some.filled & ~some.mask])) <= baked


@pytest.mark.parametrize("kw", [{"samples": 16, "maps": ("ao", "bent", "error")},
                                {"target_error": 0.05, "maps": ("ao", "error")}, {"method": "disks"}])
def test_banding_does_not_change_the_result(monkeypatch, kw):
    # Both methods run through the one band loop: patching it covers them all.
    import aobake.core.bands as bands

    mesh = plane_under_sphere(subdivisions=3)
    ref = aobake.bake(mesh, res=24, seed=1, **kw)
    monkeypatch.setattr(bands, "BAND_TEXELS", 24 * 5)  # bands of 5 rows
    other = aobake.bake(mesh, res=24, seed=1, **kw)
    for name in ref.images:
        assert np.array_equal(ref.images[name], other.images[name])


def test_full_padding_over_many_rings_never_overwrites_baked_texels():
    from aobake.core.dilate import pad

    mask = np.zeros((300, 300), bool)
    mask[0, 0] = mask[299, 150] = True
    img = {"a": np.where(mask, [[1.0]], 0.0) * np.arange(1, 300 * 300 + 1).reshape(300, 300)}
    filled = pad(img, mask, None)
    assert filled.all()
    assert img["a"][0, 0] == 1.0 and img["a"][299, 150] == 299 * 300 + 151
    assert set(np.unique(img["a"])) == {1.0, 299 * 300 + 151.0}
    # Nearest source: the far corner takes the nearer of the two.
    assert img["a"][299, 299] == 299 * 300 + 151 and img["a"][0, 299] == 1.0
