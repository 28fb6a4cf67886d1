"""Disk-based ambient occlusion and one bounce of indirect light (``--method disks``).

Bunnell, "Dynamic Ambient Occlusion and Indirect Lighting", GPU Gems 2, ch. 14 (2005). No
rays: the mesh becomes a set of oriented disks (surface elements), one per vertex, and every
disk's accessibility is the sky left over after summing the shadow that the other disks cast
on it. docs/methods.md gives the model, its deviations from the chapter, and its measured
error against ray-traced references.

1. **Disks** (``make_disks``): one per distinct (position, normal) pair, so vertices that UV
   seams duplicate are one disk, while a hard edge (split normals) keeps one disk per side.
   Area: a third of every incident triangle's area; normal: the vertex normal.
2. **Form factor** (``form_factor``): an emitter disk of area A whose centre is at distance r
   from the receiver, in direction v, with cos_E = n_E . v and cos_R = n_R . v,

       F = A max(0, cos_E) max(0, cos_R) / (pi r^2 + A)

   the fraction of the receiver's cosine-weighted hemisphere it covers: exact (a^2 / (a^2 +
   h^2)) for a disk of radius a seen face-on on its axis at height h, and A cos cos / (pi r^2)
   far away. Shadows are cast by disks the receiver sees from behind (n_E . v > 0), light is
   reflected by disks seen from the front (n_E . v < 0), as in the chapter: on a closed
   surface every blocked direction crosses exactly one more back face than front faces, so
   the back faces add up to the occluded part of the hemisphere.
3. **Passes**: pass 1 sums F over the back-facing disks, A_1 = 1 - sum. Pass k >= 2 weights
   each emitter by its own accessibility from pass k - 1 (a disk in shadow casts less: the
   chapter's fix for counting overlapping shadows several times). The result oscillates
   about the fixed point; the output is the mean of the last two passes (docs/methods.md
   measures the alternatives).
4. **Hierarchy** (``build_tree``): a k-d tree over the disks (median splits of the widest
   spatial axis; a node whose normals disagree, |area-weighted mean normal| <
   ``SPLIT_COHERENCE``, is split by the normal component instead, so the two sides of a
   thin shell or plate go to different subtrees; leaves of up to ``LEAF_SIZE`` disks).
   Every node is itself a disk: summed area, area-weighted mean position, area-weighted
   mean normal m (not renormalised: for a patch seen from one side, A (m . v) is exactly
   its projected area). A receiver uses a node instead of its children when r^2 >
   threshold x the node's area, r > ``RADIUS_FACTOR`` x its bounding radius, |m| >=
   ``COHERENCE_MIN`` and the node's cone of normals, widened by its angular radius, stays
   within 90 degrees of m; nodes wholly below the receiver's tangent plane are skipped.
   Seen nearly edge-on (some of its disks facing the receiver, some not) a node's back and
   front projected areas are estimated from the mean and second moment of its normals
   (``_positive_part_mean``) instead of the clamped mean. A node uses the point form
   A cos cos / (pi r^2): it stands for many small disks, each in its own far field. The
   cost is then about n log n interactions (``tests/test_disks.py`` counts them).
5. **Bent normal**: normalise (2/3) n - sum_E w_E F_E v_E, the unoccluded mean direction
   E[V w] of the cosine-weighted hemisphere ((2/3) n unoccluded) minus each shadowing disk's
   share in its direction, the estimator the ray bake uses (docs/design.md); the chapter
   uses n instead of (2/3) n, which tilts less than the analytic answer.
6. **One bounce** (``bounces=1``): each disk seen from the front reflects albedo x its own
   (final) accessibility towards the receiver through the same form factor, so in a uniform
   white sky ``indirect`` is in the units of AO and AO + indirect is the irradiance fraction
   after one bounce. Visibility between the reflector and the receiver is not tested (as
   for the first AO pass).

Per-disk results are interpolated to texels with each texel's face and barycentrics, like a
vertex colour. The traversal is a numba kernel over chunks of receivers on a thread pool;
every receiver's sum runs in a fixed order into its own slot, so results do not depend on
the thread count. No rays make the maps: the only error is the model's, which the validation
sample measures with rays at a few hundred texels (``_validate``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from aobake._jit import njit, timed
from aobake.core.bands import (
    BakeInput,
    Bands,
    TexelValues,
    TileImages,
    kept_tiles,
    layout_warnings,
)
from aobake.core.report import texture_report
from aobake.core.result import BakeResult, TileBake
from aobake.core.shading import Surface
from aobake.methods.rays import validation as vl
from aobake.parallel import run_chunks
from aobake.settings import DiskModel, IndirectLight
from aobake.trace import (
    LocalFrame,  # the frame only: trace.py imports embreex lazily, in Tracer
)

#: Most disks in a leaf of the tree.
LEAF_SIZE = 4
#: A node stands in for its children only when |area-weighted mean normal| is at least this.
COHERENCE_MIN = 0.9
#: A node whose |area-weighted mean normal| is below this is split by normal, not by position.
SPLIT_COHERENCE = 0.5
#: A node is used whole only by receivers farther than this many bounding radii from its centre.
RADIUS_FACTOR = 4.0
#: Default distance^2 / area ratio above which a node is used whole (``disk_threshold``).
DEFAULT_THRESHOLD = 16.0
#: E[w] of the unoccluded cosine-weighted hemisphere, in units of the normal: the bent-normal
#: estimator starts from it (the chapter starts from the normal itself, 1).
BENT_UNOCCLUDED = 2.0 / 3.0
#: Receivers per work chunk on the thread pool.
_CHUNK = 4096
# Squared distances (local units, the mesh's bounding box has diagonal 1) below which two
# disk centres count as coincident and do not interact (split normals at one position).
_COINCIDENT = 1e-24
# Stack depth of the traversal: the tree is balanced, so its depth is about log2(n / LEAF_SIZE).
_STACK = 256


@dataclass
class Disks:
    """Surface elements in the local frame (bounding-box diagonal 1, centred).

    position : (n, 3) float64.  normal : (n, 3) float64 unit (zero for degenerate vertices).
    area : (n,) float64.  vertex_disk : (V,) int64, the disk of every mesh vertex.
    scale : float, local units per scene unit.
    """

    position: np.ndarray
    normal: np.ndarray
    area: np.ndarray
    vertex_disk: np.ndarray
    scale: float = 1.0

    @property
    def count(self) -> int:
        return len(self.area)


def make_disks(positions: np.ndarray, faces: np.ndarray, normals: np.ndarray) -> Disks:
    """One disk per distinct (position, normal) among the vertices the faces use."""
    positions = np.asarray(positions, np.float64)
    faces = np.asarray(faces, np.int64)
    used = np.unique(faces) if len(faces) else np.zeros(0, np.int64)
    if len(used):
        lo, hi = positions[used].min(axis=0), positions[used].max(axis=0)
        centre = 0.5 * (lo + hi)
        diag = float(np.linalg.norm(hi - lo))
    else:
        centre, diag = np.zeros(3), 1.0
    scale = 1.0 / diag if math.isfinite(diag) and diag > 0 else 1.0
    local = (positions - centre) * scale
    nrm = np.asarray(normals, np.float64)
    length = np.linalg.norm(nrm, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = np.where(length > 1e-12, nrm / np.where(length > 0, length, 1.0), 0.0)
    unit = np.where(np.isfinite(unit), unit, 0.0)
    # Weld on the exact (position, normal) bits: UV seams merge, hard edges stay split.
    key = np.ascontiguousarray(np.concatenate([positions, unit], axis=1) + 0.0)  # -0.0 -> 0.0
    _, first, inverse = np.unique(key.view(np.dtype((np.void, key.dtype.itemsize * 6))).ravel(),
                                  return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    n = len(first)
    tri = local[faces]
    face_area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    area = np.zeros(n)
    for k in range(3):
        np.add.at(area, inverse[faces[:, k]], face_area / 3.0)
    return Disks(local[first], unit[first], area, inverse.astype(np.int64), scale)


@dataclass
class Tree:
    """A k-d tree over disks, disks stored in tree order (``order[i]`` = original index).

    Node k covers disks start[k]..end[k]-1; left/right are its children (-1 for leaves).
    area : summed area.  pos : area-weighted mean position.  nrm : area-weighted mean normal
    (not renormalised).  mom : area-weighted second moment of the normals, (xx, yy, zz, xy,
    xz, yz).  radius : bounding sphere about ``pos``.  cone_cos, cone_sin : of the half-angle
    of the cone about ``nrm`` that holds the node's normals.
    """

    order: np.ndarray
    start: np.ndarray
    end: np.ndarray
    left: np.ndarray
    right: np.ndarray
    area: np.ndarray
    pos: np.ndarray
    nrm: np.ndarray
    mom: np.ndarray
    radius: np.ndarray
    cone_cos: np.ndarray
    cone_sin: np.ndarray
    # The disks, permuted into tree order.
    d_pos: np.ndarray
    d_nrm: np.ndarray
    d_area: np.ndarray

    @property
    def node_count(self) -> int:
        return len(self.start)


def build_tree(disks: Disks, leaf_size: int = LEAF_SIZE) -> Tree:
    n = disks.count
    cap = 2 * n + 1  # every leaf holds at least one disk
    order = np.arange(n, dtype=np.int64)
    start = np.zeros(cap, np.int64)
    end = np.zeros(cap, np.int64)
    left = np.full(cap, -1, np.int64)
    right = np.full(cap, -1, np.int64)
    count = _build(np.ascontiguousarray(disks.position), np.ascontiguousarray(disks.normal),
                   np.ascontiguousarray(disks.area), order, leaf_size, SPLIT_COHERENCE, start, end, left, right)
    start, end, left, right = start[:count], end[:count], left[:count], right[:count]
    d_pos = np.ascontiguousarray(disks.position[order])
    d_nrm = np.ascontiguousarray(disks.normal[order])
    d_area = np.ascontiguousarray(disks.area[order])
    area = np.zeros(count)
    pos = np.zeros((count, 3))
    nrm = np.zeros((count, 3))
    mom = np.zeros((count, 6))
    radius = np.zeros(count)
    cone = np.zeros(count)
    _aggregate(start, end, d_pos, d_nrm, d_area, area, pos, nrm, mom, radius, cone)
    return Tree(order, start, end, left, right, area, pos, nrm, mom, radius, np.cos(cone), np.sin(cone),
                d_pos, d_nrm, d_area)


@njit
def _build(position, normal, area, order, leaf_size, split_coherence, start, end, left, right):
    """Median splits, depth first; node 0 is the root. Returns the node count.

    A node whose disks' normals disagree (|area-weighted mean normal| < ``split_coherence``)
    is split at the median of the normal component that varies most, so the two sides of a
    thin shell or plate go to different subtrees; any other node at the median of its
    widest spatial axis.
    """
    n = order.shape[0]
    stack = np.empty(_STACK, np.int64)
    start[0], end[0] = 0, n
    count = 1
    stack[0] = 0
    top = 1
    while top > 0:
        top -= 1
        k = stack[top]
        s, e = start[k], end[k]
        if e - s <= leaf_size:
            continue
        lo = np.full(6, np.inf)
        hi = np.full(6, -np.inf)
        a = 0.0
        m = np.zeros(3)
        for i in range(s, e):
            j = order[i]
            a += area[j]
            for c in range(3):
                lo[c] = min(lo[c], position[j, c])
                hi[c] = max(hi[c], position[j, c])
                lo[3 + c] = min(lo[3 + c], normal[j, c])
                hi[3 + c] = max(hi[3 + c], normal[j, c])
                m[c] += area[j] * normal[j, c]
        ml = math.sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2])
        first = 3 if a > 0.0 and ml < split_coherence * a else 0
        axis = first
        for c in range(first + 1, first + 3):
            if hi[c] - lo[c] > hi[axis] - lo[axis]:
                axis = c
        keys = np.empty(e - s)
        for i in range(s, e):
            keys[i - s] = position[order[i], axis] if axis < 3 else normal[order[i], axis - 3]
        perm = np.argsort(keys, kind="mergesort")  # stable: ties keep their order
        seg = order[s:e].copy()
        for i in range(e - s):
            order[s + i] = seg[perm[i]]
        mid = (s + e) // 2
        left[k], right[k] = count, count + 1
        start[count], end[count] = s, mid
        start[count + 1], end[count + 1] = mid, e
        stack[top] = count + 1
        stack[top + 1] = count
        top += 2
        count += 2
    return count


@njit
def _aggregate(start, end, d_pos, d_nrm, d_area, area, pos, nrm, mom, radius, cone):
    for k in range(start.shape[0]):
        s, e = start[k], end[k]
        a = 0.0
        p = np.zeros(3)
        m = np.zeros(3)
        q = np.zeros(6)
        for i in range(s, e):
            w = d_area[i]
            a += w
            x, y, z = d_nrm[i, 0], d_nrm[i, 1], d_nrm[i, 2]
            for c in range(3):
                p[c] += w * d_pos[i, c]
            m[0] += w * x
            m[1] += w * y
            m[2] += w * z
            q[0] += w * x * x
            q[1] += w * y * y
            q[2] += w * z * z
            q[3] += w * x * y
            q[4] += w * x * z
            q[5] += w * y * z
        if a > 0.0:
            p /= a
            m /= a
            q /= a
        else:
            for i in range(s, e):
                for c in range(3):
                    p[c] += d_pos[i, c] / (e - s)
        r = 0.0
        for i in range(s, e):
            d = math.sqrt((d_pos[i, 0] - p[0]) ** 2 + (d_pos[i, 1] - p[1]) ** 2 + (d_pos[i, 2] - p[2]) ** 2)
            r = max(r, d + math.sqrt(d_area[i] / math.pi))
        ml = math.sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2])
        c_min = 1.0
        if ml > 0.0:
            for i in range(s, e):
                if d_area[i] > 0.0:
                    c_min = min(c_min, (d_nrm[i, 0] * m[0] + d_nrm[i, 1] * m[1] + d_nrm[i, 2] * m[2]) / ml)
        else:
            c_min = -1.0
        area[k] = a
        pos[k, :] = p
        nrm[k, :] = m
        mom[k, :] = q
        radius[k] = r
        cone[k] = math.acos(max(-1.0, min(1.0, c_min)))


@njit
def _node_weights(start, end, d_area, w, out):
    """Area-weighted mean of the per-disk weights ``w`` (tree order) over every node."""
    for k in range(start.shape[0]):
        a = 0.0
        s = 0.0
        for i in range(start[k], end[k]):
            a += d_area[i]
            s += d_area[i] * w[i]
        out[k] = s / a if a > 0.0 else 1.0


@njit
def form_factor(area, dist2, cos_e, cos_r):
    """F = A max(0, cos_E) max(0, cos_R) / (pi r^2 + A) (see the module docstring)."""
    if cos_e <= 0.0 or cos_r <= 0.0:
        return 0.0
    return area * cos_e * cos_r / (math.pi * dist2 + area)


@njit
def _add(acc, vx, vy, vz, d2, cos_r, back, front, near, wb, wf, want_front):
    """Add one emitter's terms to a receiver's sums ``acc`` = [shadow, bent x, y, z, front light].

    back, front : the emitter's projected area seen from behind / in front (A cos_E, both
    >= 0); v : unit direction to it at squared distance d2; near : the area term of the
    denominator (the disk's own area; 0 for a tree node: see ``_traverse``).
    """
    if back > 0.0:
        f = back * cos_r / (math.pi * d2 + near) * wb
        acc[0] += f
        acc[1] += f * vx
        acc[2] += f * vy
        acc[3] += f * vz
    if want_front and front > 0.0:
        acc[4] += front * cos_r / (math.pi * d2 + near) * wf


@njit
def _disk(acc, px, py, pz, nx, ny, nz, d_pos, d_nrm, d_area, j, wb, wf, want_front):
    """One disk j as an emitter (the chapter's disk form factor). Returns 1 (an interaction)."""
    vx, vy, vz = d_pos[j, 0] - px, d_pos[j, 1] - py, d_pos[j, 2] - pz
    d2 = vx * vx + vy * vy + vz * vz
    if d2 < _COINCIDENT:
        return 0
    inv = 1.0 / math.sqrt(d2)
    vx *= inv
    vy *= inv
    vz *= inv
    cos_r = nx * vx + ny * vy + nz * vz
    if cos_r > 0.0:
        a = d_area[j]
        cos_e = d_nrm[j, 0] * vx + d_nrm[j, 1] * vy + d_nrm[j, 2] * vz
        _add(acc, vx, vy, vz, d2, cos_r, a * max(cos_e, 0.0), a * max(-cos_e, 0.0), a, wb, wf, want_front)
    return 1


@njit
def _positive_part_mean(mu, sigma):
    """E[max(0, x)] for x normal with mean mu and deviation sigma (mu Phi + sigma phi)."""
    if sigma <= 1e-12 * abs(mu) or sigma == 0.0:
        return max(mu, 0.0)
    t = mu / sigma
    return mu * 0.5 * (1.0 + math.erf(t / math.sqrt(2.0))) + sigma * math.exp(-0.5 * t * t) / math.sqrt(2.0 * math.pi)


@njit
def _traverse(lo, hi, start, end, left, right, n_area, n_pos, n_nrm, n_mom, n_rad, n_cos, n_sin, d_pos, d_nrm,
              d_area, w_disk, w_node, wf_disk, wf_node, threshold, radius_factor, coherence_min, max_d,
              want_front, out_shadow, out_bent, out_front, out_count):
    """Receivers lo..hi-1 (tree order) against the tree; sums into the out_* slots.

    A node stands in for its disks when r^2 > threshold x area, r > radius_factor x its
    bounding radius, its normals are coherent (|mean normal| >= coherence_min) and its cone
    of normals, widened by its angular radius seen from the receiver, stays within 90
    degrees of the mean normal. Its projected area is then exactly A (n_mean . v) when the
    view direction v lies outside that widened cone's band about the node's plane (every
    disk faces the receiver the same way); inside the band, where some disks face it and
    others do not, the back and front parts are estimated as A (+-n_mean . v + rms) / 2 with
    rms = sqrt(v^T M v) from the normals' second moment M (exact for a node of two opposite
    normals; at most about 25% high on the small part for a narrow cone seen edge-on). A
    node's form factor uses the point form A cos / (pi r^2): it stands for many small disks,
    each in its far field, and its own area in the denominator would bias it low.
    """
    stack = np.empty(_STACK, np.int64)
    acc = np.zeros(5)
    limited = max_d < np.inf
    for i in range(lo, hi):
        px, py, pz = d_pos[i, 0], d_pos[i, 1], d_pos[i, 2]
        nx, ny, nz = d_nrm[i, 0], d_nrm[i, 1], d_nrm[i, 2]
        acc[:] = 0.0
        count = 0
        if nx != 0.0 or ny != 0.0 or nz != 0.0:
            stack[0] = 0
            top = 1
            while top > 0:
                top -= 1
                k = stack[top]
                vx, vy, vz = n_pos[k, 0] - px, n_pos[k, 1] - py, n_pos[k, 2] - pz
                rb = n_rad[k]
                up = nx * vx + ny * vy + nz * vz
                # Entirely below the receiver's tangent plane: every cos_R <= 0.
                if up < -rb:
                    continue
                d2 = vx * vx + vy * vy + vz * vz
                d = math.sqrt(d2)
                if limited and d - rb > max_d:
                    continue
                use = d2 > threshold * n_area[k] and d > radius_factor * rb and (not limited or d + rb <= max_d)
                if use:
                    mx, my, mz = n_nrm[k, 0], n_nrm[k, 1], n_nrm[k, 2]
                    ml = math.sqrt(mx * mx + my * my + mz * mz)
                    sa = rb / d
                    ca = math.sqrt(1.0 - sa * sa)
                    if ml < coherence_min or n_cos[k] * ca - n_sin[k] * sa <= 0.0:  # cos(cone + angular radius)
                        use = False
                if use:
                    count += 1
                    if up > 0.0:
                        inv = 1.0 / d
                        ux, uy, uz = vx * inv, vy * inv, vz * inv
                        mv = mx * ux + my * uy + mz * uz
                        a = n_area[k]
                        if abs(mv) >= ml * (n_sin[k] * ca + n_cos[k] * sa):  # outside the band: one-sided
                            back, front = a * max(mv, 0.0), a * max(-mv, 0.0)
                        else:
                            q = n_mom[k]
                            var = (q[0] * ux * ux + q[1] * uy * uy + q[2] * uz * uz
                                   + 2.0 * (q[3] * ux * uy + q[4] * ux * uz + q[5] * uy * uz)) - mv * mv
                            back = a * _positive_part_mean(mv, math.sqrt(max(var, 0.0)))
                            front = back - a * mv
                        _add(acc, ux, uy, uz, d2, up * inv, back, front, 0.0, w_node[k], wf_node[k], want_front)
                elif left[k] < 0:
                    for j in range(start[k], end[k]):
                        if j == i:
                            continue
                        if limited:
                            ex, ey, ez = d_pos[j, 0] - px, d_pos[j, 1] - py, d_pos[j, 2] - pz
                            if ex * ex + ey * ey + ez * ez > max_d * max_d:
                                continue
                        count += _disk(acc, px, py, pz, nx, ny, nz, d_pos, d_nrm, d_area, j, w_disk[j], wf_disk[j],
                                       want_front)
                else:
                    stack[top] = right[k]
                    stack[top + 1] = left[k]
                    top += 2
        out_shadow[i] = acc[0]
        out_bent[i, 0], out_bent[i, 1], out_bent[i, 2] = acc[1], acc[2], acc[3]
        out_front[i] = acc[4]
        out_count[i] = count


@njit
def _all_pairs(lo, hi, d_pos, d_nrm, d_area, w_disk, wf_disk, max_d, want_front,
               out_shadow, out_bent, out_front, out_count):
    """Reference: every receiver against every other disk (O(n^2); tests only)."""
    acc = np.zeros(5)
    n = d_area.shape[0]
    for i in range(lo, hi):
        px, py, pz = d_pos[i, 0], d_pos[i, 1], d_pos[i, 2]
        nx, ny, nz = d_nrm[i, 0], d_nrm[i, 1], d_nrm[i, 2]
        acc[:] = 0.0
        count = 0
        if nx != 0.0 or ny != 0.0 or nz != 0.0:
            for j in range(n):
                if j == i:
                    continue
                ex, ey, ez = d_pos[j, 0] - px, d_pos[j, 1] - py, d_pos[j, 2] - pz
                if ex * ex + ey * ey + ez * ez > max_d * max_d:
                    continue
                count += _disk(acc, px, py, pz, nx, ny, nz, d_pos, d_nrm, d_area, j, w_disk[j], wf_disk[j],
                               want_front)
        out_shadow[i] = acc[0]
        out_bent[i, 0], out_bent[i, 1], out_bent[i, 2] = acc[1], acc[2], acc[3]
        out_front[i] = acc[4]
        out_count[i] = count


@dataclass
class DiskResult:
    """Per-disk results, in the original disk order (``Disks``).

    ao : (n,) float64 in [0, 1].  bent : (n, 3) float64 unit object-space vectors.
    indirect : (n,) float64 or None (``bounces=1``).  passes : list of (n,) AO per pass.
    interactions : form-factor evaluations per traversal (one per pass, plus the bounce).
    """

    ao: np.ndarray
    bent: np.ndarray
    indirect: np.ndarray | None
    passes: list
    interactions: list
    tree_nodes: int
    timings: dict = field(default_factory=dict)


def compute(disks: Disks, *, passes: int = 2, threshold: float = DEFAULT_THRESHOLD, combine: str = "average",
            bounces: int = 0, albedo: float = 0.8, max_distance: float = math.inf, threads: int = 1,
            hierarchical: bool = True, coherence_min: float = COHERENCE_MIN, radius_factor: float = RADIUS_FACTOR,
            leaf_size: int = LEAF_SIZE, progress=None) -> DiskResult:
    """Disk AO (and one bounce) for every disk.

    passes : >= 1 shadowing passes; pass k >= 2 weights emitters by their pass k-1 result.
    threshold : a node replaces its children when distance^2 > threshold x its area.
    combine : ``"average"`` (mean of the last two passes) or ``"last"``.
    bounces : 0, or 1 for ``indirect`` (albedo x the light reflected once).
    max_distance : scene units; farther disks do not shadow or reflect.
    hierarchical : False runs the O(n^2) all-pairs reference (tests).
    progress : callable(done, total) or None, over all traversals.
    """
    if passes < 1:
        raise ValueError("passes must be at least 1")
    if combine not in ("average", "last"):
        raise ValueError(f"combine: {combine!r}")
    seconds: dict[str, float] = {}
    with timed(seconds, "tree_s"):
        tree = build_tree(disks, leaf_size)
    n = disks.count
    max_d = max_distance * disks.scale if math.isfinite(max_distance) else math.inf
    traversals = passes + (1 if bounces else 0)
    done = [0]

    def run(w_disk, wf_disk, want_front):
        shadow = np.zeros(n)
        bent = np.zeros((n, 3))
        front = np.zeros(n)
        count = np.zeros(n, np.int64)
        w_node = np.empty(tree.node_count)
        wf_node = np.empty(tree.node_count)
        _node_weights(tree.start, tree.end, tree.d_area, w_disk, w_node)
        _node_weights(tree.start, tree.end, tree.d_area, wf_disk, wf_node)

        def chunk(lo, hi):
            if hierarchical:
                _traverse(lo, hi, tree.start, tree.end, tree.left, tree.right, tree.area, tree.pos, tree.nrm,
                          tree.mom, tree.radius, tree.cone_cos, tree.cone_sin, tree.d_pos, tree.d_nrm, tree.d_area,
                          w_disk, w_node, wf_disk, wf_node, float(threshold), float(radius_factor),
                          float(coherence_min), max_d, want_front, shadow, bent, front, count)
            else:
                _all_pairs(lo, hi, tree.d_pos, tree.d_nrm, tree.d_area, w_disk, wf_disk, max_d, want_front,
                           shadow, bent, front, count)
            return hi - lo

        bounds = [(lo, min(n, lo + _CHUNK)) for lo in range(0, n, _CHUNK)]
        for c in run_chunks(chunk, bounds, threads):
            done[0] += c
            if progress is not None:
                progress(done[0], n * traversals)
        return shadow, bent, front, int(count.sum())

    ones = np.ones(n)
    weights = ones
    ao_passes, bent_passes, interactions = [], [], []
    with timed(seconds, "occlusion_s"):
        for _ in range(passes):
            shadow, occ_dir, _, count = run(weights, ones, False)
            ao = np.clip(1.0 - shadow, 0.0, 1.0)
            ao_passes.append(ao)
            bent_passes.append(BENT_UNOCCLUDED * tree.d_nrm - occ_dir)
            interactions.append(count)
            weights = ao
        if combine == "average" and passes >= 2:
            ao = 0.5 * (ao_passes[-1] + ao_passes[-2])
            bent_raw = 0.5 * (bent_passes[-1] + bent_passes[-2])
        else:
            ao = ao_passes[-1]
            bent_raw = bent_passes[-1]
        bent = _unit_bent(bent_raw, tree.d_nrm)
    with timed(seconds, "bounce_s"):
        indirect = None
        if bounces:
            _, _, front, count = run(ones, ao, True)
            indirect = albedo * front
            interactions.append(count)
    inv = np.empty(n, np.int64)
    inv[tree.order] = np.arange(n)
    return DiskResult(ao[inv], bent[inv], None if indirect is None else indirect[inv],
                      [p[inv] for p in ao_passes], interactions, tree.node_count,
                      seconds)


def _unit_bent(raw: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Normalise; a vector of no length or at or below the tangent plane gives the normal."""
    length = np.linalg.norm(raw, axis=1, keepdims=True)
    up = np.einsum("ij,ij->i", raw, normal)[:, None]
    ok = (length > 1e-9) & (up > 0.0)
    return np.where(ok, raw / np.where(ok, length, 1.0), normal)


def open_edges(positions: np.ndarray, faces: np.ndarray) -> int:
    """Edges used by exactly one face once vertices are welded by position (0: closed)."""
    if not len(faces):
        return 0
    _, weld = np.unique(np.asarray(positions, np.float64), axis=0, return_inverse=True)
    f = weld.reshape(-1)[faces]
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    e = e[e[:, 0] != e[:, 1]]
    _, counts = np.unique(e, axis=0, return_counts=True)
    return int(np.count_nonzero(counts == 1))


# ---------------------------------------------------------------------------------------------
# The bake: disks -> per-vertex values -> texels, written like the ray-traced maps.
# ---------------------------------------------------------------------------------------------

def _texel_values(data, texels, points, values):
    """Per-vertex ``values`` (V,) or (V, c) interpolated at the texels' surface points
    (``raster.SurfacePoints``) and averaged over each texel's points."""
    per_point = np.einsum("pk,pk...->p...", points.bary, values[data.faces[points.face]])
    counts = np.diff(points.start)
    if np.all(counts == 1):
        return per_point
    out = np.zeros((texels.count,) + per_point.shape[1:])
    np.add.at(out, np.repeat(np.arange(texels.count), counts), per_point)
    return out / counts.reshape((-1,) + (1,) * (per_point.ndim - 1)).astype(np.float64)


def bake_disks(inp: BakeInput) -> BakeResult:
    """The disk method after the raster stage: disks, their passes, then per-vertex values
    interpolated into every tile's texels. The disks need no Embree; the one scene built is the
    validation sample's (with ``ao`` in the maps), which measures the model's error."""
    data, s, timings = inp.mesh, inp.settings, inp.timings  # options that need rays were refused by BakeSettings
    with timed(timings, "disks"):
        disks = make_disks(data.positions, data.faces, data.normals)
        boundary = open_edges(data.positions, data.faces)
    surface = None
    if "bent" in s.maps and s.bent_space == "tangent":
        with timed(timings, "tangents"):
            frame = LocalFrame.fit(data.positions[np.unique(data.faces)])
            surface = Surface(data, s.normal_mapping, s.output, frame.to_local(data.positions))
    with timed(timings, "occlusion"):
        model, bounce = s.disk_model, s.indirect_light
        result = compute(disks, passes=model.passes, threshold=model.threshold, bounces=bounce.bounces,
                         albedo=bounce.albedo, max_distance=s.occlusion.max_distance, threads=s.thread_count,
                         progress=lambda done, total: inp.progress("occlusion", done, total))

    # "texels" is the interpolation with its rasterising; the padding inside it is "pad".
    with timed(timings, "texels"):
        vd = disks.vertex_disk
        per_vertex = _VertexValues(data, result.ao[vd], result.bent[vd] if "bent" in s.maps else None,
                                   None if result.indirect is None else result.indirect[vd], surface)
        baked: list[TileBake] = []
        overlapped = 0
        # The model's error is measured on a validation sample, as if 16 rays a texel were the budget.
        pickers = vl.pickers(data, inp.tiles, s.shape, s.seed, 16) if "ao" in s.maps else [None] * len(inp.tiles)
        for tile, picker in zip(inp.tiles, pickers):
            images = TileImages(s.shape, s, picker)
            bands = Bands(data, tile, s.sampling, images)
            for texels, _ in bands():
                if texels.count:
                    images.store(texels, per_vertex.at(texels))
            overlapped += images.overlapped
            baked.append(images.finish(tile.udim, timings))
        kept = kept_tiles(baked)
        pickers = [p for b, p in zip(baked, pickers) if any(b is k for k in kept)]
        baked = kept
    validation = None
    if "ao" in s.maps:
        inp.progress("validate", 0, 0)
        with timed(timings, "validate"):
            validation = _validate(data, baked, pickers, s)
    timings["total"] = time.perf_counter() - inp.t_start

    warnings = layout_warnings(data, inp.tile_warnings, inp.tiles, overlapped, ("open_edges", boundary))
    report = _report(inp, model, bounce, disks, result, baked, warnings, validation)
    if inp.tiles[0].udim is not None:
        report["udim_tiles"] = [{"udim": b.udim, "texels": int(b.texel_count)} for b in baked]
    return BakeResult.of_tiles(baked, report, s, data, unwrapped=inp.unwrapped, source_suffix=inp.suffix,
                               timings=timings)


class _VertexValues:
    """Per-vertex AO, bent normals (or None) and indirect light (or None), read at texels'
    surface points."""

    def __init__(self, mesh, ao, bent, indirect, surface):
        self.mesh, self.ao, self.bent, self.indirect, self.surface = mesh, ao, bent, indirect, surface

    def at(self, texels) -> TexelValues:
        points = texels.points()
        ao = np.clip(_texel_values(self.mesh, texels, points, self.ao), 0.0, 1.0)
        b = None
        if self.bent is not None:
            b = _texel_values(self.mesh, texels, points, self.bent)
            length = np.linalg.norm(b, axis=1, keepdims=True)
            b = np.where(length > 1e-12, b / np.where(length > 0, length, 1.0), 0.0)
            if self.surface is not None:
                b = self.surface.bent_output(b, self.surface.frames(texels.face, texels.bary), texels.face,
                                             texels.bary)
        maps = {"ao": ao}
        if b is not None:
            maps["bent"] = b
        if self.indirect is not None:
            maps["indirect"] = _texel_values(self.mesh, texels, points, self.indirect)
        return TexelValues(maps)


def _validate(data, baked: list, pickers: list, settings) -> dict:
    """The disk model's error, measured with rays at the validation texels (the one place a
    disk bake builds an Embree scene)."""
    from aobake.geometry import face_normals, unit_or_zero
    from aobake.methods.rays.bake import validate_tiles
    from aobake.methods.rays.occluders import Occluders

    frame = LocalFrame.fit(data.positions[np.unique(data.faces)])
    local = frame.to_local(data.positions)
    occluders = Occluders(data, local, unit_or_zero(face_normals(local, data.faces)), frame, settings.occlusion)
    # Texels and the ray cap as for a 16-ray bake of the same texels.
    texels = sum(b.texel_count for b in baked)
    return validate_tiles(baked, pickers, occluders, None, settings, kind="disk model", samples=16,
                          bake_rays=16 * texels)


def _report(inp: BakeInput, model: DiskModel, bounce: IndirectLight, disks: Disks, result: DiskResult, baked: list,
            warnings: dict, validation: dict | None) -> dict:
    bounces = bounce.bounces
    per_pass = result.interactions[: model.passes]
    report = texture_report(inp, "disks", baked, {
        "samples_per_texel": None,
        "rays_traced": 0,
        "disks": {
            "count": disks.count,
            "passes": model.passes,
            "combine": "mean of the last two passes" if model.passes >= 2 else "one pass",
            "threshold": model.threshold,
            "tree_nodes": result.tree_nodes,
            "interactions_per_pass": per_pass,
            "interactions_per_disk": round(per_pass[0] / max(disks.count, 1), 1),
            "bounce_interactions": result.interactions[model.passes] if bounces else 0,
            # Bunnell's disks shadow from their back faces only: an open surface (boundary
            # edges) lets some directions cross no back face, which then count as open.
            "open_edges": int(warnings.get("open_edges", 0)),
        },
        "bounces": bounces,
        "albedo": bounce.albedo if bounces else None,
    }, error=validation.pop("error") if validation is not None else {
        "kind": "model",
        "monte_carlo_standard_error": None,
        "note": "the disk method has no sampling noise: its error is the model's (disk shapes, no exact "
                "visibility, the pass heuristic); with ao in --maps it is measured on a validation sample",
    }, warnings=warnings)
    if validation is not None:
        report["validation"] = validation
    return report
