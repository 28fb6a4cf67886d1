"""Diffuse environment lighting per texel: the bent-normal approximation and its ray-traced
reference (``aobake light``).

What is baked
-------------
Every value is the radiance leaving a white (albedo 1) Lambertian surface lit by the
environment, L_out = E / pi, in the units of the environment map: an unoccluded texel in a
constant environment of radiance L gets exactly L.

* ``light`` (the approximation of the text): L_out ~= A * E(b) / pi, with A the baked
  accessibility, b the bent normal (object space) and E the order-2 SH irradiance of the
  environment (``envlight``).
* ``light_reference`` (the ground truth): L_out = (1/pi) int V(w) L(w) (n.w) dw over the
  hemisphere of the shading normal n, with V the visibility under the bake's occlusion
  rules. With w cosine-distributed (density (n.w)/pi), V(w) L(w) is an unbiased estimate,
  so the reference is the mean of V L over its own rays: the bake's Owen-scrambled Sobol'
  points (``aobake.sample``), seeded independently of the bake's, in R replicates whose
  spread gives each texel's standard error (docs/accuracy.md).
* ``light_error``: light - light_reference, per channel (positive: the approximation is too
  bright, typically where the bent normal points at environment the geometry hides).

The bent normal's approximation replaces int V L cos by A times the cosine-blurred
environment at the mean open direction. Apart from the order-2 SH truncation (bounded in
``envlight``), it is exact for an unoccluded texel and, in a constant environment, for any
occlusion; it fails where the visible directions are not one cone about b: a crease that
sees sky on two sides, a bent normal that points between two openings into an occluded
direction, or a small bright source (the sun) behind the occluder.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from aobake._jit import njit
from aobake._version import __version__
from aobake.core.dilate import pad
from aobake.core.frames import from_tangent_space
from aobake.core.raster import rasterize
from aobake.core.shading import Surface
from aobake.errors import InputError, SettingsError
from aobake.files import check_writable_dir, output_set, write_json
from aobake.formats.exr import read_exr, write_exr
from aobake.formats.images import LUMINANCE
from aobake.formats.meshes import export_mesh
from aobake.formats.registry import unwrapped_suffix
from aobake.geometry import MeshData, unit_or_zero
from aobake.lighting.envlight import EnvMap, irradiance
from aobake.mesh.prepare import as_mesh_data
from aobake.methods.rays.accumulate import (
    GROUND_TOLERANCE,
    OPEN_TOLERANCE,
    falloff_weight,
    height_above_plane,
    point_steps,
    surface_point,
)
from aobake.methods.rays.occluders import Occluders
from aobake.parallel import run_chunks
from aobake.pipeline.bake import bake
from aobake.sample import (
    cosine_hemisphere,
    hash_combine,
    orthonormal_basis,
    scramble_seeds,
    scrambled_sobol2_seeded,
    seed32,
)
from aobake.settings import BakeSettings
from aobake.trace import LocalFrame

#: Rays per texel of the reference unless asked otherwise.
REFERENCE_SAMPLES = 256
#: Mixed into the seed so the reference's rays are independent of the bake's.
_REFERENCE_SALT = 0x4C494748  # "LIGH"
_RAYS_PER_CHUNK = 1 << 18


# ---------------------------------------------------------------------------------------------
# Inputs


def settings_from_dict(d: dict) -> BakeSettings:
    """``BakeSettings.to_dict()`` (an EXR header's ``aobake:settings``) back to settings;
    keys this version does not know are ignored."""
    names = {f.name for f in dataclasses.fields(BakeSettings)}
    kw = {k: v for k, v in d.items() if k in names}
    if kw.get("max_distance", 0) is None:
        kw["max_distance"] = math.inf
    if kw.get("padding") == "full":
        kw["padding"] = None
    if "maps" in kw:
        kw["maps"] = tuple(kw["maps"])
    return BakeSettings(**kw)


@dataclass
class BakedMaps:
    """AO and object-space bent normals on the baked texels of a mesh."""

    mesh: MeshData
    shape: tuple[int, int]
    index: np.ndarray  # (k,) linear texel index
    face: np.ndarray  # (k,)
    bary: np.ndarray  # (k, 3)
    ao: np.ndarray  # (k,) float64
    bent: np.ndarray  # (k, 3) float64 unit, object space
    settings: BakeSettings
    bake_report: dict | None = None
    sources: dict = field(default_factory=dict)
    bake_s: float = 0.0
    #: The bake unwrapped the mesh: the maps follow ``mesh``'s new UVs, which are saved too.
    unwrapped: bool = False
    source_suffix: str = ".obj"
    #: (k,) standard error of ``ao`` when the maps were baked here, else None.
    ao_error: np.ndarray | None = None

    @property
    def mask(self) -> np.ndarray:
        m = np.zeros(self.shape[0] * self.shape[1], bool)
        m[self.index] = True
        return m.reshape(self.shape)


def _texels(mesh: MeshData, shape):

    return rasterize(mesh.uv, mesh.faces, shape)


def bake_maps(mesh, settings: BakeSettings, progress=None) -> BakedMaps:
    """Bake AO and object-space bent normals for the lighting (``aobake.bake``)."""

    if settings.supersample != 1:
        raise SettingsError("supersample: aobake light and preview bake one point per texel; leave it at 1")
    s = dataclasses.replace(settings, maps=("ao", "bent"), bent_space="object", bent_cone=False, pack="none",
                            gltf=None, format="exr")
    t = time.perf_counter()
    result = bake(mesh, s, progress=progress)
    bake_s = time.perf_counter() - t
    if len(getattr(result, "tiles", ())) > 1:
        raise SettingsError(f"{result.mesh.source or result.mesh.name}: the UVs span {len(result.tiles)} UDIM tiles; "
                            "aobake light and preview bake one tile: move the UVs into [0, 1]")
    texels = _texels(result.mesh, result.mask.shape)
    keep = result.mask.reshape(-1)[texels.index]
    if not keep.all():  # the bake's own rasterisation is the authority on which texels it baked
        texels = dataclasses.replace(texels, index=texels.index[keep], face=texels.face[keep], bary=texels.bary[keep])
    ao = result.images["ao"].reshape(-1)[texels.index].astype(np.float64)
    bent = result.images["bent"].reshape(-1, 3)[texels.index].astype(np.float64)
    return BakedMaps(result.mesh, result.mask.shape, texels.index, texels.face, texels.bary, ao, unit_or_zero(bent),
                     s, bake_report=result.report, sources={"ao": "baked", "bent": "baked"}, bake_s=bake_s,
                     unwrapped=result.unwrapped, source_suffix=result.source_suffix,
                     ao_error=result.error.reshape(-1)[texels.index].astype(np.float64))


def read_maps(mesh, ao_path, bent_path, settings: BakeSettings | None = None, bent_space: str | None = None,
              convention: str | None = None) -> BakedMaps:
    """AO and bent-normal EXRs from an earlier bake of ``mesh`` (the mesh they were baked on:
    for an unwrapped bake, ``<stem>_unwrapped.obj``).

    The bent map's space and green convention come from its header (``aobake:space``,
    ``aobake:convention``) unless given; tangent-space vectors are turned back to object
    space in the texel's MikkTSpace frame, as the bake made them. ``settings``: the bake's
    occlusion rules for the reference; default the ones in the AO map's header.
    """

    data = as_mesh_data(mesh)[0]
    if data.uv is None:
        raise InputError(f"{data.source or data.name}: the mesh has no UVs; pass the mesh the maps were baked on "
                         "(for an unwrapped bake, <stem>_unwrapped.obj)")
    try:
        ao_ch, ao_head = read_exr(ao_path)
        bent_ch, bent_head = read_exr(bent_path)
    except Exception as exc:
        raise InputError(f"cannot read the maps ({exc}); pass EXRs written by aobake") from exc
    ao_img = ao_ch.get("Y", ao_ch.get("R"))
    if ao_img is None:
        raise InputError(f"{ao_path}: an AO map needs a Y (or R) channel")
    if not {"R", "G", "B"} <= set(bent_ch):
        raise InputError(f"{bent_path}: a bent-normal map needs R, G and B channels")
    bent_img = np.stack([bent_ch[c] for c in "RGB"], -1).astype(np.float64)
    if ao_img.shape != bent_img.shape[:2]:
        raise InputError(f"{ao_path} is {ao_img.shape[1]}x{ao_img.shape[0]} but {bent_path} is "
                         f"{bent_img.shape[1]}x{bent_img.shape[0]}; pass maps of one bake")
    if settings is None:
        text = _header_text(ao_head.get("aobake:settings")) or _header_text(bent_head.get("aobake:settings"))
        settings = settings_from_dict(json.loads(text)) if text else BakeSettings()
    space = bent_space or _header_text(bent_head.get("aobake:space")) or "tangent"
    conv = convention or _header_text(bent_head.get("aobake:convention")) or "opengl"
    if space not in ("tangent", "object") or conv not in ("opengl", "directx"):
        raise InputError(f"{bent_path}: unknown bent space {space!r} or convention {conv!r}")
    shape = ao_img.shape
    texels = _texels(data, shape)
    if texels.count == 0:
        raise InputError(f"{data.source or data.name}: no texel of the {shape[1]}x{shape[0]} maps lies on the mesh's UVs")
    ao = np.asarray(ao_img, np.float64).reshape(-1)[texels.index]
    bent = bent_img.reshape(-1, 3)[texels.index]
    if space == "tangent":

        frame = LocalFrame.fit(data.positions[np.unique(data.faces)])
        plain = dataclasses.replace(settings.normal_mapping, normal_map=None, detail_normal_map=None)
        surface = Surface(data, plain, settings.output, frame.to_local(data.positions))
        T, B, N = surface.frames(texels.face, texels.bary)
        bent = from_tangent_space(bent, T, B, N, conv)
    else:
        bent = unit_or_zero(bent)
    return BakedMaps(data, shape, texels.index, texels.face, texels.bary, ao, bent, settings,
                     sources={"ao": str(ao_path), "bent": str(bent_path), "bent_space": space, "convention": conv})


def _header_text(value):
    if value is None:
        return None
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    return str(value)


# ---------------------------------------------------------------------------------------------
# The approximation


def approximate_light(ao: np.ndarray, bent: np.ndarray, env: EnvMap, sh: np.ndarray | None = None) -> np.ndarray:
    """(k, 3) A * E(b) / pi: ao (k,), bent (k, 3) object-space unit vectors."""
    sh = env.sh() if sh is None else sh
    return np.asarray(ao, np.float64)[:, None] * irradiance(sh, bent) / math.pi


# ---------------------------------------------------------------------------------------------
# The reference by rays


@dataclass
class Reference:
    """Ray-traced L_out per texel: ``value`` (k, 3), ``error`` (k, 3) standard error."""

    value: np.ndarray
    error: np.ndarray
    samples: int
    replicates: int
    rays_traced: int
    rays_known: int
    seconds: float
    #: ``Occluders.tracer_report``: which tracer answered the rays, and why when not packets.
    tracer: dict = field(default_factory=dict)


def reference_light(mesh: MeshData, face: np.ndarray, bary: np.ndarray, index: np.ndarray, env: EnvMap,
                    settings: BakeSettings, samples: int = REFERENCE_SAMPLES, progress=None) -> Reference:
    """Ray-traced L_out = (1/pi) int V L cos at the surface points (face, bary).

    index : (k,) linear texel indices (key the per-texel scrambling, as in the bake).
    The occlusion rules of ``settings`` apply (max distance, falloff, back faces, ground
    plane, normal maps); a spread cone and same-part occlusion are not modelled (SettingsError).
    """
    s = settings.with_model_distances(mesh.positions[np.unique(mesh.faces)])
    if s.spread_angle < 180.0:
        raise SettingsError("spread_angle: the lighting reference integrates the whole hemisphere; "
                            "bake without --spread-angle or skip the reference (--no-reference)")
    if s.self_occlusion == "same-part" and len(np.unique(mesh.part)) > 1:
        raise SettingsError("self_occlusion: the lighting reference lets every part occlude every other; "
                            "skip the reference (--no-reference) for same-part bakes")
    t_start = time.perf_counter()
    k = len(index)
    replicates = max(1, min(s.replicates, samples))
    occluders = Occluders.of_mesh(mesh, s.occlusion)
    scene, tracer = occluders.single
    local, fn, tmax = scene.positions, scene.face_normals, scene.tmax
    box = np.concatenate([scene.box_lo, scene.box_hi])
    ground = np.zeros(0) if occluders.ground is None else occluders.ground
    shading_all = None
    if s.normal_map is not None:

        surface = Surface(mesh, s.normal_mapping, s.output, local)
        shading_all = surface.shading_normals(face, bary, surface.frames(face, bary))
    seed_hash = hash_combine(seed32(s.seed), _REFERENCE_SALT)
    needs_distance = s.falloff != "none" or s.ignore_backfaces
    value = np.empty((k, 3))
    error = np.empty((k, 3))
    per_chunk = max(1, _RAYS_PER_CHUNK // samples)
    bounds = [(lo, min(k, lo + per_chunk)) for lo in range(0, k, per_chunk)]
    radiance = env.radiance
    matrix = env.matrix

    def run(lo, hi):
        c = hi - lo
        n = c * samples
        origins = np.empty((n, 3), np.float32)
        dirs = np.empty((n, 3), np.float32)
        state = np.empty(n, np.int8)
        t_ground = np.empty(n, np.float64)
        shading_in = np.zeros((0, 3)) if shading_all is None else np.ascontiguousarray(shading_all[lo:hi])
        steps = point_steps(tracer, face[lo:hi], bary[lo:hi], local, mesh.faces, mesh.normals, fn)
        _generate(index[lo:hi], face[lo:hi], bary[lo:hi], steps, local, mesh.faces, mesh.normals, fn, box,
                  shading_in, samples, replicates, seed_hash, ground, tmax, origins, dirs, state, t_ground)
        blocked = np.zeros(n)
        blocked[state == 1] = 1.0
        trace = np.flatnonzero(state == 0)
        known_open = np.flatnonzero(state == 2)
        if needs_distance:

            if len(trace):
                limit = np.minimum(tmax, t_ground[trace])
                t = tracer.first_hit_distance(origins[trace], dirs[trace], limit, cull_backfaces=s.ignore_backfaces)
                blocked[trace] = falloff_weight(np.minimum(t, t_ground[trace]), tmax, s.falloff)
            blocked[known_open] = falloff_weight(t_ground[known_open], tmax, s.falloff)
        else:
            hit_ground = np.isfinite(t_ground)
            blocked[hit_ground & (state != 1)] = 1.0
            trace = trace[~hit_ground[trace]]
            if len(trace):
                blocked[trace] = tracer.occluded(np.ascontiguousarray(origins[trace]),
                                                 np.ascontiguousarray(dirs[trace]), tmax)
        sums = np.zeros((c, replicates, 3))
        _accumulate(dirs, blocked, radiance, matrix, samples, replicates, sums)
        counts = np.array([(samples - r + replicates - 1) // replicates for r in range(replicates)], np.float64)
        value[lo:hi] = sums.sum(axis=1) / samples
        if replicates >= 2:
            means = sums / counts[None, :, None]
            error[lo:hi] = np.sqrt(np.var(means, axis=1, ddof=1) / replicates)
        else:
            # One replicate shows no spread: the worst case of a [0, max L] variable.
            error[lo:hi] = 0.5 * radiance.max(axis=(0, 1)) / math.sqrt(samples)
        return c, len(trace), n - len(trace)

    traced = known = done = 0
    for c, a, b in run_chunks(run, bounds, s.thread_count):
        traced += a
        known += b
        done += c
        if progress is not None:
            progress(done, k)
    return Reference(value, error, samples, replicates, traced, known, time.perf_counter() - t_start,
                     occluders.tracer_report)


@njit
def _generate(texel_index, face, bary, steps, positions, faces, normals, face_normals, box, shading_in, samples,
              replicates, seed32, ground, tmax, origins, dirs, state, t_ground):
    """Every ray of every texel: origin, direction, and what is known without tracing.

    state: 0 = trace it; 1 = blocked (below the triangle's plane, or the point is under the
    ground); 2 = no mesh can block it (the scene's box lies below the texel's plane).
    t_ground: distance to the ground plane along the ray within tmax, else inf.
    """
    has_ground = ground.shape[0] > 0
    w = 0
    for k in range(texel_index.shape[0]):
        px, py, pz, gx, gy, gz, sx, sy, sz = surface_point(positions, faces, normals, face_normals, face[k],
                                                           bary[k, 0], bary[k, 1], bary[k, 2])
        if shading_in.shape[0] > 0:
            sx, sy, sz = shading_in[k, 0], shading_in[k, 1], shading_in[k, 2]
        is_open = height_above_plane(box, px, py, pz, gx, gy, gz) <= OPEN_TOLERANCE
        # Moved off the surface by ``point_steps`` (trace.origin_steps), as in the bake.
        ox, oy, oz = px + steps[k] * gx, py + steps[k] * gy, pz + steps[k] * gz
        tx, ty, tz, bx, by, bz = orthonormal_basis(sx, sy, sz)
        height = 0.0
        if has_ground:
            height = px * ground[0] + py * ground[1] + pz * ground[2] - ground[3]
        t = texel_index[k]
        texel_seed = hash_combine(hash_combine(seed32, t & 0xFFFFFFFF), (t >> 32) & 0xFFFFFFFF)
        for r in range(replicates):
            count = (samples - r + replicates - 1) // replicates
            s_x, s_y = scramble_seeds(hash_combine(texel_seed, r))
            for i in range(count):
                u1, u2 = scrambled_sobol2_seeded(i, s_x, s_y)
                lx, ly, lz = cosine_hemisphere(u1, u2)
                dx = lx * tx + ly * bx + lz * sx
                dy = lx * ty + ly * by + lz * sy
                dz = lx * tz + ly * bz + lz * sz
                st = 2 if is_open else 0
                tg = np.inf
                if dx * gx + dy * gy + dz * gz <= 0.0:
                    st = 1
                elif has_ground:
                    down = -(dx * ground[0] + dy * ground[1] + dz * ground[2])
                    if height < -GROUND_TOLERANCE:
                        st = 1
                    elif down > 0.0 and max(height, 0.0) < down * tmax:
                        tg = max(height, 0.0) / down
                origins[w, 0], origins[w, 1], origins[w, 2] = ox, oy, oz
                dirs[w, 0], dirs[w, 1], dirs[w, 2] = dx, dy, dz
                state[w] = st
                t_ground[w] = tg
                w += 1
    return w


@njit
def _accumulate(dirs, blocked, radiance, matrix, samples, replicates, sums):
    """sums[texel, replicate] += (1 - blocked) * L(direction); rays in ``_generate``'s order.

    L is the environment texel the direction falls in (``EnvMap.texel_of``, in numba)."""
    h, w = radiance.shape[0], radiance.shape[1]
    ray = 0
    for k in range(sums.shape[0]):
        for r in range(replicates):
            count = (samples - r + replicates - 1) // replicates
            for _i in range(count):
                v = 1.0 - blocked[ray]
                if v > 0.0:
                    dx, dy, dz = np.float64(dirs[ray, 0]), np.float64(dirs[ray, 1]), np.float64(dirs[ray, 2])
                    mx = dx * matrix[0, 0] + dy * matrix[1, 0] + dz * matrix[2, 0]
                    my = dx * matrix[0, 1] + dy * matrix[1, 1] + dz * matrix[2, 1]
                    mz = dx * matrix[0, 2] + dy * matrix[1, 2] + dz * matrix[2, 2]
                    length = math.sqrt(mx * mx + my * my + mz * mz)
                    ct = min(1.0, max(-1.0, my / length))
                    row = min(int(math.acos(ct) * (h / math.pi)), h - 1)
                    u = math.atan2(mx, -mz) / (2.0 * math.pi) + 0.5
                    col = int(math.floor(u * w)) % w
                    for ch in range(3):
                        sums[k, r, ch] += v * radiance[row, col, ch]
                ray += 1


# ---------------------------------------------------------------------------------------------
# The whole light bake


@dataclass
class LightResult:
    """images: ``light``, and with a reference ``light_reference`` and ``light_error``
    ((H, W, 3) float32, padded like the bake); mask: baked texels; report: see ``report``."""

    images: dict
    mask: np.ndarray
    filled: np.ndarray
    report: dict
    maps: BakedMaps
    reference: Reference | None = None

    def save(self, out_dir=None, stem: str | None = None, float32: bool | None = None) -> dict[str, Path]:
        """Write ``<stem>_light.exr`` (+ ``_light_reference.exr``, ``_light_error.exr``),
        ``<stem>_light.json`` and, when the bake unwrapped the mesh, ``<stem>_unwrapped.obj``
        (or ``.glb``) whose UVs the maps follow. Returns name -> path."""

        mesh = self.maps.mesh
        if out_dir is None:
            out_dir = Path(mesh.source).parent if mesh.source else Path.cwd()
        out_dir = check_writable_dir(out_dir)
        stem = stem or mesh.name
        half = not (self.maps.settings.float32 if float32 is None else float32)
        attrs = {"aobake:version": __version__,
                 "aobake:settings": json.dumps(self.maps.settings.to_dict(), sort_keys=True),
                 "aobake:environment": json.dumps(self.report["environment"], sort_keys=True),
                 "aobake:quantity": "radiance leaving a white Lambertian surface (E/pi), environment units"}
        paths = {}
        with output_set(out_dir):  # one unit, the report renamed into place last
            for name, img in self.images.items():
                path = out_dir / f"{stem}_{name}.exr"
                write_exr(path, {"RGB": img}, {**attrs, "aobake:map": name}, half=half)
                paths[name] = path
            if self.maps.unwrapped:
                suffix = unwrapped_suffix(self.maps.source_suffix)
                path = out_dir / f"{stem}_unwrapped{suffix}"
                export_mesh(mesh, path)
                paths["mesh"] = path
            self.report["outputs"] = {k: str(v) for k, v in paths.items()}
            path = out_dir / f"{stem}_light.json"
            write_json(path, self.report)
            paths["report"] = path
        return paths


def bake_light(mesh, env: EnvMap, settings: BakeSettings | None = None, *, ao=None, bent=None, reference: bool = True,
               reference_samples: int = REFERENCE_SAMPLES, progress=None, **kwargs) -> LightResult:
    """Diffuse environment lighting of every texel, approximated through the bent normal and,
    with ``reference``, ray traced, with the approximation's error.

    mesh : path, trimesh object or MeshData.  env : ``EnvMap`` (``envlight.read_env``).
    settings / kwargs : the bake's settings (``BakeSettings`` fields), used to bake AO and
        bent normals unless ``ao`` and ``bent`` (EXR paths of an earlier bake) are given;
        then the maps' header settings give the occlusion rules of the reference, and the
        threads, seed and padding come from ``settings`` when it is given.
    """
    t_start = time.perf_counter()
    if settings is None:
        settings = BakeSettings(**kwargs)
    elif kwargs:
        settings = dataclasses.replace(settings, **kwargs)
    if (ao is None) != (bent is None):
        raise SettingsError("ao and bent: give both maps of an earlier bake, or neither to bake them now")
    if reference_samples < 1:
        raise SettingsError(f"reference_samples: must be at least 1, got {reference_samples}")
    if ao is None:
        maps = bake_maps(mesh, settings, progress=None)
    else:
        maps = read_maps(mesh, ao, bent)
        maps.settings = dataclasses.replace(maps.settings, threads=settings.threads, seed=settings.seed,
                                            padding=settings.padding, float32=settings.float32)
    s = maps.settings
    t = time.perf_counter()
    sh = env.sh()
    approx = approximate_light(maps.ao, maps.bent, env, sh)
    approx_s = time.perf_counter() - t
    ref = None
    if reference:
        ref = reference_light(maps.mesh, maps.face, maps.bary, maps.index, env, s, reference_samples, progress)
    h, w = maps.shape
    images = {"light": _image(maps, approx)}
    if ref is not None:
        images["light_reference"] = _image(maps, ref.value)
        images["light_error"] = _image(maps, approx - ref.value)

    mask = maps.mask
    filled = pad(images, mask, s.padding)
    report = _report(maps, env, sh, approx, ref, s)
    timings = {"bake": round(maps.bake_s, 4)} if maps.bake_report is not None else {}
    timings["sh_and_approximation"] = round(approx_s, 4)
    if ref is not None:
        timings["reference"] = round(ref.seconds, 4)
    timings["total"] = round(time.perf_counter() - t_start, 4)
    report["timings_s"] = timings
    return LightResult(images, mask, filled, report, maps, ref)


def _image(maps: BakedMaps, values: np.ndarray) -> np.ndarray:
    h, w = maps.shape
    img = np.zeros((h * w, 3), np.float32)
    img[maps.index] = values
    return img.reshape(h, w, 3)


def error_stats(approx: np.ndarray, ref: Reference, approx_error: np.ndarray | None = None) -> dict:
    """The approximation's error against the reference, over the baked texels (luminance).

    approx_error : (k,) standard error of the approximation's luminance from the bake's own
        noise (AO standard error times E(b)/pi), when known. Then ``rmse_beyond_noise`` is
        the part of the RMSE that neither Monte Carlo error explains: the bent normal's own.
    """
    diff = approx - ref.value
    lum = diff @ LUMINANCE
    ref_lum = ref.value @ LUMINANCE
    se_lum = np.sqrt((ref.error ** 2) @ (LUMINANCE ** 2))  # channels' errors taken independent
    rmse = float(np.sqrt(np.mean(lum ** 2))) if len(lum) else 0.0
    noise = float(np.sqrt(np.mean(se_lum ** 2))) if len(lum) else 0.0
    mean_ref = float(np.mean(ref_lum)) if len(lum) else 0.0
    out = {
        "rmse_rgb": [float(x) for x in np.sqrt(np.mean(diff ** 2, axis=0))] if len(lum) else [0.0] * 3,
        "rmse": rmse,
        "p95_abs": float(np.percentile(np.abs(lum), 95)) if len(lum) else 0.0,
        "max_abs": float(np.max(np.abs(lum))) if len(lum) else 0.0,
        "mean": float(np.mean(lum)) if len(lum) else 0.0,
        "relative_rmse": rmse / mean_ref if mean_ref > 0 else None,
        "reference_noise_rmse": noise,
        # E[diff^2] = bias^2 + reference variance: the part of the RMSE the reference's own
        # noise does not explain.
        "rmse_beyond_reference_noise": math.sqrt(max(0.0, rmse * rmse - noise * noise)),
        "texels_beyond_3_sigma": int(np.count_nonzero(np.abs(lum) > 3.0 * np.maximum(se_lum, 1e-300))),
    }
    if approx_error is not None and len(lum):
        bake_noise = float(np.sqrt(np.mean(approx_error ** 2)))
        out["approximation_noise_rmse"] = bake_noise
        out["rmse_beyond_noise"] = math.sqrt(max(0.0, rmse * rmse - noise * noise - bake_noise * bake_noise))
    return out


def _report(maps: BakedMaps, env: EnvMap, sh, approx, ref: Reference | None, s: BakeSettings) -> dict:
    lum = approx @ LUMINANCE
    report = {
        "aobake_version": __version__,
        "input": maps.mesh.source,
        "quantity": "radiance leaving a white Lambertian surface, E/pi, in the environment's units "
                    "(an unoccluded texel in a constant environment L gets L); luminance = Rec. 709 weights",
        "environment": {"name": env.name, "path": env.source, "size": [env.shape[1], env.shape[0]], "up": env.up,
                        "rotate": env.rotate,
                        "mean_radiance": [float(x) for x in env.mean_radiance()],
                        "sh_radiance": [[float(x) for x in row] for row in sh]},
        "maps": maps.sources,
        "resolution": [maps.shape[1], maps.shape[0]],
        "width": maps.shape[1],
        "height": maps.shape[0],
        "texels_baked": int(len(maps.index)),
        "approximation": {"method": "A * E_sh2(bent) / pi", "mean": float(lum.mean()) if len(lum) else 0.0},
        "settings": s.to_dict(),
    }
    if maps.bake_report is not None:
        report["bake"] = {k: maps.bake_report[k] for k in ("samples_per_texel", "rays_traced", "error", "warnings")
                          if k in maps.bake_report}
    if ref is not None:
        se_lum = np.sqrt((ref.error ** 2) @ (LUMINANCE ** 2))
        report["reference"] = {
            "method": "mean of V * L over cosine-distributed rays (scrambled Sobol', independent of the bake's)",
            "samples_per_texel": ref.samples, "replicates": ref.replicates,
            "rays_traced": int(ref.rays_traced), "rays_known_without_tracing": int(ref.rays_known),
            **ref.tracer,
            "mean": float((ref.value @ LUMINANCE).mean()) if len(se_lum) else 0.0,
            "mean_standard_error": float(se_lum.mean()) if len(se_lum) else 0.0,
            "p95_standard_error": float(np.percentile(se_lum, 95)) if len(se_lum) else 0.0,
            "estimated_rmse": float(np.sqrt(np.mean(se_lum ** 2))) if len(se_lum) else 0.0,
        }
        approx_error = None
        if maps.ao_error is not None:
            approx_error = maps.ao_error * ((irradiance(sh, maps.bent) / math.pi) @ LUMINANCE)
        report["error"] = error_stats(approx, ref, approx_error)
    return report


def summary(report: dict) -> str:
    """A few human lines for stderr."""
    env = report["environment"]
    lines = [f"aobake light: {report['input']}: {report['texels_baked']:,} texels at "
             f"{report['resolution'][0]}x{report['resolution'][1]}, environment {env['name']} "
             f"({env['size'][0]}x{env['size'][1]}, up {env['up']})",
             f"  approximation A*E(bent)/pi: mean {report['approximation']['mean']:.4g}"]
    ref = report.get("reference")
    if ref:
        e = report["error"]
        rel = f" ({100 * e['relative_rmse']:.1f}% of the mean)" if e["relative_rmse"] is not None else ""
        lines.append(f"  reference by rays: mean {ref['mean']:.4g}, {ref['samples_per_texel']} rays per texel, "
                     f"its own error RMSE {ref['estimated_rmse']:.3g}")
        lines.append(f"  approximation error: RMSE {e['rmse']:.4g}{rel}, 95th percentile |error| {e['p95_abs']:.4g}, "
                     f"mean {e['mean']:+.3g}")
        if "rmse_beyond_noise" in e:
            lines.append(f"  of which Monte Carlo noise: bake {e['approximation_noise_rmse']:.3g}, reference "
                         f"{e['reference_noise_rmse']:.3g}; the bent normal's own error RMSE ~{e['rmse_beyond_noise']:.4g}")
        else:
            lines.append(f"  beyond the reference's noise: RMSE {e['rmse_beyond_reference_noise']:.4g}")
    t = report.get("timings_s", {})
    if t:
        lines.append("  time " + ", ".join(f"{k} {v:.2f}s" for k, v in t.items()))
    return "\n".join(lines)
