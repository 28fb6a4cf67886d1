"""Where denoising hurts: crops of spot's AO map, 4096 rays | 16 rays raw | 16 rays denoised
| |denoised - 4096 rays| x 10, at the window where the denoised map is worst and at one
inside a chart.

    python docs/pictures/denoise_detail.py      # writes docs/pictures/denoise_detail.png

Deterministic (fixed seeds). The window is chosen by the measured error, not by eye.
"""

from pathlib import Path

import numpy as np
from PIL import Image
from scipy import ndimage

import aobake
from aobake.core.denoise import chart_edge

ROOT = Path(__file__).resolve().parents[2]
RES, WIN, ZOOM = 512, 48, 4


def main() -> None:
    mesh = str(ROOT / "examples" / "spot" / "spot.obj")
    ref = aobake.bake(mesh, res=RES, samples=4096, maps=("ao",), padding=0, seed=99)
    raw = aobake.bake(mesh, res=RES, samples=16, maps=("ao",), padding=0, seed=1)
    den = aobake.bake(mesh, res=RES, samples=16, maps=("ao",), padding=0, seed=1, denoise=True)
    mask = ref.mask
    err = np.where(mask, np.abs(den.images["ao"] - ref.images["ao"]), 0.0)
    # Mean error over each window, counting only windows mostly inside the charts.
    mean_err = ndimage.uniform_filter(err, WIN)
    full = ndimage.uniform_filter(mask.astype(float), WIN) > 0.9
    inner = ndimage.uniform_filter((mask & ~chart_edge(mask)).astype(float), WIN) > 0.99
    rows = []
    for pick in (np.where(full, mean_err, -1.0), np.where(inner, -np.abs(mean_err - np.median(mean_err[inner])), -1.0)):
        r, c = np.unravel_index(np.argmax(pick), pick.shape)
        r0, c0 = max(0, r - WIN // 2), max(0, c - WIN // 2)
        crop = (slice(r0, r0 + WIN), slice(c0, c0 + WIN))
        panels = [ref.images["ao"][crop], raw.images["ao"][crop], den.images["ao"][crop],
                  np.clip(10 * err[crop], 0, 1)]
        rows.append(np.concatenate([np.pad(p, 2, constant_values=1.0) for p in panels], axis=1))
        print(f"window at row {r0}, col {c0}: denoised RMSE {np.sqrt(np.mean(err[crop][mask[crop]] ** 2)):.4f}, "
              f"raw {np.sqrt(np.mean((raw.images['ao'] - ref.images['ao'])[crop][mask[crop]] ** 2)):.4f}")
    img = np.clip(np.concatenate(rows, axis=0), 0, 1)
    big = np.kron(img, np.ones((ZOOM, ZOOM)))
    Image.fromarray(np.rint(big * 255).astype(np.uint8)).save(Path(__file__).with_name("denoise_detail.png"),
                                                              optimize=True)


if __name__ == "__main__":
    main()
