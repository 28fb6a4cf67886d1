"""High-to-low projection against a displaced copy of the low mesh, whose answer is known.

The high mesh is spot with every vertex moved ``a`` along its unit vertex normal. The point
of a low texel at barycentrics b of face f is P = sum b_i v_i, and the line from P along the
interpolated normal n~ = sum b_i n_i (the projection's direction, normalised) meets the copy's
face f at P + a n~, the copy's own point at the same barycentrics: that is the right answer,
found without the code under test. Issue 25: the first hit from the cage baked the ear for
texels of the head in front of which it lies, and texels on a chart's border missed.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SPOT

from aobake.core.project import project
from aobake.core.raster import rasterize
from aobake.formats.meshes import load_mesh

RES = 256
CAGE = 0.02  # the default cage distance, a share of the bounding-box diagonal


@pytest.fixture(scope="module")
def spot():
    mesh = load_mesh(SPOT)
    texels = rasterize(mesh.uv, mesh.faces, (RES, RES))
    diagonal = float(np.linalg.norm(mesh.positions.max(0) - mesh.positions.min(0)))
    corners = mesh.faces[texels.face]
    p = np.einsum("kc,kcd->kd", texels.bary, mesh.positions[corners])
    n = np.einsum("kc,kcd->kd", texels.bary, mesh.normals[corners])
    return mesh, texels, diagonal, p, n


# Small amplitudes, where the copy nowhere folds over itself by more than a few percent of
# the amplitude at spot's creases (a crease folds the offset surface; a wrong surface would
# be at least the amplitude away).
@pytest.mark.parametrize("share", [-0.0025, -0.001, 0.001, 0.0025])
def test_every_texel_bakes_its_own_point_of_a_displaced_copy(spot, share):
    mesh, texels, diagonal, p, n = spot
    a = share * diagonal
    high = mesh.positions + a * mesh.normals
    proj = project(mesh.positions, mesh.normals, mesh.faces, texels.face, texels.bary, high, mesh.faces,
                   front=CAGE * diagonal, rear=CAGE * diagonal)
    assert proj.hit.all(), f"{np.count_nonzero(~proj.hit)} texels missed the copy"
    x = np.einsum("kc,kcd->kd", proj.bary, high[mesh.faces[proj.face]])
    off = np.linalg.norm(x - (p + a * n), axis=1)
    assert off.max() <= 0.05 * abs(a), f"{np.count_nonzero(off > 0.05 * abs(a))} texels baked another surface"
    np.testing.assert_allclose(proj.distance, a * np.linalg.norm(n, axis=1), atol=0.05 * abs(a))


@pytest.mark.parametrize("share", [-0.01, -0.005, 0.005, 0.01])
def test_no_texel_bakes_a_surface_farther_than_the_copy(spot, share):
    """At larger amplitudes the copy folds at creases and a texel may bake a neighbouring
    face's offset point, but never a surface farther from P than the copy is (|a| |n~|, to
    within 5%: the float32 hit distance at grazing incidence, and a neighbour's offset face
    across a fold): the first hit from the cage baked the ear, up to 5 |a| away."""
    mesh, texels, diagonal, p, n = spot
    a = share * diagonal
    high = mesh.positions + a * mesh.normals
    proj = project(mesh.positions, mesh.normals, mesh.faces, texels.face, texels.bary, high, mesh.faces,
                   front=CAGE * diagonal, rear=CAGE * diagonal)
    assert proj.hit.all()
    assert np.all(np.abs(proj.distance) <= 1.05 * abs(a) * np.linalg.norm(n, axis=1))
