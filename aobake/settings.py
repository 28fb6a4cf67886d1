"""Bake settings: one frozen dataclass, validated once at the API boundary.

The CLI builds a ``BakeSettings`` from its flags and ``aobake.bake()`` builds one from keyword
arguments, so both paths share the same checks and the same messages.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
from dataclasses import dataclass

from .errors import SettingsError

#: Maps the bake can write. ``error`` is the per-texel standard error of the AO.
MAP_NAMES = ("ao", "bent", "error")
SAMPLERS = ("sobol", "random")


@dataclass(frozen=True)
class BakeSettings:
    """What to bake and how.

    res : int
        Texture width and height in texels (square), 1 to 16384.
    samples : int
        Rays per texel (>= 1).
    maps : tuple of str
        Which of ``MAP_NAMES`` to compute and write.
    max_distance : float
        Occluders farther than this (scene units) do not count; ``math.inf`` = unlimited.
    seed : int
        Seed of the scrambled sample sequence; the same seed gives the same bytes.
    threads : int
        Worker threads for tracing; 0 = all cores. The result does not depend on it.
    padding : int or None
        Texels of padding grown around every chart; ``None`` fills the whole background.
    float32 : bool
        Write full float EXRs instead of half.
    unwrap : bool
        Unwrap with xatlas even when the mesh has UVs.
    replicates : int
        Independently scrambled point sets per texel, from which the standard error is
        estimated (see docs/accuracy.md). Clamped to ``samples``.
    target_error : float or None
        Adaptive sampling: give each texel rays until the standard error of its AO is
        expected below this (see ``adaptive.py``); ``samples`` is then ignored.
    target_rmse : float or None
        Adaptive sampling to a map-level target: share rays among texels so that the AO
        map's expected RMSE reaches this with the fewest rays (``adaptive.plan_rmse``).
        Exclusive with ``target_error``.
    max_samples : int
        Adaptive sampling: most rays per texel, pilot included.
    sampler : str
        ``"sobol"`` (Owen-scrambled Sobol' sets, the default) or ``"random"`` (independent
        uniform points, for comparisons).
    """

    res: int = 2048
    samples: int = 64
    maps: tuple[str, ...] = ("ao", "bent")
    max_distance: float = math.inf
    seed: int = 0
    threads: int = 0
    padding: int | None = 8
    float32: bool = False
    unwrap: bool = False
    replicates: int = 4
    target_error: float | None = None
    target_rmse: float | None = None
    max_samples: int = 1024
    sampler: str = "sobol"

    def __post_init__(self) -> None:
        for name in ("res", "samples", "seed", "threads", "replicates", "max_samples", "padding"):
            value = getattr(self, name)
            if isinstance(value, numbers.Integral) and not isinstance(value, bool):
                object.__setattr__(self, name, int(value))
        _check_int("res", self.res, 1, 16384)
        _check_int("samples", self.samples, 1, 1 << 20)
        _check_int("seed", self.seed, 0, (1 << 63) - 1)
        _check_int("threads", self.threads, 0, 1024)
        _check_int("replicates", self.replicates, 1, 64)
        if self.padding is not None:
            _check_int("padding", self.padding, 0, 1 << 16)
        maps = tuple(self.maps)
        if not maps:
            raise SettingsError(f"maps: choose at least one of {', '.join(MAP_NAMES)}")
        for name in maps:
            if name not in MAP_NAMES:
                raise SettingsError(f"maps: unknown map {name!r}; choose from {', '.join(MAP_NAMES)}")
        # Keep the canonical order so settings compare and serialise the same way.
        object.__setattr__(self, "maps", tuple(m for m in MAP_NAMES if m in maps))
        for name in ("target_error", "target_rmse"):
            e = getattr(self, name)
            if e is None:
                continue
            if isinstance(e, bool) or not isinstance(e, (int, float)) or not 0 < e < 1:
                raise SettingsError(f"{name}: must be a standard error between 0 and 1 (e.g. 0.01), got {e!r}")
            object.__setattr__(self, name, float(e))
        if self.target_error is not None and self.target_rmse is not None:
            raise SettingsError("target_error and target_rmse: choose one (per texel or for the whole map)")
        _check_int("max_samples", self.max_samples, 1, 1 << 20)
        if self.sampler not in SAMPLERS:
            raise SettingsError(f"sampler: unknown {self.sampler!r}; choose from {', '.join(SAMPLERS)}")
        d = self.max_distance
        if not isinstance(d, (int, float)) or math.isnan(d) or d <= 0:
            raise SettingsError(f"max_distance: must be a positive number of scene units or inf, got {d!r}")
        object.__setattr__(self, "max_distance", float(d))

    @property
    def thread_count(self) -> int:
        return self.threads or os.cpu_count() or 1

    @property
    def adaptive(self) -> bool:
        return self.target_error is not None or self.target_rmse is not None

    @property
    def replicate_count(self) -> int:
        return min(self.replicates, self.samples)

    def to_dict(self) -> dict:
        """The settings as JSON-ready values (for EXR headers and the report)."""
        d = dataclasses.asdict(self)
        d.pop("threads")  # does not change the result, so it stays out of the outputs' bytes
        d["maps"] = list(self.maps)
        d["max_distance"] = None if math.isinf(self.max_distance) else self.max_distance
        d["padding"] = "full" if self.padding is None else self.padding
        return d


def _check_int(name: str, value, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise SettingsError(f"{name}: must be an integer, got {value!r}")
    if not lo <= value <= hi:
        raise SettingsError(f"{name}: must be between {lo} and {hi}, got {value}")
