"""Bake settings: one frozen dataclass, validated once at the API boundary.

Each field is declared once, with its value type (how it is written and checked), its
option's help and how ``--help`` states its default (``Setting``, the field's metadata;
the types in ``settings/values.py``). ``options/flags.py`` makes the command's options from
these declarations, and ``aobake.bake()`` builds a ``BakeSettings`` from keyword arguments:
flags, config files, ``AOBAKE_*`` variables, batch manifests and the API share one parser per
value type, the same checks (each field's, then each concern's combinations, in
``settings/concerns.py``) and the same messages.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from typing import Any, cast

from aobake.errors import SettingsError
from aobake.maps import FILE_FORMATS, MAP_NAMES, MAPS
from aobake.presets import PRESET_NAMES, PRESETS
from aobake.settings.concerns import (
    EIGHT_BIT_FORMATS,
    GROUPS,
    Denoising,
    DiskModel,
    HighToLow,
    IndirectLight,
    NormalMapping,
    OcclusionRules,
    OutputFiles,
    PerVertex,
    Sampling,
)
from aobake.settings.values import (
    Choice,
    Distance,
    FilePath,
    Flag,
    Int,
    Invalid,
    MapList,
    Memory,
    Padding,
    Real,
    Size,
    Template,
    UvSet,
    relative_fraction,
    setting,
)
from aobake.settings.values import texture_size as texture_size  # the map size parser, also here

SAMPLERS = ("sobol", "random")
ESTIMATORS = ("net", "replicates")
BENT_SPACES = ("tangent", "object")
CONVENTIONS = ("opengl", "directx")
#: How input normal maps store vectors: decided per file, unsigned n * 0.5 + 0.5, or signed.
NORMAL_ENCODINGS = ("auto", "unorm", "signed")
DETAIL_BLENDS = ("basis", "rnm")
#: Which UV tiles a bake fills: "auto" (one image, or one per UDIM tile when the faces span
#: several), "0-1" (the 0-1 square only), "udim" (one image per occupied UDIM tile, always).
TILE_MODES = ("auto", "0-1", "udim")
#: Denoisers: the built-in filter, Open Image Denoise, none (``BakeSettings.denoise``).
DENOISERS = ("fast", "oidn", "off")
#: Rays per texel when ``samples`` is not given, by denoiser: the raw bake's 64 as before;
#: the built-in filter's from its measured error per second (docs/benchmarks.md, "The
#: built-in filter").
DEFAULT_SAMPLES = {"off": 64, "oidn": 64, "fast": 16}
#: The most texels per image the built-in filter is chosen for by default. It holds about 66
#: bytes per texel of the image beyond the raw bake's (spot at 2048²: 653 MB peak against
#: 375 MB): at 16384² that is about 18 GB more than the raw bake's 7.4 GB, so larger maps
#: bake raw unless ``denoise`` says otherwise.
FAST_DEFAULT_MAX_TEXELS = 8192 * 8192
FORMATS = tuple(FILE_FORMATS)
PACK_TARGETS = ("gltf-orm", "unreal-orm", "unity-urp", "hdrp-mask")
#: What ``pack`` accepts: a target, or "none" (no packed texture, also under a preset that packs).
PACK_CHOICES = (*PACK_TARGETS, "none")
SUPERSAMPLES = (1, 4, 16)
UP_AXES = ("y", "z")
FALLOFFS = ("none", "linear", "smooth")
SELF_OCCLUSION = ("all", "same-part")
VERTEX_FITS = ("least-squares", "area")
METHODS = ("rays", "disks")


@dataclass(frozen=True)
class BakeSettings:
    """What to bake and how.

    Built flat, from the keyword fields below; the stages read each concern as one record,
    checked when the settings are made: ``sampling``, ``output``, ``normal_mapping``,
    ``occlusion``, ``indirect_light``, ``denoising``, ``disk_model``, ``vertex_bake``, ``high_to_low``
    (``GROUPS``). Each field's value type, option help and default text are its metadata
    (``Setting``).

    res : int or (int, int)
        Texture size in texels, each side 1 to 16384: an int for a square map, or a
        ``(width, height)`` pair, width first as in image editors (and Pillow's
        ``Image.size``); the images are then ``(height, width)`` numpy arrays. The string
        ``"WxH"`` (the command line's spelling) is accepted too. Stored as an int when square
        (``(1024, 1024)`` becomes ``1024``), else as the ``(width, height)`` tuple (a
        ``[width, height]`` list in ``to_dict``, the report and headers); ``width``,
        ``height`` and ``shape`` read it either way.
    samples : int or None
        Rays per texel (>= 1). None (the default): ``DEFAULT_SAMPLES`` of the filter in
        effect (``denoiser``), 64 for a raw bake and fewer for the built-in filter;
        ``sample_count`` is the number used.
    maps : tuple of str
        Which of ``MAP_NAMES`` to compute and write (``aobake/maps.py`` declares each).
    max_distance : float or str
        Occluders farther than this (scene units) do not count; ``math.inf`` = unlimited.
        A string such as ``"5%"`` is that share of the mesh's bounding-box diagonal
        (sbsbaker's "relative to bounding box"), turned into scene units once the mesh is
        loaded (``with_model_distances``). ``cage_front``/``cage_rear`` take the same form.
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
    flip_normals : bool
        Bake the mesh turned inside out: every face's winding and every normal reversed (for
        closed shells wound inward, which the report names; ``mesh/orientation.py``).
    denoise : str, bool or None
        How the AO, bent-normal and indirect maps are filtered (``core/denoise.py``):
        ``"fast"``, the built-in filter guided by each texel's surface position, normal and
        measured noise (``core/atrous.py``); ``"oidn"``, Open Image Denoise's lightmap filter,
        seam-aware (the ``denoise`` extra); ``"off"``, the raw bake. None (the default) is
        ``"fast"`` where the built-in filter has something to do: a ray bake of the AO map
        that is not per-vertex, adaptive or asked for the per-texel ``error`` map, which
        only a raw bake has, and whose images are at most 8192² texels (the filter's memory:
        ``FAST_DEFAULT_MAX_TEXELS``); ``"off"`` otherwise (``denoiser`` says which). True and False
        stand for ``"oidn"`` and ``"off"`` (what they meant before the built-in filter).
        When filtering, texels at chart edges get up to ``denoise.EDGE_RAYS`` (``FAST_EDGE_RAYS``) times
        ``samples`` (at most ``denoise.EDGE_EXTRA`` more rays over the map); the map's error
        is measured on a validation sample traced with an independent seed (its RMSE, bias
        and their intervals in the report), and the per-texel ``error`` map is not written:
        a denoised texel's error is not known texel by texel.
    estimator : str
        How a texel's rays are drawn and its error estimated (docs/accuracy.md, "The
        estimator"): ``"net"`` (the default) draws all of them from one Owen-scrambled Sobol'
        sequence and rescales the spread of its four blocks by the convergence rate measured
        on the map; ``"replicates"`` draws ``replicates`` independently scrambled sequences
        and takes their spread as it is (no model, but about 1.4 times the error at equal rays).
    replicates : int
        Independently scrambled sequences per texel (2 to 64) for ``estimator="replicates"``.
        Clamped to ``samples``.
    target_error : float or None
        Adaptive sampling: give each texel rays until the standard error of its AO is
        expected below this (see ``methods/rays/adaptive.py``); ``samples`` is then ignored.
    target_rmse : float or None
        Adaptive sampling to a map-level target: share rays among texels so that the AO
        map's expected RMSE reaches this with the fewest rays (``adaptive.plan_rmse``).
        Exclusive with ``target_error``.
    max_samples : int
        Adaptive sampling: most rays per texel, pilot included.
    sampler : str
        ``"sobol"`` (Owen-scrambled Sobol' sets, the default) or ``"random"`` (independent
        uniform points, for comparisons).
    bent_space : str
        ``"tangent"`` (MikkTSpace: X = +u tangent, Y = bitangent, Z = normal) or ``"object"``.
    normal_convention : str or None
        Green channel of tangent-space outputs: ``"opengl"`` (Y+) or ``"directx"`` (Y-). None
        (the default): ``"directx"`` with ``pack="unreal-orm"`` (the maps are going to Unreal,
        which reads DirectX), else the ``preset``'s, else ``"opengl"``; ``output_convention``
        is the one used. Object-space vectors have no such convention and are never flipped.
    bent_cone : bool
        Also store the bent cone's aperture (sin^2 alpha = AO, Klehm et al. 2011) as alpha
        of the bent map, as alpha / (pi / 2) in [0, 1].
    normal_map, detail_normal_map : str or None
        Tangent-space normal maps (PNG, EXR, TGA) that tilt the hemisphere of every texel.
    normal_map_convention : str
        Green channel of the input normal maps: ``"opengl"`` or ``"directx"``.
    normal_map_encoding : str
        How the input normal maps store vectors: ``"unorm"`` (n * 0.5 + 0.5, every PNG and
        TGA), ``"signed"`` (n itself, an EXR only), or ``"auto"``: an EXR is signed when a
        value is negative or its vectors come closer to unit length read as signed.
    detail_tiling : float
        UV repeat of the detail normal map.
    detail_blend : str
        ``"basis"`` (re-orthonormalised second perturbation) or ``"rnm"`` (reoriented
        normal mapping, Barre-Brisebois and Hill 2012).
    format : str or None
        ``"exr"``, ``"png16"``, ``"png8"``, ``"tga"`` or ``"tiff16"`` (linear, no sRGB). None
        (the default): the ``preset``'s, else ``"exr"`` (``file_format``).
    pack : str or None
        Also write an engine-packed texture: ``gltf-orm``, ``unreal-orm``, ``unity-urp``,
        ``hdrp-mask``, with ``roughness_map`` / ``metallic_map`` merged in (else defaults);
        ``"none"``: no packed texture. None (the default): the ``preset``'s, else none
        (``pack_target``).
    preset : str or None
        An engine (``aobake/presets.py``: ``blender``, ``unreal``, ``unity``, ``godot``,
        ``gltf``) whose import defaults fill ``normal_convention``, ``format``, ``pack`` and
        ``name`` where those are None; a value given for them wins. The fields keep what was
        given, so ``dataclasses.replace`` with another preset decides them again.
    gltf : str or None
        Also write this ``.glb`` (or one self-contained ``.gltf``) with the AO bound as each baked
        material's occlusionTexture: for a glTF/GLB input, the input file itself with everything
        in it kept (``formats/gltf.py``; an unwrap adds its UVs as the next ``TEXCOORD_n``); for
        other inputs, the mesh with its (baked) UVs.
    supersample : int
        1, 4 or 16 surface points per texel on a regular sub-grid (those on the surface),
        sharing the texel's rays.
    ignore_backfaces : bool
        Hits on the back of a triangle (as its vertex normals orient it) do not occlude.
    ground_plane : bool
        Add an infinite solid plane, perpendicular to ``up``, at ``ground_height``.
    ground_height : float or None
        Height of the ground plane along ``up`` (scene units); None = the mesh's lowest point.
    up : str
        ``"y"`` (glTF's up) or ``"z"``.
    falloff : str
        ``"none"``: any hit within ``max_distance`` occludes fully; ``"linear"``/``"smooth"``:
        a hit at distance t occludes 1 - t/d or 1 - smoothstep(t/d) (needs ``max_distance``).
    self_occlusion : str
        ``"all"``: every part occludes every other; ``"same-part"``: each part only itself.
    spread_angle : float
        Full apex angle (degrees, (0, 180]) of the cone around the normal that rays are cast
        into, cosine-weighted; 180 = the hemisphere.
    high : str or None
        High-to-low: bake the AO and bent normal of this high-poly mesh's surface, found
        along the (low) mesh's normals, into the low mesh's UVs (``core/project.py``).
    cage : str or None
        High-to-low: a cage mesh (the low mesh with moved vertices) the rays start from.
    cage_front, cage_rear : float or None
        High-to-low: how far in front of / behind the low surface to look for the high one
        (scene units). Default: 2% of the low mesh's bounding-box diagonal; ``cage_rear``
        defaults to ``cage_front``.
    match_names : bool
        High-to-low: ``X_low`` parts project only onto ``X_high`` parts.
    per_vertex : bool
        Bake per vertex instead of per texel (no UVs needed): AO and bent normal (object
        space) fitted to every vertex from surface samples, written as ``{stem}_vertex.ply``
        and ``{stem}_vertex.glb`` (``methods/rays/pervertex.py``).
    vertex_fit : str
        ``"least-squares"`` (Kavan et al. 2011: the per-triangle linear field closest to the
        samples) or ``"area"`` (area-weighted average of the samples around each vertex).
    bounces : int
        0, or 1: also bake the light reflected once by the occluders under a uniform white
        sky, the ``indirect`` map (same units as AO; AO + indirect is the total).
    albedo : float
        Reflectance of the occluders for ``bounces`` (0 to 1), where no ``albedo_map`` says.
    albedo_map : str or None
        Reflectance texture in the occluder mesh's UVs (its base-colour map: the luminance
        of its linearised colour is used), or ``"material"``: the mesh file's own base
        colour textures and factors, per part (``formats.meshes.material_albedo``).
    method : str
        ``"rays"`` (Embree, the default) or ``"disks"``: Bunnell's disk-based AO (GPU Gems 2,
        ch. 14; ``methods/disks.py``), no rays, no sampling noise, a model error instead
        (docs/methods.md). Disks support ao, bent and the bounce (with ``albedo``), not the
        ray-only options (refused here, with the reason).
    disk_passes : int
        Disks: shadowing passes (>= 1); pass k weights each emitter by its accessibility from
        pass k - 1; the result is the mean of the last two passes.
    disk_threshold : float
        Disks: a tree node stands in for its disks when distance^2 > this x its area.
    dither : bool
        8-bit outputs (``png8``, ``tga``): add triangular noise of one code step before
        rounding, so soft AO gradients do not band (the mean is unchanged; the same seed
        gives the same bytes).
    uv_set : int or str
        The mesh's UV set to bake into: 0 is the first; N > 0 is a glTF file's
        ``TEXCOORD_N`` or an FBX file's N-th UV layer (lightmap and AO layouts often live on
        ``TEXCOORD_1``, where ``TEXCOORD_0`` overlaps or tiles); a name picks an FBX UV layer
        by its name (a string of digits is the number). A glTF input's ``--gltf`` output binds the
        occlusion with ``texCoord`` N; another input's carries that set as its only one (``texCoord`` 0).
    tiles : str
        ``"auto"``: one image, or one per UDIM tile when the faces span several; ``"0-1"``:
        only the faces in the 0-1 UV square are baked (the common habit of moving mirrored
        or stacked shells one tile over keeps them out), and every face still occludes;
        ``"udim"``: one image per occupied UDIM tile even for a single tile.
    name : str or None
        Output file name template with ``{stem}``, ``{map}``, ``{udim}`` and ``{ext}``
        (``mesh/udim.py``); None: the ``preset``'s, else ``{stem}_{map}.{ext}``, or
        ``{stem}_{map}.{udim}.{ext}`` when the UVs span several UDIM tiles (``name_template``).
        Only a template given here decides the tiles (one with ``{udim}`` asks for them).
    max_memory : int, str or None
        The most memory the bake may use, in bytes or as a size such as ``"8G"`` (``K``, ``M``,
        ``G``, ``T``: powers of 1024); stored in bytes. A bake whose estimated peak is more is
        refused before it starts (``budget.check``). None: the memory the machine has free
        (its cgroup's and the address-space limit included). Does not change the result.
    """

    res: int | tuple[int, int] = setting(
        2048, Size(), "Texture size in texels: N for N x N, or WxH (width x height, e.g. 2048x1024); sides 1 to 16384.")
    samples: int | None = setting(
        None, Int(1, most=1 << 20), "Rays per texel.",
        default_text=", ".join(f"{n} with --denoise {d}" for d, n in DEFAULT_SAMPLES.items()))
    maps: tuple[str, ...] = setting(
        ("ao", "bent"), MapList(),
        "Maps to compute and write, a comma list of: " + "; ".join(f"{m.name} ({m.summary})" for m in MAPS.values()) + ".")
    max_distance: float | str = setting(
        math.inf, Distance(), "Ignore occluders farther than this: scene units, or N% of the bounding-box diagonal.",
        default_text="unlimited")
    seed: int = setting(0, Int(0, (1 << 63) - 1), "Seed of the sample scrambling.")
    threads: int = setting(0, Int(0, most=1024), "Tracing threads; 0 = all cores. Does not change the result.")
    padding: int | None = setting(8, Padding(), "Texels of padding around charts, or 'full' to fill the background.")
    float32: bool = setting(False, Flag(), "Write full-float EXRs instead of half floats.")
    unwrap: bool = setting(False, Flag(), "Unwrap with xatlas even if the mesh has UVs.")
    flip_normals: bool = setting(
        False, Flag(), "Bake the mesh turned inside out (faces and normals reversed): for closed shells wound "
                       "inward, which bake black and which the summary names.")
    estimator: str = setting(
        "net", Choice(ESTIMATORS),
        "All of a texel's rays in one scrambled net (error from its blocks, rescaled by the measured convergence "
        "rate), or --replicates independent sets (a model-free error bar, about 1.4x the error at equal rays).")
    replicates: int = setting(4, Int(2, 64), "Independent point sets per texel with --estimator replicates.")
    target_error: float | None = setting(
        None, Real("a standard error between 0 and 1 (e.g. 0.01)", 0, 1, lo_open=True, hi_open=True),
        "Adaptive: give each texel rays until its AO standard error is below this (e.g. 0.01); --samples is then "
        "ignored.")
    target_rmse: float | None = setting(
        None, Real("a standard error between 0 and 1 (e.g. 0.01)", 0, 1, lo_open=True, hi_open=True),
        "Adaptive: share rays among texels to reach this AO map RMSE with the fewest rays.")
    max_samples: int = setting(1024, Int(1, most=1 << 20), "Adaptive: most rays per texel.")
    sampler: str = setting(
        "sobol", Choice(SAMPLERS), "Scrambled Sobol' points, or independent random points (for comparisons).")
    bent_space: str = setting(
        "tangent", Choice(BENT_SPACES),
        "Bent normals in MikkTSpace tangent space (X = +u, Y = bitangent, Z = normal) or object space.")
    normal_convention: str | None = setting(
        None, Choice(CONVENTIONS), "Green channel of tangent-space outputs: OpenGL Y+ or DirectX Y-.",
        default_text="directx with --pack unreal-orm, else the --preset's, else opengl")
    bent_cone: bool = setting(False, Flag(), "Also store the bent cone aperture (sin^2 a = AO) as alpha / (pi/2).")
    normal_map: str | None = setting(
        None, FilePath(), "Tangent-space normal map (PNG, EXR, TGA) tilting each texel's hemisphere.")
    detail_normal_map: str | None = setting(
        None, FilePath(), "A second, tiled normal map applied on top of --normal-map.")
    normal_map_convention: str = setting(
        "opengl", Choice(CONVENTIONS), "Green channel of the input normal maps.")
    normal_map_encoding: str = setting(
        "auto", Choice(NORMAL_ENCODINGS),
        "How the input normal maps store vectors: unorm (n*0.5+0.5; every PNG/TGA), signed (an EXR holding n), "
        "or auto (an EXR by its values).")
    detail_tiling: float = setting(
        1.0, Real("a positive number", 0, lo_open=True, finite=True), "UV repeat of the detail map.")
    detail_blend: str = setting(
        "basis", Choice(DETAIL_BLENDS), "Re-orthonormalised second perturbation, or reoriented normal mapping.")
    format: str | None = setting(
        None, Choice(FORMATS),
        "Map file format; PNG, TGA (8-bit) and TIFF (16-bit) are linear, vectors encoded n*0.5+0.5.",
        default_text="the --preset's, else exr")
    pack: str | None = setting(
        None, Choice(PACK_CHOICES),
        "Also write AO packed into the channel layout an engine expects; none: no packed texture.",
        default_text="the --preset's, else none")
    preset: str | None = setting(
        None, Choice(PRESET_NAMES),
        f"Defaults for an engine's import ({', '.join(PRESET_NAMES)}): --normal-convention, --format, --pack and "
        "--name as docs/engines.md lists them; options given still win.", default_text="none", metavar="ENGINE")
    roughness_map: str | None = setting(None, FilePath(), "Roughness to merge into --pack (else 1.0).")
    metallic_map: str | None = setting(None, FilePath(), "Metallic to merge into --pack (else 0.0).")
    gltf: str | None = setting(
        None, FilePath(),
        "Also write this .glb (or one self-contained .gltf) with the AO bound as occlusionTexture: a glTF/GLB "
        "input's own file, everything in it kept; other inputs' mesh and UVs.")
    supersample: int = setting(
        1, Choice(SUPERSAMPLES, "1, 4 or 16 points per texel"),
        "Surface points per texel (a 2x2 or 4x4 sub-grid), sharing the texel's rays: smooths fine UV detail and "
        "chart silhouettes.")
    ignore_backfaces: bool = setting(
        False, Flag(), "Hits on the back of a face do not occlude (floating geometry, open shells).")
    ground_plane: bool = setting(False, Flag(), via="--ground-plane")
    ground_height: float | None = setting(
        None, Real("a finite height in scene units", finite=True),
        "The ground plane at this height, negative ones too (implies --ground-plane).", metavar="HEIGHT")
    up: str = setting("y", Choice(UP_AXES), "Up axis of the ground plane (glTF: y).")
    falloff: str = setting(
        "none", Choice(FALLOFFS), "How occlusion fades with hit distance out to --max-distance (which it needs).")
    self_occlusion: str = setting(
        "all", Choice(SELF_OCCLUSION),
        "Whether every part of the file occludes the others, or each part only itself.")
    spread_angle: float = setting(
        180.0, Real("a cone angle in degrees, more than 0 and at most 180", 0, 180, lo_open=True),
        "Apex angle of the cone of rays around the normal; 180 = the whole hemisphere.", metavar="DEG")
    high: str | None = setting(
        None, FilePath(), "High-to-low: bake this high-poly mesh's AO and bent normals into MESH's UVs.")
    cage: str | None = setting(
        None, FilePath(), "High-to-low: cast the rays from this cage (MESH with moved vertices) towards MESH.")
    cage_front: float | str | None = setting(None, Distance(positive=False), via="--cage-distance")
    cage_rear: float | str | None = setting(None, Distance(positive=False), via="--cage-distance")
    match_names: bool = setting(False, Flag(), "High-to-low: X_low parts project only onto X_high parts.")
    per_vertex: bool = setting(
        False, Flag(), "Bake per vertex instead (no UVs needed): <stem>_vertex.ply and .glb with AO as vertex "
                       "colour plus ao/bent attributes.")
    vertex_fit: str = setting(
        "least-squares", Choice(VERTEX_FITS),
        "Per-vertex: least-squares fit to surface samples (Kavan et al. 2011) or area-weighted mean.")
    bounces: int = setting(
        0, Int(0, 1),
        "1: also bake one bounce of light off the occluders (<stem>_indirect.exr; AO + indirect = total).")
    albedo: float = setting(
        0.8, Real("a reflectance between 0 and 1", 0, 1), "Reflectance of the occluders for --bounces.")
    albedo_map: str | None = setting(
        None, FilePath(keyword="material"),
        "Reflectance texture in the occluders' UVs (e.g. the base-colour map) for --bounces, or 'material' for "
        "the mesh file's own base colour (glTF baseColor, OBJ map_Kd/Kd).")
    method: str = setting(
        "rays", Choice(METHODS),
        "rays: Embree, Monte Carlo. disks: Bunnell's disk-based AO (no rays, no noise, a model error; "
        "docs/methods.md).")
    disk_passes: int = setting(
        2, Int(1, 16),
        "Disks: shadowing passes; each weights the shadow casters by their accessibility from the last.")
    disk_threshold: float = setting(
        16.0, Real("a positive number (distance^2 / area)", 0, lo_open=True, finite=True),
        "Disks: a tree node stands in for its disks beyond distance^2 = this x its area.")
    name: str | None = setting(
        None, Template(), "Output file names from {stem}, {map}, {udim}, {ext}.",
        default_text="the --preset's, else {stem}_{map}.{ext}, or {stem}_{map}.{udim}.{ext} when the UVs span "
                     "several UDIM tiles")
    tiles: str = setting(
        "auto", Choice(TILE_MODES),
        "UV tiles to bake: auto (several UDIM tiles when the faces span them), 0-1 (only the 0-1 square; shells "
        "moved out of it still occlude), udim (one image per tile, always).")
    uv_set: int | str = setting(
        0, UvSet(),
        "UV set to bake into: 0 = the first; N = a glTF's TEXCOORD_N or an FBX's N-th UV layer (e.g. 1 for a "
        "lightmap layout); NAME = an FBX UV layer's name.")
    dither: bool = setting(
        False, Flag(), f"8-bit outputs ({', '.join(EIGHT_BIT_FORMATS)}): dither by one code step so soft gradients "
                       "do not band.")
    denoise: str | bool | None = setting(
        None, Choice(DENOISERS),
        "Filter the AO, bent and indirect maps: fast, the built-in filter guided by each texel's surface position, "
        "normal and measured noise; oidn, Open Image Denoise (pip install 'aobake[denoise]'); off, the raw bake "
        "(with the per-texel error map). Chart edges get up to 3x --samples (at most 25% more rays in all) and the "
        "error is measured on a validation sample.",
        default_text="fast, or off for --maps error, --target-error/--target-rmse, --per-vertex, --method disks and "
                     "maps over 8192x8192")
    thickness_distance: float | str = setting(
        "10%", Distance(),
        "The thickness map's reach: rays into the inside that travel this far unblocked count as thick; scene "
        "units, or N% of the bounding-box diagonal.")
    max_memory: int | str | None = setting(
        None, Memory(),
        "The most memory the bake may use (e.g. 8G, 512M); a bake estimated to need more is refused before it "
        "starts.", default_text="the memory the machine has free")

    def __post_init__(self) -> None:
        self._check_denoise()
        self._check_values()
        self._check_maps()
        self._check_combinations()

    def _check_values(self) -> None:
        """Each field on its own, through its value type (``Setting.value``), stored as that
        type stores it (ints as int, reals as float, paths as str, distances as float or "N%")."""
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is None and f.default is None:
                continue  # left to a default decided later (the preset's, the filter's, the mesh's)
            try:
                object.__setattr__(self, f.name, f.metadata["setting"].value.parse(value))
            except Invalid as exc:
                raise SettingsError(f"{f.name}: {exc}") from None
        if self.ground_height is not None:
            object.__setattr__(self, "ground_plane", True)

    def _check_denoise(self) -> None:
        """``denoise`` as given (True/False become "oidn"/"off"). It and ``samples`` keep what
        was asked for, None included, so that ``dataclasses.replace`` with other maps or
        another method decides the defaults again; ``denoiser`` and ``sample_count`` are what
        this bake does."""
        if isinstance(self.denoise, bool):
            object.__setattr__(self, "denoise", "oidn" if self.denoise else "off")

    @property
    def denoiser(self) -> str:
        """The filter this bake runs, one of ``DENOISERS``: ``denoise`` where given, else
        ``"fast"`` for a ray bake of the AO map that is not per-vertex, adaptive or asked for
        the per-texel error map (which only a raw bake has), of at most
        ``FAST_DEFAULT_MAX_TEXELS`` texels an image; else ``"off"``."""
        if isinstance(self.denoise, str):  # True and False became "oidn" and "off"
            return self.denoise
        raw = (self.method != "rays" or self.per_vertex or self.adaptive or "error" in self.maps
               or "ao" not in self.maps or self.width * self.height > FAST_DEFAULT_MAX_TEXELS)
        return "off" if raw else "fast"

    @property
    def denoised(self) -> bool:
        """Whether a filter runs (``denoiser`` is not ``"off"``)."""
        return self.denoiser != "off"

    @property
    def sample_count(self) -> int:
        """Rays per texel: ``samples``, else the default of the filter in effect."""
        return self.samples if self.samples is not None else DEFAULT_SAMPLES[self.denoiser]

    def _check_maps(self) -> None:
        """What the maps need, and the map the bounce writes (the names are checked by ``MapList``)."""
        maps = self.maps
        if self.bounces:
            maps = (*maps, "indirect")  # the bounce is what was asked for: its map is written
        # Keep the canonical order so settings compare and serialise the same way.
        object.__setattr__(self, "maps", tuple(m for m in MAP_NAMES if m in maps))
        for name in self.maps:
            for need in MAPS[name].needs:
                why = {"high": (self.high is None, "a high mesh (--high): it is measured between the low surface "
                                                   "and the high one"),
                       "rays": (self.method != "rays", "the rays method (--method rays)"),
                       "bounces": (not self.bounces, "bounces=1 (--bounces 1)")}[need]
                if why[0]:
                    raise SettingsError(f"maps: {name} needs {why[1]}")

    def _check_combinations(self) -> None:
        """Options that need, or exclude, each other: each concern's record checks its own
        (``GROUPS``), and is kept for the stages that take it."""
        object.__setattr__(self, "_groups", {name: group(self) for name, group in GROUPS.items()})

    @property
    def sampling(self) -> Sampling:
        return self.__dict__["_groups"]["sampling"]

    @property
    def output(self) -> OutputFiles:
        return self.__dict__["_groups"]["output"]

    @property
    def normal_mapping(self) -> NormalMapping:
        return self.__dict__["_groups"]["normal_mapping"]

    @property
    def occlusion(self) -> OcclusionRules:
        return self.__dict__["_groups"]["occlusion"]

    @property
    def indirect_light(self) -> IndirectLight:
        return self.__dict__["_groups"]["indirect_light"]

    @property
    def denoising(self) -> Denoising:
        return self.__dict__["_groups"]["denoising"]

    @property
    def disk_model(self) -> DiskModel:
        return self.__dict__["_groups"]["disk_model"]

    @property
    def vertex_bake(self) -> PerVertex:
        return self.__dict__["_groups"]["vertex_bake"]

    @property
    def high_to_low(self) -> HighToLow:
        return self.__dict__["_groups"]["high_to_low"]

    @property
    def relative_distances(self) -> dict[str, str]:
        """The distances given as a share of the bounding-box diagonal: field -> ``"N%"``."""
        return {name: value for name in RELATIVE_DISTANCES if isinstance(value := getattr(self, name), str)
                and (name != "thickness_distance" or "thickness" in self.maps)}

    def with_model_distances(self, positions) -> "BakeSettings":
        """These settings with every ``"N%"`` distance turned into scene units: N% of the
        bounding-box diagonal of ``positions`` ((n, 3), the vertices the faces use)."""
        relative = self.relative_distances
        if not relative:
            return self
        # numpy's array methods only: this module is imported by ``aobake --help``, which
        # loads no numpy.
        extent = positions.max(axis=0) - positions.min(axis=0) if len(positions) else None
        diagonal = math.sqrt(float((extent * extent).sum())) if extent is not None else 0.0
        if not diagonal > 0:
            raise SettingsError(f"{', '.join(relative)}: a share of the bounding-box diagonal needs a mesh with extent; "
                                "give the distance in scene units")
        # relative_distances holds "N%" strings only, each of which has its fraction.
        distances: dict[str, Any] = {name: cast(float, relative_fraction(v)) * diagonal for name, v in relative.items()}
        return dataclasses.replace(self, **distances)

    @property
    def file_format(self) -> str:
        """The map file format: ``format``, else the preset's, else ``"exr"``."""
        return self._preset_default("format", "exr")

    @property
    def output_convention(self) -> str:
        """The green channel of tangent-space outputs: ``normal_convention``, else
        ``"directx"`` for an explicit ``pack="unreal-orm"`` (Unreal reads DirectX maps), else
        the preset's, else ``"opengl"``."""
        if self.normal_convention is None and self.pack == "unreal-orm":
            return "directx"
        return self._preset_default("normal_convention", "opengl")

    @property
    def pack_target(self) -> str | None:
        """The packed texture written (one of ``PACK_TARGETS``), or None."""
        target = self._preset_default("pack", None)
        return None if target == "none" else target

    def name_template(self, udim: bool = False) -> str | None:
        """The output name template: ``name``, else the preset's for one image (or, ``udim``,
        for UDIM tiles); None: the built-in names (``names.output_name``)."""
        names = PRESETS[self.preset].name if self.preset is not None else None
        if self.name is not None or names is None:
            return self.name
        return names[1 if udim else 0]

    def _preset_default(self, field: str, default):
        """Field ``field`` as given; where None, the preset's value, else ``default``."""
        value = getattr(self, field)
        if value is None and self.preset is not None:
            value = getattr(PRESETS[self.preset], field)
        return default if value is None else value

    @property
    def width(self) -> int:
        """Texels per image row (along u)."""
        return self.res if isinstance(self.res, int) else self.res[0]

    @property
    def height(self) -> int:
        """Image rows (along v)."""
        return self.res if isinstance(self.res, int) else self.res[1]

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W): the numpy shape of every map this bake writes."""
        return self.height, self.width

    @property
    def thread_count(self) -> int:
        return self.threads or os.cpu_count() or 1

    @property
    def needs_tangents(self) -> bool:
        return (self.normal_map is not None or "normal" in self.maps
                or ("bent" in self.maps and self.bent_space == "tangent"))

    @property
    def supersample_factor(self) -> int:
        """Surface points per texel side: 1, 2 or 4."""
        return {1: 1, 4: 2, 16: 4}[self.supersample]

    @property
    def adaptive(self) -> bool:
        return self.target_error is not None or self.target_rmse is not None

    @property
    def replicate_count(self) -> int:
        return min(self.replicates, self.sample_count)

    def to_dict(self) -> dict:
        """The settings as JSON-ready values (for EXR headers and the report)."""
        d = dataclasses.asdict(self)
        for name in ("threads", "max_memory"):
            d.pop(name)  # does not change the result, so it stays out of the outputs' bytes
        d["maps"] = list(self.maps)
        d["res"] = self.res if isinstance(self.res, int) else list(self.res)  # [width, height]
        d["max_distance"] = None if self.max_distance == math.inf else self.max_distance
        d["padding"] = "full" if self.padding is None else self.padding
        # What the bake did, not what was left to the defaults.
        d["samples"], d["denoise"] = self.sample_count, self.denoiser
        d["format"], d["normal_convention"] = self.file_format, self.output_convention
        d["pack"], d["name"] = self.pack_target, self.name_template()
        if "thickness" not in self.maps:
            d.pop("thickness_distance")  # a map not baked has no settings in the outputs
        return d


#: Distances that may be given as a share of the bounding-box diagonal ("5%").
RELATIVE_DISTANCES = ("max_distance", "cage_front", "cage_rear", "thickness_distance")
