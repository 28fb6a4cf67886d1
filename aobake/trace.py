"""Occlusion queries against Embree: the one module that imports embreex.

A ``Tracer`` traces in packets as wide as the CPU's vectors through Embree's C API
(``embree.py``) where that library passes its checks, else through embreex's Python API;
both give the same answers (``backend`` says which ran, and the report's ``tracer``).

Embree works in float32. Before the scene is built, positions are moved into a local frame,
re-centred on the bounding box and scaled by a power of two so the box's half-diagonal is
about 1, in float64, and only then rounded. A mesh 1e5 units from the origin, or one 1e-4
units across, therefore keeps the full float32 precision, and the float-ulp ray offsets of
``accumulate`` mean the same thing at every scale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from aobake import embree
from aobake._jit import njit_inline


@dataclass(frozen=True)
class LocalFrame:
    """Affine map world -> local: ``local = (world - centre) * scale``."""

    centre: np.ndarray  # (3,) float64
    scale: float  # a power of two

    @classmethod
    def fit(cls, positions: np.ndarray) -> "LocalFrame":
        return cls._of_bounds(positions.min(axis=0), positions.max(axis=0))

    @classmethod
    def fit_meshes(cls, meshes) -> "LocalFrame":
        """``fit`` to the vertices the faces of ``meshes`` (``MeshData``, None skipped) use,
        without stacking copies of them (a dense high mesh's are 72 MB per 3 M vertices)."""
        from aobake.geometry import used_bounds, used_vertices

        meshes = [m for m in meshes if m is not None]
        bounds = [used_bounds(m.positions, m.faces) for m in meshes]
        lo = np.min([b[0] for b in bounds], axis=0)
        hi = np.max([b[1] for b in bounds], axis=0)
        if len(bounds) > 1 and not (np.all(lo != 0.0) and np.all(hi != 0.0)):
            # Which zero numpy's min keeps depends on its lanes: ask it the same question.
            return cls.fit(np.vstack([m.positions[used_vertices(m.faces, len(m.positions))] for m in meshes]))
        return cls._of_bounds(lo, hi)

    @classmethod
    def _of_bounds(cls, lo: np.ndarray, hi: np.ndarray) -> "LocalFrame":
        centre = 0.5 * (lo + hi)
        half_diag = 0.5 * float(np.linalg.norm(hi - lo))
        if not math.isfinite(half_diag) or half_diag <= 0.0:
            half_diag = 1.0
        return cls(centre=centre, scale=2.0 ** -math.ceil(math.log2(half_diag)))

    def to_local(self, positions: np.ndarray) -> np.ndarray:
        """(n, 3) float64 ``(positions - centre) * scale``, rounded as written, in one new array."""
        local = positions - self.centre
        local *= self.scale
        return local


class Tracer:
    """An Embree scene of the mesh in local coordinates, answering occlusion queries."""

    def __init__(self, local_positions: np.ndarray, faces: np.ndarray, front_normals: np.ndarray | None = None,
                 backend: str | None = None):
        """front_normals : (m, 3) float64 outward unit normals of ``faces`` (the geometric
        normals turned to the side the vertex normals face), needed to tell back faces.
        backend : ``embree.PACKETS`` or ``embree.EMBREEX``; None picks packets where
        ``embree.availability()`` allows."""
        self.front_normals = front_normals
        self.faces = np.asarray(faces, dtype=np.int64)  # what primitive IDs index
        #: (n, 3) float32 the local positions the scene holds (benchmarks rebuild it from them).
        self.vertices = vertices = np.ascontiguousarray(local_positions, dtype=np.float32)
        indices = np.ascontiguousarray(faces, dtype=np.uint32)
        if backend is None:
            backend = embree.PACKETS if embree.availability().packets else embree.EMBREEX
        self.backend = backend
        self._packets = None
        self._scene = None
        if backend == embree.PACKETS:
            # Committed (BVH built) on this thread: workers only ever read it.
            self._packets = embree.PacketScene(vertices, indices)
            return
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self._scene = rtcore_scene.EmbreeScene()
        TriangleMesh(self._scene, vertices, indices)
        # Embree builds its BVH on the first query; do it now, on one thread, so worker
        # threads only ever read a committed scene.
        self.occluded(np.zeros((1, 3), np.float32), np.array([[0.0, 0.0, 1.0]], np.float32), math.inf)

    @property
    def scene_handle(self) -> int | None:
        """The Embree scene for the packet kernels (``embree``), or None with embreex."""
        return self._packets.handle if self._packets is not None else None

    def occluded(self, origins: np.ndarray, directions: np.ndarray, tmax) -> np.ndarray:
        """Whether each ray hits anything within ``tmax``.

        origins, directions : (k, 3) float32, C-contiguous, local frame.
        tmax : float (``math.inf`` = unlimited) or (k,) array of per-ray limits.
        Returns (k,) bool. Releases the GIL while tracing.
        """
        if self._packets is not None:
            return self._packets.occluded(origins, directions, embree.tmax_lanes(tmax, len(origins)))
        return self._scene.run(origins, directions, dists=_dists(tmax, len(origins)), query="OCCLUDED") == 0

    def intersect(self, origins: np.ndarray, directions: np.ndarray, tmax) -> "Hits":
        """The nearest hit of each ray within ``tmax``.

        origins, directions : (k, 3) float32, C-contiguous, local frame.
        tmax : float (``math.inf`` = unlimited) or (k,) array of per-ray limits.
        Releases the GIL while tracing.
        """
        if self._packets is not None:
            prim, t, u, v = self._packets.intersect(origins, directions, embree.tmax_lanes(tmax, len(origins)))
            return Hits(prim=prim, t=t.astype(np.float64), u=u, v=v)
        out = self._scene.run(origins, directions, dists=_dists(tmax, len(origins)), output=True)
        prim = out["primID"].astype(np.int64)
        hit = prim >= 0
        # Embree leaves u, v, t and Ng undefined on a miss: make them harmless.
        t = np.where(hit, out["tfar"], np.inf).astype(np.float64)
        return Hits(prim=prim, t=t, u=np.where(hit, out["u"], 0.0), v=np.where(hit, out["v"], 0.0))

    def distance(self, origins: np.ndarray, directions: np.ndarray, tmax) -> np.ndarray:
        """(k,) float64 distance to the nearest hit within ``tmax``, inf on a miss."""
        if self._packets is not None:
            return self.intersect(origins, directions, tmax).t
        t = self._scene.run(origins, directions, dists=_dists(tmax, len(origins)), query="DISTANCE")
        t = t.astype(np.float64)
        t[t >= _MISS] = np.inf
        if np.ndim(tmax):
            t[t >= np.asarray(tmax, np.float64)] = np.inf
        elif not math.isinf(tmax):
            t[t >= tmax] = np.inf
        return t

    def first_hit_distance(self, origins: np.ndarray, directions: np.ndarray, tmax, *,
                           cull_backfaces: bool = False) -> np.ndarray:
        """(k,) float64 distance to the nearest hit that counts, inf where none within ``tmax``
        (see ``first_hit``)."""
        if not cull_backfaces:
            return self.distance(origins, directions, tmax)
        return self.first_hit(origins, directions, tmax, cull_backfaces=True).t

    def first_hit(self, origins: np.ndarray, directions: np.ndarray, tmax, *,
                  cull_backfaces: bool = False) -> "Hits":
        """The nearest hit of each ray within ``tmax`` that counts.

        cull_backfaces : a hit on a triangle's back (the ray travelling along its outward
            normal) does not count: the ray goes on from just past it, up to
            ``MAX_BACK_FACES`` times (a ray that crosses more back faces than that counts as
            blocked at the last one). ``t`` is then measured from the first origin.
        """
        if not cull_backfaces:
            return self.intersect(origins, directions, tmax)
        front_normals = self.front_normals
        if front_normals is None:
            raise ValueError("cull_backfaces needs a Tracer built with front_normals")
        k = len(origins)
        limit = np.broadcast_to(np.asarray(tmax, np.float64), (k,)).copy()
        travelled = np.zeros(k)
        result = Hits(prim=np.full(k, -1, np.int64), t=np.full(k, np.inf), u=np.zeros(k, np.float32),
                      v=np.zeros(k, np.float32))
        active = np.arange(k)
        o = np.asarray(origins, np.float32)
        d64 = np.asarray(directions, np.float64)
        for layer in range(MAX_BACK_FACES + 1):
            hits = self.intersect(np.ascontiguousarray(o), np.ascontiguousarray(directions[active]),
                                  limit[active] - travelled[active])
            hit = hits.prim >= 0
            dd = d64[active]
            back = hit.copy()
            back[hit] = np.einsum("ij,ij->i", dd[hit], front_normals[hits.prim[hit]]) > 0.0
            counts = hit & ~back
            if layer == MAX_BACK_FACES:
                counts = hit
            done = active[counts]
            result.prim[done] = hits.prim[counts]
            result.t[done] = travelled[done] + hits.t[counts]
            result.u[done], result.v[done] = hits.u[counts], hits.v[counts]
            go_on = back if layer < MAX_BACK_FACES else np.zeros_like(back)
            if not go_on.any():
                break
            # Restart on the far side of the back face: the hit point, pushed off the face
            # along its outward normal (the side the ray is heading to).
            p = o[go_on].astype(np.float64) + hits.t[go_on, None] * dd[go_on]
            o = offset_origins(p, front_normals[hits.prim[go_on]])
            travelled[active[go_on]] += hits.t[go_on]
            active = active[go_on]
        return result


# Wächter & Binder 2019, "A Fast and Robust Method for Avoiding Self-Intersection" (Ray
# Tracing Gems, ch. 6) size the step off the surface: a fixed number of float32 ulps of a
# coordinate, or a fixed absolute step near the origin where ulps vanish. The constants are
# theirs, in the local frame of ``LocalFrame`` where coordinates are at most ~1; the ray
# kernels (``methods/rays/accumulate``, ``lighting/light``) take each point's step from
# ``origin_steps``.
#
# Unlike their method, the origin moves exactly along the geometric normal, by the largest
# of the three per-axis steps. Their per-axis move (each coordinate by its own ulps) turns
# the step away from the normal wherever the coordinates differ in magnitude (by 37 degrees
# at the first speck issue 25 found on spot), and at a texel a few micrometres from a
# concave crease that tilted step crossed the neighbouring face's plane: the origin sat
# inside the mesh and every ray was blocked (the black specks). Along the normal, the origin
# clears its own plane by at least their step (the largest step >= their sum of
# step_a * g_a^2) and a concave neighbour's plane by d sin(beta) + step cos(beta) > 0 (d the
# distance to the shared edge, beta < 90 degrees the angle between the normals); rounding
# the origin to float32 moves it by at most step / 512 per axis. A fold sharper than that
# (normals more than 90 degrees apart, the other face overhanging the texel) is not covered:
# on beetle's unwrap a texel lies 2.6e-6 in front of a face turned 144 degrees from its own,
# and the full step of 7.6e-6 put the origin behind it (AO 0 where a float64 oracle gives
# 0.31; spot's copy displaced 0.25% of its diagonal has one at (332, 276) at 512^2). So the
# move is shortened where it would cross a surface (``origin_steps``): a probe ray from
# PROBE_START of the step above p along the normal, as far as the full step; a hit at t
# makes the step PROBE_START step + t / 2, halfway to the surface met, still clear of the
# texel's own plane by PROBE_START of the step (16 float32 ulps; 1/8 left beetle's two
# thinnest folds, 6e-7 and 1.5e-6 deep, behind the probe's start). Moving each ray along
# itself instead would clear the fold too, but lets rays from a point near a concave crease
# of an open mesh pass through the face across it (tried: tests/scenes.cup's rim did).
#: Where along the step the probe ray starts (a share of the step).
PROBE_START = 1.0 / 16.0

#: Below this |coordinate| the offset is a fixed step rather than ulps.
OFFSET_ORIGIN = 1.0 / 32.0
#: The fixed step near the origin, times the normal.
OFFSET_FLOAT_SCALE = 1.0 / 65536.0
#: Float32 ulps moved per unit of the normal.
OFFSET_INT_SCALE = 256.0

#: Back faces a ray may pass through before it counts as blocked (see ``first_hit_distance``).
MAX_BACK_FACES = 16

# Embree's "no hit" distance for DISTANCE queries.
_MISS = 1e36


def offset_step(points: np.ndarray) -> np.ndarray:
    """(k,) float64: how far a ray origin moves off the surface at each of ``points`` (k, 3)
    float64, local units: the largest over the axes of OFFSET_INT_SCALE float32 ulps of the
    coordinate, or OFFSET_FLOAT_SCALE where |coordinate| < OFFSET_ORIGIN."""
    mag = np.abs(points).astype(np.float32)
    up = (mag.view(np.int32) + np.int32(OFFSET_INT_SCALE)).view(np.float32)
    steps = np.where(np.abs(points) < OFFSET_ORIGIN, OFFSET_FLOAT_SCALE,
                     up.astype(np.float64) - mag.astype(np.float64))
    return steps.max(axis=1)


@njit_inline
def offset_step_at(px, py, pz, bits):
    """``offset_step`` of one point, in compiled code: the same float64. bits : (1,) float32
    scratch (its int32 view turns a float32 into its ulps)."""
    step = -np.inf
    ints = bits.view(np.int32)
    for c in (px, py, pz):
        a = abs(c)
        if a < OFFSET_ORIGIN:
            s = OFFSET_FLOAT_SCALE
        else:
            bits[0] = a
            mag = np.float64(bits[0])
            ints[0] += np.int32(OFFSET_INT_SCALE)
            s = np.float64(bits[0]) - mag
        step = max(step, s)
    return step


def origin_steps(tracer: "Tracer", points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(k,) float64 how far to move the ray origins of surface points (k, 3) float64 along
    their unit geometric normals (k, 3) float64, local units: ``offset_step``, shortened
    where a probe ray finds a surface within it (see the comment above)."""
    steps = offset_step(points)
    if not len(steps):
        return steps
    origins = np.ascontiguousarray(points + (PROBE_START * steps)[:, None] * normals, dtype=np.float32)
    dirs = np.ascontiguousarray(normals, dtype=np.float32)
    reach = (1.0 - PROBE_START) * steps
    crossed = np.flatnonzero(tracer.occluded(origins, dirs, reach))
    if len(crossed):
        t = tracer.intersect(np.ascontiguousarray(origins[crossed]), np.ascontiguousarray(dirs[crossed]),
                             reach[crossed]).t
        steps[crossed] = PROBE_START * steps[crossed] + 0.5 * np.minimum(t, reach[crossed])
    return steps


def offset_origins(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Ray origins off the surface: points (k, 3) float64 moved along their unit normals
    (k, 3) by ``offset_step`` (see the comment above). Returns (k, 3) float32."""
    return (points + offset_step(points)[:, None] * normals).astype(np.float32)


@dataclass
class Hits:
    """Nearest hits. prim : (k,) int64 triangle index into the tracer's faces, -1 = miss.
    t : (k,) float64 distance (inf on a miss).  u, v : (k,) float32 barycentrics of vertices
    1 and 2 (the point is (1 - u - v) p0 + u p1 + v p2)."""

    prim: np.ndarray
    t: np.ndarray
    u: np.ndarray
    v: np.ndarray


def _dists(tmax, k: int):
    """embreex's ``dists``: None (unlimited), a scalar, or a fresh float32 array it may overwrite."""
    if np.ndim(tmax) == 0:
        return None if math.isinf(tmax) else float(tmax)
    d = np.array(tmax, dtype=np.float32).reshape(k)
    # float32 overflow of huge limits means unlimited, as Embree's own default of 1e37 does.
    return np.minimum(np.nan_to_num(d, posinf=1e37), np.float32(1e37))
