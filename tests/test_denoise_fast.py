"""The built-in filter (``--denoise fast``, core/atrous.py) and the default that turns it on.

What the filter promises, each against a ground truth that is not the filter: texels whose
rays all agree keep their value (an open plane stays exactly 1); the crease of a cup, whose
floor has a closed form, is not washed out; the result does not depend on the thread count
or the band size; and the settings choose it (and the rays per texel) only for bakes it
suits. The error figures against closed forms are in test_denoise.py, run for every filter.
"""

import dataclasses
import json

import numpy as np
import pytest
from click.testing import CliRunner
from scenes import _mesh, cup, cup_floor_ao, grid_plane, texel_points

import aobake
from aobake.core import atrous
from aobake.errors import SettingsError
from aobake.settings import DEFAULT_SAMPLES, BakeSettings


def test_the_default_is_the_fast_filter_with_its_own_rays():
    s = BakeSettings()
    assert s.denoise is None and s.denoiser == "fast" and s.sample_count == DEFAULT_SAMPLES["fast"]
    assert s.to_dict()["denoise"] == "fast" and s.to_dict()["samples"] == DEFAULT_SAMPLES["fast"]
    off = BakeSettings(denoise="off")
    assert off.denoiser == "off" and off.sample_count == 64 == DEFAULT_SAMPLES["off"]
    assert BakeSettings(samples=7).sample_count == 7


@pytest.mark.parametrize("kwargs", [
    {"maps": ("ao", "bent", "error")},  # the per-texel error map is a raw bake's
    {"method": "disks"},                # no sampling noise
    {"per_vertex": True},               # no image
    {"target_error": 0.02},             # adaptive bakes place rays by the raw variance
    {"target_rmse": 0.01},
    {"maps": ("bent",)},                # the filter is guided by the AO
    {"res": 8192 * 2},                  # the filter's memory: FAST_DEFAULT_MAX_TEXELS
    {"res": (16384, 8192 + 1)},
])
def test_bakes_the_filter_does_not_suit_stay_raw_by_default(kwargs):
    s = BakeSettings(**kwargs)
    assert s.denoiser == "off" and not s.denoised
    if "target_error" not in kwargs and "target_rmse" not in kwargs:
        assert s.sample_count == DEFAULT_SAMPLES["off"]


def test_the_largest_map_the_filter_is_chosen_for():
    from aobake.settings import FAST_DEFAULT_MAX_TEXELS

    assert BakeSettings(res=8192).denoiser == "fast" and 8192 * 8192 == FAST_DEFAULT_MAX_TEXELS
    assert BakeSettings(res=(16384, 4096)).denoiser == "fast"
    assert BakeSettings(res=16384, denoise="fast").denoiser == "fast"  # asked for: kept


def test_replace_decides_the_default_again():
    """The fields keep what was asked for: a default bake replaced into a disk bake is a raw
    disk bake, not an error about a filter nobody asked for."""
    s = BakeSettings(res=64)
    assert dataclasses.replace(s, method="disks").denoiser == "off"
    assert dataclasses.replace(s, maps=("ao", "error")).sample_count == 64
    assert dataclasses.replace(BakeSettings(maps=("ao", "error")), maps=("ao",)).denoiser == "fast"


def test_explicit_choices_and_the_old_booleans():
    assert BakeSettings(denoise=True).denoiser == "oidn" and BakeSettings(denoise=False).denoiser == "off"
    with pytest.raises(SettingsError, match="choose from fast, oidn, off"):
        BakeSettings(denoise="bilateral")
    with pytest.raises(SettingsError, match="add ao to maps"):
        BakeSettings(denoise="fast", maps=("bent",))
    with pytest.raises(SettingsError, match="drop denoise"):
        BakeSettings(denoise="fast", method="disks")


def open_plane():
    return _mesh([grid_plane(2.0, 8)], "open")


def test_texels_whose_rays_all_agree_keep_their_value():
    """Nothing above the plane: every ray escapes, every texel's AO is exactly 1 and its bent
    normal exactly the normal, and so they stay through the filter."""
    r = aobake.bake(open_plane(), res=64, maps=("ao", "bent"), bent_space="object", padding=0, seed=2)
    assert r.settings.denoiser == "fast" and r.report["denoise"]["maps"] == ["ao", "bent"]
    assert np.all(r.images["ao"][r.mask] == 1.0)
    assert np.all(r.images["bent"][r.mask] == np.array([0.0, 0.0, 1.0], np.float32))


CUP = dict(res=128, samples=16, maps=("ao",), padding=0, seed=5, tiles="0-1")


def _floor_error(result, near_wall):
    """Errors against the closed form at the cup floor's texels within ``near_wall`` of the
    wall (radius 1), and at the others."""
    pts, rows, cols = texel_points(result, half=1.0)
    rho = np.hypot(pts[:, 0], pts[:, 1])
    floor = rho < 1.0
    d = result.images["ao"][rows, cols].astype(np.float64)[floor] - cup_floor_ao(rho[floor])
    near = (1.0 - rho[floor]) < near_wall
    return d[near], d[~near]


def test_the_crease_between_floor_and_wall_is_kept():
    """The cup's floor darkens steeply towards the wall (a crease, where the normals turn 90
    degrees). The filter must not pull the wall's or the open floor's values into it: next
    to the wall its error stays well under the raw bake's at equal rays, and its mean (the
    darkening) within a few of the raw map's own standard errors of the closed form."""
    mesh = cup()
    raw = aobake.bake(mesh, denoise="off", **CUP)
    den = aobake.bake(mesh, denoise="fast", **CUP)
    texel = 2.0 / 128  # the floor spans about the image's width
    raw_near, _ = _floor_error(raw, 4 * texel)
    den_near, den_far = _floor_error(den, 4 * texel)
    assert len(den_near) > 50
    rmse = lambda d: float(np.sqrt(np.mean(d * d)))  # noqa: E731
    assert rmse(den_near) < 0.5 * rmse(raw_near), (rmse(den_near), rmse(raw_near))
    # The raw map's mean error near the wall has the standard error rmse/sqrt(n); a filter
    # that washed the crease out would brighten it by far more.
    assert abs(den_near.mean()) < 4 * rmse(raw_near) / np.sqrt(len(raw_near)), (den_near.mean(), rmse(raw_near))


def test_threads_and_bands_do_not_change_the_bytes(monkeypatch):
    from aobake.core import bands

    kw = dict(res=96, samples=8, maps=("ao", "bent"), seed=4)
    mesh = cup()
    one = aobake.bake(mesh, threads=1, **kw)
    two = aobake.bake(mesh, threads=2, **kw)
    monkeypatch.setattr(bands, "BAND_TEXELS", 5 * 96)
    monkeypatch.setattr(atrous, "CHUNK", 777)
    banded = aobake.bake(mesh, threads=2, **kw)
    for other in (two, banded):
        assert np.array_equal(one.images["ao"], other.images["ao"])
        assert np.array_equal(one.images["bent"], other.images["bent"])


def test_the_cli_default_and_its_switches(tmp_path, monkeypatch):
    """The command line bakes with the filter by default; ``--denoise off``, AOBAKE_DENOISE
    and a config file give the raw bake, whose report has no validation sample."""
    from aobake.cli import main

    mesh = tmp_path / "cup.obj"
    from aobake.formats.meshes import export_mesh

    export_mesh(cup(), mesh)
    args = [str(mesh), "--res", "32", "--maps", "ao", "-q"]

    def report(out_dir, *extra, env=None):
        out = CliRunner().invoke(main, [*args, "--out-dir", str(out_dir), *extra], env=env or {})
        assert out.exit_code == 0, out.output
        return json.loads((out_dir / "cup_bake.json").read_text())

    default = report(tmp_path / "a")
    assert default["settings"]["denoise"] == "fast" and default["settings"]["samples"] == DEFAULT_SAMPLES["fast"]
    assert default["error"]["measured_by"] == "validation sample"
    for raw in (report(tmp_path / "b", "--denoise", "off"), report(tmp_path / "c", env={"AOBAKE_DENOISE": "off"})):
        assert raw["settings"]["denoise"] == "off" and raw["settings"]["samples"] == 64
        assert "validation" not in raw and "denoise" not in raw
    config = tmp_path / "aobake.toml"
    config.write_text('denoise = "off"\nsamples = 12\n')
    cfg = report(tmp_path / "d", "--config", str(config))
    assert cfg["settings"]["denoise"] == "off" and cfg["settings"]["samples"] == 12
    bad = CliRunner().invoke(main, [*args, "--out-dir", str(tmp_path / "e"), "--denoise", "on"])
    assert bad.exit_code == 2 and "fast" in bad.output and "Traceback" not in bad.output


def test_chart_edges_are_those_an_erosion_finds():
    """``chart_edge`` (one distance transform) against its definition: the baked texels a
    (2 EDGE_TEXELS + 1)² erosion with nothing beyond the image removes; and ``edge_distance``
    against the brute-force chessboard distance to the nearest texel not baked."""
    from scipy import ndimage

    from aobake.core import denoise as dn

    rng = np.random.default_rng(3)
    size = 2 * dn.EDGE_TEXELS + 1
    for shape, density in [((23, 31), 0.9), ((40, 17), 0.97), ((9, 9), 1.0), ((12, 5), 0.0), ((30, 30), 0.995)]:
        mask = ndimage.binary_opening(rng.random(shape) < density) if density < 1 else np.ones(shape, bool)
        eroded = ndimage.binary_erosion(mask, np.ones((size, size), bool), border_value=0)
        assert np.array_equal(dn.chart_edge(mask), mask & ~eroded), shape
        off = np.argwhere(~mask)
        if len(off):
            rows, cols = np.indices(shape)
            brute = np.min(np.maximum(np.abs(rows[..., None] - off[:, 0]), np.abs(cols[..., None] - off[:, 1])), axis=-1)
            assert np.array_equal(dn.edge_distance(mask), brute), shape


def test_the_gutter_the_passes_read_is_all_they_need(monkeypatch):
    """The guide matches gutter texels across the seams only as far out as the passes read
    (``atrous.gutter_rings`` with the chart edges' shorter passes), not the widest pass's
    whole reach. Matching the whole reach (more gutter texels matched) gives the same bytes:
    no tap reads a gutter texel the narrower guide left out."""
    from pathlib import Path

    from aobake.core import denoise as dn

    spot = Path(__file__).resolve().parents[1] / "examples" / "spot" / "spot.obj"
    kw = dict(res=96, samples=8, maps=("ao", "bent"), seed=6, padding=0)
    cut = aobake.bake(spot, **kw)
    assert dn.gutter_rings(dn.EDGE_TEXELS, dn.EDGE_PASSES) < atrous.reach()
    monkeypatch.setattr(dn, "gutter_rings", lambda *edges: atrous.reach())
    whole = aobake.bake(spot, **kw)
    assert whole.report["denoise"]["gutter_texels_across_seams"] > cut.report["denoise"]["gutter_texels_across_seams"]
    assert np.array_equal(cut.images["ao"], whole.images["ao"])
    assert np.array_equal(cut.images["bent"], whole.images["bent"])
