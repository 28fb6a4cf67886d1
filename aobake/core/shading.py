"""Tangent frames on the baked texels, normal maps that tilt the hemisphere, and bent
normals in tangent space.

One ``Surface`` per bake: MikkTSpace tangents (``mesh/tangents.py``) are computed once for the
mesh, then each band of texels gets its per-texel frame the way a per-pixel MikkTSpace
shader builds it (``frames.texel_frames``). With a normal map, a texel's rays are spread
around Normal' = n1.x T + n1.y B + n1.z N; a detail map perturbs again, after
re-orthonormalising the basis against Normal' (``normalmap.perturb``), or blends by
reoriented normal mapping. The mesh's geometric surface still bounds the rays: a direction
below the triangle counts as blocked (``accumulate``). Bent normals are expressed in the
mesh's own frame (T, B, N), the space the normal map itself lives in, as engines expect.
"""

from __future__ import annotations

import math

import numpy as np

from aobake.formats.images import read_normal_image
from aobake.geometry import MeshData
from aobake.settings import NormalMapping, OutputFiles


class Surface:
    """Per-texel frames and shading normals for one bake."""

    def __init__(self, mesh: MeshData, normal_mapping: NormalMapping, output: OutputFiles,
                 positions: np.ndarray | None = None):
        """normal_mapping : the input normal maps that tilt the rays (``BakeSettings.normal_mapping``).
        output : the bent normals' output space and convention (``BakeSettings.output``).
        positions : (n, 3) float64, the mesh in the tracer's local frame (a translation and
        a uniform scale of ``MeshData.positions``, which leave tangents unchanged)."""
        from aobake.mesh.tangents import mikktspace

        self.mesh = mesh
        self.output = output
        p = mesh.positions if positions is None else positions
        if mesh.tangents is not None:
            # The file's own tangents (glTF TANGENT): the basis its normal maps were made in.
            corners = mesh.tangents[mesh.faces]
            self.tangents, self.signs = corners[..., :3], np.where(corners[..., 3] < 0, -1.0, 1.0)
            self.source = "file"
        else:
            self.tangents, self.signs = mikktspace(p, mesh.normals, mesh.uv, mesh.faces)
            self.source = "mikktspace"
        self.corner_normals = mesh.normals[mesh.faces]
        self.normal_mapping = maps = normal_mapping
        self.base = read_normal_image(maps.normal_map, maps.encoding) if maps.normal_map else None
        self.detail = read_normal_image(maps.detail_normal_map, maps.encoding) if maps.detail_normal_map else None

    def frames(self, face: np.ndarray, bary: np.ndarray):
        """(T, B, N), each (k, 3) float64, at the texels' surface points."""
        from aobake.core.frames import texel_frames

        return texel_frames(self.tangents, self.signs, self.corner_normals, face, bary)

    def decoder_frames(self, face: np.ndarray, bary: np.ndarray):
        """(t, n, sign): the bary-interpolated corner tangent and normal, unnormalised, (k, 3)
        float64, and the bitangent sign (k,) of the corner of largest weight: what a MikkTSpace
        pixel shader decodes a normal map with (``frames.to_decoder_tangent_space``)."""
        face = np.asarray(face, np.int64)
        t = np.einsum("kc,kcd->kd", bary, self.tangents[face])
        n = np.einsum("kc,kcd->kd", bary, self.corner_normals[face])
        sign = self.signs[face, np.argmax(bary, axis=1)]
        return t, n, np.where(sign < 0, -1.0, 1.0)

    def uv_at(self, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """(k, 2) UV of each texel's surface point (v up)."""
        return np.einsum("kj,kjc->kc", bary, self.mesh.uv[self.mesh.faces[face]])

    def shading_normals(self, face, bary, frames) -> np.ndarray | None:
        """Unit normals the rays spread around, (k, 3) object space; None without a normal map."""
        if self.base is None:
            return None
        from aobake.core.normalmap import detail_rnm, perturb, sample_normal_map

        T, B, N = frames
        maps = self.normal_mapping
        uv = self.uv_at(face, bary)
        n1 = sample_normal_map(self.base[0], uv, 1.0, maps.convention, signed=self.base[1])
        if self.detail is None:
            return perturb(T, B, N, n1)[2]
        n2 = sample_normal_map(self.detail[0], uv, maps.detail_tiling, maps.convention, signed=self.detail[1])
        if maps.detail_blend == "rnm":
            n = detail_rnm(n1, n2)
            out = n[:, :1] * T + n[:, 1:2] * B + n[:, 2:3] * N
            return out / np.linalg.norm(out, axis=1, keepdims=True)
        T1, B1, N1 = perturb(T, B, N, n1)
        return perturb(T1, B1, N1, n2)[2]

    @property
    def tilts(self) -> bool:
        """Whether a normal map tilts the rays' hemisphere (``shading_normals`` needs frames)."""
        return self.base is not None

    def bent_output(self, bent: np.ndarray, frames, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """Bent normals (k, 3) object space -> the output space and convention. In tangent
        space they are stored as a normal map is, for the MikkTSpace pixel shader that decodes
        both (``frames.to_decoder_tangent_space`` at the points ``face``, ``bary``; ``frames``
        the orthonormal ones, for texels whose tangent is degenerate, or None to build them
        for just those texels)."""
        if self.output.bent_space == "object":
            return bent
        from aobake.core.frames import decoder_tangent_space_at

        def fallback(rows):
            if frames is None:
                return self.frames(face[rows], bary[rows])
            return tuple(np.asarray(a)[rows] for a in frames)

        return decoder_tangent_space_at(bent, self.tangents, self.signs, self.corner_normals, face, bary,
                                        self.output.normal_convention, fallback)


def cone_aperture(ao: np.ndarray) -> np.ndarray:
    """Bent-cone aperture from cosine-weighted AO, sin^2(alpha) = A, as alpha / (pi/2) in [0, 1]."""
    return (np.arcsin(np.sqrt(np.clip(ao.astype(np.float64), 0.0, 1.0))) / (math.pi / 2)).astype(np.float32)
