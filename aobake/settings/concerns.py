"""``BakeSettings`` by concern: one small frozen record per concern (sampling, output files,
normal maps, occlusion rules, the bounce, the filter, the disk method, per-vertex bakes,
high-to-low), each with the settings a stage of that concern reads and, in ``of``, the checks
of the combinations that concern needs or excludes.

Each record holds its settings as a stage uses them, the defaults left to other settings
decided (``concerns.Sampling.samples`` is ``sample_count``). ``BakeSettings`` builds every
record once when it is made, in ``GROUPS`` order (which error a settings object with several
gets), and hands each out as a read-only property (``BakeSettings.sampling``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

from aobake.errors import SettingsError
from aobake.maps import FILE_FORMATS, needs_ao_rays

if TYPE_CHECKING:
    from aobake.settings import BakeSettings

#: The formats with 8-bit channels, which ``dither`` applies to.
EIGHT_BIT_FORMATS = tuple(f.name for f in FILE_FORMATS.values() if f.dither)


@dataclass(frozen=True)
class Sampling:
    """The rays of a ray bake: how many per texel and how they are drawn (``methods/rays``).

    samples : rays per texel in effect (``BakeSettings.sample_count``).
    replicates : independent sequences in effect, at most ``samples`` (``replicate_count``).
    """

    samples: int
    seed: int
    estimator: str
    replicates: int
    sampler: str
    supersample: int
    target_error: float | None
    target_rmse: float | None
    max_samples: int

    @property
    def adaptive(self) -> bool:
        return self.target_error is not None or self.target_rmse is not None

    @property
    def supersample_factor(self) -> int:
        """Surface points per texel side: 1, 2 or 4."""
        return {1: 1, 4: 2, 16: 4}[self.supersample]

    @classmethod
    def of(cls, s: BakeSettings) -> Sampling:
        if s.target_error is not None and s.target_rmse is not None:
            raise SettingsError("target_error and target_rmse: choose one (per texel or for the whole map)")
        if s.adaptive and not needs_ao_rays(s.maps):
            raise SettingsError(f"target_error/target_rmse: they place the AO's rays, and maps {', '.join(s.maps)} "
                                "trace none; bake with --samples, or add ao to maps")
        return cls(samples=s.sample_count, seed=s.seed, estimator=s.estimator, replicates=s.replicate_count,
                   sampler=s.sampler, supersample=s.supersample, target_error=s.target_error,
                   target_rmse=s.target_rmse, max_samples=s.max_samples)


@dataclass(frozen=True)
class OutputFiles:
    """How the maps are written (``core/result.py``, ``names.py``, the bent and normal maps'
    space in ``core/shading.py``): the preset's defaults decided.

    format : one of ``FORMATS`` (``file_format``); pack : one of ``PACK_TARGETS`` or None
    (``pack_target``); name : the template given, None for the preset's or the built-in names
    (``BakeSettings.name_template``); normal_convention : the green channel of tangent-space
    outputs, one of ``CONVENTIONS`` (``output_convention``); bent_space : one of
    ``BENT_SPACES``."""

    format: str
    float32: bool
    dither: bool
    pack: str | None
    roughness_map: str | None
    metallic_map: str | None
    gltf: str | None
    name: str | None
    tiles: str
    normal_convention: str
    bent_space: str

    @classmethod
    def of(cls, s: BakeSettings) -> OutputFiles:
        if s.dither and s.file_format not in EIGHT_BIT_FORMATS:
            raise SettingsError(f"dither: only 8-bit outputs band; use it with format {' or '.join(EIGHT_BIT_FORMATS)}")
        return cls(format=s.file_format, float32=s.float32, dither=s.dither, pack=s.pack_target,
                   roughness_map=s.roughness_map, metallic_map=s.metallic_map, gltf=s.gltf, name=s.name,
                   tiles=s.tiles, normal_convention=s.output_convention, bent_space=s.bent_space)


@dataclass(frozen=True)
class NormalMapping:
    """The input normal maps that tilt each texel's hemisphere (``core/shading.py``)."""

    normal_map: str | None
    detail_normal_map: str | None
    convention: str
    encoding: str
    detail_tiling: float
    detail_blend: str

    @classmethod
    def of(cls, s: BakeSettings) -> NormalMapping:
        if s.detail_normal_map is not None and s.normal_map is None:
            raise SettingsError("detail_normal_map: needs a base normal_map as well")
        return cls(normal_map=s.normal_map, detail_normal_map=s.detail_normal_map,
                   convention=s.normal_map_convention, encoding=s.normal_map_encoding,
                   detail_tiling=s.detail_tiling, detail_blend=s.detail_blend)


@dataclass(frozen=True)
class OcclusionRules:
    """What occludes, and how much (the tracer's rules): reach, fade, back faces, the ground
    plane, parts, the cone of directions."""

    max_distance: float | str
    falloff: str
    ignore_backfaces: bool
    ground_plane: bool
    ground_height: float | None
    up: str
    self_occlusion: str
    spread_angle: float

    @classmethod
    def of(cls, s: BakeSettings) -> OcclusionRules:
        if s.falloff != "none" and s.max_distance == math.inf:
            raise SettingsError(f"falloff: {s.falloff!r} fades occlusion out to max_distance; give a max_distance too")
        return cls(max_distance=s.max_distance, falloff=s.falloff, ignore_backfaces=s.ignore_backfaces,
                   ground_plane=s.ground_plane, ground_height=s.ground_height, up=s.up,
                   self_occlusion=s.self_occlusion, spread_angle=s.spread_angle)


@dataclass(frozen=True)
class IndirectLight:
    """The light reflected once by the occluders (the ``indirect`` map)."""

    bounces: int
    albedo: float
    albedo_map: str | None

    @classmethod
    def of(cls, s: BakeSettings) -> IndirectLight:
        if s.bounces:
            for name, bad in (("ground_plane", True), ("self_occlusion", "same-part"), ("per_vertex", True)):
                if getattr(s, name) == bad:
                    raise SettingsError(f"bounces with {name}: not built yet; bake the bounce without it")
        return cls(bounces=s.bounces, albedo=s.albedo, albedo_map=s.albedo_map)


@dataclass(frozen=True)
class Denoising:
    """The filter of the AO, bent and indirect maps (``core/denoise.py``).

    asked : ``BakeSettings.denoise`` as given (None: left to the default); filter : the one
    this bake runs (``denoiser``)."""

    asked: str | None
    filter: str

    @property
    def on(self) -> bool:
        return self.filter != "off"

    @classmethod
    def of(cls, s: BakeSettings) -> Denoising:
        if s.denoiser == "fast" and "ao" not in s.maps:
            raise SettingsError("denoise fast: the built-in filter is guided by the AO and its measured noise; "
                                "add ao to maps, or use denoise oidn")
        if s.denoised:
            why = ("method disks: its maps have no sampling noise to filter (their error is measured on a "
                   "validation sample anyway)" if s.method == "disks" else
                   "per_vertex: the values live on vertices, not in an image" if s.per_vertex else None)
            if why:
                raise SettingsError(f"denoise with {why}; drop denoise")
        return cls(asked=s.denoise if isinstance(s.denoise, str) else None, filter=s.denoiser)


@dataclass(frozen=True)
class DiskModel:
    """Bunnell's disk method (``methods/disks.py``): its passes and tree threshold. With
    ``method="disks"`` the options that need rays are refused here, each with its reason
    (docs/methods.md, "What the disk method does not do")."""

    passes: int
    threshold: float

    @classmethod
    def of(cls, s: BakeSettings) -> DiskModel:
        if s.method == "disks":
            bad = [f"{name} ({why})" for name, on, why in (
                ("target_error/target_rmse", s.adaptive, "no samples to adapt"),
                ("normal_map", s.normal_map is not None, "disks are per vertex, coarser than its detail"),
                ("high/cage", s.high is not None or s.cage is not None, "high-to-low projects rays"),
                ("per_vertex", s.per_vertex, "not built for disks"),
                ("albedo_map", s.albedo_map is not None, "not built for disks; use albedo"),
                ("ground_plane", s.ground_plane or s.ground_height is not None, "not built for disks"),
                ("falloff", s.falloff != "none", "not built for disks"),
                ("self_occlusion same-part", s.self_occlusion != "all", "not built for disks"),
                ("spread_angle", s.spread_angle < 180.0, "not built for disks"),
                ("ignore_backfaces", s.ignore_backfaces, "disks shadow from their back faces only")) if on]
            if bad:
                raise SettingsError("method disks: not with " + "; ".join(bad) + "; use method rays for these")
        return cls(passes=s.disk_passes, threshold=s.disk_threshold)


@dataclass(frozen=True)
class PerVertex:
    """A bake per vertex instead of per texel (``methods/rays/pervertex.py``)."""

    on: bool
    fit: str

    @classmethod
    def of(cls, s: BakeSettings) -> PerVertex:
        if s.per_vertex:
            other = [m for m in s.maps if m not in ("ao", "bent")]
            if other:
                raise SettingsError(f"per_vertex with maps {', '.join(other)}: per-vertex bakes store ao and bent; "
                                    "bake the other maps as textures")
            for name, why in (("high", "high-to-low writes textures"), ("normal_map", "normal maps need texels"),
                              ("pack", "packs are textures"), ("gltf", "it writes its own GLB")):
                if getattr(s, name) not in (None, "none"):
                    raise SettingsError(f"per_vertex with {name}: not together ({why})")
            if s.self_occlusion != "all":
                raise SettingsError("per_vertex with self_occlusion same-part: not built; bake the parts as "
                                    "separate files")
            if s.adaptive:
                raise SettingsError("per_vertex with a target error: per-vertex bakes use --samples rays per "
                                    "surface point; drop --target-error/--target-rmse")
        return cls(on=s.per_vertex, fit=s.vertex_fit)


@dataclass(frozen=True)
class HighToLow:
    """High-to-low projection (``core/project.py``): the high mesh, the cage and how far to look.

    high : None when the bake is no high-to-low bake (then every other field is unset)."""

    high: str | None
    cage: str | None
    cage_front: float | str | None
    cage_rear: float | str | None
    match_names: bool

    @classmethod
    def of(cls, s: BakeSettings) -> HighToLow:
        if s.high is None:
            for name in ("cage", "cage_front", "cage_rear"):
                if getattr(s, name) is not None:
                    raise SettingsError(f"{name}: only means something when baking from a high mesh; give high too")
            if s.match_names:
                raise SettingsError("match_names: pairs *_low with *_high parts; give a high mesh too")
        elif s.normal_map is not None:
            raise SettingsError("normal_map with a high mesh: the high mesh's own normals carry the detail; "
                                "bake one or the other")
        return cls(high=s.high, cage=s.cage, cage_front=s.cage_front, cage_rear=s.cage_rear,
                   match_names=s.match_names)


#: How ``BakeSettings`` builds its record of each concern (``of``, which checks it), by the
#: property that hands the record out, in the order they are checked.
GROUPS: dict[str, Callable[[BakeSettings], object]] = {
    "sampling": Sampling.of, "output": OutputFiles.of, "normal_mapping": NormalMapping.of,
    "occlusion": OcclusionRules.of, "indirect_light": IndirectLight.of, "denoising": Denoising.of, "disk_model": DiskModel.of,
    "vertex_bake": PerVertex.of, "high_to_low": HighToLow.of,
}
