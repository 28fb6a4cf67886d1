"""What the rays can hit: the Embree scene(s) and the occlusion rules of a bake.

One setup for every ray kind: the texel bake, the per-vertex bake, the bounce pre-pass and
the lighting reference all trace against an ``Occluders``.
"""

from __future__ import annotations

import math

import numpy as np

from aobake import embree
from aobake.geometry import MeshData, face_normals, outward_normals, unit_or_zero, used_bounds, used_vertices
from aobake.methods.rays.accumulate import RayScene
from aobake.settings import OcclusionRules
from aobake.trace import LocalFrame, Tracer


class Occluders:
    """What the rays can hit: the Embree scene(s) and the occlusion rules (``RayScene``).

    With ``self_occlusion="same-part"`` each part gets its own Embree scene and scene bounds,
    and the texels of a part trace only against it (``groups``); otherwise one group.
    """

    def __init__(self, data: MeshData, local: np.ndarray, fn: np.ndarray, frame: LocalFrame, rules: OcclusionRules):
        """data : the occluding mesh; local : (n, 3) float64 its positions in ``frame``;
        fn : (m, 3) float64 its unit geometric normals in that frame (zero if degenerate);
        rules : the bake's (``BakeSettings.occlusion``), its distances in scene units
        (``BakeSettings.with_model_distances``)."""
        # Only back-face culling needs the front sides (an (m, 3) float64 array).
        front = outward_normals(data, fn) if rules.ignore_backfaces else None
        self.ground = None
        self.ground_height = None
        if rules.ground_plane:
            axis = 1 if rules.up == "y" else 2
            used = data.positions[used_vertices(data.faces, len(data.positions))]
            height = float(used[:, axis].min()) if rules.ground_height is None else rules.ground_height
            self.ground_height = height
            up = np.zeros(3)
            up[axis] = 1.0
            self.ground = np.array([*up, (height - frame.centre[axis]) * frame.scale])
        spread = math.sin(math.radians(rules.spread_angle) / 2.0) if rules.spread_angle < 180.0 else 1.0
        self.part_of_face = data.part if rules.self_occlusion == "same-part" else np.zeros(len(data.faces), np.int32)
        self.groups: dict[int, tuple] = {}
        if rules.self_occlusion == "same-part":
            parts = np.unique(self.part_of_face)
        else:  # np.unique of the zeros, without sorting a copy of them
            parts = np.zeros(min(1, len(data.faces)), np.int32)
        for p in parts:
            if len(parts) == 1:
                # One group of every face: the mesh's own arrays, not copies of them (a
                # dense high mesh's faces are 144 MB per 6 M triangles).
                faces, front_p = data.faces, front
            else:
                faces_p = np.flatnonzero(self.part_of_face == p)
                faces, front_p = data.faces[faces_p], None if front is None else front[faces_p]
            tracer = Tracer(local, faces, front_p)
            lo, hi = used_bounds(local, faces)
            scene = RayScene(local, data.faces, data.normals, fn, lo, hi, rules.max_distance * frame.scale,
                             falloff=rules.falloff, cull_backfaces=rules.ignore_backfaces, ground=self.ground,
                             spread=spread)
            self.groups[int(p)] = (scene, tracer)

    @classmethod
    def of_mesh(cls, mesh: MeshData, rules: OcclusionRules) -> "Occluders":
        """The occluders of a mesh baked on its own, in a frame fitted to it, under ``rules``."""
        frame = LocalFrame.fit(mesh.positions[used_vertices(mesh.faces, len(mesh.positions))])
        local = frame.to_local(mesh.positions)
        return cls(mesh, local, unit_or_zero(face_normals(local, mesh.faces)), frame, rules)

    @property
    def tracer_report(self) -> dict:
        """The report's ``tracer`` (``embree.PACKETS`` or ``embree.EMBREEX``) and, when the
        embreex fallback ran, ``tracer_note``: why."""
        backend = next(iter(self.groups.values()))[1].backend
        note = embree.availability().note
        return {"tracer": backend, **({"tracer_note": note} if backend != embree.PACKETS and note else {})}

    @property
    def single(self) -> tuple[RayScene, Tracer]:
        """The one (scene, tracer) group of a bake without same-part occlusion."""
        (group,) = self.groups.values()
        return group
