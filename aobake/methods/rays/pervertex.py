"""Per-vertex AO and bent normals, fitted from baked surface points (``--per-vertex``).

A vertex colour is interpolated linearly across each triangle, so baking AO at the vertices
themselves makes large triangles look faceted or wrong: one ray set at a corner says nothing
about the middle of the face. Instead the bake (docs/design.md, "Per-vertex output"):

1. scatters stratified points over every triangle, about ``per_area`` points per unit area
   and at least ``min_per_face`` per face (``surface_samples``);
2. bakes AO, its standard error and the bent normal at those points with the texel kernel
   (``accumulate.bake_texels``);
3. fits one value per vertex so that the linear interpolant matches the points in the
   least-squares sense, each point weighted by the area it stands for (Kavan, Bargteil and
   Sloan 2011, "Least Squares Vertex Baking"), with a small smoothness term that keeps
   vertices with few points determined (``fit_vertex_values``); or, with
   ``method="area"``, takes the area-weighted average of the points around each vertex;
4. propagates the points' standard errors through the (linear) fit to a per-vertex
   standard error.

Vertices at the same position whose normals agree (UV seams) are one unknown and get the
same value. scipy is imported inside the functions that need it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from aobake._jit import njit, timed
from aobake.core.report import report_footer, report_header, standard_error_summary
from aobake.core.result import BakeResult
from aobake.geometry import MeshData, face_normals
from aobake.methods.rays.occluders import Occluders
from aobake.settings import BakeSettings

#: Default density: this many points per distinct vertex position on average, spread over
#: the surface by area. At least ``MIN_POINTS_PER_FACE`` per face already give ~8 per vertex
#: on a closed mesh (about two faces per vertex), so the area-proportional share decides only
#: for faces larger than average.
DEFAULT_POINTS_PER_VERTEX = 12
#: Four points fill a face's 2 x 2 strata (three corners and the middle), so even a tiny face
#: determines its three vertices by itself instead of leaning on the smoothness term.
MIN_POINTS_PER_FACE = 4
#: A face's three vertex values gain little from more points than this; the cap keeps one
#: huge face (a ground plane under a small detailed object) from taking the whole budget.
MAX_POINTS_PER_FACE = 256
#: Weight of the smoothness term relative to the data term at a vertex (see ``_System``).
SMOOTHNESS = 1e-3
#: Vertices at one position are one unknown when their normals agree to within 1 degree
#: (UV seams); across a hard edge (normals apart) the AO and bent normal differ legitimately.
WELD_NORMAL_COS = math.cos(math.radians(1.0))
#: Graph distance between vertices that share a probe when the variance is propagated
#: (``_System.variance``): the probe error falls like the fit's influence at that distance.
PROBE_DISTANCE = 4
_PROBE_BATCH = 16
_CG_RTOL = 1e-12
_CG_MAXITER = 2000
# Keeps the point placement independent of the ray scrambling, which hashes the same seed.
_POINT_SALT = 0x51ED_5A3D


@dataclass
class VertexBake:
    """Per-vertex results, aligned with ``MeshData.positions``.

    ao : (n,) float32 in [0, 1].  bent : (n, 3) float32 unit vectors, object space.
    error : (n,) float32, standard error of ``ao`` from the points' Monte Carlo noise.
    sample_count : surface points baked.  rays_traced, rays_known : as ``TexelBake``.
    residual_rms : area-weighted RMS of (point AO - fitted field at the point), which holds
        the points' own noise and what a linear-per-triangle field cannot follow.
    noise_rms : area-weighted RMS of the points' standard errors;
        ``sqrt(max(0, residual_rms**2 - noise_rms**2))`` estimates the representation error.
    """

    ao: np.ndarray
    bent: np.ndarray
    error: np.ndarray
    sample_count: int
    rays_traced: int
    rays_known: int
    method: str = "least-squares"
    per_area: float = 0.0
    residual_rms: float = 0.0
    noise_rms: float = 0.0
    timings: dict = field(default_factory=dict)


def default_per_area(positions: np.ndarray, faces: np.ndarray) -> float:
    """Points per unit area giving ``DEFAULT_POINTS_PER_VERTEX`` per distinct used position."""
    area = _face_areas(positions, faces)
    total = float(area.sum())
    if not total > 0.0:
        return 0.0
    distinct = len(np.unique(positions[np.unique(faces)], axis=0))
    return DEFAULT_POINTS_PER_VERTEX * distinct / total


def surface_samples(positions: np.ndarray, faces: np.ndarray, per_area: float,
                    min_per_face: int = MIN_POINTS_PER_FACE, seed: int = 0,
                    max_per_face: int = MAX_POINTS_PER_FACE) -> tuple[np.ndarray, np.ndarray]:
    """Stratified points on every triangle.

    positions : (n, 3) float64.  faces : (m, 3) int64.
    Face f gets ``clip(round(area_f * per_area), min_per_face, max_per_face)`` points; a
    degenerate face (zero or non-finite area) gets none. A face with k points is cut into
    q^2 congruent sub-triangles (q = ceil(sqrt(k))), k of them are picked at random and each
    gets one uniform point, so the points cover the face evenly. Deterministic for a seed.

    Returns face (s,) int64 ascending and bary (s, 3) float64 (non-negative, rows sum to 1).
    """
    if not (math.isfinite(per_area) and per_area >= 0.0) or min_per_face < 0 or max_per_face < min_per_face:
        raise ValueError("per_area must be finite and >= 0, and 0 <= min_per_face <= max_per_face")
    area = _face_areas(positions, faces)
    with np.errstate(invalid="ignore", over="ignore"):
        wanted = np.rint(np.minimum(area * per_area, float(max_per_face)))
    counts = np.where(area > 0.0, np.clip(wanted, min_per_face, max_per_face), 0).astype(np.int64)
    q = _isqrt_ceil(counts)
    strata = q * q
    start = np.cumsum(strata) - strata
    total = int(strata.sum())
    face_of = np.repeat(np.arange(len(faces), dtype=np.int64), strata)
    local = np.arange(total, dtype=np.int64) - np.repeat(start, strata)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFFFFFFFFFF, _POINT_SALT]))
    # A random permutation of each face's strata; keep the first ``counts`` of each.
    order = np.lexsort((rng.random(total), face_of))
    chosen = np.sort(order[local < np.repeat(counts, strata)])
    face = face_of[chosen]
    t = local[chosen]
    qf = q[face].astype(np.float64)
    # Stratum t: strip i (between lattice levels i and i+1 of b1 + b2), position j in it.
    i = _isqrt_floor(t)
    j = t - i * i
    half = j // 2
    up = (j % 2) == 0
    # Corners in lattice units (b1, b2) * q: upward (h, i-h), (h+1, i-h), (h, i-h+1);
    # downward (h+1, i-1-h), (h, i-h), (h+1, i-h).
    c0 = np.where(up[:, None], np.stack([half, i - half], 1), np.stack([half + 1, i - 1 - half], 1))
    c1 = np.where(up[:, None], np.stack([half + 1, i - half], 1), np.stack([half, i - half], 1))
    c2 = np.where(up[:, None], np.stack([half, i - half + 1], 1), np.stack([half + 1, i - half], 1))
    u = rng.random((len(face), 2))
    r = np.sqrt(u[:, :1])
    l0, l1, l2 = 1.0 - r, r * (1.0 - u[:, 1:]), r * u[:, 1:]
    ab = (l0 * c0 + l1 * c1 + l2 * c2) / qf[:, None]
    ab = np.clip(ab, 0.0, 1.0)
    b0 = np.clip(1.0 - ab[:, 0] - ab[:, 1], 0.0, 1.0)
    bary = np.column_stack([b0, ab])
    bary /= bary.sum(axis=1, keepdims=True)
    return face, bary


def weld_vertices(positions: np.ndarray, normals: np.ndarray | None = None,
                  cos_tol: float = WELD_NORMAL_COS) -> np.ndarray:
    """One id per group of vertices at exactly the same position (and, given ``normals``,
    with normals within ``cos_tol`` of the group's first such vertex).

    positions : (n, 3) float64.  normals : (n, 3) float64 unit or None.
    Returns (n,) int64 ids in 0..u-1.
    """
    n = len(positions)
    if n == 0:
        return np.zeros(0, np.int64)
    _, group = np.unique(positions, axis=0, return_inverse=True)
    group = group.reshape(-1).astype(np.int64)
    if normals is None:
        return group
    # Greedy within each position group: the lowest unassigned vertex founds a class and
    # takes every unassigned vertex whose normal agrees with it; repeat until all belong.
    cls = np.full(n, -1, np.int64)
    idx = np.arange(n, dtype=np.int64)
    while True:
        open_ = np.flatnonzero(cls < 0)
        if not len(open_):
            break
        founder = np.full(group.max() + 1, n, np.int64)
        np.minimum.at(founder, group[open_], idx[open_])
        f = founder[group[open_]]
        agree = np.einsum("ij,ij->i", normals[open_], normals[f]) >= cos_tol
        agree |= open_ == f
        cls[open_[agree]] = f[agree]
    return np.unique(cls, return_inverse=True)[1].reshape(-1).astype(np.int64)


def fit_vertex_values(positions: np.ndarray, faces: np.ndarray, face: np.ndarray, bary: np.ndarray,
                      values: np.ndarray, *, method: str = "least-squares", smoothness: float = SMOOTHNESS,
                      normals: np.ndarray | None = None,
                      errors: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """Per-vertex values whose linear interpolant fits values sampled on the surface.

    positions : (n, 3) float64.  faces : (m, 3) int64.
    face : (s,) int64 and bary : (s, 3) float64, the sample points (as ``surface_samples``);
        each stands for area(face) / (points on that face).
    values : (s,) or (s, c) float.  errors : None or the values' standard errors, same shape.
    method : "least-squares" minimises sum_i w_i (sum_j bary_ij x_v(ij) - value_i)^2 plus
        ``smoothness`` times an edge-difference term (``_System``); it reproduces every field
        linear over each triangle when ``smoothness`` is 0, and to within ~``smoothness``
        times the field's change across an edge otherwise. "area" is the average of the
        samples around each vertex weighted by bary_ij * w_i; it reproduces constants.
    normals : (n, 3) or None; if given, vertices at one position are merged only where their
        normals agree (``weld_vertices``); otherwise all vertices at one position are.

    Vertices no sample reaches (all their faces degenerate) take the mean of their
    neighbours, or the area-weighted mean of all samples where no neighbour has a value.
    Returns (fit, error): (n,) or (n, c) float64, and the propagated standard error of the
    fit in the same shape (or None without ``errors``).
    """
    system = _System(positions, faces, face, bary, method=method, smoothness=smoothness, normals=normals)
    return system.fit(values, errors)


def bake_vertices(data: MeshData, scene, tracer, *, samples, seed: int, threads: int, estimator: str = "net",
                  replicates: int = 4, method: str = "least-squares", per_area: float | None = None,
                  smoothness: float = SMOOTHNESS, min_per_face: int = MIN_POINTS_PER_FACE) -> VertexBake:
    """Bake AO, its standard error and the bent normal of every vertex of ``data``.

    scene : ``accumulate.RayScene`` and tracer : ``trace.Tracer``, built as ``pipeline.bake``
        builds them (local-frame positions of ``data``).
    samples : rays per surface point.  estimator, replicates : as in ``accumulate.bake_texels``;
        the net's rate is measured on all the surface points together.
    per_area : surface points per unit area (``data``'s units); default
        ``default_per_area`` (about ``DEFAULT_POINTS_PER_VERTEX`` points per vertex).
    """
    from aobake.methods.rays.accumulate import bake_texels, calibrated_error

    seconds: dict[str, float] = {}
    with timed(seconds, "points_s"):
        if per_area is None:
            per_area = default_per_area(data.positions, data.faces)
        face, bary = surface_samples(data.positions, data.faces, per_area, min_per_face, seed)
        s = len(face)
    with timed(seconds, "trace_s"):
        if s:
            baked = bake_texels(np.arange(s, dtype=np.int64), face, bary, scene, tracer, samples=samples,
                                estimator=estimator, replicates=replicates, seed=seed, want_bent=True,
                                threads=threads)
            ao_s, bent_s = baked.ao.astype(np.float64), baked.bent
            se_s, _ = calibrated_error(baked.spread, baked.coarse, estimator)
            traced, known = baked.rays_traced, baked.rays_known
        else:
            ao_s, se_s, bent_s = np.zeros(0), np.zeros(0), np.zeros((0, 3))
            traced = known = 0
    with timed(seconds, "fit_s"):
        system = _System(data.positions, data.faces, face, bary, method=method, smoothness=smoothness,
                         normals=data.normals)
        ao, error = system.fit(ao_s, se_s, default=1.0)
        # Unreached vertices get a zero vector, hence their own normal below.
        bent, _ = system.fit(np.asarray(bent_s, np.float64), default=np.zeros(3))
        length = np.linalg.norm(bent, axis=1, keepdims=True)
        ok = np.isfinite(length) & (length > 1e-9)
        bent = np.where(ok, bent / np.where(ok, length, 1.0), data.normals)
        residual, noise = system.residual_rms(ao_s, se_s, ao)
    return VertexBake(ao=np.clip(ao, 0.0, 1.0).astype(np.float32), bent=bent.astype(np.float32),
                      error=error.astype(np.float32), sample_count=s, rays_traced=int(traced),
                      rays_known=int(known), method=method, per_area=float(per_area), residual_rms=residual,
                      noise_rms=noise, timings=seconds)


class _System:
    """The linear fit from sample values to per-vertex values, built once per point set.

    Unknowns are welded vertices (``weld_vertices``) that some sample of positive weight
    touches. Least squares solves (A^T W A + lam L) x = A^T W b with A (s, u) the sample
    barycentrics, W the samples' areas and L the Laplacian of the welded edges, each edge
    weighted by a third of the area of the faces along it. On a regular mesh the data term's
    diagonal at a vertex is about (its faces' area) / 6 and L's about (its faces' area) * 2/3,
    so lam = smoothness / 4 makes ``smoothness`` the ratio of the two: at 1e-3 the term
    settles only what the data leave open (a face with one point, a sliver). The system is
    solved by Jacobi-preconditioned conjugate gradients: the preconditioned P1 mass matrix has
    its spectrum in [1/2, 2] on any mesh (Wathen 1987), so about 25 iterations reach 1e-12.
    """

    def __init__(self, positions, faces, face, bary, *, method: str, smoothness: float, normals=None):
        import scipy.sparse as sp

        if method not in ("least-squares", "area"):
            raise ValueError(f"method must be 'least-squares' or 'area', not {method!r}")
        if not (math.isfinite(smoothness) and smoothness >= 0.0):
            raise ValueError("smoothness must be finite and >= 0")
        faces = np.asarray(faces, np.int64)
        face = np.asarray(face, np.int64)
        bary = np.asarray(bary, np.float64)
        self.method = method
        self.n = len(positions)
        self.weld = weld_vertices(np.asarray(positions, np.float64), normals)
        u = int(self.weld.max()) + 1 if self.n else 0
        area = _face_areas(positions, faces)
        per_face = np.bincount(face, minlength=len(faces)).astype(np.float64)
        w = area[face] / np.maximum(per_face[face], 1.0)
        self.w = w
        s = len(face)
        cols = self.weld[faces[face]].reshape(-1)
        rows = np.repeat(np.arange(s), 3)
        self.A = sp.csr_matrix((bary.reshape(-1), (rows, cols)), shape=(s, u))
        weight = self.A.T @ w
        self.solved = np.flatnonzero(weight > 0.0)
        self.A_s = self.A[:, self.solved].tocsr()
        # Welded edges (both directions), for the smoothness term and for filling unreached
        # vertices from their neighbours.
        wf = self.weld[faces]
        a = np.concatenate([wf[:, 0], wf[:, 1], wf[:, 2]])
        b = np.concatenate([wf[:, 1], wf[:, 2], wf[:, 0]])
        ea = np.tile(area / 3.0, 3)
        keep = a != b
        a, b, ea = a[keep], b[keep], ea[keep]
        self.adjacency = sp.csr_matrix((np.ones(2 * len(a)), (np.concatenate([a, b]), np.concatenate([b, a]))),
                                       shape=(u, u))
        if method == "area":
            self.weight = weight[self.solved]
            return
        k = len(self.solved)
        pos = np.full(u, -1, np.int64)
        pos[self.solved] = np.arange(k)
        both = (pos[a] >= 0) & (pos[b] >= 0)
        pa, pb, pe = pos[a[both]], pos[b[both]], ea[both]
        edges = sp.csr_matrix((np.concatenate([pe, pe]), (np.concatenate([pa, pb]), np.concatenate([pb, pa]))),
                              shape=(k, k))
        laplacian = sp.diags(np.asarray(edges.sum(axis=1)).reshape(-1)) - edges
        data = (self.A_s.T @ sp.diags(w) @ self.A_s).tocsr()
        self.K = (data + (smoothness / 4.0) * laplacian).tocsr()
        self.K.sum_duplicates()
        self.K.sort_indices()
        self.diag = self.K.diagonal()

    # -- fitting ----------------------------------------------------------------------------
    def fit(self, values, errors=None, default=None):
        """values (s,) or (s, c) -> (fit (n,) or (n, c) float64, error or None); see
        ``fit_vertex_values``. ``default`` replaces the mean of all samples for vertices that
        nothing reaches."""
        values = np.asarray(values, np.float64)
        flat = values.ndim == 1
        v2 = values[:, None] if flat else values
        rhs = self.A_s.T @ (self.w[:, None] * v2)
        if self.method == "area":
            x = rhs / self.weight[:, None]
        else:
            x = _pcg(self.K, rhs, self.diag)
        total = self.w.sum()
        mean = (self.w @ v2) / total if total > 0 else np.zeros(v2.shape[1])
        fill = np.broadcast_to(mean if default is None else np.asarray(default, np.float64), (v2.shape[1],))
        out = self._scatter(x, fill)
        err = None
        if errors is not None:
            e2 = np.broadcast_to(np.asarray(errors, np.float64), values.shape) ** 2
            e2 = e2[:, None] if flat else e2
            var = np.column_stack([self.variance(e2[:, c]) for c in range(e2.shape[1])])
            err = np.sqrt(self._scatter(var, np.zeros(v2.shape[1])))
        if flat:
            return out[:, 0], None if err is None else err[:, 0]
        return out, err

    def variance(self, se2: np.ndarray) -> np.ndarray:
        """Variance of the solved unknowns (k,) for independent samples of variance ``se2`` (s,).

        The fit is x = F b, so var(x) = diag(F diag(se2) F^T). For "area" F is explicit and
        this is exact. For least squares F = K^-1 A^T W, so var(x) = diag(K^-1 C K^-1) with
        C = A^T W diag(se2) W A, read off by probing (Tang and Saad 2012): vertices coloured
        so that two of one colour are more than ``PROBE_DISTANCE`` edges apart share a probe
        vector z, and (K^-1 C K^-1 z)_v is var_v plus the couplings to the other vertices
        of its colour, which fall off geometrically with distance (the inverse of a
        mass-like matrix decays by a factor of about 4 per edge). Tested against the exact
        diagonal (tests/test_pervertex.py): within 1% here.
        """
        import scipy.sparse as sp

        ws = self.w * self.w * se2
        if self.method == "area":
            a2 = self.A_s.multiply(self.A_s)
            return (a2.T @ ws) / (self.weight * self.weight)
        k = len(self.solved)
        if k == 0:
            return np.zeros(0)
        C = (self.A_s.T @ sp.diags(ws) @ self.A_s).tocsr()
        colour = _distance_colouring(self.K.indptr.astype(np.int64), self.K.indices.astype(np.int64),
                                     PROBE_DISTANCE)
        var = np.zeros(k)
        n_colours = int(colour.max()) + 1
        for c0 in range(0, n_colours, _PROBE_BATCH):
            c1 = min(n_colours, c0 + _PROBE_BATCH)
            sel = np.flatnonzero((colour >= c0) & (colour < c1))
            Z = np.zeros((k, c1 - c0))
            Z[sel, colour[sel] - c0] = 1.0
            G = _pcg(self.K, C @ _pcg(self.K, Z, self.diag), self.diag)
            var[sel] = G[sel, colour[sel] - c0]
        return np.maximum(var, 0.0)

    def residual_rms(self, values: np.ndarray, errors: np.ndarray, fitted: np.ndarray) -> tuple[float, float]:
        """Area-weighted RMS of (value - fitted field) at the samples, and of ``errors``.

        values, errors : (s,).  fitted : (n,) per-vertex fit of ``values`` (before clamping).
        """
        total = self.w.sum()
        if not len(values) or not total > 0:
            return 0.0, 0.0
        welded = np.asarray(fitted, np.float64)[np.unique(self.weld, return_index=True)[1]]
        r2 = self.w @ (self.A @ welded - values) ** 2 / total
        e2 = self.w @ np.asarray(errors, np.float64) ** 2 / total
        return float(math.sqrt(r2)), float(math.sqrt(e2))

    def _scatter(self, x: np.ndarray, fill: np.ndarray) -> np.ndarray:
        """Solved unknowns (k, c) -> per-vertex (n, c): fill the rest from their neighbours."""
        u = self.adjacency.shape[0]
        c = x.shape[1]
        full = np.zeros((u, c))
        known = np.zeros(u, bool)
        full[self.solved] = x
        known[self.solved] = True
        # Unreached unknowns (all faces degenerate) take the mean of their known neighbours,
        # ring by ring; what no ring reaches takes ``fill``.
        while not known.all():
            hits = self.adjacency @ known.astype(np.float64)
            grow = (~known) & (hits > 0)
            if not grow.any():
                break
            full[grow] = (self.adjacency[grow] @ (full * known[:, None])) / hits[grow, None]
            known |= grow
        full[~known] = fill
        return full[self.weld]


def _pcg(K, B: np.ndarray, diag: np.ndarray) -> np.ndarray:
    """Solve K X = B (K SPD sparse, B (k, r)) by Jacobi-preconditioned CG, column by column
    in lockstep; columns that have not converged after ``_CG_MAXITER`` steps (a badly
    conditioned point set) are solved directly."""
    B = np.asarray(B, np.float64)
    X = np.zeros_like(B)
    if B.size == 0:
        return X
    R = B.copy()
    inv = (1.0 / diag)[:, None]
    Z = R * inv
    P = Z.copy()
    rz = np.einsum("ij,ij->j", R, Z)
    tol = _CG_RTOL * np.linalg.norm(B, axis=0)
    # Whole-array steps, converged columns frozen (step 0): cheaper than gathering the
    # active columns, and they converge at nearly the same step anyway.
    live = np.linalg.norm(R, axis=0) > tol
    for _ in range(_CG_MAXITER):
        if not live.any():
            break
        Q = K @ P
        pq = np.einsum("ij,ij->j", P, Q)
        alpha = np.where(live, rz / np.where(live, pq, 1.0), 0.0)
        X += alpha * P
        R -= alpha * Q
        np.multiply(R, inv, out=Z)
        rz_new = np.einsum("ij,ij->j", R, Z)
        beta = np.where(live, rz_new / np.where(live, rz, 1.0), 0.0)
        P *= beta
        P += Z
        rz = np.where(live, rz_new, rz)
        live &= np.linalg.norm(R, axis=0) > tol
    active = np.flatnonzero(live)
    if len(active):
        import scipy.sparse.linalg as sla

        X[:, active] = sla.spsolve(K.tocsc(), B[:, active]).reshape(len(B), -1)
    return X


@njit
def _distance_colouring(indptr, indices, depth):
    """Greedy colouring in which two vertices within ``depth`` edges get different colours.

    indptr, indices : CSR adjacency (int64). Returns (n,) int64 colours 0, 1, ...
    """
    n = indptr.shape[0] - 1
    colour = np.full(n, -1, np.int64)
    seen = np.full(n, -1, np.int64)
    taken = np.full(n + 1, -1, np.int64)
    queue = np.empty(n, np.int64)
    for v in range(n):
        seen[v] = v
        queue[0] = v
        head = 0
        tail = 1
        for _ in range(depth):
            end = tail
            while head < end:
                x = queue[head]
                head += 1
                for p in range(indptr[x], indptr[x + 1]):
                    y = indices[p]
                    if seen[y] != v:
                        seen[y] = v
                        queue[tail] = y
                        tail += 1
                        if colour[y] >= 0:
                            taken[colour[y]] = v
        c = 0
        while taken[c] == v:
            c += 1
        colour[v] = c
    return colour


def _face_areas(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,) float64 triangle areas; zero for degenerate or non-finite faces."""
    with np.errstate(invalid="ignore", over="ignore"):
        normals = face_normals(np.asarray(positions, np.float64), np.asarray(faces, np.int64))
        area = 0.5 * np.linalg.norm(normals, axis=1)
    return np.where(np.isfinite(area) & (area > 1e-300), area, 0.0)


def _isqrt_floor(k: np.ndarray) -> np.ndarray:
    r = np.floor(np.sqrt(k.astype(np.float64))).astype(np.int64)
    r -= r * r > k
    r += (r + 1) * (r + 1) <= k
    return r


def _isqrt_ceil(k: np.ndarray) -> np.ndarray:
    r = _isqrt_floor(k)
    return r + (r * r < k)


def bake_per_vertex(data: MeshData, settings: BakeSettings, timings: dict, t_start: float,
                    suffix: str) -> BakeResult:
    """``per_vertex``: AO and bent normals fitted to the vertices; no UVs, no texels."""
    with timed(timings, "build"):
        occluders = Occluders.of_mesh(data, settings.occlusion)
        scene, tracer = occluders.single
    vb = bake_vertices(data, scene, tracer, samples=settings.sample_count, estimator=settings.estimator,
                       replicates=settings.replicate_count, seed=settings.seed, threads=settings.thread_count,
                       method=settings.vertex_fit)
    timings["trace"] = vb.timings["trace_s"]
    timings["fit"] = vb.timings["fit_s"] + vb.timings["points_s"]
    timings["total"] = time.perf_counter() - t_start
    trace_s = timings["trace"]
    report = {
        **report_header(data, "rays"),
        "per_vertex": {"fit": vb.method, "surface_points": int(vb.sample_count),
                       "points_per_unit_area": vb.per_area, "fit_residual_rms": vb.residual_rms,
                       "sample_noise_rms": vb.noise_rms},
        "samples_per_point": settings.sample_count,
        "estimator": settings.estimator,
        "replicates": settings.replicate_count if settings.estimator == "replicates" else None,
        **occluders.tracer_report,
        "rays_traced": int(vb.rays_traced),
        "rays_known_without_tracing": int(vb.rays_known),
        "mrays_per_s": round(vb.rays_traced / trace_s / 1e6, 3) if trace_s > 0 else None,
        # The fitted values' Monte Carlo standard error (propagated through the fit).
        **report_footer(settings, timings, standard_error_summary(vb.error), dict(data.warnings)),
    }
    if occluders.ground is not None:
        report["ground_height"] = occluders.ground_height
    h = w = 0
    empty = np.zeros((h, w), bool)
    return BakeResult(images={}, mask=empty, filled=empty, error=np.zeros((h, w), np.float32), report=report,
                      settings=settings, mesh=data, source_suffix=suffix, timings=timings, vertex=vb)
