"""One declaration per output map: what it holds and how every stage treats it.

The stages read a map's facts from here and nowhere else: the images a tile allocates and
their background (``core/bands.py``), which maps the denoiser filters (``core/denoise.py``),
how 8- and 16-bit files store them (``core/encode.py``), the dither salt and the file
headers (``core/result.py``), the settings' checks (``aobake/settings/__init__.py``) and ``--maps``'s help.
A new map is one entry here plus its computation.

The map file formats (``--format``) are declared here too (``FILE_FORMATS``: suffix, bits,
header, the pack's format), read by the settings, the output names (``names.py``) and the
writers (``formats/registry.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

#: ``MapSpec.encoding`` values: how 8- and 16-bit files store a map. EXR always stores the
#: values themselves.
UNIT, VECTOR, RANGE = "unit", "vector", "range"


@dataclass(frozen=True)
class MapSpec:
    """What one output map is.

    name : its ``--maps`` name and the ``{map}`` of its file name.
    summary : one line for ``--help`` and the docs.
    channels : 1 for a scalar map (H, W); 3 for unit vectors (H, W, 3).
    background : the value of texels neither baked nor padded, one per channel.
    encoding : 8- and 16-bit files: ``UNIT`` stores the value clipped to [0, 1], ``VECTOR``
        n * 0.5 + 0.5, ``RANGE`` (v - lo) / (hi - lo) with the map's measured range [lo, hi],
        which the report and the file's header state.
    upper : the largest value the map can hold (the denoiser clips to [0, upper]); None: no bound.
    denoise : whether the denoiser filters it (it has sampling noise to filter).
    dither_salt : its dither noise's offset, so the maps of one bake get independent grain.
    space : for vector maps, a fixed space (``"tangent"``, ``"object"``) or the settings
        field that names it (``"bent_space"``).
    cone : it takes the bent-cone aperture as a fourth channel when ``BakeSettings.bent_cone``.
    raw_only : only a raw bake writes it (a denoised texel's error is not known texel by texel).
    needs : ``"high"`` (a high mesh), ``"bounces"`` (one bounce), ``"rays"`` (the rays method) or None.
    role : ``"occlusion"`` for the map channel packs and glTF bind as occlusion, else None.
    ao_rays : it comes from the AO's hemisphere rays; a bake asking for no such map traces none.
    """

    name: str
    summary: str
    channels: int
    background: tuple[float, ...]
    encoding: str
    upper: float | None
    denoise: bool
    dither_salt: int
    space: str | None = None
    cone: bool = False
    raw_only: bool = False
    needs: tuple[str, ...] = ()
    role: str | None = None
    ao_rays: bool = False

    @property
    def vector(self) -> bool:
        return self.channels == 3

    def space_of(self, settings) -> str | None:
        """"tangent" or "object" for a vector map under ``settings``; None for a scalar one."""
        if self.space is None or self.space in ("tangent", "object"):
            return self.space
        return getattr(settings, self.space)

    def channels_of(self, settings) -> int:
        return self.channels + (1 if self.cone and settings.bent_cone else 0)

    def background_of(self, settings) -> tuple[float, ...]:
        # A cone's background aperture is the open hemisphere's (shading.cone_aperture(1) = 1),
        # beside the AO background it stands next to.
        return self.background + ((CONE_BACKGROUND,) if self.cone and settings.bent_cone else ())

    def pads_whole_background(self, settings) -> bool:
        """An object-space vector map has no flat value to stand for "no data" (any fixed
        direction would cancel against charts facing the other way): its whole background
        takes the nearest baked texel's value (``bands.TileImages.finish``)."""
        return self.space_of(settings) == "object"


#: The bent-cone aperture (alpha) of background texels: the open hemisphere, stored 1.0.
CONE_BACKGROUND = 1.0

#: The flat normal in tangent space: (128, 128, 255) in 8 bits. Engines read every texel of
#: a normal-like map as a direction, and mip levels and bilinear filtering blend the
#: background into the charts, where the zero vector would shorten or tilt them. Y is +0 in
#: both green conventions, so OpenGL and DirectX maps store the same codes. An object-space
#: map has no flat value: its background takes the nearest baked texel's value instead
#: (``MapSpec.pads_whole_background``), and this vector only where a tile has no baked texel.
FLAT_NORMAL = (0.0, 0.0, 1.0)

_ALL = (
    MapSpec("ao", "accessibility: the cosine-weighted unoccluded share of the hemisphere (1 = open)",
            1, (1.0,), UNIT, 1.0, True, 1, role="occlusion", ao_rays=True),
    MapSpec("bent", "bent normals: the mean unoccluded direction (--bent-space, --normal-convention)",
            3, FLAT_NORMAL, VECTOR, None, True, 2, space="bent_space", cone=True, ao_rays=True),
    MapSpec("error", "the AO's per-texel standard error (a raw bake's)",
            1, (0.0,), UNIT, None, False, 3, raw_only=True, needs=("rays",), ao_rays=True),
    MapSpec("indirect", "one bounce of light from the lit surroundings (--bounces 1)",
            1, (0.0,), UNIT, None, True, 4, needs=("bounces",), ao_rays=True),
    MapSpec("normal", "tangent-space normal map of the high mesh (else the --normal-map resampled, or flat)",
            3, FLAT_NORMAL, VECTOR, None, False, 6, space="tangent", needs=("rays",)),
    MapSpec("object-normal", "object-space normals of the high mesh (else of the mesh, --normal-map applied)",
            3, FLAT_NORMAL, VECTOR, None, False, 7, space="object", needs=("rays",)),
    MapSpec("height", "signed distance from the low surface to the high one along the projection, outward +",
            1, (0.0,), RANGE, None, False, 8, needs=("high",)),
    MapSpec("thickness", "share of cosine-weighted rays into the inside that travel --thickness-distance "
                         "unblocked (0 = thin)",
            1, (1.0,), UNIT, 1.0, False, 9, needs=("rays",)),
)

#: name -> MapSpec, in the canonical order settings, files and reports use.
MAPS: dict[str, MapSpec] = {m.name: m for m in _ALL}
MAP_NAMES: tuple[str, ...] = tuple(MAPS)

#: The dither salt of a channel pack (not a map of its own).
PACK_DITHER_SALT = 5


def needs_ao_rays(maps) -> bool:
    """Whether any of ``maps`` (names) comes from the AO's hemisphere rays."""
    return any(MAPS[m].ao_rays for m in maps)


#: ``FileFormat.header`` values: what of a bake's header attributes (version, settings,
#: map...) a file keeps. ``ATTRIBUTES``: all, as EXR header attributes; ``TEXT``: PNG text
#: chunks; ``SETTINGS``: only the settings JSON (TIFF's ImageDescription); ``NO_HEADER``: none
#: (TGA has nowhere to put them: the report has them).
ATTRIBUTES, TEXT, SETTINGS, NO_HEADER = "attributes", "text", "settings", "none"


@dataclass(frozen=True)
class FileFormat:
    """One ``--format``: the files its maps and packed textures are written as.

    name : its ``--format`` name.
    suffix : the file name's suffix (``{ext}`` of the name template is it without the dot);
        ``formats/registry.WRITERS`` holds a writer for each.
    bits : bits per channel of its integer codes; None: floats (EXR: half, float32 with
        ``--float32``), which store a map's values themselves.
    header : what of the header attributes it keeps (``ATTRIBUTES`` ...).
    pack : the format its packed texture is written as: its own, except EXR's (an engine's
        channel pack is an 8-bit texture).
    """

    name: str
    suffix: str
    bits: int | None
    header: str
    pack: str

    @property
    def dither(self) -> bool:
        """Whether ``dither`` applies: only 8-bit codes band visibly."""
        return self.bits == 8


#: name -> FileFormat, in the order ``--format``'s help lists them.
FILE_FORMATS: dict[str, FileFormat] = {f.name: f for f in (
    FileFormat("exr", ".exr", None, ATTRIBUTES, "png8"),
    FileFormat("png16", ".png", 16, TEXT, "png16"),
    FileFormat("png8", ".png", 8, TEXT, "png8"),
    FileFormat("tga", ".tga", 8, NO_HEADER, "tga"),
    FileFormat("tiff16", ".tif", 16, SETTINGS, "tiff16"),
)}
#: The files a per-vertex bake writes, one of each (``formats/meshes.export_vertex_bake``).
VERTEX_SUFFIXES = (".ply", ".glb")
