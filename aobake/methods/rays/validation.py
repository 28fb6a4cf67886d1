"""The validation sample: a measured error for maps whose per-texel spread does not describe
them (a denoised bake, the disk method).

A jittered grid of texels (one candidate per cell of ``cell`` x ``cell`` texels, at a place
drawn from the seed, kept when it is baked) is traced again with an independent seed and
``MIN_SAMPLES`` rays each or more (``next_batch``), in independent scramblings of
``REPLICATE_RAYS`` rays. With ``d`` the map's value minus the validation value and
``s`` the validation value's standard error, E[d²] = (map − truth)² + s², so

    MSE = mean(d²) − mean(s²),    bias = mean(d),

each with a 95 % interval from the spread of its terms over the sample (docs/accuracy.md,
"The validation sample"). Every texel is equally likely to be picked, so both describe the
whole map; they are also given for the chart-edge and interior texels apart.
"""

from __future__ import annotations

import math

import numpy as np

from aobake.core.raster import TexelSet

#: Rays per validation texel to start with, and at most (``next_batch``).
MIN_SAMPLES, MAX_SAMPLES = 512, 8192

#: Rays per independent scrambling of a validation texel: the scramblings' spread estimates
#: the variance of their mean without bias (a net's rescaled block spread does not, texel by
#: texel).
REPLICATE_RAYS = 64

#: Validation rays, all batches together, stop growing at this share of the bake's rays.
RAY_CAP = 0.3

#: Validation texels aimed for: at least MIN, at most MAX, otherwise a tenth of the bake's
#: rays at ``MIN_SAMPLES`` each.
MIN_TEXELS, MAX_TEXELS = 512, 4096
RAY_SHARE = 0.1

#: A seed for the validation rays that no bake seed shares, so its scrambles are independent
#: of the map's (bake seeds are below 2^63).
SEED_FLIP = 1 << 62

#: z of a two-sided 95 % interval.
Z95 = 1.959963984540054


def validation_seed(seed: int) -> int:
    return int(seed) ^ SEED_FLIP


def next_batch(difference: np.ndarray, variance: np.ndarray, rays: int, traced: int, bake_rays: int) -> bool:
    """Whether to trace another batch of validation rays as large as all before it.

    difference : (k,) map − validation values.  variance : (k,) the validation values'
    variance.  rays : rays per texel so far; traced : validation rays so far.

    The MSE subtracts mean(variance) from mean(difference²); when that variance is larger
    than the MSE itself, the subtraction is most of the estimate and its interval is wide.
    Doubling the rays halves the variance. At a fixed number of validation rays the interval
    is narrowest with the variance at about half the MSE, and each doubling stops at or
    below it. Batches stop at ``MAX_SAMPLES`` rays per texel or ``RAY_CAP`` of the bake's rays.
    """
    if not len(difference) or 2 * rays > MAX_SAMPLES or 2 * traced > max(RAY_CAP * bake_rays, traced):
        return False
    noise = float(np.mean(variance))
    return noise > float(np.mean(difference ** 2)) - noise


def target_texels(expected_texels: float, samples_per_texel: float) -> int:
    """How many validation texels a bake of ``expected_texels`` at ``samples_per_texel`` gets
    (``MIN_SAMPLES`` rays each to start with)."""
    share = RAY_SHARE * expected_texels * samples_per_texel / MIN_SAMPLES
    return int(min(MAX_TEXELS, max(MIN_TEXELS, share)))


def trimmed(sets: list[TexelSet], keep: int, seed: int) -> list[TexelSet]:
    """About ``keep`` of the picked texels, each kept with the same probability (a hash of
    its index), so the sample stays uniform over the map."""
    total = sum(t.count for t in sets)
    if total <= keep:
        return sets
    limit = np.uint64(min(int(keep / total * 2.0**64), 2**64 - 1))
    out = []
    for t in sets:
        sel = np.flatnonzero(_mix(t.index.astype(np.uint64) ^ np.uint64(seed) ^ np.uint64(0xA5A5)) < limit)
        if len(sel):
            out.append(t.subset(sel))
    return out


class Picker:
    """Picks the validation texels of one tile as its bands are stored.

    shape : (H, W).  expected_texels : about how many texels the tile bakes (its UV coverage
    times H W).  target : texels wanted.  seed : the validation seed.
    """

    def __init__(self, shape: tuple[int, int], expected_texels: float, target: int, seed: int):
        self.width = shape[1]
        self.cell = max(1, int(round(math.sqrt(max(expected_texels, 1.0) / max(target, 1)))))
        self.seed = np.uint64(seed)
        self.sets: list[TexelSet] = []

    def picked(self, index: np.ndarray) -> np.ndarray:
        """(k,) bool: which of the linear texel indices ``index`` are picked."""
        r, c = index // self.width, index % self.width
        cell = self.cell
        key = (r // cell).astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15) + (c // cell).astype(np.uint64)
        h = _mix(key ^ self.seed)
        spot = (h % np.uint64(cell * cell)).astype(np.int64)
        return (r % cell) * cell + (c % cell) == spot

    def take(self, texels: TexelSet) -> None:
        sel = np.flatnonzero(self.picked(texels.index))
        if len(sel):
            self.sets.append(texels.subset(sel))


def pickers(mesh, tiles: list, shape: tuple[int, int], seed: int, samples: float) -> list[Picker]:
    """One ``Picker`` per raster tile (``core.bands.RasterTile``) of an (H, W) ``shape``,
    sharing the bake's validation texels by the tiles' expected texel counts; ``seed`` is
    the bake's. They pick as many as the fewest validation rays would allow; ``trimmed``
    drops the surplus once the rays per texel are known."""
    expected = [tile.expected_texels(mesh, shape) for tile in tiles]
    total = max(sum(expected), 1.0)
    n = target_texels(total, samples)
    return [Picker(shape, e, max(1, round(n * e / total)), validation_seed(seed)) for e in expected]


def _mix(x: np.ndarray) -> np.ndarray:
    """SplitMix64's finaliser (uint64 arithmetic wraps, as it should)."""
    with np.errstate(over="ignore"):
        x = x + np.uint64(0x9E3779B97F4A7C15)
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return x ^ (x >> np.uint64(31))


def measured_error(difference: np.ndarray, validation_se: np.ndarray) -> dict:
    """RMSE and bias of a map from ``difference`` (k,) = map − validation and the validation
    values' standard errors (k,), with 95 % intervals."""
    d = np.asarray(difference, np.float64)
    s2 = np.asarray(validation_se, np.float64) ** 2
    k = len(d)
    if k == 0:
        return {"texels": 0, "rmse": None, "rmse_ci95": None, "bias": None, "bias_ci95": None}
    q = d * d - s2
    mse, bias = float(q.mean()), float(d.mean())
    out = {"texels": k, "rmse": _root(mse), "rmse_ci95": None, "bias": bias, "bias_ci95": None,
           "validation_standard_error_rms": math.sqrt(float(s2.mean()))}
    if k > 1:  # one texel gives no spread, so no interval
        half = Z95 * float(q.std(ddof=1)) / math.sqrt(k)
        bias_half = Z95 * float(d.std(ddof=1)) / math.sqrt(k)
        out.update(rmse_ci95=[_root(mse - half), _root(mse + half)], bias_ci95=[bias - bias_half, bias + bias_half])
    return out


def _root(v: float) -> float:
    """The RMSE of an MSE estimate, which noise can take below zero."""
    return math.sqrt(max(v, 0.0))


def error_report(map_values: np.ndarray, validation_ao: np.ndarray, validation_se: np.ndarray,
                 on_edge: np.ndarray, *, kind: str, before: dict | None = None) -> dict:
    """The report's ``error`` of a map measured on the validation sample.

    map_values, validation_ao, validation_se : (k,) at the validation texels.  on_edge : (k,)
    bool.  kind : what the map is ("denoised", "disk model").  before : the per-texel error
    summary of the map before denoising, or None.
    """
    d = np.asarray(map_values, np.float64) - np.asarray(validation_ao, np.float64)
    whole = measured_error(d, validation_se)
    out = {
        "measured_by": "validation sample",
        "kind": kind,
        "ao_estimated_rmse": whole["rmse"],
        "ao_rmse_ci95": whole["rmse_ci95"],
        "ao_bias": whole["bias"],
        "ao_bias_ci95": whole["bias_ci95"],
        "interior": measured_error(d[~on_edge], validation_se[~on_edge]),
        "chart_edge": measured_error(d[on_edge], validation_se[on_edge]),
    }
    if before is not None:
        out["before_denoising"] = before
    return out
