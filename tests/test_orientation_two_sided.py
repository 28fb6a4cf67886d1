"""Closed shells without volume (issue 25): a two-sided card (a face and its reverse on the
same three vertices) or a flat closed pillow has both sides facing out, so it is neither
called inside out nor turned by a flip, at any scale and any distance from the origin; an
inside-out closed box still is. Every mesh is built here, independently of the code."""

import numpy as np
import pytest

from aobake.geometry import MeshData
from aobake.mesh.orientation import FLAT_SHELL, consistent_flips, flipped, orientation


def _card(scale=1.0, offset=(0.0, 0.0, 0.0)):
    """One triangle and its reverse on the same three (tilted, off-axis) vertices."""
    tri = np.array([[0.0, 0.0, 0.0], [1.0, 0.2, 0.3], [0.1, 1.0, -0.4]]) * scale + np.asarray(offset)
    return tri, np.array([[0, 1, 2], [2, 1, 0]])


def _box(lo, hi, inside_out=False):
    """The 12 triangles of an axis-aligned box, wound outward (or inward)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[(hi if i & 1 else lo)[0], (hi if i & 2 else lo)[1], (hi if i & 4 else lo)[2]]
                        for i in range(8)])
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    faces = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    return corners, (faces[:, ::-1] if inside_out else faces)


def _pillow(n=6, offset=(0.0, 0.0, 0.0)):
    """A flat closed shell: an n x n grid on top, and underneath a fan from an off-grid
    centre to the grid's boundary vertices, wound the other way; every edge has two faces.
    Tilted off the axes, so its vertices round off their plane."""
    x, y = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
    top = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    faces = []
    for r in range(n):
        for c in range(n):
            a, b, d, e = idx[r, c], idx[r, c + 1], idx[r + 1, c], idx[r + 1, c + 1]
            faces += [(a, b, e), (a, e, d)]
    ring = np.concatenate([idx[0, :-1], idx[:-1, -1], idx[-1, :0:-1], idx[:0:-1, 0]])  # counter-clockwise
    centre = len(top)
    a, b = 0.7, 0.4
    tilt = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]) @ np.array(
        [[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    positions = np.concatenate([top, [[0.5 + 0.13, 0.5 + 0.07, 0.0]]]) @ tilt.T + np.asarray(offset)
    faces += [(centre, ring[(i + 1) % len(ring)], ring[i]) for i in range(len(ring))]  # facing -z
    return positions, np.array(faces)


def _join(*parts):
    positions, faces, base = [], [], 0
    for p, f in parts:
        positions.append(p)
        faces.append(f + base)
        base += len(p)
    return np.concatenate(positions), np.concatenate(faces)


@pytest.mark.parametrize("scale, offset", [(1.0, 0.0), (1.0, 1e5), (1e-4, 0.0), (1e-4, 1e5), (1e4, -3e7)])
def test_a_two_sided_card_is_closed_but_not_inside_out(scale, offset):
    positions, faces = _card(scale, (offset, -0.5 * offset, 0.25 * offset))
    o = orientation(positions, faces)
    assert o.closed == 1 and o.two_sided == (1, 2)
    assert o.inside_out == (0, 0) and o.warnings() == {} and o.advice() is None
    # Flipping the whole mesh changes nothing, and the winding needs no repair.
    assert orientation(positions, faces[:, ::-1]).warnings() == {}
    assert not consistent_flips(faces).any()


@pytest.mark.parametrize("offset", [0.0, 1e5])
def test_a_flat_closed_pillow_of_many_faces_is_not_inside_out(offset):
    positions, faces = _pillow(6, (offset, offset, -offset))
    o = orientation(positions, faces)
    assert o.closed == 1 and o.inconsistent == (0, 0) and o.two_sided == (1, len(faces)) and len(faces) == 96
    assert o.warnings() == {}
    assert orientation(positions, faces[:, ::-1]).warnings() == {}


def test_an_inside_out_box_is_still_named_beside_cards():
    card = _card(1.0, (3.0, 0.0, 0.0))
    o = orientation(*_join(_box((0, 0, 0), (1, 1, 1), inside_out=True), card, _pillow(4, (0.0, 5.0, 0.0))))
    assert o.inside_out == (1, 12) and o.two_sided[0] == 2
    assert o.warnings() == {"inside_out_shells": 1}
    # Nothing faces out that a flip would break: the advice is the flag.
    assert o.outward == 0 and "bake with --flip-normals" in o.advice()
    assert "of 12 faces" in o.advice()
    # The flag's flip turns the box the right way out and leaves the cards as they were.
    positions, faces = _join(_box((0, 0, 0), (1, 1, 1), inside_out=True), card)
    mesh = MeshData(positions, faces, np.zeros_like(positions), None, np.zeros(len(faces), np.int32))
    turned = flipped(mesh)
    o = orientation(turned.positions, turned.faces)
    assert o.inside_out == (0, 0) and o.two_sided == (1, 2) and o.warnings() == {}


def test_thin_and_far_inside_out_boxes_are_still_named():
    """Solids far thicker than the rule's 2.8e-6 of their side: a plate 1e-3 of its side
    thick, a box at 1e5 from the origin, a box of 1e-4."""
    for lo, hi in [((0, 0, 0), (1, 1, 1e-3)), ((1e5, 1e5, 1e5), (1e5 + 1, 1e5 + 2, 1e5 + 0.5)),
                   ((0, 0, 0), (1e-4, 1e-4, 1e-4))]:
        positions, faces = _box(lo, hi, inside_out=True)
        assert orientation(positions, faces).inside_out == (1, 12), (lo, hi)
        assert orientation(positions, faces[:, ::-1]).warnings() == {}


def test_a_plate_below_the_rule_is_two_sided():
    """The threshold itself: a closed plate a tenth of the rule's thickness (and so thinner
    than the ray offset) is two-sided either way round; ten times the rule is a solid."""
    t = 2.0**1.5 * FLAT_SHELL
    assert orientation(*_box((0, 0, 0), (1, 1, 0.1 * t), inside_out=True)).two_sided == (1, 12)
    assert orientation(*_box((0, 0, 0), (1, 1, 10 * t), inside_out=True)).inside_out == (1, 12)


def test_flip_advice_names_the_shells_the_flag_would_break():
    o = orientation(*_join(_box((0, 0, 0), (1, 1, 1)), _box((3, 0, 0), (4, 1, 1), inside_out=True)))
    assert o.inside_out == (1, 12) and o.outward == 1
    assert "bake with --flip-normals" not in o.advice() and "flip them in the source file" in o.advice()
