"""--denoise: the seam fill against geometry, the denoised map against closed forms, and the
validation sample's error against the true error, for each filter (the built-in one always;
Open Image Denoise's where the ``denoise`` extra is installed).

The scenes are those of test_analytic (a plane under a sphere, whose accessibility has a
closed form), with the plane cut into two UV charts for the seam. Monte Carlo figures are
compared with intervals derived from the estimator's own spread, at fixed seeds.
"""

import json
import sys

import numpy as np
import pytest
from click.testing import CliRunner
from scenes import _mesh, icosphere, plane_under_sphere, sphere_over_plane_ao

import aobake
from aobake.core import atrous
from aobake.core import denoise as dn
from aobake.core.raster import rasterize

try:
    import pyoidn  # noqa: F401
    _OIDN = []
except ImportError:
    _OIDN = [pytest.mark.skip(reason="the denoise extra (pyoidn) is not installed")]

FILTERS = [pytest.param("fast", id="fast"), pytest.param("oidn", id="oidn", marks=_OIDN)]

HALF = 4.0
RES = 128


def _rect(x0, x1, y0, y1, uv_of, nx=16, ny=32):
    """A plane z=0 over [x0, x1] x [y0, y1] facing +z, UVs from uv_of(x, y) -> (u, v)."""
    x, y = np.meshgrid(np.linspace(x0, x1, nx + 1), np.linspace(y0, y1, ny + 1), indexing="xy")
    v = np.stack([x, y, np.zeros_like(x)], -1).reshape(-1, 3)
    uv = np.stack(uv_of(x, y), -1).reshape(-1, 2)
    idx = np.arange((nx + 1) * (ny + 1)).reshape(ny + 1, nx + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return v, f, uv, np.tile([0.0, 0.0, 1.0], (len(v), 1))


# The seamed layout: the plane's halves x < 0 and x > 0 as two charts, the second turned by
# 180 degrees, so the texels that meet at x = 0 in 3-D lie at opposite sides of the texture.
def _left(x, y):
    return 0.02 + 0.40 * (x + HALF) / HALF, 0.02 + 0.96 * (y + HALF) / (2 * HALF)


def _right(x, y):
    return 0.98 - 0.40 * x / HALF, 0.98 - 0.96 * (y + HALF) / (2 * HALF)


def _whole(x, y):
    return 0.02 + 0.96 * (x + HALF) / (2 * HALF), 0.02 + 0.96 * (y + HALF) / (2 * HALF)


def seamed_plane():
    return _mesh([_rect(-HALF, 0.0, -HALF, HALF, _left), _rect(0.0, HALF, -HALF, HALF, _right),
                  icosphere(1.0, (0.0, 0.0, 2.0), 4)], "seamed")


def whole_plane():
    return _mesh([_rect(-HALF, HALF, -HALF, HALF, _whole, nx=32), icosphere(1.0, (0.0, 0.0, 2.0), 4)], "whole")


def texel_points(result):
    """(k, 3) surface point each baked texel bakes (the raster's own, border texels clamped
    onto their triangle), its rows and columns."""
    mesh = result.mesh
    texels = rasterize(mesh.uv, mesh.faces, result.mask.shape)
    points = np.einsum("kj,kjd->kd", texels.bary, mesh.positions[mesh.faces[texels.face]])
    rows, cols = np.divmod(texels.index, result.mask.shape[1])
    assert result.mask[rows, cols].all() and len(rows) == result.mask.sum()
    return points, rows, cols


@pytest.fixture(params=FILTERS)
def denoiser(request):
    return request.param


def test_seam_fill_carries_the_surface_across_the_seam():
    """A gutter texel near the seam takes the value of the 3-D point its texel position lands
    on beyond the seam: for a map that is a linear function of x, that value continues the
    chart's gradient instead of repeating its edge (nearest-texel padding)."""
    mesh = seamed_plane()
    shape = (RES, RES)
    texels = rasterize(mesh.uv, mesh.faces, shape)
    mask = np.zeros(shape, bool)
    mask.reshape(-1)[texels.index] = True
    record = dn.SurfaceRecord.empty(shape)
    record.store(texels.index, texels.face, texels.bary)
    pos = np.einsum("kj,kjd->kd", texels.bary, mesh.positions[mesh.faces[texels.face]])
    img = np.zeros(shape, np.float32)
    img.reshape(-1)[texels.index] = pos[:, 0]  # the map: x itself
    fill = dn.SeamFill(mask, record, mesh, np.zeros(2))
    filled, padded = fill(img), fill.nearest(img)
    # The left chart's gutter beyond its seam edge (u just above 0.48): x > 0 there, across.
    texel_x = HALF / (0.40 * RES)  # plane units per texel along x
    rows = np.arange(int(0.1 * RES), int(0.9 * RES))
    col_edge = int(np.flatnonzero(mask[rows].all(axis=0)[: RES // 2]).max())  # the left chart's last column
    # The charts are 5 texels apart in U: the first two gutter columns pad the left chart.
    for ring in (1, 2):
        c = col_edge + ring
        assert not mask[rows, c].any()
        expected = (c + 0.5 - 0.42 * RES) * texel_x  # x the texel position carries to
        got = filled[rows, c]
        # The nearest baked texel lies within a texel diagonal of the carried point.
        assert np.all(np.abs(got - expected) <= np.sqrt(2) * texel_x), (ring, got.min(), got.max(), expected)
        assert np.all(got > 0.0)  # across the seam, not a copy of the edge (x <= 0)
        assert np.all(padded[rows, c] <= 0.0 + 1e-6)
    assert fill.matched > 0


def _plane_error(result, near_seam=None):
    xy, rows, cols = texel_points(result)
    truth = sphere_over_plane_ao(np.hypot(xy[:, 0], xy[:, 1]))
    d = result.images["ao"][rows, cols].astype(np.float64) - truth
    sel = np.ones(len(d), bool) if near_seam is None else np.abs(xy[:, 0]) < near_seam
    return d[sel], truth[sel]


KW = dict(res=RES, samples=16, maps=("ao",), padding=0, seed=3, tiles="0-1")


@pytest.fixture(scope="module", params=FILTERS)
def bakes(request):
    return {"seamed": aobake.bake(seamed_plane(), denoise=request.param, **KW),
            "whole": aobake.bake(whole_plane(), denoise=request.param, **KW),
            "raw": aobake.bake(whole_plane(), denoise="off", **KW), "filter": request.param}


def _rmse(d):
    return float(np.sqrt(np.mean(d ** 2)))


def test_denoising_cuts_the_error_on_the_analytic_plane(bakes):
    raw, _ = _plane_error(bakes["raw"])
    den, _ = _plane_error(bakes["whole"])
    # The raw map's own error estimate agrees with the closed form (test_analytic); the
    # filter must remove most of it: 16 rays denoised beat 16 x 16 rays raw.
    assert _rmse(den) < _rmse(raw) / 16 ** 0.75, (_rmse(raw), _rmse(den))


def test_the_seam_fill_lowers_the_error_at_the_seam(monkeypatch, denoiser):
    """Same rays, same filter: only what lies across the seam differs. With the texels across
    the seam in it (the gutter filled from there for OIDN, the built-in filter's taps landing
    there), the seam texels come out closer to the closed form than with nothing across
    (nearest-texel padding; taps that stop at the chart's edge). (Every texel gets the same
    rays here: more rays at chart edges lower the same error, measured below.)

    The built-in filter gains less from it (about 10 %, where OIDN gains over 20 %: without
    the texels across, its taps are fewer but none is a copy of the edge), so its figures
    are pooled over three seeds; and the seam, crossed, is within 1.5x of the same places on
    the plane baked as one chart."""
    texel = HALF / (0.40 * RES)
    # The seam alone: chart-edge texels get no extra rays, nor (the built-in filter) their
    # narrower noise scale, both of which the plane baked as one chart has no use for there.
    monkeypatch.setattr(dn, _edge_factor(denoiser), 1)
    monkeypatch.setattr(atrous, "SIGMA_EDGE", atrous.SIGMA_VALUE)
    seeds = (3,) if denoiser == "oidn" else (3, 4, 5)

    def near_seam(mesh):
        return np.concatenate([_plane_error(aobake.bake(mesh, denoise=denoiser, **{**KW, "seed": s}),
                                            near_seam=2 * texel)[0] for s in seeds])

    seam = near_seam(seamed_plane())
    whole = near_seam(whole_plane())
    monkeypatch.setattr(dn, "SEAM_RINGS", 0)
    monkeypatch.setattr(dn, "gutter_rings", lambda *edges: 0)
    plain = near_seam(seamed_plane())
    if denoiser == "oidn":
        assert _rmse(seam) < 0.8 * _rmse(plain), (_rmse(seam), _rmse(plain))
    else:
        assert _rmse(seam) < _rmse(plain), (_rmse(seam), _rmse(plain))
        assert _rmse(seam) <= 1.5 * _rmse(whole), (_rmse(seam), _rmse(whole))


def _edge_factor(denoiser: str) -> str:
    """The name of the constant that sets ``denoiser``'s extra rays at chart edges."""
    return "FAST_EDGE_RAYS" if denoiser == "fast" else "EDGE_RAYS"


def _edge_split(result):
    """The map's errors against the closed form at chart-edge texels and inside the charts."""
    d, _ = _plane_error(result)
    _, rows, cols = texel_points(result)
    edge = dn.chart_edge(result.mask)[rows, cols]
    return d[edge], d[~edge]


def test_chart_edge_texels_get_more_rays(bakes):
    """``samples`` rays at interior texels, the filter's factor (EDGE_RAYS, FAST_EDGE_RAYS)
    times as many at every texel within EDGE_TEXELS of the chart's edge (found from the finished map's coverage), and every ray
    accounted for."""
    r = bakes["seamed"]
    plan = r.report["denoise"]["rays_per_texel"]
    n_edge = int(dn.chart_edge(r.mask).sum())
    n = int(r.mask.sum())
    assert plan["chart_edge_texels"] == n_edge > 0
    # The plan for this share (test_edge_rays_add_at_most_edge_extra checks the rule itself).
    assert (plan["interior"], plan["chart_edge"]) == dn.edge_rays(KW["samples"], n_edge, n, bakes["filter"])
    assert plan["chart_edge"] > plan["interior"] == KW["samples"]
    rays = r.report["rays_traced"] + r.report["rays_known_without_tracing"]
    assert rays == plan["interior"] * (n - n_edge) + plan["chart_edge"] * n_edge
    from aobake.core.report import summary

    assert (f"16 samples ({plan['chart_edge']} at chart edges, {rays / n:.1f} on average)"
            in summary(r.report).splitlines()[0])


@pytest.mark.parametrize("samples", [1, 2, 4, 16, 64, 1024])
@pytest.mark.parametrize("share", [0.0, 0.02, 0.1, 0.35, 0.9, 1.0])
@pytest.mark.parametrize("filter_name", ["oidn", "fast"])
def test_edge_rays_add_at_most_edge_extra(samples, share, filter_name):
    """Whatever the share of edge texels: the interior keeps ``samples``, the edge gets
    between that and the filter's factor (EDGE_RAYS, FAST_EDGE_RAYS) times as many, and the
    map at most EDGE_EXTRA more rays (to within rounding one edge count)."""
    texels = 10_000
    edge_texels = round(share * texels)
    factor = getattr(dn, _edge_factor(filter_name))
    inner, edge = dn.edge_rays(samples, edge_texels, texels, filter_name)
    f = edge_texels / texels
    assert inner == samples <= edge <= factor * samples
    assert inner * (1 - f) + edge * f <= samples * (1 + dn.EDGE_EXTRA) + 0.5 * f
    if f and (factor - 1) * f <= dn.EDGE_EXTRA:
        assert edge == factor * samples


def test_more_rays_at_chart_edges_lower_their_error_after_denoising(monkeypatch, denoiser):
    """The filter removes less noise next to a chart's edge than inside (it sees the gutter
    there): the filter's factor times the rays at the edge texels lowers their error against
    the closed form, and brings it within the issue's 1.5x of the interior's. Pooled over three
    fixed seeds of the seamed plane."""
    def pooled(edge_rays):
        monkeypatch.setattr(dn, _edge_factor(denoiser), edge_rays)
        parts = [_edge_split(aobake.bake(seamed_plane(), denoise=denoiser, **{**KW, "seed": s})) for s in (3, 4, 5)]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    shipped = getattr(dn, _edge_factor(denoiser))
    edge_flat, inner_flat = pooled(1)
    edge, inner = pooled(shipped)
    assert _rmse(edge) < _rmse(edge_flat), (_rmse(edge), _rmse(edge_flat))
    assert _rmse(edge) <= 1.5 * _rmse(inner), (_rmse(edge), _rmse(inner), _rmse(edge_flat), _rmse(inner_flat))


def test_chart_edges_found_band_by_band_give_the_same_bake(bakes, monkeypatch):
    """A map baked in bands of a few rows finds the same chart-edge texels (each band looks
    EDGE_TEXELS rows beyond itself) and so the same bytes as one baked in one band."""
    from aobake.core import bands

    monkeypatch.setattr(bands, "BAND_TEXELS", 7 * RES)
    r = aobake.bake(seamed_plane(), denoise=bakes["filter"], **KW)
    assert r.report["denoise"]["rays_per_texel"] == bakes["seamed"].report["denoise"]["rays_per_texel"]
    assert np.array_equal(r.images["ao"], bakes["seamed"].images["ao"])


@pytest.mark.parametrize("name", ["whole", "seamed"])
def test_validation_interval_covers_the_true_error(bakes, name):
    r = bakes[name]
    d, _ = _plane_error(r)
    e = r.report["error"]
    assert e["measured_by"] == "validation sample" and e["kind"] == "denoised"
    lo, hi = e["ao_rmse_ci95"]
    assert lo <= _rmse(d) <= hi, (_rmse(d), e["ao_rmse_ci95"])
    lo, hi = e["ao_bias_ci95"]
    assert lo <= d.mean() <= hi, (d.mean(), e["ao_bias_ci95"])
    v = r.report["validation"]
    assert v["texels"] == e["interior"]["texels"] + e["chart_edge"]["texels"] > 0
    assert v["rays_traced"] == v["texels"] * v["samples_per_texel"]
    assert v["seed"] != r.settings.seed


@pytest.mark.parametrize("shape", [(RES, RES // 2), (RES // 2, RES)])
def test_a_non_square_map_is_denoised_the_right_way_round(shape, denoiser):
    """A W x H map goes through the filter, the seam fill and the validation sample without a
    transposition: the denoised plane agrees with the closed form (a transposed image would
    put each texel's value at another point, far off), its error is cut as on a square map,
    and the validation interval still covers the true error."""
    kw = {**KW, "res": shape}
    den = aobake.bake(whole_plane(), denoise=denoiser, **kw)
    raw = aobake.bake(whole_plane(), denoise="off", **kw)
    assert den.images["ao"].shape == (shape[1], shape[0])
    d, _ = _plane_error(den)
    r, _ = _plane_error(raw)
    # A transposed map would be off by the AO's own variation (tenths); the filter's gain is
    # held to 16^0.75 on the square map above, and here to 4x, its orientation the point.
    assert _rmse(d) < _rmse(r) / 4, (_rmse(r), _rmse(d))
    lo, hi = den.report["error"]["ao_rmse_ci95"]
    assert lo <= _rmse(d) <= hi, (_rmse(d), (lo, hi))


def test_disk_method_reports_its_measured_error():
    r = aobake.bake(plane_under_sphere(), res=64, method="disks", maps=("ao",), padding=0)
    from scenes import texel_points as plane_points

    pts, rows, cols = plane_points(r, half=4.0)
    d = r.images["ao"][rows, cols] - sphere_over_plane_ao(np.hypot(pts[:, 0], pts[:, 1]))
    e = r.report["error"]
    assert e["kind"] == "disk model"
    lo, hi = e["ao_rmse_ci95"]
    assert lo <= _rmse(d) <= hi, (_rmse(d), e["ao_rmse_ci95"])


def test_raw_bakes_trace_no_validation():
    r = aobake.bake(plane_under_sphere(), res=32, samples=16, maps=("ao",), denoise="off")
    assert "validation" not in r.report and "denoise" not in r.report
    assert r.report["error"]["ao_estimated_rmse"] > 0


def test_denoised_bake_is_deterministic_and_writes_no_error_map(tmp_path, denoiser):
    kw = dict(res=64, samples=8, maps=("ao", "bent", "error"), seed=11, bent_space="object")
    a = aobake.bake(plane_under_sphere(), denoise=denoiser, **kw)
    b = aobake.bake(plane_under_sphere(), denoise=denoiser, **kw)
    assert np.array_equal(a.images["ao"], b.images["ao"]) and np.array_equal(a.images["bent"], b.images["bent"])
    bent = a.images["bent"][a.mask]
    assert np.allclose(np.linalg.norm(bent, axis=1), 1.0, atol=1e-5)
    paths = a.save(tmp_path, "p")
    assert "error" not in paths and not list(tmp_path.glob("*error*"))
    report = json.loads(paths["report"].read_text())
    assert "not written" in report["denoise"]["error_map"]


def test_missing_extra_is_one_line(tmp_path, monkeypatch):
    from aobake.cli import main

    monkeypatch.setitem(sys.modules, "pyoidn", None)  # import pyoidn now raises ImportError
    mesh = tmp_path / "tri.obj"
    mesh.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n")
    out = CliRunner().invoke(main, [str(mesh), "--res", "8", "--denoise", "oidn", "--out-dir", str(tmp_path)])
    lines = [ln for ln in out.output.splitlines() if ln.strip()]
    assert out.exit_code in (1, 2) and len(lines) == 1, out.output
    assert "aobake[denoise]" in lines[0] and "Traceback" not in out.output
    assert not list(tmp_path.glob("tri_*"))
