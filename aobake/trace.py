"""Occlusion queries against Embree: the one module that imports embreex.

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


@dataclass(frozen=True)
class LocalFrame:
    """Affine map world -> local: ``local = (world - centre) * scale``."""

    centre: np.ndarray  # (3,) float64
    scale: float  # a power of two

    @classmethod
    def fit(cls, positions: np.ndarray) -> "LocalFrame":
        lo = positions.min(axis=0)
        hi = positions.max(axis=0)
        centre = 0.5 * (lo + hi)
        half_diag = 0.5 * float(np.linalg.norm(hi - lo))
        if not math.isfinite(half_diag) or half_diag <= 0.0:
            half_diag = 1.0
        return cls(centre=centre, scale=2.0 ** -math.ceil(math.log2(half_diag)))

    def to_local(self, positions: np.ndarray) -> np.ndarray:
        return (positions - self.centre) * self.scale


class Tracer:
    """An Embree scene of the mesh in local coordinates, answering occlusion queries."""

    def __init__(self, local_positions: np.ndarray, faces: np.ndarray):
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self._scene = rtcore_scene.EmbreeScene()
        TriangleMesh(self._scene, np.ascontiguousarray(local_positions, dtype=np.float32),
                     np.ascontiguousarray(faces, dtype=np.uint32))
        # Embree builds its BVH on the first query; do it now, on one thread, so worker
        # threads only ever read a committed scene.
        self.occluded(np.zeros((1, 3), np.float32), np.array([[0.0, 0.0, 1.0]], np.float32), math.inf)

    def occluded(self, origins: np.ndarray, directions: np.ndarray, tmax: float) -> np.ndarray:
        """Whether each ray hits anything within ``tmax``.

        origins, directions : (k, 3) float32, C-contiguous, local frame.
        Returns (k,) bool. Releases the GIL while tracing.
        """
        dists = None if math.isinf(tmax) else float(tmax)
        return self._scene.run(origins, directions, dists=dists, query="OCCLUDED") == 0
