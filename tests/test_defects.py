"""The isolated-texel measure (aobake.core.defects) on hand-made images."""

from __future__ import annotations

import numpy as np

from aobake.core.defects import isolated_texels


def test_a_speck_in_a_smooth_ramp_is_found_and_nothing_else():
    rows, cols = np.mgrid[0:32, 0:32]
    image = 0.2 + 0.6 * cols / 31.0  # a ramp: neighbours differ by 0.02
    baked = np.ones((32, 32), bool)
    image[10, 12] = 0.0  # a black speck, 0.43 below its lowest neighbour
    image[20, 5] = image[20, 5] + 0.29  # bright but within 0.3 of its highest neighbour
    found = isolated_texels(image, baked)
    np.testing.assert_array_equal(found, [[10, 12]])


def test_only_baked_neighbours_count_and_lonely_texels_are_not_judged():
    image = np.full((8, 8), 0.6)
    baked = np.zeros((8, 8), bool)
    baked[2:5, 2:5] = True
    image[~baked] = 0.0  # background far from the chart must not make the chart's edge a defect
    image[6, 6] = 1.0
    baked[6, 6] = True  # a baked texel with no baked neighbour: nothing to compare it with
    assert len(isolated_texels(image, baked)) == 0
    image[3, 3] = 0.1
    np.testing.assert_array_equal(isolated_texels(image, baked), [[3, 3]])


def test_any_channel_of_a_vector_map_counts_and_the_threshold_is_strict():
    image = np.zeros((5, 5, 3))
    image[..., 2] = 1.0
    baked = np.ones((5, 5), bool)
    image[2, 2, 0] = 0.3  # exactly the threshold above its neighbours' maximum: not a defect
    assert len(isolated_texels(image, baked)) == 0
    image[2, 2, 0] = 0.31
    np.testing.assert_array_equal(isolated_texels(image, baked), [[2, 2]])
    np.testing.assert_array_equal(isolated_texels(image, baked, threshold=0.5), np.zeros((0, 2)))
