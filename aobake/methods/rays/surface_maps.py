"""The maps of a bake that come from the surface and the projection, not from the AO's rays:
``normal`` and ``object-normal`` (the normals of the surface each texel lands on), ``height``
(how far the projection travelled) and ``thickness`` (rays into the inside).

Definitions (docs/methods.md, "Normal, height and thickness maps"):

* ``normal``: the high mesh's interpolated vertex normal at the texel's projected point,
  stored for the MikkTSpace pixel shader at the texel's own low point: M^-1 n normalised,
  M = [t | sign n x t | n] of the interpolated low tangent and normal
  (``frames.to_decoder_tangent_space``), so the shader's normalize(x t + y b + z n) gives the
  high normal back (Blender's bake does the same). Y is negated for
  ``normal_convention="directx"``. Without a high mesh: the ``normal_map`` resampled into
  the mesh's own layout (the shading normal the rays spread around), else the flat normal.
* ``object-normal``: the same normal in object space (the mesh file's axes).
* ``height``: the signed distance from the low point to the high hit along the projection
  ray, in scene units, positive where the high surface lies outside (in front of) the low.
* ``thickness``: A computed with the normals reversed, out to ``thickness_distance``: the
  cosine-weighted share of directions into the inside, (1/pi) int V_D(w) |n.w| dw over the
  inner hemisphere, whose ray travels ``thickness_distance`` without meeting a surface. Thin
  parts are dark (0), thick ones white (1): Substance's convention ("as if you were baking
  an AO with the normal inverted"), without its automatic normalisation, so maps of one
  asset's parts compare. Its standard error is calibrated as the AO's is.

Supersampled texels average their points' values (normals then made unit again).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from aobake.core.frames import to_decoder_tangent_space, to_tangent_space
from aobake.core.raster import TexelSet
from aobake.geometry import MeshData, unit_or_zero
from aobake.maps import FLAT_NORMAL
from aobake.methods.rays.accumulate import RayScene
from aobake.settings import HighToLow, NormalMapping, OutputFiles

#: The maps this module computes.
NORMAL_MAPS = ("normal", "object-normal")


def wanted(maps: tuple[str, ...]) -> tuple[str, ...]:
    """The maps of ``maps`` (those asked for, ``BakeSettings.maps``) that ``texel_maps``
    computes (thickness is traced: ``inside_scene``)."""
    return tuple(m for m in (*NORMAL_MAPS, "height") if m in maps)


def normal_source(projection: HighToLow, normal_mapping: NormalMapping) -> str:
    """What the normal maps hold, for the report: the high mesh's normals, else the input
    normal map's, else the flat normal."""
    if projection.high is not None:
        return "high mesh: its vertex normals at each texel's projected point"
    if normal_mapping.normal_map is not None:
        return "normal_map resampled: the shading normal of each texel (detail map included), no high mesh"
    return "flat: no high mesh and no normal_map, so the mesh's own interpolated normal (0, 0, 1 in tangent space)"


def texel_maps(texels: TexelSet, maps: tuple[str, ...], output: OutputFiles, surface, high: MeshData | None,
               low: MeshData) -> dict[str, np.ndarray]:
    """The ``wanted`` maps of ``maps`` for a band's texels: name -> (k, 3) unit vectors or (k,)
    float64.

    texels : as baked (on the high mesh when ``high``, their own low points in
    ``frame_face``/``frame_bary``).  output : the tangent-space normal map's convention
    (``OutputFiles.normal_convention``).  surface : the bake's ``shading.Surface`` (tangents
    and the normal map), needed for ``normal`` and for a normal map.
    """
    names = wanted(maps)
    out: dict[str, np.ndarray] = {}
    if not names or not texels.count:
        return {name: np.zeros((texels.count, 3) if name in NORMAL_MAPS else texels.count) for name in names}
    own_face = texels.face if texels.frame_face is None else texels.frame_face
    own_bary = texels.bary if texels.frame_bary is None else texels.frame_bary
    frames = surface.frames(own_face, own_bary) if surface is not None else None
    if any(name in names for name in NORMAL_MAPS):
        if high is not None:
            n = _mean_over_points(texels, lambda f, b: _interpolated(high, f, b))
        elif surface is not None and surface.base is not None:
            n = surface.shading_normals(own_face, own_bary, frames)
        elif frames is not None:
            n = frames[2]
        else:
            n = _interpolated(low, own_face, own_bary)
        n = unit_or_zero(n)
        if "object-normal" in names:
            out["object-normal"] = n
        if "normal" in names:
            if high is not None:
                out["normal"] = to_decoder_tangent_space(n, *surface.decoder_frames(own_face, own_bary),
                                                         output.normal_convention, fallback=frames)
            elif surface.base is not None:
                # The inverse of the decode that tilted the rays (``normalmap.perturb``), so an
                # input map in the mesh's own layout comes back as it was.
                out["normal"] = to_tangent_space(n, *frames, output.normal_convention)
            else:
                out["normal"] = np.broadcast_to(np.asarray(FLAT_NORMAL), n.shape).copy()
    if "height" in names:
        out["height"] = texels.height
    return out


def inside_scene(scene: RayScene, distance: float, scale: float) -> RayScene:
    """The thickness map's rays: ``scene`` with its normals reversed, out to ``distance``
    (``thickness_distance`` in scene units; ``scale`` turns them into the local frame's), with
    none of the AO's occlusion rules (falloff, ground, spread, back faces): every surface
    met inside counts."""
    return dataclasses.replace(scene, normals=-scene.normals, face_normals=-scene.face_normals,
                               tmax=distance * scale, falloff="none",
                               cull_backfaces=False, ground=None, spread=1.0, bounce=None)


def _interpolated(mesh: MeshData, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """(k, 3) float64 barycentric blend of the vertex normals at the points (not unit)."""
    return np.einsum("kc,kcd->kd", bary, mesh.normals[mesh.faces[face]])


def _mean_over_points(texels: TexelSet, value) -> np.ndarray:
    """value(face, bary) at each texel's point, or averaged over its supersampling points."""
    if texels.positions is None:
        return value(texels.face, texels.bary)
    p = texels.positions
    per_point = value(p.face, p.bary)
    counts = np.diff(p.start)
    sums = np.add.reduceat(per_point, p.start[:-1], axis=0) if len(per_point) else per_point
    return sums / counts[:, None]
