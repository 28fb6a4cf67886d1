"""Generating, tracing and accumulating the rays of every baked texel, chunk by chunk.

Per texel the bake draws ``samples`` cosine-distributed directions about the shading normal
from Owen-scrambled Sobol' points (``sample.py``); the unoccluded fraction of any such set is
an unbiased estimate of the accessibility A = (1/pi) int V(w) (n.w) dw, and the texel's AO is
that of all its rays. Its standard error depends on the estimator (docs/accuracy.md, "How the
error is estimated"): with ``"net"``, the default, the rays are one scrambled sequence cut into
``NET_BLOCKS`` consecutive blocks, whose spread ``calibrated_error`` rescales by the
convergence rate measured on the whole map; with ``"replicates"`` they are ``R``
independently scrambled sets, whose spread is the error as it is.

Rays whose answer is already known are not traced:

* a direction below the triangle's geometric plane (possible when the shading normal tilts
  away from it) would enter the surface: it counts as occluded;
* when the whole scene's bounding box lies on or below the texel's geometric plane, nothing
  can block a ray leaving it: those rays count as open.

Chunks of texels run on a thread pool; each chunk's ray generation and accumulation are
numba kernels and its trace an Embree call, all of which release the GIL. A texel's rays
depend only on the seed and the texel's index, so the result is the same for any thread
count or chunk size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from aobake import embree
from aobake._jit import clock, njit, njit_inline
from aobake.parallel import run_chunks
from aobake.sample import (
    cosine_hemisphere_run,
    hash32,
    hash_combine,
    orthonormal_basis,
    scramble_seeds,
    scrambled_sobol2_run,
    seed32,
)
from aobake.trace import PROBE_START, offset_step_at, origin_steps

# Rays per chunk: large enough to amortise a Python round trip and an Embree call, small
# enough (about 7 MB of rays) that memory stays flat at any resolution.
RAYS_PER_CHUNK = 1 << 18
#: The smallest of the chunks a band ends with (``_chunks``).
TAIL_CHUNK_RAYS = RAYS_PER_CHUNK // 16

# Rays the fused kernel (``_bake_fused``) generates at a time before tracing them in packets:
# about 100 kB per thread, which stays in the core's cache between generation and trace.
FUSED_RAYS = 4096

_FALLOFF_CODES = {"none": 0, "linear": 1, "smooth": 2}

# Bounds at most this far above a texel's plane (local units) still count as below it.
OPEN_TOLERANCE = 1e-9

# Points at most this far below the ground plane (local units, scene size ~1) count as on
# it: the default plane passes through the lowest vertex, which rounding may put a hair below.
GROUND_TOLERANCE = 1e-9


def mean_cosine(spread: float) -> float:
    """E[w . n] for w cosine-distributed in the cone of half-angle asin(spread) about n.

    The cone keeps the directions whose disk projection lies within radius ``spread``, so
    cos(theta) = sqrt(1 - spread^2 t) with t uniform on [0, 1]. The bent normal's control
    variate is this times n; (2/3) for the hemisphere.
    """
    s2 = spread * spread
    if s2 < 1e-8:
        return 1.0 - s2 / 4.0
    return 2.0 * (1.0 - (1.0 - s2) ** 1.5) / (3.0 * s2)


#: Blocks of the "net" estimator (``settings.ESTIMATORS``, docs/accuracy.md): all of a
#: texel's rays are one scrambled Sobol' sequence, cut into this many consecutive blocks.
NET_BLOCKS = 4


# The kernels' arguments, grouped by what they are: a swapped pair of same-typed arrays in a
# list of thirty positional ones would fail silently. numba takes named tuples as they are
# (each field typed on its own) and builds them in compiled code, which is how
# ``_bake_fused`` hands ``_generate`` its runs of texels.


class Geometry(NamedTuple):
    """The mesh the rays leave, in the tracer's local frame (``RayScene``'s arrays).

    positions : (n, 3) float64.  faces : (m, 3) int64.  normals : (n, 3) float64 unit.
    face_normals : (m, 3) float64 unit, zero for degenerate faces.
    box : (6,) float64 the scene bounds, lo xyz then hi xyz.
    """

    positions: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    face_normals: np.ndarray
    box: np.ndarray


class Texels(NamedTuple):
    """The texels of one call and their surface points.

    index : (k,) int64 linear texel index (drives the scrambling).
    pos_start : (k + 1,) int64, from 0: texel j's points are pos_start[j]..pos_start[j+1]-1.
    pos_face : (p,) int64.  pos_bary : (p, 3) float64.
    pos_step : (p,) float64 how far each point's ray origin moves along its geometric normal
        (``point_steps``).
    samples : (k,) int64 rays per texel.
    shading : (k, 3) float64 unit normals the rays spread around (a normal map's), or (0, 3)
        for the interpolated vertex normals.
    """

    index: np.ndarray
    pos_start: np.ndarray
    pos_face: np.ndarray
    pos_bary: np.ndarray
    pos_step: np.ndarray
    samples: np.ndarray
    shading: np.ndarray


class Sampling(NamedTuple):
    """How a texel's rays are drawn: ``sets`` independently scrambled sequences, each cut into
    ``parts`` consecutive runs (``bake_texels``' estimator), the first numbered ``stream``;
    ``seed32`` the bake's hashed seed; ``random_points`` independent uniform points instead of
    Sobol' sets; ``want_bent`` whether the direction sums are kept; ``spread`` the sine of the
    cone's half-angle (1: the hemisphere)."""

    sets: int
    parts: int
    stream: int
    seed32: int
    random_points: bool
    want_bent: bool
    spread: float


class Rules(NamedTuple):
    """The occlusion rules the rays are generated under.

    ground : (4,) float64 (up xyz, height) of a solid ground plane, or (0,) for none.
    weigh_ground : a falloff weighs the ground's hit (the ray is traced up to it).
    falloff : ``_FALLOFF_CODES`` of the scene's falloff.  tmax : float, inf for unlimited.
    """

    ground: np.ndarray
    weigh_ground: bool
    falloff: int
    tmax: float


class Rays(NamedTuple):
    """The rays ``_generate`` writes for tracing, (n,) rows each: origins, dirs (n, 3)
    float32; tex (n,) int32 the texel (within the call); rep (n,) int32 its run's column of
    ``Sums``; limit (n,) float64 its distance limit with ``Rules.weigh_ground``, else (0,)."""

    origins: np.ndarray
    dirs: np.ndarray
    tex: np.ndarray
    rep: np.ndarray
    limit: np.ndarray


class Sums(NamedTuple):
    """Per-texel sums the rays add into, (k, ...) rows aligned with ``Texels``.

    n_rep : (k, sets * parts) int32 rays per run.  open_rep : (k, sets * parts) float64 open
    rays per run (fractional under a falloff).  open_dir, occ_dir : (k, 3) float64 sums of
    the open and of the blocked directions (weighted).  shading : (k, 3) float64 the mean of
    the texel's points' shading normals (``_finalize``'s control variate and fallback).
    """

    n_rep: np.ndarray
    open_rep: np.ndarray
    open_dir: np.ndarray
    occ_dir: np.ndarray
    shading: np.ndarray


class Packets(NamedTuple):
    """Where the fused kernel traces: the Embree ``scene`` handle, the packet ``width`` and a
    packet and its lane mask of ``embree.new_packet(width)`` (one per thread)."""

    scene: int
    width: int
    packet: np.ndarray
    valid: np.ndarray


def _sums(c: int, columns: int) -> Sums:
    """Zeroed ``Sums`` of c texels with ``columns`` runs each."""
    return Sums(np.zeros((c, columns), np.int32), np.zeros((c, columns), np.float64), np.zeros((c, 3), np.float64),
                np.zeros((c, 3), np.float64), np.empty((c, 3), np.float64))


@dataclass
class TexelBake:
    """Per-texel results, aligned with ``TexelSet.index``.

    ao : (k,) float32 in [0, 1].  bent : (k, 3) float32 unit vectors, or None when not asked
    for.  spread : (k,) float64, the variance of the AO's mean as if its groups of rays (the
    net's blocks, or the replicates) were independent: s^2 / g over the g group means.
    coarse : (k,) float64, the same from coarser groups (the net's two halves, or the first
    halves of the replicates); ``spread`` and ``coarse`` summed over a map measure the
    convergence rate (``net_exponent``).  error : (k,) float32, sqrt(spread): the standard
    error for the replicates estimator; for the net, ``calibrated_error`` turns it into one.
    """

    ao: np.ndarray
    error: np.ndarray
    bent: np.ndarray | None
    spread: np.ndarray | None = None
    coarse: np.ndarray | None = None
    rays_traced: int = 0
    rays_known: int = 0
    timings: dict = field(default_factory=dict)
    #: (k,) float32 one-bounce light, with the ``spread`` and ``coarse`` of its mean, or None.
    indirect: np.ndarray | None = None
    indirect_spread: np.ndarray | None = None
    indirect_coarse: np.ndarray | None = None


@dataclass
class RayScene:
    """Everything the ray kernels need, in the tracer's local frame.

    positions : (n, 3) float64.  faces : (m, 3) int64.  normals : (n, 3) float64 unit.
    face_normals : (m, 3) float64 unit geometric normals, zero for degenerate faces.
    box_lo, box_hi : (3,) float64 scene bounds.  tmax : float, inf for unlimited.
    """

    positions: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    face_normals: np.ndarray
    box_lo: np.ndarray
    box_hi: np.ndarray
    tmax: float
    #: Occlusion rules (docs/design.md, "Occlusion rules"). ``falloff``: "none", "linear" or
    #: "smooth" weight of a hit at distance t < tmax (needs a finite tmax).
    falloff: str = "none"
    #: Hits on back faces do not occlude (the tracer holds the outward normals).
    cull_backfaces: bool = False
    #: (4,) float64 (up_x, up_y, up_z, height) of an infinite solid ground plane, or None.
    ground: np.ndarray | None = None
    #: sin of the half-angle of the cone the rays are spread over (1 = the hemisphere).
    spread: float = 1.0
    #: One bounce of light (``Bounce``), or None.
    bounce: "bounce.Bounce | None" = None

    @property
    def needs_distance(self) -> bool:
        return self.falloff != "none" or self.cull_backfaces


def bake_texels(texel_index, texel_face, texel_bary, scene: RayScene, tracer, *, samples,
                seed: int, want_bent: bool, threads: int, estimator: str = "net", replicates: int = 4,
                stream: int = 0, random_points: bool = False, chunk_hook=None, progress=None, positions=None,
                want_indirect: bool = True) -> TexelBake:
    """Bake AO, the spread of its estimate and (optionally) the bent normal of every texel.

    texel_index : (k,) int64 linear texel index (drives the per-texel scrambling).
    texel_face : (k,) int64.  texel_bary : (k, 3) float64.
    samples : int or (k,) int64, rays per texel.
    estimator : "net" (one scrambled sequence per texel, in ``NET_BLOCKS`` blocks) or
        "replicates" (``replicates`` independently scrambled sequences).
    stream : the first sequence number; passes that must be independent of each other (the
        adaptive pilot and its follow-up) use disjoint sequence numbers.
    random_points : independent uniform points instead of scrambled Sobol' sets (for
        comparisons only; same estimator).
    chunk_hook : callable(lo, hi) -> (shading, finish) or None, run on the worker thread for
        each chunk of texels [lo, hi): ``shading`` is (hi - lo, 3) float64 unit normals to
        spread the rays around (a normal map's) or None for the interpolated vertex normals
        (the geometric surface bounds the rays either way: directions below it count as
        blocked); ``finish(bent)`` or None rewrites the chunk's (hi - lo, 3) bent normals in
        place (e.g. into tangent space). Per-chunk work on the workers keeps it parallel
        and its memory small.
    progress : callable(done, total) or None, called from this thread.
    positions : None, or ``raster.SurfacePoints``: several surface points per texel
        (supersampling); texel j's rays are shared out over points
        start[j]..start[j+1]-1 in consecutive runs of each sequence, so each point gets a
        well-spread run of directions. ``texel_face``/``texel_bary``
        then only serve the chunk hook. Default: one point per texel, its own.
    want_indirect : with ``scene.bounce``, also estimate the one-bounce light (``indirect``
        and ``indirect_error`` of the result); the rays are then intersected, not only tested.
    """
    k = len(texel_index)
    samples = np.broadcast_to(np.asarray(samples, dtype=np.int64), (k,))
    sets, parts = (1, NET_BLOCKS) if estimator == "net" else (max(1, int(replicates)), 2)
    ao = np.empty(k, np.float32)
    spread = np.empty(k, np.float64)
    coarse = np.empty(k, np.float64)
    bent = np.empty((k, 3), np.float32) if want_bent else None
    bounce = scene.bounce if want_indirect else None
    indirect = np.empty(k, np.float32) if bounce is not None else None
    ind_spread = np.empty(k, np.float64) if bounce is not None else None
    ind_coarse = np.empty(k, np.float64) if bounce is not None else None
    if positions is None:
        pos_start = np.arange(k + 1, dtype=np.int64)
        pos_face, pos_bary = texel_face, texel_bary
    else:
        pos_start, pos_face, pos_bary = positions.start, positions.face, positions.bary
    bounds = _chunks(samples, threads)
    seed_hash = seed32(seed)
    box = np.concatenate([scene.box_lo, scene.box_hi])
    ground = np.zeros(0) if scene.ground is None else np.asarray(scene.ground, np.float64)
    falloff = _FALLOFF_CODES[scene.falloff]
    # With a falloff a ray that reaches the ground may still meet the mesh first: it is
    # traced up to the ground, which then weighs in at its own distance.
    weigh_ground = falloff != 0 and len(ground) > 0
    mean_cos = mean_cosine(scene.spread)
    # Plain occlusion (no distances, no bounce) on an Embree packet scene: generate, trace
    # and accumulate without leaving compiled code. Same rays, same answers, same bytes.
    handle = getattr(tracer, "scene_handle", None)
    fused = handle is not None and bounce is None and not scene.needs_distance
    width = embree.availability().width if fused else 0

    geometry = Geometry(scene.positions, scene.faces, scene.normals, scene.face_normals, box)
    sampling = Sampling(int(sets), int(parts), int(stream), int(seed_hash), bool(random_points), bool(want_bent),
                        float(scene.spread))
    rules = Rules(ground, bool(weigh_ground), int(falloff), float(scene.tmax))
    no_bent = np.empty((0, 3), np.float32)

    def run(lo: int, hi: int):
        t0 = clock()
        c = hi - lo
        cap = int(samples[lo:hi].sum())
        sums = _sums(c, sets * parts)
        shading_in, finish = chunk_hook(lo, hi) if chunk_hook is not None else (None, None)
        shading_in = np.zeros((0, 3)) if shading_in is None else np.ascontiguousarray(shading_in, dtype=np.float64)
        p_lo, p_hi = pos_start[lo], pos_start[hi]
        pos_step = point_steps(tracer, pos_face[p_lo:p_hi], pos_bary[p_lo:p_hi], scene.positions, scene.faces,
                               scene.normals, scene.face_normals)
        texels = Texels(texel_index[lo:hi], pos_start[lo:hi + 1] - p_lo, pos_face[p_lo:p_hi], pos_bary[p_lo:p_hi],
                        pos_step, samples[lo:hi], shading_in)
        bent_out = bent[lo:hi] if want_bent else no_bent
        if fused:
            n = _bake_fused(Packets(handle, width, *embree.new_packet(width)), texels, geometry, sampling, rules,
                            sums)
            t1 = clock()
            _finalize(*sums, want_bent, mean_cos, ao[lo:hi], bent_out)
            spread[lo:hi], coarse[lo:hi] = _spreads(sums.open_rep, sums.n_rep, sets, parts)
            if finish is not None and want_bent:
                bent[lo:hi] = finish(bent[lo:hi])
            # Generation, trace and accumulation are one kernel: its time is all "fused".
            return c, n, cap - n, 0.0, 0.0, clock() - t1, t1 - t0
        rays = Rays(np.empty((cap, 3), np.float32), np.empty((cap, 3), np.float32), np.empty(cap, np.int32),
                    np.empty(cap, np.int32), np.empty(cap if weigh_ground else 0, np.float64))
        n = _generate(texels, geometry, sampling, rules, rays, sums)
        origins, dirs = rays.origins, rays.dirs
        t1 = clock()
        ind_rep = None
        if bounce is not None:
            ind_rep = np.zeros((c, sets * parts), np.float64)
        if not n:
            weight = np.zeros(0)
        elif bounce is not None:
            hits = tracer.first_hit(origins[:n], dirs[:n], scene.tmax, cull_backfaces=scene.cull_backfaces)
            weight = falloff_weight(hits.t, scene.tmax, scene.falloff)
            # A faded occluder also reflects in proportion to how much it occludes.
            _accumulate_indirect(weight * bounce.at_hits(tracer.faces, hits), rays.tex, rays.rep, ind_rep)
        elif scene.needs_distance:
            limit = rays.limit[:n] if weigh_ground else scene.tmax
            t = tracer.first_hit_distance(origins[:n], dirs[:n], limit, cull_backfaces=scene.cull_backfaces)
            if weigh_ground:
                t = np.minimum(t, rays.limit[:n])
            weight = falloff_weight(t, scene.tmax, scene.falloff)
        else:
            weight = tracer.occluded(origins[:n], dirs[:n], scene.tmax)
        t2 = clock()
        _accumulate(weight, dirs, rays.tex, rays.rep, want_bent, sums.open_rep, sums.open_dir, sums.occ_dir)
        _finalize(*sums, want_bent, mean_cos, ao[lo:hi], bent_out)
        spread[lo:hi], coarse[lo:hi] = _spreads(sums.open_rep, sums.n_rep, sets, parts)
        if ind_rep is not None:
            indirect[lo:hi] = ind_rep.sum(axis=1) / sums.n_rep.sum(axis=1)
            ind_spread[lo:hi], ind_coarse[lo:hi] = _spreads(ind_rep, sums.n_rep, sets, parts)
        if finish is not None and want_bent:
            bent[lo:hi] = finish(bent[lo:hi])
        t3 = clock()
        return c, n, cap - n, t1 - t0, t2 - t1, t3 - t2, 0.0

    stats = np.zeros(6)
    done = 0
    for c, *rest in run_chunks(run, bounds, threads):
        stats += rest
        done += c
        if progress is not None:
            progress(done, k)
    return TexelBake(ao, np.sqrt(spread).astype(np.float32), bent, spread, coarse, rays_traced=int(stats[0]),
                     rays_known=int(stats[1]),
                     timings={"generate_thread_s": stats[2], "embree_thread_s": stats[3],
                              "accumulate_thread_s": stats[4], "fused_thread_s": stats[5]},
                     indirect=indirect, indirect_spread=ind_spread, indirect_coarse=ind_coarse)


def _spreads(sums: np.ndarray, counts: np.ndarray, sets: int, parts: int) -> tuple[np.ndarray, np.ndarray]:
    """(spread, coarse) (k,) float64 of per-run ``sums`` over ``counts`` rays, both (k, sets * parts).

    One sequence (``sets`` 1): its ``parts`` blocks, and its two halves. Several sequences:
    the sequences, and their first parts.
    """
    k = len(sums)
    if sets == 1:
        # Compiled: numpy's nanvar took most of a low-ray bake's per-texel time (spot at
        # 2048², 16 rays: 1.0 of 1.7 thread-seconds after the trace). Same floats.
        spread, coarse = np.empty(k), np.empty(k)
        _net_spreads(np.ascontiguousarray(sums, np.float64), np.ascontiguousarray(counts), spread, coarse)
        return spread, coarse
    by_set = sums.reshape(k, sets, parts)
    n_by_set = counts.reshape(k, sets, parts)
    return (_mean_variance(by_set.sum(axis=2), n_by_set.sum(axis=2)),
            _mean_variance(by_set[:, :, 0], n_by_set[:, :, 0]))


@njit
def _group_variance(sums, counts, groups, means):
    """``_mean_variance`` of one texel whose ``groups`` groups are equal runs of consecutive
    columns of its row (each group's sum and count the runs' total), computed as numpy
    computes it (sums in order from 0, nanvar's steps). means : (>= groups,) scratch."""
    width = len(sums) // groups
    g = 0
    total_n = 0
    mean_sum = 0.0
    for q in range(groups):
        s = 0.0
        n = 0
        for c in range(q * width, (q + 1) * width):
            s += sums[c]
            n += counts[c]
        total_n += n
        means[q] = s / n if n > 0 else np.nan
        if n > 0:
            g += 1
            mean_sum += means[q]
    if g < 2:
        return 0.25 / max(total_n, 1)
    avg = mean_sum / g
    sq = 0.0
    for q in range(groups):
        if not np.isnan(means[q]):
            dev = means[q] - avg
            sq += dev * dev
    return sq / (g - 1) / g


@njit
def _net_spreads(sums, counts, spread, coarse):
    """(spread, coarse) of ``_spreads`` for one sequence in an even number of blocks: the
    blocks' variance, and that of its two halves."""
    parts = sums.shape[1]
    means = np.empty(parts)
    for k in range(sums.shape[0]):
        spread[k] = _group_variance(sums[k], counts[k], parts, means)
        coarse[k] = _group_variance(sums[k], counts[k], 2, means)


def _mean_variance(sums: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """s^2 / g of the g group means ``sums / counts`` (both (k, G)) that have rays, as if the
    groups were independent; with fewer than two such groups, the Bernoulli worst case
    1 / (4 n) of n rays."""
    with np.errstate(invalid="ignore", divide="ignore"):
        means = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    g = np.sum(counts > 0, axis=1)
    var = np.nanvar(means, axis=1, ddof=1) if means.shape[1] > 1 and (g >= 2).any() else np.zeros(len(means))
    worst = 0.25 / np.maximum(counts.sum(axis=1), 1)
    return np.where(g >= 2, np.nan_to_num(var) / np.maximum(g, 1), worst)


def net_exponent(spread_sum: float, coarse_sum: float) -> float:
    """The rate gamma in var ~ n^-gamma of a map of net estimates, from the summed ``spread``
    (four blocks) and ``coarse`` (two halves) of its texels (docs/accuracy.md).

    With block means of variance C m^-gamma, E[s_g^2 / g] = C n^-gamma (g^gamma - 1) / (g - 1)
    for g consecutive blocks of one sequence, so coarse / spread = 3 / (2^gamma + 1). Clamped
    to [1, 3] (Monte Carlo to a smooth integrand in 2-D); 1.5 when nothing varies.
    """
    if spread_sum <= 0.0 or coarse_sum <= 0.0:
        return DEFAULT_NET_EXPONENT
    return float(np.clip(math.log2(max(3.0 * spread_sum / coarse_sum - 1.0, 1e-300)), 1.0, 3.0))


def calibrated_error(spread: np.ndarray, coarse: np.ndarray, estimator: str) -> tuple[np.ndarray, float]:
    """(standard error (k,) float64, the rate gamma) of estimates whose ``spread`` and
    ``coarse`` (k,) come from ``bake_texels``, all taken together (a whole map: the rate is
    measured on them). Replicates are independent: their spread is the variance already."""
    spread = np.asarray(spread, np.float64)
    coarse = np.asarray(coarse, np.float64)
    if estimator == "net":
        gamma = net_exponent(float(spread.sum()), float(coarse.sum()))
        return np.sqrt(spread * net_variance_factor(gamma)), gamma
    return np.sqrt(spread), replicate_exponent(float(spread.sum()), float(coarse.sum()))


def replicate_exponent(spread_sum: float, coarse_sum: float) -> float:
    """The rate gamma of independent replicates, from their ``spread`` and the ``coarse``
    spread of their first halves: half the points give 2^gamma times the variance. Clamped
    to [1, 2]; 1 when nothing varies."""
    if spread_sum <= 0.0 or coarse_sum <= 0.0:
        return 1.0
    return float(np.clip(math.log2(coarse_sum / spread_sum), 1.0, 2.0))


#: Scrambled-net variance of an indicator with a smooth boundary in 2-D falls as n^-1.5
#: (He and Wang 2015): the rate when a map gives nothing to measure it by.
DEFAULT_NET_EXPONENT = 1.5


def net_variance_factor(gamma: float, blocks: int = NET_BLOCKS) -> float:
    """var(mean of all n rays) / spread for ``blocks`` consecutive blocks of one sequence at
    rate ``gamma``: (g - 1) / (g^gamma - 1); 1 for independent groups (gamma = 1)."""
    return (blocks - 1) / (blocks**gamma - 1.0)


def _chunks(samples: np.ndarray, threads: int = 1) -> list[tuple[int, int]]:
    """Split texels into runs of about ``RAYS_PER_CHUNK`` rays (at least one texel each).

    With several threads the runs shrink near the end, to a share of the rays left (not under
    ``TAIL_CHUNK_RAYS``): a band's last full chunk would otherwise keep one thread busy while
    the others wait, up to a chunk's time per band. Where the cuts fall changes no result
    (see the module docstring).
    """
    ends = np.cumsum(samples)
    bounds = []
    lo = 0
    k = len(samples)
    total = int(ends[-1]) if k else 0
    while lo < k:
        start = ends[lo - 1] if lo else 0
        size = RAYS_PER_CHUNK
        if threads > 1:
            size = min(size, max(TAIL_CHUNK_RAYS, (total - int(start)) // (2 * threads)))
        hi = int(np.searchsorted(ends, start + size, side="right"))
        hi = min(k, max(hi, lo + 1))
        bounds.append((lo, hi))
        lo = hi
    return bounds


def falloff_weight(t: np.ndarray, tmax: float, falloff: str) -> np.ndarray:
    """How much a hit at distance ``t`` (inf = none) occludes, (n,) float64 in [0, 1].

    "none": 1 within ``tmax``; "linear": 1 - t/tmax; "smooth": 1 - smoothstep(t/tmax) =
    (1 - x)^2 (1 + 2x), which leaves both ends with zero slope.
    """
    t = np.asarray(t, np.float64)
    if falloff == "none" or math.isinf(tmax):
        return (t < tmax).astype(np.float64)
    x = np.minimum(t / tmax, 1.0)
    if falloff == "linear":
        return 1.0 - x
    return (1.0 - x) ** 2 * (1.0 + 2.0 * x)


@njit
def _falloff(t, tmax, code):
    if not t < tmax:
        return 0.0
    if code == 0:
        return 1.0
    x = t / tmax
    if code == 1:
        return 1.0 - x
    return (1.0 - x) * (1.0 - x) * (1.0 + 2.0 * x)


@njit_inline
def surface_point(positions, faces, normals, face_normals, f, b0, b1, b2):
    """The point of face ``f`` at barycentrics (b0, b1, b2), its geometric normal turned to
    the side the vertex normals face, and its unit interpolated (shading) normal:
    (px, py, pz, gx, gy, gz, sx, sy, sz). Degenerate faces take the shading normal as
    geometric one; a vanishing interpolated normal falls back to the geometric one."""
    i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
    px = b0 * positions[i0, 0] + b1 * positions[i1, 0] + b2 * positions[i2, 0]
    py = b0 * positions[i0, 1] + b1 * positions[i1, 1] + b2 * positions[i2, 1]
    pz = b0 * positions[i0, 2] + b1 * positions[i1, 2] + b2 * positions[i2, 2]
    gx, gy, gz = face_normals[f, 0], face_normals[f, 1], face_normals[f, 2]
    sx = b0 * normals[i0, 0] + b1 * normals[i1, 0] + b2 * normals[i2, 0]
    sy = b0 * normals[i0, 1] + b1 * normals[i1, 1] + b2 * normals[i2, 1]
    sz = b0 * normals[i0, 2] + b1 * normals[i1, 2] + b2 * normals[i2, 2]
    sl = math.sqrt(sx * sx + sy * sy + sz * sz)
    g_ok = gx != 0.0 or gy != 0.0 or gz != 0.0
    if sl > 1e-12 and math.isfinite(sl):
        sx, sy, sz = sx / sl, sy / sl, sz / sl
    elif g_ok:
        sx, sy, sz = gx, gy, gz
    else:
        sx, sy, sz = normals[i0, 0], normals[i0, 1], normals[i0, 2]
    if not g_ok:
        gx, gy, gz = sx, sy, sz
    elif gx * sx + gy * sy + gz * sz < 0.0:
        # Winding disagrees with the normals: the side the normals face is the outside.
        gx, gy, gz = -gx, -gy, -gz
    return px, py, pz, gx, gy, gz, sx, sy, sz


@njit_inline
def height_above_plane(box, px, py, pz, gx, gy, gz):
    """How far the highest corner of ``box`` (lo xyz, hi xyz) lies above the plane through p
    with normal g; <= 0 means nothing in the box can block a ray leaving the plane."""
    top = -np.inf
    for cx in (box[0], box[3]):
        for cy in (box[1], box[4]):
            for cz in (box[2], box[5]):
                top = max(top, (cx - px) * gx + (cy - py) * gy + (cz - pz) * gz)
    return top


@embree.fallback_kernel
@njit
def _points_and_normals(pos_face, pos_bary, positions, faces, normals, face_normals, points, geometric):
    """Every surface point (``surface_point``) and its geometric normal, the side the vertex
    normals face: rows of ``points`` and ``geometric`` (p, 3) float64, for ``origin_steps``."""
    for q in range(pos_face.shape[0]):
        px, py, pz, gx, gy, gz, _, _, _ = surface_point(positions, faces, normals, face_normals, pos_face[q],
                                                        pos_bary[q, 0], pos_bary[q, 1], pos_bary[q, 2])
        points[q, 0], points[q, 1], points[q, 2] = px, py, pz
        geometric[q, 0], geometric[q, 1], geometric[q, 2] = gx, gy, gz


def point_steps(tracer, pos_face, pos_bary, positions, faces, normals, face_normals) -> np.ndarray:
    """(p,) float64: how far each surface point's ray origin moves along its geometric
    normal (``trace.origin_steps``: the Wächter-Binder step, shortened where it would cross
    a surface). On an Embree packet scene in one kernel (``_point_steps``), the same floats."""
    handle = getattr(tracer, "scene_handle", None)
    if handle is not None and len(pos_face):
        width = embree.availability().width
        steps = np.empty(len(pos_face), np.float64)
        _point_steps(Packets(handle, width, *embree.new_packet(width)), pos_face, pos_bary,
                     Geometry(positions, faces, normals, face_normals, np.zeros(6)), steps)
        return steps
    points = np.empty((len(pos_face), 3), np.float64)
    geometric = np.empty((len(pos_face), 3), np.float64)
    _points_and_normals(pos_face, pos_bary, positions, faces, normals, face_normals, points, geometric)
    return origin_steps(tracer, points, geometric)


@embree.packet_kernel
@njit
def _point_steps(packets, pos_face, pos_bary, geometry, steps):
    """``trace.origin_steps`` of every surface point, written to ``steps`` (p,) float64: the
    probe rays traced in packets as ``Tracer.occluded`` traces them (in order, ``width`` at
    a time), then the crossed ones' nearest hits as ``Tracer.intersect`` does, packed in
    order; so each packet holds the rays it held there, and the answers are the same."""
    scene, width, packet, valid = packets
    positions, faces, normals, face_normals, _ = geometry
    p = pos_face.shape[0]
    # Probe origin (float32, as the numpy path rounds it), direction (the geometric normal)
    # and reach of each point.
    probe = np.empty((p, 6), np.float32)
    reach = np.empty(p, np.float64)
    bits = np.empty(1, np.float32)
    for q in range(p):
        px, py, pz, gx, gy, gz, _, _, _ = surface_point(positions, faces, normals, face_normals, pos_face[q],
                                                        pos_bary[q, 0], pos_bary[q, 1], pos_bary[q, 2])
        step = offset_step_at(px, py, pz, bits)
        steps[q] = step
        start = PROBE_START * step
        probe[q, 0], probe[q, 1], probe[q, 2] = px + start * gx, py + start * gy, pz + start * gz
        probe[q, 3], probe[q, 4], probe[q, 5] = gx, gy, gz
        reach[q] = (1.0 - PROBE_START) * step
    crossed = np.empty(p, np.int64)
    n_crossed = 0
    for first in range(0, p, width):
        lanes = min(width, p - first)
        for j in range(lanes):
            q = first + j
            embree.load_lane(packet, valid, width, j, probe[q, 0], probe[q, 1], probe[q, 2], probe[q, 3],
                             probe[q, 4], probe[q, 5], reach[q])
        embree.occlude_packet(scene, packet, valid, width, lanes)
        for j in range(lanes):
            if embree.lane_occluded(packet, width, j):
                crossed[n_crossed] = first + j
                n_crossed += 1
    for first in range(0, n_crossed, width):
        lanes = min(width, n_crossed - first)
        for j in range(lanes):
            q = crossed[first + j]
            embree.load_lane(packet, valid, width, j, probe[q, 0], probe[q, 1], probe[q, 2], probe[q, 3],
                             probe[q, 4], probe[q, 5], reach[q])
        embree.intersect_packet(scene, packet, valid, width, lanes)
        for j in range(lanes):
            q = crossed[first + j]
            t = np.float64(embree.lane_hit(packet, width, j)[1])
            steps[q] = PROBE_START * steps[q] + 0.5 * min(t, reach[q])


@njit_inline
def _add_known(open_rep, open_dir, occ_dir, k, col, known, dx, dy, dz, want_bent):
    """Add a ray whose answer is known without tracing (``known``: its occluded weight, 1 for
    blocked, 0 for open) to texel k's sums of run ``col``, as ``_accumulate`` adds a traced one."""
    opened = 1.0 - known
    open_rep[k, col] += opened
    if want_bent:
        open_dir[k, 0] += opened * dx
        open_dir[k, 1] += opened * dy
        open_dir[k, 2] += opened * dz
        occ_dir[k, 0] += known * dx
        occ_dir[k, 1] += known * dy
        occ_dir[k, 2] += known * dz


# Per-point quantities _generate keeps while it draws a texel's rays (columns of ``point``).
_PX, _PY, _PZ, _GX, _GY, _GZ, _SX, _SY, _SZ, _OX, _OY, _OZ, _TX, _TY, _TZ, _BX, _BY, _BZ, _OPEN, _HEIGHT = range(20)


@njit
def _generate(texels, geometry, sampling, rules, rays, sums):
    """Write the rays that must be traced (``Rays``); add the ones whose answer is known
    into ``Sums``. The records are ``Texels``, ``Geometry``, ``Sampling``, ``Rules``.

    Texel k's rays leave the surface points pos_start[k]..pos_start[k+1]-1. They come from
    ``sets`` independently scrambled sequences (an equal share each), each cut into ``parts``
    consecutive runs; run p of set r is column r * parts + p of ``n_rep``/``open_rep`` and the
    ``rep`` code of its traced rays. The rays of point q leave it moved ``pos_step[q]``
    along its geometric normal (``point_steps``). Returns the number of rays written.
    """
    texel_index, pos_start, pos_face, pos_bary, pos_step, samples, shading_in = texels
    positions, faces, normals, face_normals, box = geometry
    sets, parts, stream, seed32, random_points, want_bent, spread = sampling
    ground, weigh_ground, falloff, tmax = rules
    origins, dirs, ray_tex, ray_rep, ray_limit = rays
    n_rep, open_rep, open_dir, occ_dir, shading = sums
    max_points = 1
    for k in range(texel_index.shape[0]):
        max_points = max(max_points, pos_start[k + 1] - pos_start[k])
    point = np.empty((max_points, 20), np.float64)
    # One set's points, directions about +z and turned directions: (most,) each.
    most = 1
    for k in range(samples.shape[0]):
        most = max(most, samples[k])
    bits = np.empty(most, np.int64)
    u1, u2 = np.empty(most, np.float64), np.empty(most, np.float64)
    lx, ly, lz = np.empty(most, np.float64), np.empty(most, np.float64), np.empty(most, np.float64)
    ddx, ddy, ddz = np.empty(most, np.float64), np.empty(most, np.float64), np.empty(most, np.float64)
    has_ground = ground.shape[0] > 0
    w = 0
    for k in range(texel_index.shape[0]):
        n_points = pos_start[k + 1] - pos_start[k]
        ax = ay = az = 0.0
        for j in range(n_points):
            q = pos_start[k] + j
            px, py, pz, gx, gy, gz, sx, sy, sz = surface_point(
                positions, faces, normals, face_normals, pos_face[q], pos_bary[q, 0], pos_bary[q, 1], pos_bary[q, 2])
            if shading_in.shape[0] > 0:
                # A normal map tilts the hemisphere; the side of the surface stays the mesh's.
                sx, sy, sz = shading_in[k, 0], shading_in[k, 1], shading_in[k, 2]
            ax += sx
            ay += sy
            az += sz

            # Nothing above the geometric plane => every ray that leaves the surface is open.
            top = height_above_plane(box, px, py, pz, gx, gy, gz)
            step = pos_step[q]
            ox, oy, oz = px + step * gx, py + step * gy, pz + step * gz
            tx, ty, tz, bx, by, bz = orthonormal_basis(sx, sy, sz)
            point[j, _PX], point[j, _PY], point[j, _PZ] = px, py, pz
            point[j, _GX], point[j, _GY], point[j, _GZ] = gx, gy, gz
            point[j, _SX], point[j, _SY], point[j, _SZ] = sx, sy, sz
            point[j, _OX], point[j, _OY], point[j, _OZ] = ox, oy, oz
            point[j, _TX], point[j, _TY], point[j, _TZ] = tx, ty, tz
            point[j, _BX], point[j, _BY], point[j, _BZ] = bx, by, bz
            # Within OPEN_TOLERANCE counts as on the plane: the origin offset (>= ~1e-6, a
            # sixteenth of the step where shortened) puts every ray's start above anything that
            # close, so such geometry is unreachable.
            point[j, _OPEN] = 1.0 if top <= OPEN_TOLERANCE else 0.0
            if has_ground:
                point[j, _HEIGHT] = px * ground[0] + py * ground[1] + pz * ground[2] - ground[3]
        # The mean normal of the texel's points (each takes an equal share of the rays): its
        # multiple is E[w], the bent normal's control variate; normalised, its fallback.
        shading[k, 0], shading[k, 1], shading[k, 2] = ax / n_points, ay / n_points, az / n_points

        t = texel_index[k]
        texel_seed = hash_combine(hash_combine(seed32, t & 0xFFFFFFFF), (t >> 32) & 0xFFFFFFFF)
        n_k = samples[k]
        for r in range(sets):
            # Set r takes an equal share of the texel's rays: points 0, 1, 2, ... of its sequence.
            count = (n_k - r + sets - 1) // sets
            for p in range(parts):
                n_rep[k, r * parts + p] = ((p + 1) * count) // parts - (p * count) // parts
            rep_seed = hash_combine(texel_seed, stream + r)
            # The set's directions in the frame of the normal, then turned into each point's
            # frame: loops without branches, which compile to vector instructions.
            if random_points:
                for i in range(count):
                    h = hash_combine(rep_seed, i)
                    u1[i] = (h + 0.5) * 2.3283064365386963e-10
                    u2[i] = (hash32(h ^ 0x68E31DA4) + 0.5) * 2.3283064365386963e-10
            else:
                s_x, s_y = scramble_seeds(rep_seed)
                scrambled_sobol2_run(count, s_x, s_y, bits, u1, u2)
            cosine_hemisphere_run(count, u1, u2, lx, ly, lz)
            if spread < 1.0:
                # The cone of half-angle asin(spread): the same disk point, shrunk.
                for i in range(count):
                    cx, cy = lx[i] * spread, ly[i] * spread
                    lx[i], ly[i] = cx, cy
                    lz[i] = math.sqrt(max(0.0, 1.0 - cx * cx - cy * cy))
            # Point j takes rays [ceil(j count / n_points), ceil((j + 1) count / n_points)).
            i_lo = 0
            for j in range(n_points):
                i_hi = -(-(j + 1) * count // n_points)
                tx, ty, tz = point[j, _TX], point[j, _TY], point[j, _TZ]
                bx, by, bz = point[j, _BX], point[j, _BY], point[j, _BZ]
                sx, sy, sz = point[j, _SX], point[j, _SY], point[j, _SZ]
                for i in range(i_lo, i_hi):
                    ddx[i] = lx[i] * tx + ly[i] * bx + lz[i] * sx
                    ddy[i] = lx[i] * ty + ly[i] * by + lz[i] * sy
                    ddz[i] = lx[i] * tz + ly[i] * bz + lz[i] * sz
                i_lo = i_hi
            if n_points == 1 and not has_ground:
                # One point and no ground (the default): a ray's answer is known only below
                # the plane, or when nothing is above it. The same answers and sums, in the
                # same order, as the loop below, with less to decide per ray.
                gx, gy, gz = point[0, _GX], point[0, _GY], point[0, _GZ]
                ox, oy, oz = point[0, _OX], point[0, _OY], point[0, _OZ]
                all_open = point[0, _OPEN] > 0.0
                for p in range(parts):
                    col = r * parts + p
                    for i in range((p * count) // parts, ((p + 1) * count) // parts):
                        dx, dy, dz = ddx[i], ddy[i], ddz[i]
                        below = dx * gx + dy * gy + dz * gz <= 0.0
                        if below or all_open:
                            _add_known(open_rep, open_dir, occ_dir, k, col, 1.0 if below else 0.0, dx, dy, dz,
                                       want_bent)
                        else:
                            origins[w, 0], origins[w, 1], origins[w, 2] = ox, oy, oz
                            dirs[w, 0], dirs[w, 1], dirs[w, 2] = dx, dy, dz
                            ray_tex[w] = k
                            ray_rep[w] = col
                            w += 1
                continue
            # The point (j) and the run (p) of ray i, kept incrementally: the same values as
            # j = (i * n_points) // count and p = ((i + 1) * parts - 1) // count, without
            # two integer divisions per ray.
            j = 0
            next_j = -(-count // n_points)
            p = 0
            p_end = count // parts
            for i in range(count):
                while i >= next_j:
                    j += 1
                    next_j = -(-(j + 1) * count // n_points)
                while i >= p_end:
                    p += 1
                    p_end = ((p + 1) * count) // parts
                dx, dy, dz = ddx[i], ddy[i], ddz[i]
                gx, gy, gz = point[j, _GX], point[j, _GY], point[j, _GZ]
                # Weight of the ray's occlusion known without tracing (-1: must be traced).
                known = -1.0
                limit = tmax
                if dx * gx + dy * gy + dz * gz <= 0.0:
                    known = 1.0
                elif has_ground:
                    height = point[j, _HEIGHT]
                    down = -(dx * ground[0] + dy * ground[1] + dz * ground[2])
                    if height < -GROUND_TOLERANCE:
                        known = 1.0  # under the ground: inside solid matter
                    elif down > 0.0 and max(height, 0.0) < down * tmax:
                        t_ground = max(height, 0.0) / down
                        if not weigh_ground:
                            known = 1.0
                        elif point[j, _OPEN] > 0.0:
                            known = _falloff(t_ground, tmax, falloff)
                        else:
                            limit = t_ground
                if known < 0.0 and point[j, _OPEN] > 0.0:
                    known = 0.0
                # The run of the set this point falls in: p with (p * count) // parts <= i.
                col = r * parts + p
                if known >= 0.0:
                    _add_known(open_rep, open_dir, occ_dir, k, col, known, dx, dy, dz, want_bent)
                else:
                    origins[w, 0], origins[w, 1], origins[w, 2] = point[j, _OX], point[j, _OY], point[j, _OZ]
                    dirs[w, 0], dirs[w, 1], dirs[w, 2] = dx, dy, dz
                    ray_tex[w] = k
                    ray_rep[w] = col
                    if weigh_ground:
                        ray_limit[w] = limit
                    w += 1
    return w


@embree.packet_kernel
@njit
def _bake_fused(packets, texels, geometry, sampling, rules, sums):
    """``_generate``, the occlusion trace and ``_accumulate`` in one kernel, for plain
    occlusion (no falloff, no back-face rule, no bounce: ``rules`` weighs no ground): texels
    are taken a run at a time, their rays (about ``FUSED_RAYS``) generated into a small
    buffer and traced in ``packets`` straight from it. Results and sums are exactly those of
    the three steps apart. Returns the number of rays traced."""
    scene_handle, width, packet, valid = packets
    tmax = rules.tmax
    want_bent = sampling.want_bent
    samples = texels.samples
    pos_start = texels.pos_start
    k_all = samples.shape[0]
    most = FUSED_RAYS
    for k in range(k_all):
        most = max(most, samples[k])
    rays = Rays(np.empty((most, 3), np.float32), np.empty((most, 3), np.float32), np.empty(most, np.int32),
                np.empty(most, np.int32), np.empty(0, np.float64))
    origins, dirs = rays.origins, rays.dirs
    blocked = np.empty(most, np.bool_)
    has_shading = texels.shading.shape[0] > 0
    traced = 0
    k0 = 0
    while k0 < k_all:
        count = samples[k0]
        k1 = k0 + 1
        while k1 < k_all and count + samples[k1] <= most:
            count += samples[k1]
            k1 += 1
        p0, p1 = pos_start[k0], pos_start[k1]
        shading_k = texels.shading[k0:k1] if has_shading else texels.shading[:0]
        run = Texels(texels.index[k0:k1], pos_start[k0:k1 + 1] - p0, texels.pos_face[p0:p1], texels.pos_bary[p0:p1],
                     texels.pos_step[p0:p1], samples[k0:k1], shading_k)
        run_sums = Sums(sums.n_rep[k0:k1], sums.open_rep[k0:k1], sums.open_dir[k0:k1], sums.occ_dir[k0:k1],
                        sums.shading[k0:k1])
        n = _generate(run, geometry, sampling, rules, rays, run_sums)
        for start in range(0, n, width):
            lanes = min(width, n - start)
            for j in range(lanes):
                i = start + j
                embree.load_lane(packet, valid, width, j, origins[i, 0], origins[i, 1], origins[i, 2], dirs[i, 0],
                                 dirs[i, 1], dirs[i, 2], tmax)
            embree.occlude_packet(scene_handle, packet, valid, width, lanes)
            for j in range(lanes):
                blocked[start + j] = embree.lane_occluded(packet, width, j)
        _accumulate(blocked[:n], dirs, rays.tex, rays.rep, want_bent, run_sums.open_rep, run_sums.open_dir,
                    run_sums.occ_dir)
        traced += n
        k0 = k1
    return traced


@njit
def _accumulate(weight, dirs, ray_tex, ray_rep, want_bent, open_rep, open_dir, occ_dir):
    """Add the traced rays into the texel sums of their runs (``ray_rep``).

    weight : (n,) bool (occluded or not) or float64 occlusion weight in [0, 1].
    """
    # No branch on the weight: whether a ray is blocked is a coin toss, and a mispredicted
    # branch costs more than the adds. Adding a zero leaves a sum as it is (sums start at
    # +0.0, and x + -0.0 == x), so the results are those of adding only the non-zero terms.
    for w in range(weight.shape[0]):
        k = ray_tex[w]
        blocked = np.float64(weight[w])
        opened = 1.0 - blocked
        open_rep[k, ray_rep[w]] += opened
        if want_bent:
            occ_dir[k, 0] += blocked * dirs[w, 0]
            occ_dir[k, 1] += blocked * dirs[w, 1]
            occ_dir[k, 2] += blocked * dirs[w, 2]
            open_dir[k, 0] += opened * dirs[w, 0]
            open_dir[k, 1] += opened * dirs[w, 1]
            open_dir[k, 2] += opened * dirs[w, 2]


@njit
def _accumulate_indirect(value, ray_tex, ray_rep, ind_rep):
    """Add each traced ray's bounce ``value`` into its texel's run sum."""
    for w in range(value.shape[0]):
        ind_rep[ray_tex[w], ray_rep[w]] += value[w]


@njit
def _finalize(n_rep, open_rep, open_dir, occ_dir, shading, want_bent, mean_cos, ao, bent):
    """Per texel: AO = pooled open fraction of all its rays; bent normal.

    The bent normal estimates E[V w] (then normalised) with whichever of two unbiased
    estimators has less variance here: the mean of the open directions when most rays are
    blocked, or the control variate E[w] - mean of the blocked directions when most are
    open, which is exact for an unoccluded texel. E[w] = ``mean_cos`` n ((2/3) n for the
    hemisphere).
    """
    reps = n_rep.shape[1]
    for k in range(n_rep.shape[0]):
        total = 0
        opened = 0.0
        for r in range(reps):
            total += n_rep[k, r]
            opened += open_rep[k, r]
        ao[k] = opened / total
        if not want_bent:
            continue
        sx, sy, sz = shading[k, 0], shading[k, 1], shading[k, 2]
        # Fallback direction: the unit mean normal (+z in the rare case the points' cancel out).
        fl = math.sqrt(sx * sx + sy * sy + sz * sz)
        fx, fy, fz = (sx / fl, sy / fl, sz / fl) if fl > 1e-12 else (0.0, 0.0, 1.0)
        if opened == 0 or opened == total:
            bent[k, 0], bent[k, 1], bent[k, 2] = fx, fy, fz
            continue
        if 2 * opened >= total:
            vx = mean_cos * sx - occ_dir[k, 0] / total
            vy = mean_cos * sy - occ_dir[k, 1] / total
            vz = mean_cos * sz - occ_dir[k, 2] / total
        else:
            vx, vy, vz = open_dir[k, 0] / total, open_dir[k, 1] / total, open_dir[k, 2] / total
        length = math.sqrt(vx * vx + vy * vy + vz * vz)
        if not length > 1e-9:
            vx, vy, vz = open_dir[k, 0] / total, open_dir[k, 1] / total, open_dir[k, 2] / total
            length = math.sqrt(vx * vx + vy * vy + vz * vz)
        if length > 1e-12:
            bent[k, 0], bent[k, 1], bent[k, 2] = vx / length, vy / length, vz / length
        else:
            bent[k, 0], bent[k, 1], bent[k, 2] = fx, fy, fz
