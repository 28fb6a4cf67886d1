"""``--format tga``, ``tiff16`` and ``--dither``: files checked by readers other than the writers, and the
dither's statistics."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

import aobake
from aobake.core.encode import dithered
from aobake.errors import SettingsError


def read_tga(path) -> np.ndarray:
    """An uncompressed true-colour or grey TGA (image types 2 and 3) per the Truevision spec:
    18-byte header, ID field, pixels stored BGR(A), bottom row first unless bit 5 of the
    descriptor says top first. Returns (H, W) or (H, W, C) uint8 with row 0 at the top."""
    data = Path(path).read_bytes()
    id_len, cmap_type, kind = data[0], data[1], data[2]
    width, height, bpp, descriptor = struct.unpack("<HHBB", data[12:18])
    assert cmap_type == 0 and kind in (2, 3), (cmap_type, kind)
    channels = bpp // 8
    pixels = np.frombuffer(data, np.uint8, width * height * channels, 18 + id_len)
    img = pixels.reshape(height, width, channels)
    if not descriptor & 0x20:
        img = img[::-1]
    if channels == 1:
        return img[..., 0]
    return img[..., [2, 1, 0, 3][:channels]]  # BGR(A) -> RGB(A)


def test_tga_maps_hold_the_rounded_linear_values(spot_path, tmp_path):
    result = aobake.bake(spot_path, res=32, samples=8, format="tga", maps=("ao", "bent"))
    paths = result.save(tmp_path)
    assert paths["ao"].name == "spot_ao.tga" and paths["bent"].name == "spot_bent.tga"
    ao = read_tga(paths["ao"])
    want_ao = np.rint(np.clip(result.images["ao"].astype(np.float64), 0, 1) * 255).astype(np.uint8)
    np.testing.assert_array_equal(ao, want_ao)
    bent = read_tga(paths["bent"])
    want_bent = np.rint((result.images["bent"].astype(np.float64) * 0.5 + 0.5) * 255).astype(np.uint8)
    np.testing.assert_array_equal(bent, want_bent)


def test_dither_keeps_the_mean_and_removes_bands():
    """A slow ramp across 3 code steps: plain rounding leaves a few flat bands, so a moving
    average is a staircase; dithered codes average back to the ramp. The dither's mean is
    zero (z-test with its own variance, 1/6 step^2 plus the rounding's 1/12)."""
    n = 200_000
    ramp = 0.5 + np.linspace(0.0, 3.0 / 255.0, n)
    plain = np.rint(ramp * 255)
    dith = np.rint(dithered(ramp, seed=0, salt=1) * 255)
    assert len(np.unique(plain)) <= 4 and len(np.unique(dith)) > len(np.unique(plain))
    err = dith / 255.0 - ramp
    z = err.mean() / (np.sqrt(1 / 6 + 1 / 12) / 255.0 / np.sqrt(n))
    assert abs(z) < 4
    window = 2000
    kernel = np.ones(window) / window
    smooth_plain = np.convolve(plain / 255.0 - ramp, kernel, mode="valid")
    smooth_dith = np.convolve(err, kernel, mode="valid")
    # The staircase's error is a sawtooth of +-half a step; dithered grain averages out.
    assert np.sqrt(np.mean(smooth_plain**2)) > 0.25 / 255.0
    assert np.sqrt(np.mean(smooth_dith**2)) < 0.05 / 255.0


def test_dither_is_deterministic_and_only_for_8_bit(spot_path, tmp_path):
    kw = {"res": 32, "samples": 8, "format": "png8", "dither": True, "maps": ("ao",)}
    a = aobake.bake(spot_path, **kw).save(tmp_path / "a")["ao"].read_bytes()
    b = aobake.bake(spot_path, **kw).save(tmp_path / "b")["ao"].read_bytes()
    assert a == b
    other = aobake.bake(spot_path, **{**kw, "seed": 7}).save(tmp_path / "c")["ao"].read_bytes()
    assert other != a
    np.testing.assert_array_equal(dithered(np.full(10, 0.3), 3, 1), dithered(np.full(10, 0.3), 3, 1))
    with pytest.raises(SettingsError, match="dither"):
        aobake.bake(spot_path, res=16, dither=True)


def test_tiff16_maps_read_back_with_libtiff(spot_path, tmp_path):
    """16-bit TIFF maps decoded by libtiff (imagecodecs), not by the writer: the rounded
    16-bit codes of the linear values, grey for AO and RGB for bent normals, settings in
    the description; dither is refused at 16 bits."""
    import imagecodecs

    result = aobake.bake(spot_path, res=32, samples=8, format="tiff16", maps=("ao", "bent"))
    paths = result.save(tmp_path)
    assert paths["ao"].suffix == ".tif"
    ao = imagecodecs.tiff_decode(paths["ao"].read_bytes())
    assert ao.dtype == np.uint16 and ao.shape == (32, 32)
    want_ao = np.rint(np.clip(result.images["ao"].astype(np.float64), 0, 1) * 65535).astype(np.uint16)
    np.testing.assert_array_equal(ao, want_ao)
    bent = imagecodecs.tiff_decode(paths["bent"].read_bytes())
    want_bent = np.rint((result.images["bent"].astype(np.float64) * 0.5 + 0.5) * 65535).astype(np.uint16)
    np.testing.assert_array_equal(bent, want_bent)
    raw = paths["ao"].read_bytes()
    assert b"\"samples\": 8" in raw and b"sRGB" not in raw and b"ICC" not in raw
    with pytest.raises(SettingsError, match="dither"):
        aobake.bake(spot_path, res=16, format="tiff16", dither=True)
