"""High-to-low projection: which point of the high-poly surface each low-poly texel bakes.

For every low-poly texel (a low face and barycentrics, from ``raster``) the high mesh is
searched along one line through the low surface point P, in both directions:

* without a cage (``--cage-distance FRONT[,REAR]``): along the interpolated, normalised low
  normal N, from FRONT in front of the low surface to REAR behind it;
* with a cage (``--cage CAGE_MESH``, the low mesh with its vertices moved): along the
  direction from P to the cage point C at the same barycentrics, from C (|C - P| in front)
  to REAR behind. Where the cage touches the low surface (C == P) there is no direction to
  take, and the cage-less line is used instead.

**Nearest hit.** Two rays leave P, one outwards up to the front limit and one inwards up
to the rear limit, and the texel bakes the nearer of the two hits (a tie goes to the
front): the high surface that corresponds to the low one is the one closest to it.
Taking the first surface met from the cage instead (the
outermost, as a bare ray from the cage does) picks a far surface whenever the cage reaches
past a fold of the high mesh: on a subdivided, displaced spot at the default cage, a wedge of
the head baked the underside of the ear in front of it (issue 25). Each ray starts ``_STANDOFF``
(2^-16 local units, about 128 float32 ulps at the local frame's unit scale) on the other
side of P and reaches ``_STANDOFF`` past its limit, so a high surface exactly at P (the
low mesh baked onto itself) or exactly at a limit is hit at a small positive t instead of
being lost to the float32 rounding of the origin.

**Buried surfaces.** Where the high mesh passes through itself (a part sunk into another,
a displaced copy whose offsets cross), the nearest surface can lie inside the high solid and
bakes dark, as it is. On a copy of spot subdivided twice and moved 0.01 along its normals,
the ear's underside, displaced towards the head, sinks into the head's displaced surface
near the ear's root (docs/benchmarks.md counts those texels).

Either side of a high triangle counts as a hit, unless ``high_front`` is given
(``--ignore-backfaces``): then a high face counts only where its outward side faces the
way the low surface does, whichever of the two rays meets it (``_facing_out``), so the
inside of a high shell is never baked.

**Ambiguous texels.** The choice is called ambiguous when another high surface, distinct
from the chosen one (more than 2 ``_STANDOFF`` from it), lies no farther than twice the
chosen hit's distance from P: on the other side (the other ray's hit), or beyond the
chosen hit on the same side (a third, short ray from just past it). Such texels are
counted (``Projection.ambiguous``; the report's ``projection_ambiguous`` warning), as a
hint that the cage is too large or the high mesh folds close to the low surface.

**Matching names** (``match_names``): a part pairs by its *stem*. A part name is lowercased
and trimmed; then, until it ends in a tag, a mesh-file extension (``.obj``, ``.fbx``...) or
a copy suffix (Blender's ``.001``, trimesh's ``_1`` for repeated node names) is stripped
from its end. A name ending in ``_low`` or ``_lo`` (low mesh) or ``_high`` or ``_hi`` (high
mesh) has the rest as its stem: ``Wheel_Low.001`` and ``wheel_high_1`` pair as ``wheel``.
Low texels of a stem project only onto high parts of the same stem (one Embree scene per
group). Low parts without a partner (no tag, or no high part of that stem) project onto the
high parts without a partner (the default group); if there are none, their texels miss.
Without ``match_names`` every texel projects onto the whole high mesh.

Everything is in the local frame of ``trace.LocalFrame``, fitted once over the low, high
and cage meshes together, so the three meet in the same float32 coordinates; FRONT and
REAR are in local units (world distance times ``LocalFrame.scale``).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import re
from dataclasses import dataclass

import numpy as np

from aobake._jit import timed
from aobake.core.raster import SurfacePoints, TexelSet
from aobake.errors import InputError, SettingsError
from aobake.formats.registry import FOREIGN_MESH_SUFFIXES, MESH_SUFFIXES
from aobake.geometry import MeshData, face_normals, outward_normals, unit_or_zero, used_vertices
from aobake.parallel import run_chunks
from aobake.settings import BakeSettings

# Rays per Embree call: the same trade-off as ``accumulate.RAYS_PER_CHUNK`` (about 30 MB
# of float64 temporaries per chunk), so projecting a 4M-texel band stays flat in memory.
RAYS_PER_CHUNK = 1 << 18

# How far beyond its nominal limits each ray reaches, in local units (see the docstring).
_STANDOFF = 2.0 ** -16

# Below this |C - P| (local units) the cage gives no usable direction: it is under the
# float32 resolution of the origin (about 6e-8 at unit coordinates) with margin.
_MIN_CAGE_GAP = 1e-7

# A low point on (or within this barycentric share of) an edge of its face whose rays both
# miss is tried once more, moved this share of the way to the face's centroid. A texel at a
# chart's border is clamped onto the edge of its face (``raster``), and that edge is shared
# with the face across the seam; in a high mesh with the same edge (the low mesh itself, a
# displaced copy) the rays then run exactly along the edge of two triangles, where Embree's
# fast triangle test (no robust flag) can miss both: 50 of spot's 132,343 texels at 512 on a
# displaced copy of itself did. Moved ~1e-3 of the face's size inside, a few hundred float32
# ulps clear of the edge, they hit; the point moves by a small fraction of a texel, and only
# where there was no answer.
_INSET = 2.0 ** -10

# Extensions a part named after its file may carry (trimesh names single-mesh PLY/STL/OBJ
# parts after the file; DCC tools name imported parts after files aobake does not read).
_MESH_EXTENSIONS = MESH_SUFFIXES + FOREIGN_MESH_SUFFIXES
_TAGGED = re.compile(r"^(?P<stem>.*\S)_(?P<tag>low|lo|high|hi)$")
_COPY_SUFFIX = re.compile(r"(\.\d+|_\d+)$")
_LOW_TAGS = ("low", "lo")


@dataclass
class Projection:
    """Where each low texel lands on the high mesh.

    face : (k,) int64
        High face hit (index into the high mesh's faces), -1 where the projection missed.
    bary : (k, 3) float64
        Barycentrics of the hit on that face, weights of its vertices in MeshData face order
        (p0, p1, p2), each >= 0, summing to 1; zeros on a miss.
    hit : (k,) bool
        Whether the projection found high surface.
    distance : (k,) float64
        Signed offset of the hit from the low surface along the ray, local units: positive
        in front of (outside) the low surface, negative behind it; 0 on a miss (``hit`` is
        the truth, no NaN is ever returned).
    ambiguous : (k,) bool
        Whether another high surface, distinct from the hit, lies within twice the hit's
        |distance| of the low point (module docstring); False on a miss.
    counts : dict
        JSON-ready summary for the report: ``texels``, ``hits``, ``misses``, ``ambiguous``
        and ``groups``, a list of {``name`` (the stem; "" for the default group),
        ``low_parts``, ``high_parts``, ``texels``, ``misses``}.
    """

    face: np.ndarray
    bary: np.ndarray
    hit: np.ndarray
    distance: np.ndarray
    ambiguous: np.ndarray
    counts: dict

    @property
    def misses(self) -> int:
        return int(self.counts["misses"])

    def points(self, high_local: np.ndarray, high_faces: np.ndarray) -> np.ndarray:
        """(k, 3) float64 hit points on the high mesh (zeros on a miss)."""
        f = np.where(self.hit, self.face, 0)
        if len(high_faces) == 0:
            return np.zeros((len(f), 3))
        return np.einsum("kc,kcd->kd", self.bary, high_local[high_faces[f]])


def pair_key(name: str) -> tuple[str, str] | None:
    """(stem, "low" | "high") of a part name that ends in a low or high tag, else None.

    See the module docstring for the rule; e.g. ``"Wheel_Low.001"`` -> ("wheel", "low"),
    ``"wheel_hi.obj"`` -> ("wheel", "high"), ``"wheel"`` -> None.
    """
    s = str(name).strip().lower()
    while s:
        m = _TAGGED.match(s)
        if m:
            return m["stem"], ("low" if m["tag"] in _LOW_TAGS else "high")
        stripped = next((s[: -len(e)] for e in _MESH_EXTENSIONS if s.endswith(e)), None)
        if stripped is None:
            stripped = _COPY_SUFFIX.sub("", s)
        if stripped == s:
            return None
        s = stripped.rstrip()
    return None


@dataclass(frozen=True)
class Cage:
    """The cage mesh of a projection, in the local frame.

    local : (nc, 3) float64 cage vertices.
    faces : (m, 3) int64 or None (= the low mesh's faces). The cage must be the low mesh with
        moved vertices: the same faces in the same order; its vertices may be split
        differently (e.g. exported without UVs) as long as every low vertex moves to one
        place. Otherwise ``InputError`` naming ``name``.
    name : what the errors call it (its file).
    """

    local: np.ndarray
    faces: np.ndarray | None = None
    name: str = "cage"


@dataclass(frozen=True)
class Parts:
    """The parts of the low and high meshes, for the report's groups and ``match``.

    low, high : (m,) and (mh,) int32 or None, the part of each low and high face (indices
    into ``low_names``, ``high_names``).  match : pair ``*_low``/``*_high`` parts by name
    (module docstring); otherwise every texel projects onto the whole high mesh.
    """

    low: np.ndarray | None = None
    high: np.ndarray | None = None
    low_names: tuple | list = ()
    high_names: tuple | list = ()
    match: bool = False


@dataclass
class _Lines:
    """One projection's inputs as every chunk reads them, and its outputs, which each chunk
    writes at its own texels only.

    low_local (n, 3) float64, low_normals (n, 3) float64, low_faces (m, 3) int64, low_fn
    (m, 3) float64 unit geometric normals; cage_corners (m, 3, 3) float64 or None;
    texel_face (k,) int64, texel_bary (k, 3) float64; front, rear in local units; facing:
    only facing high faces count. face (k,) int64, bary (k, 3) float64, distance (k,)
    float64, ambiguous (k,) bool as in ``Projection``.
    """

    low_local: np.ndarray
    low_normals: np.ndarray
    low_faces: np.ndarray
    low_fn: np.ndarray
    cage_corners: np.ndarray | None
    texel_face: np.ndarray
    texel_bary: np.ndarray
    front: float
    rear: float
    facing: bool
    face: np.ndarray
    bary: np.ndarray
    distance: np.ndarray
    ambiguous: np.ndarray


def project(low_local, low_normals, low_faces, texel_face, texel_bary, high_local, high_faces, *,
            front: float, rear: float, cage: Cage | None = None, parts: Parts | None = None, threads: int = 1,
            tracers: dict | None = None, high_front: np.ndarray | None = None) -> Projection:
    """Project every low texel onto the high mesh (see the module docstring).

    low_local : (n, 3) float64, low vertices in the local frame.
    low_normals : (n, 3) float64 unit low shading normals (zero rows allowed: the face's
        geometric normal is used where the interpolated normal vanishes).
    low_faces : (m, 3) int64.
    texel_face : (k,) int64 low face of each texel.  texel_bary : (k, 3) float64.
    high_local : (nh, 3) float64, high vertices in the same local frame.
    high_faces : (mh, 3) int64.
    front, rear : float >= 0, local units: how far in front of / behind the low surface the
        ray looks (with a cage, ``front`` is only used where the cage touches the surface).
    cage : the cage, or None.  parts : the meshes' parts and whether they pair by name (None:
        one part each, not matched).
    threads : Embree calls in flight at once (each releases the GIL).
    tracers : a dict kept by the caller across calls with the same meshes (bands of one
        bake): the Embree scene of each group is built once and kept in it, by group name.
    high_front : (mh, 3) float64 outward unit normals of the high faces, or None. When given,
        only high faces facing the way the low surface does are hit: the
        ``--ignore-backfaces`` rule applied to projection (module docstring).

    Returns a ``Projection`` aligned with the texels. The stages: the lines (``_lines``),
    the groups (``_groups``), one chunk of texels of one group after another on ``threads``
    (``_group_chunks``, ``_project_chunk``), the counts (``_counts``).
    """
    parts = Parts() if parts is None else parts
    lines = _lines(low_local, low_normals, low_faces, texel_face, texel_bary, front, rear, cage,
                   facing=high_front is not None)
    high_local = np.asarray(high_local, dtype=np.float64)
    high_faces = np.asarray(high_faces, dtype=np.int64).reshape(-1, 3)
    groups, texel_group = _groups(lines.low_faces, lines.texel_face, high_faces, parts.low, parts.high,
                                  parts.low_names, parts.high_names, parts.match)
    jobs = _group_chunks(groups, texel_group, high_local, high_faces, high_front, tracers)
    # Each chunk writes only its own texels' slots, so the result does not depend on the
    # order the chunks finish in.
    for _ in run_chunks(lambda *job: _project_chunk(lines, *job), jobs, threads):
        pass
    hit = lines.face >= 0
    return Projection(face=lines.face, bary=lines.bary, hit=hit, distance=lines.distance, ambiguous=lines.ambiguous,
                      counts=_counts(groups, texel_group, hit, lines.ambiguous))


def _lines(low_local, low_normals, low_faces, texel_face, texel_bary, front: float, rear: float, cage: Cage | None,
           facing: bool) -> _Lines:
    """The inputs checked and converted, the cage's corners, and empty outputs."""
    for label, value in (("front", front), ("rear", rear)):
        if not (math.isfinite(value) and value >= 0.0):
            raise SettingsError(f"cage distance {label} must be a finite number >= 0, got {value!r}")
    low_local = np.asarray(low_local, dtype=np.float64)
    low_faces = np.asarray(low_faces, dtype=np.int64)
    texel_face = np.asarray(texel_face, dtype=np.int64)
    k = len(texel_face)
    cage_corners = None
    if cage is not None:
        cage_corners = _cage_corners(low_local, low_faces, np.asarray(cage.local, dtype=np.float64),
                                     None if cage.faces is None else np.asarray(cage.faces, dtype=np.int64),
                                     cage.name)
    # Geometric normals stand in where the interpolated shading normal vanishes.
    low_fn = unit_or_zero(face_normals(low_local, low_faces))
    return _Lines(low_local, low_normals, low_faces, low_fn, cage_corners, texel_face,
                  np.asarray(texel_bary, dtype=np.float64), front, rear, facing, face=np.full(k, -1, np.int64),
                  bary=np.zeros((k, 3), np.float64), distance=np.zeros(k, np.float64), ambiguous=np.zeros(k, bool))


def _group_chunks(groups: list[dict], texel_group: np.ndarray, high_local: np.ndarray, high_faces: np.ndarray,
                  high_front: np.ndarray | None, tracers: dict | None) -> list[tuple]:
    """(inward tracer, outward tracer, high faces (mh_g,) int64, texels (c,) int64) per chunk
    of at most ``RAYS_PER_CHUNK`` texels of each group; each group's scene built once
    (kept in ``tracers``, when given)."""
    from aobake.trace import Tracer

    jobs = []
    for g, group in enumerate(groups):
        texels = np.flatnonzero(texel_group == g)
        if len(texels) == 0 or len(group["high_index"]) == 0:
            continue  # nothing to trace, or nothing to hit: those texels stay misses
        tracer = None if tracers is None else tracers.get(group["name"])
        if tracer is None:
            idx = group["high_index"]
            tracer = Tracer(high_local, high_faces[idx], None if high_front is None else high_front[idx])
            if tracers is not None:
                tracers[group["name"]] = tracer
        outward = _facing_out(tracer) if high_front is not None else tracer
        for lo in range(0, len(texels), RAYS_PER_CHUNK):
            jobs.append((tracer, outward, group["high_index"], texels[lo: lo + RAYS_PER_CHUNK]))
    return jobs


def _project_chunk(lines: _Lines, inward, outward, high_index: np.ndarray, texels: np.ndarray,
                   inset: bool = False) -> None:
    """Project ``texels`` (c,) int64 of one group into ``lines``' outputs; a point on an edge
    of its face whose rays both miss is tried once more moved ``_INSET`` inside (``inset``)."""
    tb = lines.texel_bary[texels]
    if inset:
        tb = (1.0 - _INSET) * tb + _INSET / 3.0
    p, u, reach_front, reach_rear, ok = _rays(lines.low_local, lines.low_normals, lines.low_faces, lines.low_fn,
                                              lines.cage_corners, lines.texel_face[texels], tb, lines.front,
                                              lines.rear)
    if not ok.any():
        return
    sel, p, u, reach_front, reach_rear = texels[ok], p[ok], u[ok], reach_front[ok], reach_rear[ok]
    found, d1, prim, hu, hv, amb = _nearest_hits(inward, outward, p, u, reach_front, reach_rear, lines.facing)
    # Embree's (u, v) weigh vertices 1 and 2; float32 rounding can leave 1 - u - v a hair
    # below 0, so clamp and renormalise to keep the weights a true convex combination.
    b = np.clip(np.stack([1.0 - hu - hv, hu, hv], 1)[found], 0.0, 1.0)
    b /= np.maximum(b.sum(1, keepdims=True), 1e-300)
    lines.face[sel[found]] = high_index[prim[found]]
    lines.bary[sel[found]] = b
    lines.distance[sel[found]] = d1[found]
    lines.ambiguous[sel] = amb
    on_edge = ~found & (lines.texel_bary[sel].min(axis=1) < _INSET)
    if not inset and on_edge.any():
        _project_chunk(lines, inward, outward, high_index, sel[on_edge], inset=True)


def _nearest_hits(inward, outward, p, u, reach_front, reach_rear, cull):
    """The nearest hit on either side of each P: (found, signed distance d1, primitive,
    Embree u, v, ambiguous), one entry per ray; ``cull`` counts only facing high faces."""
    # One ray out of the low surface and one into it, each starting _STANDOFF on the other
    # side of P so that high surface at P itself is found by both.
    d_out, hits_out = _cast(outward, p - _STANDOFF * u, u, reach_front + 2.0 * _STANDOFF, cull)
    d_in, hits_in = _cast(inward, p + _STANDOFF * u, -u, reach_rear + 2.0 * _STANDOFF, cull)
    d_out -= _STANDOFF
    d_in = _STANDOFF - d_in  # negative behind the low surface
    take_out = np.abs(d_out) <= np.abs(d_in)  # the nearer; a tie goes to the front
    d1 = np.where(take_out, d_out, d_in)
    d_other = np.where(take_out, d_in, d_out)
    found = np.isfinite(d1)
    # Ambiguous: another distinct surface (more than 2 _STANDOFF away from the chosen
    # one) no farther from P than twice the chosen one, on the other side ...
    amb = found & np.isfinite(d_other) & (np.abs(d_other) <= 2.0 * np.abs(d1)) & \
        (np.abs(d_other - d1) > 2.0 * _STANDOFF)
    # ... or on the same side, beyond it: a short third ray from 2 _STANDOFF past the chosen
    # hit (at ``a`` along the chosen ray's direction) to twice its distance from P.
    sign = np.where(take_out, 1.0, -1.0)
    a = sign * d1
    reach = np.where(take_out, reach_front, reach_rear) + _STANDOFF
    span = np.minimum(2.0 * np.abs(d1), reach) - (a + 2.0 * _STANDOFF)
    third = found & ~amb & (span > 0.0)
    for tracer, mine in ((outward, third & take_out), (inward, third & ~take_out)):
        if mine.any():
            along = sign[mine, None] * u[mine]
            t, _ = _cast(tracer, p[mine] + (a[mine] + 2.0 * _STANDOFF)[:, None] * along, along, span[mine], cull)
            amb[mine] |= np.isfinite(t)
    prim = np.where(take_out, hits_out.prim, hits_in.prim)
    hu = np.where(take_out, hits_out.u, hits_in.u).astype(np.float64)
    hv = np.where(take_out, hits_out.v, hits_in.v).astype(np.float64)
    return found, d1, prim, hu, hv, amb


def _counts(groups: list[dict], texel_group: np.ndarray, hit: np.ndarray, ambiguous: np.ndarray) -> dict:
    """``Projection.counts``: the totals and each group's."""
    k = len(hit)
    summary = []
    for g, group in enumerate(groups):
        in_group = texel_group == g
        summary.append({"name": group["name"], "low_parts": group["low_parts"], "high_parts": group["high_parts"],
                        "texels": int(in_group.sum()), "misses": int((in_group & ~hit).sum())})
    return {"texels": k, "hits": int(hit.sum()), "misses": int(k - hit.sum()), "ambiguous": int(ambiguous.sum()),
            "groups": summary}


def _cast(tracer, origins, directions, length, cull):
    """(distances (c,) float64, inf on a miss, and the ``Hits``) of rays from ``origins`` along
    unit ``directions`` (c, 3) float64 up to ``length`` (c,)."""
    hits = tracer.first_hit(np.ascontiguousarray(origins, np.float32), np.ascontiguousarray(directions, np.float32),
                            length, cull_backfaces=cull)
    t = np.where((hits.prim >= 0) & np.isfinite(hits.t), hits.t, np.inf)
    return t, hits


def _facing_out(tracer):
    """The tracer's scene with its faces' outward normals reversed, for rays leaving the low
    surface: ``--ignore-backfaces`` keeps the high faces that face the way the low surface
    does, which an outgoing ray meets from behind."""
    flipped = copy.copy(tracer)  # shares the Embree scene, which is only read
    flipped.front_normals = -tracer.front_normals
    return flipped


def _rays(low_local, low_normals, low_faces, low_fn, cage_corners, tf, tb, front, rear):
    """The projection line of texels (faces ``tf`` (c,), barycentrics ``tb`` (c, 3)).

    Returns the low points P (c, 3) float64, the unit outward directions (c, 3) float64 (the
    low normal, or towards the cage point), how far to look in front of and behind P along
    them, (c,) float64 each, and (c,) bool: whether a ray can be cast at all.
    """
    corners = low_faces[tf]
    p = np.einsum("kc,kcd->kd", tb, low_local[corners])
    n = unit_or_zero(np.einsum("kc,kcd->kd", tb, low_normals[corners]))
    flat = ~np.any(n != 0.0, axis=1)
    n[flat] = low_fn[tf[flat]]  # still zero for a degenerate face with zero normals: no ray
    no_dir = ~np.any(n != 0.0, axis=1)

    reach_front = np.full(len(tf), float(front))
    reach_rear = np.full(len(tf), float(rear))
    if cage_corners is not None:
        c = np.einsum("kc,kcd->kd", tb, cage_corners[tf])
        gap_vec = c - p
        gap = np.linalg.norm(gap_vec, axis=1)
        use = np.isfinite(gap) & (gap > _MIN_CAGE_GAP)
        n[use] = gap_vec[use] / gap[use, None]
        reach_front[use] = gap[use]
        no_dir &= ~use  # the cage gives a direction where the normal has none
    bad = no_dir | ~np.all(np.isfinite(p), axis=1) | ~np.all(np.isfinite(n), axis=1)
    p[bad] = 0.0
    n[bad] = (0.0, 0.0, 1.0)
    return p, n, reach_front, reach_rear, ~bad


def _cage_corners(low_local, low_faces, cage_local, cage_faces, cage_name) -> np.ndarray:
    """Cage positions at each low face's corners, (m, 3, 3) float64; checks the topology."""
    m, n = len(low_faces), len(low_local)
    if cage_local.ndim != 2 or cage_local.shape[1] != 3:
        raise InputError(f"{cage_name}: cage vertices have shape {cage_local.shape}, expected (n, 3)")
    if cage_faces is None:
        if len(cage_local) != n:
            raise InputError(f"{cage_name}: the cage has {len(cage_local)} vertices, the low mesh {n}; "
                             "export the cage from the low mesh with only its vertices moved")
        return cage_local[low_faces]
    cage_faces = cage_faces.reshape(-1, 3) if cage_faces.size else cage_faces.reshape(0, 3)
    if len(cage_faces) != m:
        raise InputError(f"{cage_name}: the cage has {len(cage_faces)} triangles, the low mesh {m}; "
                         "export the cage from the low mesh with only its vertices moved")
    if len(cage_faces) and (cage_faces.min() < 0 or cage_faces.max() >= len(cage_local)):
        raise InputError(f"{cage_name}: cage faces index missing vertices; the file is corrupt")
    corners = cage_local[cage_faces]
    if len(cage_local) == n and np.array_equal(cage_faces, low_faces):
        return corners
    # Vertices may be split differently (UV seams, hard edges), but the same triangles in the
    # same order must move every low vertex to one place and come from one low position for
    # every cage vertex; re-ordered or different triangles fail one of the two.
    low_idx = low_faces.reshape(-1)
    cage_idx = cage_faces.reshape(-1)
    cage_pos = corners.reshape(-1, 3)
    low_pos = low_local[low_idx]
    for idx, pos, what in ((low_idx, cage_pos, "low"), (cage_idx, low_pos, "cage")):
        ref = np.zeros((max(n, len(cage_local)), 3))
        ref[idx] = pos
        bad = np.flatnonzero(np.any(np.abs(ref[idx] - pos) > 1e-9 * (1.0 + np.abs(pos)), axis=1))
        if len(bad):
            f = int(bad[0] // 3)
            raise InputError(f"{cage_name}: triangle {f} of the cage does not match the low mesh's (a {what} "
                             "vertex would sit in two places); the cage must have the low mesh's triangles "
                             "in the same order")
    return corners


def _groups(low_faces, texel_face, high_faces, low_part, high_part, low_names, high_names, match_names):
    """Projection groups and the group of every texel.

    Returns (groups, texel_group (k,) int64): each group a dict with ``name``, ``low_parts``
    and ``high_parts`` (names) and ``high_index`` (mh_g,) int64 high faces it may hit.
    """
    every_high = np.arange(len(high_faces), dtype=np.int64)
    if not match_names:
        group = {"name": "", "low_parts": list(map(str, low_names)), "high_parts": list(map(str, high_names)),
                 "high_index": every_high}
        return [group], np.zeros(len(texel_face), np.int64)

    low_names = list(map(str, low_names))
    high_names = list(map(str, high_names))
    low_part = np.zeros(len(low_faces), np.int64) if low_part is None else np.asarray(low_part, np.int64)
    high_part = np.zeros(len(high_faces), np.int64) if high_part is None else np.asarray(high_part, np.int64)

    # A part without a name (fewer names than parts) pairs with nothing.
    def key(names, i, side):
        kk = pair_key(names[i]) if 0 <= i < len(names) else None
        return kk[0] if kk is not None and kk[1] == side else None

    n_low = max(len(low_names), int(low_part.max()) + 1 if len(low_part) else 0)
    n_high = max(len(high_names), int(high_part.max()) + 1 if len(high_part) else 0)
    low_stem = [key(low_names, i, "low") for i in range(n_low)]
    high_stem = [key(high_names, i, "high") for i in range(n_high)]
    paired = sorted(set(s for s in low_stem if s is not None) & set(s for s in high_stem if s is not None))

    def name_of(names, i):
        return names[i] if i < len(names) else f"part {i}"

    groups = []
    part_group = np.zeros(n_low, np.int64)
    for stem in paired + [None]:  # the default group (unpaired parts) last
        lows = [i for i in range(n_low) if (low_stem[i] == stem if stem is not None else low_stem[i] not in paired)]
        highs = [i for i in range(n_high)
                 if (high_stem[i] == stem if stem is not None else high_stem[i] not in paired)]
        part_group[lows] = len(groups)
        groups.append({"name": stem or "", "low_parts": [name_of(low_names, i) for i in lows],
                       "high_parts": [name_of(high_names, i) for i in highs],
                       "high_index": every_high[np.isin(high_part, highs)]})
    return groups, part_group[low_part[texel_face]]


#: Default reach of the high-to-low rays in front of and behind the low surface, as a
#: fraction of the low mesh's bounding-box diagonal.
DEFAULT_CAGE_FRACTION = 0.02


class Projector:
    """High-to-low: moves each band's low texels onto the high mesh (``project``, above)."""

    def __init__(self, low: MeshData, low_local, high: MeshData, high_local, cage: MeshData | None, frame,
                 settings: BakeSettings, timings: dict[str, float]):
        """low_local, high_local : (n, 3) float64 positions in the shared ``frame``.
        timings : the bake's; the projecting adds its seconds to ``"project"`` (``_jit.timed``)."""
        s = settings
        used = low.positions[used_vertices(low.faces, len(low.positions))]
        diagonal = float(np.linalg.norm(used.max(axis=0) - used.min(axis=0)))
        self.front = s.cage_front if s.cage_front is not None else DEFAULT_CAGE_FRACTION * diagonal
        self.rear = s.cage_rear if s.cage_rear is not None else self.front
        self.low, self.low_local, self.high, self.high_local = low, low_local, high, high_local
        self.cage = cage
        self.cage_lines = (None if cage is None else
                           Cage(frame.to_local(cage.positions), cage.faces, name=s.cage or "cage"))
        self.parts = Parts(low.part, high.part, low.part_names, high.part_names, match=s.match_names)
        self.scale = frame.scale
        self.settings = settings
        self.timings = timings
        timings.setdefault("project", 0.0)
        self.counts: dict = {}
        self.ambiguous_texels = 0  # texels with an ambiguous point (``Projection.ambiguous``)
        self.tracers: dict = {}  # Embree scenes of the projection groups, built once per bake
        self.high_front = None
        if s.ignore_backfaces:
            self.high_front = outward_normals(high, unit_or_zero(face_normals(high_local, high.faces)))

    def apply(self, texels: TexelSet) -> tuple[TexelSet, np.ndarray]:
        """(texels on the high mesh, linear indices of the texels that missed)."""
        with timed(self.timings, "project"):
            return self._apply(texels)

    def _apply(self, texels: TexelSet) -> tuple[TexelSet, np.ndarray]:
        dc = dataclasses
        low, high, s = self.low, self.high, self.settings
        if texels.positions is None:
            face, bary = texels.face, texels.bary
        else:
            face, bary = texels.positions.face, texels.positions.bary
        proj = project(self.low_local, low.normals, low.faces, face, bary, self.high_local, high.faces,
                       front=self.front * self.scale, rear=self.rear * self.scale, cage=self.cage_lines,
                       parts=self.parts, threads=s.thread_count, tracers=self.tracers, high_front=self.high_front)
        self._add_counts(proj.counts)
        if texels.positions is None:
            self.ambiguous_texels += int(proj.ambiguous.sum())
            hit = proj.hit
            out = dc.replace(texels, index=texels.index[hit], face=proj.face[hit], bary=proj.bary[hit],
                             frame_face=texels.face[hit], frame_bary=texels.bary[hit],
                             height=proj.distance[hit] / self.scale)
        else:
            # A texel keeps the points that hit; it misses when none does.
            start = texels.positions.start
            owner = np.repeat(np.arange(texels.count), np.diff(start))
            self.ambiguous_texels += int(np.count_nonzero(np.bincount(owner[proj.ambiguous], minlength=texels.count)))
            keep = proj.hit
            counts = np.bincount(owner[keep], minlength=texels.count)
            hit = counts > 0
            new_start = np.concatenate([[0], np.cumsum(counts[hit])]).astype(np.int64)
            pf, pb = proj.face[keep], proj.bary[keep]
            height = np.bincount(owner[keep], proj.distance[keep], minlength=texels.count)[hit] / counts[hit]
            out = dc.replace(texels, index=texels.index[hit], face=pf[new_start[:-1]], bary=pb[new_start[:-1]],
                             positions=SurfacePoints(new_start, pf, pb), frame_face=texels.face[hit],
                             frame_bary=texels.bary[hit], height=height / self.scale)
        return out, texels.index[~hit]

    def _add_counts(self, counts: dict) -> None:
        for key in ("texels", "hits", "misses", "ambiguous"):
            self.counts[key] = self.counts.get(key, 0) + int(counts.get(key, 0))
        groups = self.counts.setdefault("groups", {})
        for g in counts.get("groups", []):
            entry = groups.setdefault(g["name"], {**g, "texels": 0, "misses": 0})
            entry["texels"] += g["texels"]
            entry["misses"] += g["misses"]

    def summary(self, missed_texels: int) -> dict:
        s = self.settings
        return {
            "high": s.high, "high_triangles": int(self.high.face_count), "cage": s.cage,
            "cage_front": self.front, "cage_rear": self.rear, "match_names": s.match_names,
            # Points (several per texel when supersampling) and texels with no point on the high mesh.
            "points": self.counts.get("texels", 0), "points_missed": self.counts.get("misses", 0),
            "texels_missed": missed_texels,
            # Points, and texels with any such point, where another high surface was nearly as near.
            "points_ambiguous": self.counts.get("ambiguous", 0), "texels_ambiguous": self.ambiguous_texels,
            "groups": list(self.counts.get("groups", {}).values()),
        }


#: Default reach of the high-to-low rays in front of and behind the low surface, as a
#: fraction of the low mesh's bounding-box diagonal.
DEFAULT_CAGE_FRACTION = 0.02
