"""Issue 25's black specks: texels whose every ray counted as blocked, against a float64 oracle.

On spot at 512^2, texel (row 155, col 293) baked AO 0 among neighbours near 0.58 (and
(698, 579) at 1024^2): its point lies a few micrometres from a concave crease, and the
Wächter-Binder origin offset, applied per axis, tilted the step off the normal and put the
origin behind the neighbouring face. The oracle here traces the texel's own surface point in
float64 against every triangle (no offset is needed: the texel's own face is left out, and
float64 resolves the neighbour at any distance that matters), with the bake's rules: rays
cosine-distributed about the interpolated shading normal, those below the geometric plane
blocked.

A move along the normal alone left a second kind: at a fold whose far face overhangs the
texel (spot's copy moved 0.25% of its diagonal along its normals, texel (332, 276) at 512^2,
3e-6 in front of faces turned 109 degrees from its own), the full step crossed that face's
plane; it is now shortened where a probe ray meets a surface within it. And a third: chart
border texels baked points on their face's edge, on a crease (fandisk's unwrap).
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SPOT

import aobake
from aobake.core.defects import isolated_texels
from aobake.core.raster import rasterize
from aobake.formats.meshes import load_mesh
from aobake.trace import OFFSET_FLOAT_SCALE, OFFSET_INT_SCALE, OFFSET_ORIGIN, offset_origins

ORACLE_RAYS = 8192


def _ray_hits(origin, dirs, tri):
    """(r,) bool: whether each ray from ``origin`` (3,) along ``dirs`` (r, 3) meets one of the
    triangles ``tri`` (m, 3, 3) at t > 0, float64 Möller-Trumbore."""
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    s = origin - tri[:, 0]
    q = np.cross(s, e1)
    out = np.zeros(len(dirs), bool)
    for lo in range(0, len(dirs), 256):
        d = dirs[lo:lo + 256, None, :]
        pv = np.cross(d, e2)
        det = np.einsum("rmk,mk->rm", pv, e1)
        inv = 1.0 / np.where(det == 0.0, np.inf, det)
        u = np.einsum("rmk,mk->rm", pv, s) * inv
        v = np.einsum("rmk,rmk->rm", d, np.broadcast_to(q, pv.shape)) * inv
        t = np.einsum("mk,mk->m", e2, q) * inv
        out[lo:lo + 256] = ((u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)).any(axis=1)
    return out


def oracle_ao(mesh, face, bary, rays=ORACLE_RAYS, seed=0):
    """(AO, standard error) at a surface point by plain Monte Carlo in float64."""
    corners = mesh.positions[mesh.faces[face]]
    p = bary @ corners
    n = bary @ mesh.normals[mesh.faces[face]]
    n /= np.linalg.norm(n)
    g = np.cross(corners[1] - corners[0], corners[2] - corners[0])
    g /= np.linalg.norm(g)
    g = g if g @ n > 0 else -g
    rng = np.random.default_rng(seed)
    r1, r2 = rng.random(rays), rng.random(rays)
    t = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    t /= np.linalg.norm(t)
    b = np.cross(n, t)
    rad, phi = np.sqrt(r1), 2 * np.pi * r2
    dirs = (rad * np.cos(phi))[:, None] * t + (rad * np.sin(phi))[:, None] * b + np.sqrt(1 - r1)[:, None] * n
    others = np.delete(np.arange(len(mesh.faces)), face)
    open_ = (dirs @ g > 0) & ~_ray_hits(p, dirs, mesh.positions[mesh.faces[others]])
    a = open_.mean()
    return a, np.sqrt(a * (1 - a) / rays)


def displaced_copy(mesh, share, path):
    """The mesh file ``mesh`` with every vertex moved ``share`` of its bounding-box diagonal
    along its normal (same faces, UVs and normals), written as OBJ to ``path``. Also the
    high meshes of ``benchmarks/bench_projection.py``."""
    m = load_mesh(mesh)
    v = m.positions + share * float(np.linalg.norm(np.ptp(m.positions, axis=0))) * m.normals
    lines = ["v %.17g %.17g %.17g" % tuple(x) for x in v]
    lines += ["vt %.17g %.17g" % tuple(t) for t in m.uv]
    lines += ["vn %.17g %.17g %.17g" % tuple(n) for n in m.normals]
    lines += ["f " + " ".join(f"{i + 1}/{i + 1}/{i + 1}" for i in face) for face in m.faces]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("share, res, row, col", [(0.0, 512, 155, 293), (0.0, 1024, 698, 579),
                                                  (0.0025, 512, 332, 276)])
def test_speck_texels_agree_with_a_float64_oracle(tmp_path, share, res, row, col):
    path = SPOT if share == 0.0 else displaced_copy(SPOT, share, tmp_path / "spot_copy.obj")
    mesh = load_mesh(path)
    texels = rasterize(mesh.uv, mesh.faces, (res, res))
    j = np.searchsorted(texels.index, row * res + col)
    assert texels.index[j] == row * res + col
    truth, truth_se = oracle_ao(mesh, texels.face[j], texels.bary[j])
    bake = aobake.bake(str(path), res=res, samples=256, maps=("ao", "error"), padding=0, seed=1)
    ao, se = float(bake.images["ao"][row, col]), float(bake.error[row, col])
    z = (ao - truth) / np.hypot(se, truth_se)
    assert abs(z) < 4.0, f"texel ({row}, {col}): AO {ao:.3f} +- {se:.3f}, oracle {truth:.3f} +- {truth_se:.3f}"


def test_spot_has_no_isolated_texel_at_512():
    bake = aobake.bake(str(SPOT), res=512, samples=64, maps=("ao",), padding=0, seed=0)
    assert len(isolated_texels(bake.images["ao"], bake.mask)) == 0


def test_offset_moves_along_the_normal_by_at_least_the_per_axis_step():
    """The origin moves along the normal only, and clears the surface's own plane by at least
    the Wächter-Binder per-axis offset's component along the normal (sum of step_a g_a^2),
    at coordinates of mixed magnitude (where that offset tilts most) and near the origin."""
    rng = np.random.default_rng(3)
    k = 20000
    p = rng.uniform(-1, 1, (k, 3)) * (10.0 ** rng.uniform(-4, 0, (k, 3)))
    g = rng.normal(size=(k, 3))
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    o = offset_origins(p, g).astype(np.float64)
    move = o - p
    along = np.einsum("ij,ij->i", move, g)
    p32 = np.abs(p).astype(np.float32)
    ulp_step = ((p32.view(np.int32) + np.int32(OFFSET_INT_SCALE)).view(np.float32).astype(np.float64)
                - p32.astype(np.float64))
    step = np.where(np.abs(p) < OFFSET_ORIGIN, OFFSET_FLOAT_SCALE, ulp_step)
    # float32 rounding of the origin: half an ulp of each coordinate, 1/512 of the step.
    rounding = np.linalg.norm(np.spacing(np.abs(o).astype(np.float32)).astype(np.float64), axis=1)
    assert np.all(along >= np.einsum("ij,ij->i", step, g * g) - rounding)
    sideways = np.linalg.norm(move - along[:, None] * g, axis=1)
    assert np.all(sideways <= rounding)


def test_border_texels_on_a_crease_see_past_the_face_across_it():
    """A floor chart whose border edge is a crease with a solid block leaning 1 degree over it
    (fandisk's unwrap has such 90.0x degree steps). The border texels' points used to be the
    nearest points of their faces, on the crease itself: the origin, moved along the floor's
    normal, went behind the block's face, inside the block, and every ray was blocked (AO 0
    where the float64 oracle gives about 0.5). The oracle is taken 1e-3 of the way from the
    baked point to its face's centroid, off the crease whatever the rasteriser does."""
    from scenes import _mesh, grid_plane

    res = 32
    # The crease edge (x = -1) a quarter texel right of a texel centre: that column of texels
    # lies outside the chart, partly covered, and bakes border points.
    floor = grid_plane(1.0, n=4, uv_box=(5.75 / res, 0.1, 26.25 / res, 0.9))
    lean = np.radians(1.0)
    h = 2.0 * np.cos(lean)
    x_top = -1.0 + 2.0 * np.sin(lean)
    # A closed block x in [-2, -1] whose face towards the floor leans over it; zero-area UVs:
    # it only occludes.
    block_v = np.array([[-1, -1, 0], [-1, 1, 0], [x_top, 1, h], [x_top, -1, h],
                        [-2, -1, 0], [-2, 1, 0], [-2, 1, h], [-2, -1, h]], float)
    quads = [[0, 1, 2, 3], [5, 4, 7, 6], [4, 0, 3, 7], [1, 5, 6, 2], [3, 2, 6, 7], [4, 5, 1, 0]]
    block_f = np.array([[q[0], q[1], q[2]] for q in quads] + [[q[0], q[2], q[3]] for q in quads])
    mesh = _mesh([floor, (block_v, block_f, np.zeros((8, 2)), None)], "crease")
    texels = rasterize(mesh.uv, mesh.faces, (res, res))
    p = np.einsum("kj,kjd->kd", texels.bary, mesh.positions[mesh.faces[texels.face]])
    on_crease = np.flatnonzero(p[:, 0] < -1.0 + 0.01)
    assert len(on_crease) >= 10  # the column of border texels left of the floor chart
    bake = aobake.bake(mesh, res=res, samples=256, maps=("ao", "error"), padding=0, seed=1)
    for j in on_crease[::3]:
        row, col = divmod(int(texels.index[j]), res)
        truth, truth_se = oracle_ao(mesh, texels.face[j], 0.999 * texels.bary[j] + 0.001 / 3, rays=4096)
        ao, se = float(bake.images["ao"][row, col]), float(bake.error[row, col])
        assert abs(ao - truth) / np.hypot(se, truth_se) < 4.0, (row, col, ao, truth)
        assert 0.3 < truth < 0.7  # the block takes about half the hemisphere


@pytest.mark.parametrize("packets", [True, False])
def test_origin_step_stops_short_of_a_surface_within_it(packets):
    """``origin_steps`` against the geometry: under a sheet that hangs closer above a point
    than the Wächter-Binder step (as a fold's far face does), the origin lands between the
    point's plane and the sheet, at least a sixteenth of the step up; elsewhere the step is
    the full one (256 float32 ulps of 0.5, computed here from its definition)."""
    from aobake import embree
    from aobake.trace import Tracer, origin_steps

    if packets and not embree.availability().packets:
        pytest.skip("no packet tracer here")
    points = np.array([[0.25, 0.25, 0.5], [0.75, 0.1, 0.5], [0.25, 0.6, 0.5]])
    normals = np.tile([0.0, 0.0, 1.0], (3, 1))
    full = float(np.spacing(np.float32(0.5))) * 256  # every |coordinate| >= 1/32
    gaps = np.array([0.3, 0.6]) * full
    floor = [[0, 0, 0.5], [1, 0, 0.5], [0, 1, 0.5]]
    # Small sheets, facing down, over the first and the third point only.
    sheets = []
    for (x, y, _), gap in zip(points[[0, 2]], gaps):
        sheets += [[x - 0.05, y - 0.05, 0.5 + gap], [x, y + 0.05, 0.5 + gap], [x + 0.05, y - 0.05, 0.5 + gap]]
    tracer = Tracer(np.array(floor + sheets, float), np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]]),
                    backend=embree.PACKETS if packets else embree.EMBREEX)
    steps = origin_steps(tracer, points, normals)
    assert steps[1] == full
    for i, gap in ((0, gaps[0]), (2, gaps[1])):
        assert full / 16 <= steps[i] < gap, (i, steps[i], gap)
