"""UV layout: keep the artist's UVs, or unwrap with xatlas into exactly one res x res atlas.

xatlas is imported only here and only when a mesh is actually unwrapped.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .errors import UVError
from .geometry import MeshData


def needs_unwrap(mesh: MeshData, force: bool) -> bool:
    return force or mesh.uv is None


def unwrap(mesh: MeshData, res: int, padding: int) -> MeshData:
    """Return a copy of ``mesh`` with a fresh xatlas layout for a ``res`` x ``res`` texture.

    ``PackOptions.resolution`` alone does not bound the atlas size in xatlas; it is exact only
    when ``texels_per_unit`` is set as well, and then charts may spill into several atlases.
    So a first pass estimates the density, and later passes shrink it until every chart fits
    one atlas (docs/conventions.md, xatlas). Charts are ``padding`` texels apart so the
    bake's padding has room (less when the texture is too small for that; the padding
    used is in ``warnings["unwrap_padding"]`` then). Face order is preserved; seam vertices
    are duplicated.
    """
    import xatlas

    def generate(texels_per_unit: float, pad: int):
        pack = xatlas.PackOptions()
        pack.resolution = res
        pack.padding = pad
        pack.bilinear = True
        pack.texels_per_unit = texels_per_unit
        atlas = xatlas.Atlas()
        atlas.add_mesh(mesh.positions.astype(np.float32), mesh.faces.astype(np.uint32), mesh.normals.astype(np.float32))
        atlas.generate(pack_options=pack)
        return atlas

    def fit(pad: int):
        atlas = generate(0.0, pad)
        tpu = atlas.texels_per_unit * min(res / max(atlas.width, 1), res / max(atlas.height, 1))
        for _ in range(10):
            atlas = generate(tpu, pad)
            if atlas.atlas_count == 1 and atlas.width <= res and atlas.height <= res:
                return atlas
            tpu *= 0.85
        return None

    try:
        # Small textures cannot afford wide gutters: halve the padding until the charts fit.
        pad = padding
        while (atlas := fit(pad)) is None:
            if pad <= 1:
                raise UVError(f"{mesh.source or mesh.name}: could not fit the charts into one {res}x{res} atlas; raise --res")
            pad //= 2
        vmapping, indices, uvs = atlas[0]
    except (RuntimeError, ValueError) as exc:
        raise UVError(f"{mesh.source or mesh.name}: xatlas could not unwrap the mesh ({exc})") from exc

    # xatlas normalises UVs by its atlas size, which with texels_per_unit set is res x res
    # (or smaller); rescale so one UV unit is exactly the requested texture.
    uv = np.asarray(uvs, dtype=np.float64)
    uv[:, 0] *= atlas.width / res
    uv[:, 1] *= atlas.height / res
    # xatlas's v runs down the image; MeshData's runs up.
    uv[:, 1] = 1.0 - uv[:, 1]
    vmapping = np.asarray(vmapping, dtype=np.int64)
    warnings = dict(mesh.warnings)
    if pad != padding:
        warnings["unwrap_padding"] = pad
    return dataclasses.replace(
        mesh,
        warnings=warnings,
        positions=mesh.positions[vmapping],
        normals=mesh.normals[vmapping],
        faces=np.asarray(indices, dtype=np.int64),
        uv=uv,
    )
