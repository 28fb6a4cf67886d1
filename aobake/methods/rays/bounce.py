"""One bounce of light (``bounces=1``): what a blocked ray's hit sends back to the texel.

A per-vertex AO pre-pass over the occluder mesh (``pervertex``) gives every hit point its
accessibility; the reflectance comes from ``albedo``, an albedo map or the file's materials.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aobake.errors import InputError
from aobake.formats.images import bilinear_repeat, read_albedo
from aobake.formats.meshes import material_albedo
from aobake.geometry import MeshData, rms
from aobake.methods.rays.occluders import Occluders
from aobake.methods.rays.pervertex import bake_vertices
from aobake.settings import IndirectLight, Sampling


@dataclass
class Bounce:
    """What one bounce of light needs at a ray's hit point (``bounces=1``).

    vertex_ao : (n,) float64 accessibility of the occluder mesh's vertices (a per-vertex
        pre-pass), interpolated at the hit.  albedo : float, the reflectance where no map.
    albedo_image : (H, W) float64 reflectance texture (row 0 = top) or None, sampled at the
        hit's UV from ``uv`` (n, 2) float64.

    Under a uniform white sky of radiance L a hit point of albedo rho and accessibility A
    sends rho L A back (Lambertian: rho/pi times its sky irradiance pi L A), so the light a
    texel receives after one bounce, in the units of AO (irradiance / (pi L)), is
    (1/pi) int_blocked rho A (n.w) dw: the mean of rho A over its cosine-distributed rays,
    zero for the open ones.
    """

    vertex_ao: np.ndarray
    albedo: float
    albedo_image: np.ndarray | None = None
    uv: np.ndarray | None = None
    #: Per-part reflectance from the file's materials: a list of (image (H, W) or None,
    #: factor) indexed by ``face_part`` (m,) int32; overrides ``albedo``/``albedo_image``.
    part_albedo: list | None = None
    face_part: np.ndarray | None = None

    def at_hits(self, faces: np.ndarray, hits) -> np.ndarray:
        """(k,) float64 rho A at each hit of ``hits`` (``trace.Hits``), 0 on a miss."""
        hit = hits.prim >= 0
        out = np.zeros(len(hits.prim))
        if not hit.any():
            return out
        f = faces[hits.prim[hit]]
        u, v = hits.u[hit].astype(np.float64), hits.v[hit].astype(np.float64)
        w = np.stack([1.0 - u - v, u, v], axis=1)
        a = np.einsum("kj,kj->k", w, self.vertex_ao[f])
        if self.part_albedo is not None:
            part = self.face_part[hits.prim[hit]]
            rho = np.empty(len(part))
            for p in np.unique(part):
                sel = part == p
                image, factor = self.part_albedo[p]
                if image is None:
                    rho[sel] = factor
                else:
                    uv = np.einsum("kj,kjc->kc", w[sel], self.uv[f[sel]])
                    rho[sel] = factor * bilinear_repeat(image, uv)
        elif self.albedo_image is None:
            rho = self.albedo
        else:
            uv = np.einsum("kj,kjc->kc", w, self.uv[f])
            rho = bilinear_repeat(self.albedo_image, uv)
        out[hit] = rho * np.clip(a, 0.0, 1.0)
        return out


#: ``albedo_map`` value that takes the reflectance from the mesh file's own materials.
MATERIAL_ALBEDO = "material"

#: Rays per surface point of the per-vertex AO pre-pass that one bounce reads at its hits.
BOUNCE_PREPASS_SAMPLES = 64


def prepare_bounce(mesh: MeshData, occluders: Occluders, light: IndirectLight, sampling: Sampling,
                   threads: int) -> dict:
    """Per-vertex AO of the occluder mesh (``pervertex``, with the bake's estimator and a seed
    of its own from ``sampling``'s), then ``RayScene.bounce`` with ``light``'s reflectance;
    returns the report's figures of the pre-pass."""
    scene, tracer = occluders.single
    vb = bake_vertices(mesh, scene, tracer, samples=BOUNCE_PREPASS_SAMPLES, estimator=sampling.estimator,
                       seed=sampling.seed ^ 0x5EED, threads=threads)
    image = parts = None
    if light.albedo_map is not None:
        if mesh.uv is None:
            raise InputError(f"{light.albedo_map}: --albedo-map needs UVs on {mesh.source or mesh.name}; "
                             "use --albedo instead")
        if light.albedo_map == MATERIAL_ALBEDO:
            if mesh.source is None:
                raise InputError("--albedo-map material reads the mesh file's materials; bake from a file")
            parts = material_albedo(mesh.source)
        else:
            image = read_albedo(light.albedo_map)
    scene.bounce = Bounce(vertex_ao=vb.ao.astype(np.float64), albedo=light.albedo, albedo_image=image,
                          uv=mesh.uv, part_albedo=parts, face_part=mesh.part)
    return {"albedo": light.albedo, "albedo_map": light.albedo_map,
            "prepass_samples_per_point": BOUNCE_PREPASS_SAMPLES, "prepass_surface_points": int(vb.sample_count),
            # The hits read this per-vertex AO; its own error is not in the indirect map's.
            "prepass_ao_rmse": rms(vb.error), "prepass_rays": int(vb.rays_traced)}
