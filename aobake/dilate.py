"""Padding: grow every chart outwards so filtering and mip-mapping never read background."""

from __future__ import annotations

import numpy as np


def pad(images: dict[str, np.ndarray], mask: np.ndarray, padding: int | None) -> np.ndarray:
    """Fill background texels from their nearest baked texel, in place.

    images : name -> (H, W) or (H, W, C) arrays sharing ``mask``'s shape.
    mask : (H, W) bool, True where a texel was baked.
    padding : texels of (Euclidean) distance to fill, or None for the whole background.
    Returns the (H, W) bool mask of texels that now hold data (baked or padded).
    """
    if padding == 0 or mask.all() or not mask.any():
        return mask.copy()
    from scipy import ndimage

    dist, (rows, cols) = ndimage.distance_transform_edt(~mask, return_indices=True)
    fill = ~mask if padding is None else (~mask) & (dist <= padding)
    src_r, src_c = rows[fill], cols[fill]
    for img in images.values():
        img[fill] = img[src_r, src_c]
    return mask | fill
