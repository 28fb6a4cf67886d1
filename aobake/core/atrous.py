"""The built-in denoiser: an edge-aware à-trous filter over the surface, guided by the bake's
own geometry and measured noise (``--denoise fast``).

Each baked texel is averaged with its neighbours in a 5 x 5 B3-spline kernel whose taps
spread 1, 2, 4 ... texels apart on successive passes (Dammertz et al. 2010, "Edge-avoiding
À-Trous wavelet transform"; the weights of Schied et al. 2017, SVGF). A tap's weight is the
kernel's, times

* **geometry**: ``max(0, n·n')^(2^SQUARINGS)`` of the two texels' interpolated normals (a
  crease, the other side of a thin wall), and zero beyond ``REACH`` times the tap's expected
  distance in 3-D (another chart packed beside this one);
* **noise**: Tukey's biweight ``(1 - x²)²``, ``x = |a - a'| / (SIGMA_VALUE s)``
  (``SIGMA_EDGE`` at chart edges), zero for ``x >= 1``, with ``a`` the AO and ``s`` its standard error at this pass (the bake's
  per-texel error, floored at ``FLOOR / (n (n + 1))`` and blurred over 3 x 3 once, then
  carried through each pass's weights as SVGF carries it). A contact shadow many standard
  errors darker than the lit floor beside it is not averaged into it; a texel among
  neighbours that all agree with it (an open sky, a closed cavity) keeps its value exactly.

Neighbours are found on the surface, not in the texture: a tap that lands off the chart, in
the gutter, is the baked texel that lies across the seam there (``SurfaceGuide``: the
chart's UV -> 3-D map carried past its edge, matched to the nearest baked texel in 3-D), so
chart edges get as many neighbours as the interior, on both sides of every seam.

The weights are computed once per pass from the AO and shared by every noisy map of the
tile (bent normals, indirect light), so filtering them all costs about what one map costs.
Tangent-space vectors change frame across a seam: their taps stay on their own chart.
"""

from __future__ import annotations

import numpy as np

from aobake._jit import clock, njit
from aobake.parallel import run_chunks

#: What ``report["denoise"]["filter"]`` says.
DESCRIPTION = "built-in edge-aware a-trous filter over the surface (position, normal, measured noise)"

#: Passes, with taps 1, 2, 4 ... texels apart: the kernel reaches 2 (2^PASSES - 1) texels.
PASSES = 3

#: The normal weight is ``max(0, n·n')^(2^SQUARINGS)``: 64 halves a tap at 8.4 degrees. A compile-time
#: constant: numba reads it when ``_pass`` compiles, so the tuning script cannot change it.
SQUARINGS = 6

#: The noise weight is zero beyond SIGMA_VALUE standard errors of AO difference. A smaller
#: scale keeps more of a hard-surface asset's sharp changes and averages an organic one's noise
#: less: 16 rays, RMSE against 2048 rays (benchmarks/bench_filter_tuning.py; docs/accuracy.md,
#: "Tuning"), 20, 12, 8, 4 gave spot (1024²) 0.0049, 0.0047, 0.0049, 0.0062, bob (512²) 0.0041,
#: 0.0043, 0.0047, 0.0067, the DamagedHelmet (512²) 0.0253, 0.0176, 0.0170, 0.0168.
SIGMA_VALUE = 12.0

#: ... and at chart-edge texels (those whose ``last_pass`` stops short of PASSES). Much of an
#: edge's error is the blur of what changes across the seam, which a narrower noise scale
#: keeps out; there the edge's extra rays (``denoise.FAST_EDGE_RAYS``) pay for the noise it
#: leaves. 16 rays (bench_filter_tuning), SIGMA_EDGE 12, 4, 3, 2: the DamagedHelmet (512²)
#: 0.0275, 0.0182, 0.0176, 0.0178 (its edges 0.0432, 0.0210, 0.0192, 0.0199), spot (1024²)
#: 0.0048, 0.0048, 0.0047, 0.0047 (edges 0.0075, 0.0069, 0.0067, 0.0065), bob (512²) 0.0043,
#: 0.0043, 0.0043, 0.0044 (edges 0.0047, 0.0049, 0.0052, 0.0061).
SIGMA_EDGE = 3.0

#: A tap counts only within this many times its expected distance in 3-D (step x offset x the
#: texel's size), plus one texel: an image neighbour farther away is another part of the
#: surface (a chart packed beside this one, a proxy that found the wrong side).
REACH = 2.0

#: Scale of the variance floor FLOOR / (n (n + 1)) of a texel of n rays. Without a floor a
#: texel whose rays all escaped (variance 0) keeps its 1.0 beside darker neighbours: spot at
#: 1024² with floors 0, 1, 2 has bias +0.00249, -0.00011, -0.00019 at 8 rays and +0.00104,
#: +0.00002, -0.00004 at 16 (benchmarks/bench_filter_tuning.py).
FLOOR = 2.0

#: Texels handled per call of the kernel on a worker thread.
CHUNK = 1 << 16

#: B3-spline taps.
_KERNEL = np.array([1.0 / 16, 1.0 / 4, 3.0 / 8, 1.0 / 4, 1.0 / 16], np.float32)


def reach() -> int:
    """How far from a texel the widest pass's taps land, in texels (chessboard)."""
    return (len(_KERNEL) // 2) * (1 << (PASSES - 1))


def gutter_rings(edge_texels: int = 0, edge_passes: int = 0) -> int:
    """How far off a chart the passes read, in texels: its gutter needs a texel from across
    the seam this far out, and no farther.

    A tap ``L`` texels (chessboard) from a texel ``d`` from the background lands at most
    ``L - d + 1`` from a baked texel: the last baked texel on the way is at most that far from
    it. The widest pass's taps reach from ``d = 1`` unless the texels within ``edge_texels``
    of the background stop ``edge_passes`` short (``filter_tile``'s ``last_pass``): then
    from ``d = edge_texels + 1`` (the narrower passes from 1). With the built-in filter's
    edges (2 texels, 1 pass) that is 6 rings, not 8: a quarter fewer gutter texels to match.
    """
    half = len(_KERNEL) // 2
    rings = 0
    for p in range(PASSES):
        nearest = edge_texels + 1 if p >= PASSES - edge_passes else 1
        rings = max(rings, half * (1 << p) - nearest + 1)
    return rings


class SurfaceGuide:
    """The geometry of one tile's baked texels, for the filter.

    baked : (K,) int64 linear indices of the baked texels, ascending.
    ref : (H W,) int32: the baked texel each image slot stands for: ``j`` (an index into
        ``baked``) for a baked slot, ``-2 - j`` for a gutter slot standing for texel j across
        the seam, -1 for none.
    geometry : (K, 8) float32 rows (``texel_geometry``): the texel's point about the mesh's
        centre, its size in 3-D (sqrt of its face's 3-D area over its area in texels), its
        unit interpolated normal, 0. One row is what a tap reads: one cache line, where five
        arrays would be five.
    """

    def __init__(self, shape, baked, ref, geometry):
        self.shape = shape
        self.baked, self.ref, self.geometry = baked, ref, geometry


#: Columns of the filter's rows: the AO, one more scalar map (indirect light), a vector
#: map (bent normals), then the AO's variance. Every noisy map aobake bakes fits them.
AO, SCALAR, VECTOR, VARIANCE = 0, 1, 2, 5
COLUMNS = 6


def filter_tile(guide: SurfaceGuide, ao: np.ndarray, variance: np.ndarray, *, scalar: np.ndarray | None = None,
                vector: np.ndarray | None = None, vector_on_chart: bool = False, samples: int, threads: int,
                last_pass: np.ndarray | None = None) -> float:
    """Filter one tile's noisy values of the baked texels, in place.

    ao : (K,) float32 AO of the baked texels (``guide.baked`` order).  variance : (K,)
    float32 its per-texel variance (the squared standard error).  scalar : (K,) float32
    another scalar map (indirect light) or None.  vector : (K, 3) float32 a vector map (bent
    normals), returned unnormalised, or None; ``vector_on_chart``: its taps stay on their own
    chart (tangent-space vectors change frame across a seam).  samples : the rays per texel.
    last_pass : (K,) int8, the passes each texel takes (fewer at chart edges), or None for all.
    Returns the seconds taken.
    """
    t = clock()
    k = len(guide.baked)
    if k == 0:
        return 0.0
    h, w = guide.shape
    # A texel whose ``samples`` rays all agreed measured no spread, but its AO is known only to
    # about 1/samples: the variance of a share estimated as 1/(n+1) from n draws stands in,
    # so that its neighbours can still correct it (where they agree too it stays as it is).
    var = np.maximum(np.asarray(variance, np.float32), np.float32(FLOOR / (samples * (samples + 1.0))))
    # One row per texel (a tap reads it at once).
    values = np.zeros((k, COLUMNS), np.float32)
    values[:, AO] = ao
    values[:, VARIANCE] = var
    if scalar is not None:
        values[:, SCALAR] = scalar
    if vector is not None:
        values[:, VECTOR:VECTOR + 3] = vector
    sd = np.empty(k, np.float32)
    chunks = [(lo, min(lo + CHUNK, k)) for lo in range(0, k, CHUNK)]
    if last_pass is None:
        last_pass = np.full(k, PASSES, np.int8)
    workers = threads or _cpu_count()

    margin = reach()
    padded = _padded(guide.ref, (h, w), margin)

    def blur(lo, hi):
        _blur_sd(guide.baked, w, padded, margin, guide.geometry, var, sd, lo, hi)

    for _ in run_chunks(blur, chunks, workers):
        pass
    out = np.empty_like(values)
    for p in range(PASSES):

        def work(lo, hi, taps=_taps(1 << p, w + 2 * margin), p=p):  # noqa: B008 (bound once per pass, on purpose)
            _pass(guide.baked, w, padded, margin, guide.geometry, values, sd, out, *taps, np.float32(SIGMA_VALUE),
                  np.float32(SIGMA_EDGE), PASSES, vector_on_chart, last_pass, p, lo, hi)

        for _ in run_chunks(work, chunks, workers):
            pass
        values, out = out, values
        np.sqrt(values[:, VARIANCE], out=sd)
    ao[:] = values[:, AO]
    if scalar is not None:
        scalar[:] = values[:, SCALAR]
    if vector is not None:
        vector[:] = values[:, VECTOR:VECTOR + 3]
    return clock() - t


def texel_geometry(mesh, face: np.ndarray, bary: np.ndarray, baked: np.ndarray, shape: tuple[int, int],
                   uv_offset: np.ndarray, centre: np.ndarray, *, threads: int = 0) -> np.ndarray:
    """``SurfaceGuide.geometry`` (K, 8) float32 of the texels ``baked`` (K,) int64 (linear
    indices) of a tile of ``shape`` (H, W) at ``uv_offset`` on ``mesh`` (a ``MeshData``),
    whose faces and barycentrics are ``face`` (H W,) int32 and ``bary`` (H W, 3) float32;
    positions about ``centre``. The rows are gathered in the kernel, on ``threads`` threads:
    no (K, 3) float64 copy of the barycentrics is made."""
    h, w = shape
    corners = mesh.positions[mesh.faces]
    area3 = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    uv = (mesh.uv[mesh.faces] - uv_offset) * np.array([w, h], np.float64)
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    area_t = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    face_texel = np.sqrt(area3 / np.maximum(area_t, 1e-30)).astype(np.float32)
    k = len(baked)
    geometry = np.zeros((k, 8), np.float32)
    centre = np.asarray(centre, np.float64)
    face, bary = np.ascontiguousarray(face.reshape(-1)), np.ascontiguousarray(bary.reshape(-1, 3))

    def work(lo, hi):
        _texel_geometry(mesh.faces, mesh.positions, mesh.normals, centre, face_texel, face, bary, baked, geometry,
                        lo, hi)

    for _ in run_chunks(work, [(lo, min(lo + CHUNK, k)) for lo in range(0, k, CHUNK)], threads or _cpu_count()):
        pass
    return geometry


@njit
def _texel_geometry(faces, positions, normals, centre, face_texel, face_of, bary_of, baked, geometry, lo, hi):
    for k in range(lo, hi):
        i = baked[k]
        f = face_of[i]
        length = 0.0
        for d in range(3):
            p = 0.0
            n = 0.0
            for v in range(3):
                # float32 barycentrics times float64 corners: the products are float64, as
                # when the barycentrics were converted first.
                b = np.float64(bary_of[i, v])
                p += b * (positions[faces[f, v], d] - centre[d])
                n += b * normals[faces[f, v], d]
            geometry[k, d] = p
            geometry[k, 4 + d] = n
            length += n * n
        length = np.sqrt(length)
        scale = 1.0 / length if length > 1e-12 else 0.0
        for d in range(3):
            geometry[k, 4 + d] *= scale
        geometry[k, 3] = face_texel[f]


def _cpu_count() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


@njit
def _blur_sd(baked, width, padded, margin, geo, var, sd, lo, hi):
    """sd[k] = sqrt of the mean variance over the 3 x 3 baked neighbours of k on its surface
    (gutter slots standing for texels across the seam included); ``padded`` as ``_pass``
    reads it."""
    stride = width + 2 * margin
    for k in range(lo, hi):
        i = baked[k]
        r = i // width
        base = (r + margin) * stride + (i - r * width) + margin
        total = 0.0
        count = 0
        for dy in range(-1, 2):
            for dx in range(-1, 2):
                j = padded[base + dy * stride + dx]
                if j == -1:
                    continue
                if j < -1:
                    j = -2 - j
                if j != k:
                    lim = (2.0 * np.sqrt(dx * dx + dy * dy) + 1.0) * max(geo[k, 3], geo[j, 3])
                    d0 = geo[j, 0] - geo[k, 0]
                    d1 = geo[j, 1] - geo[k, 1]
                    d2 = geo[j, 2] - geo[k, 2]
                    if d0 * d0 + d1 * d1 + d2 * d2 > lim * lim:
                        continue
                total += var[j]
                count += 1
        sd[k] = np.sqrt(total / count)


def _taps(step: int, stride: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One pass's 25 taps: their steps in a padded slot array of row length ``stride``
    int64, kernel weight float32, and the reach factor ``REACH * |offset| + 1`` float32 of
    the distance test."""
    half = len(_KERNEL) // 2
    o = np.arange(-half, half + 1)
    dy, dx = np.meshgrid(o * step, o * step, indexing="ij")
    weight = np.outer(_KERNEL, _KERNEL).astype(np.float32)
    reach = (REACH * np.hypot(dx, dy) + 1.0).astype(np.float32)
    return (dy * stride + dx).ravel().astype(np.int64), weight.ravel(), reach.ravel()


def _padded(ref: np.ndarray, shape: tuple[int, int], margin: int) -> np.ndarray:
    """``ref`` (H W,) int32 inside a border of ``margin`` -1 slots, flattened: a tap never
    leaves the array, so the passes need no bounds test."""
    h, w = shape
    padded = np.full((h + 2 * margin, w + 2 * margin), -1, np.int32)
    padded[margin:margin + h, margin:margin + w] = ref.reshape(h, w)
    return padded.reshape(-1)


@njit
def _pass(baked, width, padded, margin, geo, values, sd, out, offsets, weights, reaches, sigma, sigma_edge, passes,
          vector_on_chart, last_pass, p, lo, hi):
    """À-trous pass ``p`` over the baked texels lo..hi (see the module docstring); a texel
    whose ``last_pass`` is ``p`` or less keeps its value.

    values, out : (K, COLUMNS) float32 rows.  padded : ((H + 2 margin) (W + 2 margin),) int32
    slots (``_padded``): ``j`` for a slot holding baked texel j, ``-2 - j`` for a gutter slot
    standing for texel j across a seam, -1 none.  offsets : (25,) int64 each tap's step in it.
    """
    taps = len(offsets)
    centre = taps // 2
    stride = width + 2 * margin
    for k in range(lo, hi):
        if last_pass[k] <= p:
            for ch in range(COLUMNS):
                out[k, ch] = values[k, ch]
            continue
        i = baked[k]
        r = i // width
        base = (r + margin) * stride + (i - r * width) + margin
        # Named accumulators, not an array: they stay in registers (1.4x faster per tap).
        s_ao = s_sc = s_vx = s_vy = s_vz = np.float32(0.0)
        w_all = w_chart = s_var = np.float32(0.0)
        a = values[k, AO]
        scale = sigma if last_pass[k] >= passes else sigma_edge
        inv = np.float32(1.0) / (scale * sd[k] + np.float32(1e-6))
        px, py, pz, tk = geo[k, 0], geo[k, 1], geo[k, 2], geo[k, 3]
        nx, ny, nz = geo[k, 4], geo[k, 5], geo[k, 6]
        for t in range(taps):
            if t == centre:
                # The texel itself: its weight is the kernel's (the tests below would give
                # it n·n rounded, not 1).
                wt = weights[t]
                j = k
                across = False
            else:
                # The margin of -1 slots around the image stands for the bounds test.
                j = padded[base + offsets[t]]
                if j == -1:
                    continue
                across = j < -1
                if across:
                    j = -2 - j
                wt = weights[t]
                if j != k:
                    # Branch-free: the tests below are as likely to pass as to fail on a noisy
                    # map, and a mispredicted branch costs more than the arithmetic it skips.
                    x = min(abs(values[j, AO] - a) * inv, np.float32(1.0))
                    u = np.float32(1.0) - x * x
                    cosn = max(nx * geo[j, 4] + ny * geo[j, 5] + nz * geo[j, 6], np.float32(0.0))
                    for _ in range(SQUARINGS):
                        cosn *= cosn
                    d0 = geo[j, 0] - px
                    d1 = geo[j, 1] - py
                    d2 = geo[j, 2] - pz
                    lim = reaches[t] * max(tk, geo[j, 3])
                    near = np.float32(1.0) if d0 * d0 + d1 * d1 + d2 * d2 <= lim * lim else np.float32(0.0)
                    wt *= u * u * cosn * near
            w_all += wt
            s_var += wt * wt * values[j, VARIANCE]
            s_ao += wt * values[j, AO]
            s_sc += wt * values[j, SCALAR]
            if not (across and vector_on_chart):
                w_chart += wt
                s_vx += wt * values[j, VECTOR]
                s_vy += wt * values[j, VECTOR + 1]
                s_vz += wt * values[j, VECTOR + 2]
        out[k, AO] = s_ao / w_all
        out[k, SCALAR] = s_sc / w_all
        out[k, VECTOR] = s_vx / w_chart
        out[k, VECTOR + 1] = s_vy / w_chart
        out[k, VECTOR + 2] = s_vz / w_chart
        out[k, VARIANCE] = s_var / (w_all * w_all)
