"""Texels that are wrong by themselves: the check the tests and benchmarks run beside RMSE.

A black speck or a patch of the wrong surface hardly moves a map's RMSE, but an artist sees
it at once. A texel is *isolated* when some channel of it lies below the minimum, or above
the maximum, of the same channel over its baked 8-neighbours by more than ``threshold``
(0.3 by default: at 64 rays a texel's standard error is at most 0.5/8 = 0.0625, so an honest
estimate almost never strays that far from all eight of its neighbours at once). Only baked
texels are judged and only baked texels are neighbours; a texel with no baked neighbour is
not judged.
"""

from __future__ import annotations

import numpy as np

#: How far outside its neighbours' range a texel must lie to count as isolated.
ISOLATED_THRESHOLD = 0.3

_NEIGHBOURS = [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0)]


def isolated_texels(image: np.ndarray, baked: np.ndarray, threshold: float = ISOLATED_THRESHOLD) -> np.ndarray:
    """(n, 2) int64 (row, col) of the isolated texels, in row-major order.

    image : (H, W) or (H, W, C) float; baked : (H, W) bool, the texels the bake owns.
    """
    img = np.asarray(image, np.float64)
    if img.ndim == 2:
        img = img[:, :, None]
    h, w, c = img.shape
    lo = np.full((h, w, c), np.inf)
    hi = np.full((h, w, c), -np.inf)
    pad = np.pad(img, ((1, 1), (1, 1), (0, 0)))
    pad_baked = np.pad(baked, 1)
    for dr, dc in _NEIGHBOURS:
        nb = pad[1 + dr:1 + dr + h, 1 + dc:1 + dc + w]
        ok = pad_baked[1 + dr:1 + dr + h, 1 + dc:1 + dc + w, None]
        lo = np.minimum(lo, np.where(ok, nb, np.inf))
        hi = np.maximum(hi, np.where(ok, nb, -np.inf))
    judged = baked & np.isfinite(lo[:, :, 0])
    outside = ((img < lo - threshold) | (img > hi + threshold)).any(axis=2)
    return np.argwhere(judged & outside)
