"""The command line: a thin click parser over ``aobake.bake()``.

``aobake MESH [OPTIONS]`` bakes; later subcommands (``aobake convergence ...``) live beside it
in the same group, and a first argument that is not a subcommand name is taken as the mesh
of the default ``bake`` command.
"""

from __future__ import annotations

import math
import signal
import sys
from pathlib import Path

import click

from aobake.errors import AobakeError
from aobake.options.config import ConfigCommand
from aobake.options.config import remember as _remember
from aobake.settings import MAP_NAMES


class _DefaultGroup(click.Group):
    """A group whose unknown first word is the MESH argument of its default command."""

    default_command = "bake"

    def parse_args(self, ctx, args):
        if args and args[0] not in self.commands and args[0] not in ("-h", "--help", "--version"):
            args = [self.default_command, *args]
        return super().parse_args(ctx, args)

    def format_usage(self, ctx, formatter):
        formatter.write_usage("aobake", "MESH [OPTIONS]  |  aobake COMMAND [ARGS]...")

    def format_options(self, ctx, formatter):
        # `aobake --help` shows the bake options too: baking is what most people came for.
        command = self.commands[self.default_command]
        with formatter.section("Bake options (aobake MESH ...)"):
            formatter.write_dl([r for p in command.get_params(ctx) if (r := p.get_help_record(ctx))])
        super().format_options(ctx, formatter)


def _maps(ctx, param, value: str) -> tuple[str, ...]:
    names = tuple(v.strip() for v in value.split(",") if v.strip())
    bad = [n for n in names if n not in MAP_NAMES]
    if bad or not names:
        raise click.BadParameter(f"{', '.join(bad) or 'nothing'} is not a map; choose a comma list of {', '.join(MAP_NAMES)}")
    return names


def _ground(ctx, param, value):
    """``--ground-plane`` alone -> "auto" (the lowest point); with a value -> that height."""
    if value is None or str(value).lower() in ("auto", "true"):
        return None if value is None else "auto"
    if str(value).lower() == "false":
        return None
    try:
        height = float(value)
    except ValueError:
        height = math.nan
    if not math.isfinite(height):
        raise click.BadParameter(f"{value!r}: give a height in scene units, e.g. --ground-plane 0 "
                                 "(negative: --ground-height -0.5)")
    return height


def _cage_distance(ctx, param, value):
    """``FRONT`` or ``FRONT,REAR`` in scene units -> (front, rear)."""
    if value is None:
        return None
    try:
        parts = [float(v) for v in str(value).split(",")]
    except ValueError:
        parts = []
    if len(parts) not in (1, 2) or not all(math.isfinite(v) and v >= 0 for v in parts):
        raise click.BadParameter(f"{value!r}: give FRONT or FRONT,REAR, distances >= 0 in scene units, e.g. 0.05,0.02")
    return parts[0], parts[-1]


def _padding(ctx, param, value: str) -> int | None:
    if value == "full":
        return None
    try:
        n = int(value)
    except ValueError:
        n = -1
    if n < 0:
        raise click.BadParameter(f"{value!r}: give a number of texels (0 or more) or 'full'")
    return n


@click.group(cls=_DefaultGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="aobake", prog_name="aobake")
def main():
    """Bake ambient occlusion and bent normals from a mesh's UV layout.

    \b
      aobake mesh.obj --res 2048            bake AO and bent normals beside the mesh
      aobake bake --help                    every bake option
    """


@main.command(cls=ConfigCommand, context_settings={"show_default": True})
@click.argument("mesh", required=False, metavar="MESH", type=click.Path(dir_okay=True, path_type=Path))
@click.option("--config", type=click.Path(path_type=Path), metavar="FILE", default=None, expose_value=False,
              callback=_remember, show_default=False,
              help="TOML file of option values (keys = long flag names); flags and AOBAKE_* variables "
                   "override it.  [default: $AOBAKE_CONFIG]")
@click.option("--print-config", is_flag=True, expose_value=False, callback=_remember,
              help="Print the effective settings as TOML, with where each came from, and exit.")
@click.option("--res", type=click.IntRange(1, 16384), default=2048, help="Texture width and height in texels.")
@click.option("--samples", type=click.IntRange(min=1), default=64, help="Rays per texel.")
@click.option("--maps", default="ao,bent", callback=_maps, help=f"Maps to compute and write: a comma list of {', '.join(MAP_NAMES)}.")
@click.option("--max-distance", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Ignore occluders farther than this, in scene units.  [default: unlimited]", show_default=False)
@click.option("--target-error", type=click.FloatRange(0, 1, min_open=True, max_open=True), default=None,
              help="Adaptive: give each texel rays until its AO standard error is below this (e.g. 0.01); "
                   "--samples is then ignored.", show_default=False)
@click.option("--target-rmse", type=click.FloatRange(0, 1, min_open=True, max_open=True), default=None,
              help="Adaptive: share rays among texels to reach this AO map RMSE with the fewest rays.",
              show_default=False)
@click.option("--max-samples", type=click.IntRange(min=1), default=1024, help="Adaptive: most rays per texel.")
@click.option("--sampler", type=click.Choice(["sobol", "random"]), default="sobol",
              help="Scrambled Sobol' points, or independent random points (for comparisons).")
@click.option("--seed", type=click.IntRange(0, 2**63 - 1), default=0, help="Seed of the sample scrambling.")
@click.option("--threads", type=click.IntRange(min=0), default=0, help="Tracing threads; 0 = all cores. Does not change the result.")
@click.option("--padding", default="8", callback=_padding, help="Texels of padding around charts, or 'full' to fill the background.")
@click.option("--bent-space", type=click.Choice(["tangent", "object"]), default="tangent",
              help="Bent normals in MikkTSpace tangent space (X = +u, Y = bitangent, Z = normal) or object space.")
@click.option("--normal-convention", type=click.Choice(["opengl", "directx"]), default="opengl",
              help="Green channel of tangent-space outputs: OpenGL Y+ or DirectX Y-.")
@click.option("--bent-cone", is_flag=True, help="Also store the bent cone aperture (sin^2 a = AO) as alpha / (pi/2).")
@click.option("--normal-map", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Tangent-space normal map (PNG, EXR, TGA) tilting each texel's hemisphere.")
@click.option("--normal-map-convention", type=click.Choice(["opengl", "directx"]), default="opengl",
              help="Green channel of the input normal maps.")
@click.option("--detail-normal-map", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="A second, tiled normal map applied on top of --normal-map.")
@click.option("--detail-tiling", type=click.FloatRange(min=0, min_open=True), default=1.0, help="UV repeat of the detail map.")
@click.option("--detail-blend", type=click.Choice(["basis", "rnm"]), default="basis",
              help="Re-orthonormalised second perturbation, or reoriented normal mapping.")
@click.option("--format", "fmt", type=click.Choice(["exr", "png16", "png8"]), default="exr",
              help="Map file format; PNGs are linear, vectors encoded n*0.5+0.5.")
@click.option("--pack", type=click.Choice(["gltf-orm", "unreal-orm", "unity-urp", "hdrp-mask"]), default=None,
              help="Also write AO packed into the channel layout an engine expects.", show_default=False)
@click.option("--roughness-map", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Roughness to merge into --pack (else 1.0).", show_default=False)
@click.option("--metallic-map", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Metallic to merge into --pack (else 0.0).", show_default=False)
@click.option("--gltf", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write this GLB: the mesh, its UVs and the AO bound as occlusionTexture.", show_default=False)
@click.option("--float32", is_flag=True, help="Write full-float EXRs instead of half floats.")
@click.option("--unwrap", is_flag=True, help="Unwrap with xatlas even if the mesh has UVs.")
@click.option("--supersample", type=click.Choice(["1", "4", "16"]), default="1", callback=lambda c, p, v: int(v),
              help="Surface points per texel (a 2x2 or 4x4 sub-grid), sharing the texel's rays: smooths "
                   "fine UV detail and chart silhouettes.")
@click.option("--ignore-backfaces", is_flag=True,
              help="Hits on the back of a face do not occlude (floating geometry, open shells).")
@click.option("--ground-plane", "ground", is_flag=False, flag_value="auto", default=None, metavar="[HEIGHT]",
              callback=_ground,
              help="Add an infinite ground plane under the mesh along --up, at HEIGHT (scene units; "
                   "default: the mesh's lowest point).", show_default=False)
@click.option("--ground-height", type=float, default=None, metavar="HEIGHT", show_default=False,
              help="The ground plane at this height, negative ones too (implies --ground-plane).")
@click.option("--up", type=click.Choice(["y", "z"]), default="y", help="Up axis of the ground plane (glTF: y).")
@click.option("--falloff", type=click.Choice(["none", "linear", "smooth"]), default="none",
              help="How occlusion fades with hit distance out to --max-distance (which it needs).")
@click.option("--self-occlusion", type=click.Choice(["all", "same-part"]), default="all",
              help="Whether every part of the file occludes the others, or each part only itself.")
@click.option("--spread-angle", type=click.FloatRange(0, 180, min_open=True), default=180.0, metavar="DEG",
              help="Apex angle of the cone of rays around the normal; 180 = the whole hemisphere.")
@click.option("--high", type=click.Path(dir_okay=False, path_type=Path), default=None, show_default=False,
              help="High-to-low: bake this high-poly mesh's AO and bent normals into MESH's UVs.")
@click.option("--cage-distance", "cage_distance", default=None, metavar="FRONT[,REAR]", callback=_cage_distance,
              show_default=False,
              help="High-to-low: look for the high surface this far in front of / behind MESH (scene "
                   "units).  [default: 2% of MESH's bounding-box diagonal; REAR = FRONT]")
@click.option("--cage", type=click.Path(dir_okay=False, path_type=Path), default=None, show_default=False,
              help="High-to-low: cast the rays from this cage (MESH with moved vertices) towards MESH.")
@click.option("--match-names", is_flag=True, help="High-to-low: X_low parts project only onto X_high parts.")
@click.option("--per-vertex", is_flag=True,
              help="Bake per vertex instead (no UVs needed): <stem>_vertex.ply and .glb with AO as vertex "
                   "colour plus ao/bent attributes.")
@click.option("--vertex-fit", type=click.Choice(["least-squares", "area"]), default="least-squares",
              help="Per-vertex: least-squares fit to surface samples (Kavan et al. 2011) or area-weighted mean.")
@click.option("--bounces", type=click.IntRange(0, 1), default=0,
              help="1: also bake one bounce of light off the occluders (<stem>_indirect.exr; AO + indirect = total).")
@click.option("--albedo", type=click.FloatRange(0, 1), default=0.8, help="Reflectance of the occluders for --bounces.")
@click.option("--albedo-map", type=click.Path(dir_okay=False), default=None, show_default=False,
              help="Reflectance texture in the occluders' UVs (e.g. the base-colour map) for --bounces, or "
                   "'material' for the mesh file's own base colour (glTF baseColor, OBJ map_Kd/Kd).")
@click.option("--method", type=click.Choice(["rays", "disks"]), default="rays",
              help="rays: Embree, Monte Carlo. disks: Bunnell's disk-based AO (no rays, no noise, a model error; "
                   "docs/methods.md).")
@click.option("--disk-passes", type=click.IntRange(1, 16), default=2,
              help="Disks: shadowing passes; each weights the shadow casters by their accessibility from the last.")
@click.option("--disk-threshold", type=click.FloatRange(min=0, min_open=True), default=16.0,
              help="Disks: a tree node stands in for its disks beyond distance^2 = this x its area.")
@click.option("--name", default=None, metavar="TEMPLATE", show_default=False,
              help="Output file names from {stem}, {map}, {udim}, {ext}.  [default: {stem}_{map}.{ext}, "
                   "or {stem}_{map}.{udim}.{ext} when the UVs span several UDIM tiles]")
@click.option("--out-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Where to write the outputs.  [default: beside the mesh]", show_default=False)
@click.option("-q", "--quiet", is_flag=True, help="No summary and no progress bar.")
def bake(mesh: Path, max_distance, target_error, target_rmse, fmt, ground, ground_height, cage_distance, out_dir,
         quiet, **options):
    """Bake MESH (OBJ, glTF/GLB, PLY, STL, OFF) into <stem>_ao.exr and <stem>_bent.exr.

    Bent normals are in MikkTSpace tangent space by default (--bent-space object for object
    space).

    Also writes <stem>_bake.json (counts, timings, estimated error) and, when the mesh is
    unwrapped, <stem>_unwrapped.obj (or .glb) whose UVs the maps follow.
    """
    from aobake.files import check_writable_dir

    try:
        settings = bake_settings(max_distance=max_distance, target_error=target_error, target_rmse=target_rmse,
                                 fmt=fmt, ground=ground, ground_height=ground_height, cage_distance=cage_distance,
                                 **options)
        target = check_writable_dir(out_dir if out_dir is not None else mesh.parent)
        with _terminate_as_interrupt():
            result = _run_bake(mesh, settings, quiet)
            result.save(target)
    except AobakeError as exc:
        _fail(exc)
    if not quiet:
        from aobake.core.report import summary

        click.echo(summary(result.report), err=True)


def bake_settings(*, max_distance, target_error, target_rmse, fmt, ground, ground_height, cage_distance, **options):
    """The ``BakeSettings`` of the bake command's converted parameters (all but mesh, out_dir
    and quiet). ``bake`` and every asset of ``batch`` build their settings here, so an option
    whose parameter is not named as its BakeSettings field is translated in this one place."""
    from aobake.settings import BakeSettings

    if target_error is not None and target_rmse is not None:
        raise click.UsageError("--target-error and --target-rmse: choose one")
    # Every other option is named as its BakeSettings field.
    return BakeSettings(max_distance=math.inf if max_distance is None else max_distance,
                        target_error=target_error, target_rmse=target_rmse, format=fmt,
                        ground_plane=ground is not None or ground_height is not None,
                        ground_height=ground_height if ground in (None, "auto") else ground,
                        cage_front=cage_distance[0] if cage_distance else None,
                        cage_rear=cage_distance[1] if cage_distance else None, **options)


def _sample_list(ctx, param, value: str) -> tuple[int, ...]:
    try:
        counts = tuple(int(v) for v in value.split(",") if v.strip())
    except ValueError:
        counts = ()
    if not counts or min(counts) < 1:
        raise click.BadParameter(f"{value!r}: give a comma list of positive sample counts, e.g. 4,16,64,256")
    return counts


@main.command(context_settings={"show_default": True})
@click.argument("mesh", type=click.Path(dir_okay=True, path_type=Path))
@click.option("--res", type=click.IntRange(1, 16384), default=256, help="Texture width and height in texels.")
@click.option("--samples", default="4,8,16,32,64,128,256,512,1024", callback=_sample_list,
              help="Comma list of samples per texel to bake.")
@click.option("--reference-samples", type=click.IntRange(min=1), default=None,
              help="Samples per texel of the reference bake.  [default: 4 x the largest count]", show_default=False)
@click.option("--max-distance", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Ignore occluders farther than this, in scene units.  [default: unlimited]", show_default=False)
@click.option("--seed", type=click.IntRange(0, 2**63 - 1), default=0, help="Seed of the sample scrambling.")
@click.option("--threads", type=click.IntRange(min=0), default=0, help="Tracing threads; 0 = all cores.")
@click.option("--unwrap", is_flag=True, help="Unwrap with xatlas even if the mesh has UVs.")
@click.option("--out-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Where to write the CSV, JSON and plot.  [default: beside the mesh]", show_default=False)
@click.option("--plot/--no-plot", default=True, help="Write the log-log PNG plot (needs aobake[plot]).")
def convergence(mesh: Path, res, samples, reference_samples, max_distance, seed, threads, unwrap, out_dir, plot):
    """Bake MESH at increasing sample counts and report error against time.

    Prints samples, wall seconds, rays, measured RMSE against a high-sample reference,
    reported (estimated) RMSE and the 95th-percentile texel error; writes the same as
    <stem>_convergence.csv and .json, and a log-log plot <stem>_convergence.png.
    """
    from aobake.files import check_writable_dir
    from aobake.pipeline.convergence import convergence as run
    from aobake.pipeline.convergence import table, write_outputs
    from aobake.settings import BakeSettings

    try:
        settings = BakeSettings(res=res, max_distance=math.inf if max_distance is None else max_distance,
                                seed=seed, threads=threads, unwrap=unwrap)
        target = check_writable_dir(out_dir if out_dir is not None else mesh.parent)
        if plot:
            _require_matplotlib()
        with _terminate_as_interrupt():
            report = run(mesh, samples, reference_samples=reference_samples, settings=settings,
                         progress=lambda msg: click.echo(f"aobake convergence: {msg}", err=True))
            paths = write_outputs(report, target, Path(mesh).stem, plot=plot)
    except AobakeError as exc:
        _fail(exc)
    click.echo(table(report))
    for path in paths.values():
        click.echo(f"wrote {path}", err=True)


@main.command("compose-normals", context_settings={"show_default": True})
@click.argument("base", type=click.Path(dir_okay=False, path_type=Path))
@click.argument("detail", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--tiling", type=click.FloatRange(min=0, min_open=True), default=1.0, help="UV repeat of DETAIL over BASE.")
@click.option("--method", type=click.Choice(["basis", "rnm"]), default="basis",
              help="Re-orthonormalised second perturbation, or reoriented normal mapping.")
@click.option("--convention", type=click.Choice(["opengl", "directx"]), default="opengl", help="Green channel of all maps.")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Combined map: .png (16-bit) or .exr.")
def compose_normals(base: Path, detail: Path, tiling, method, convention, output: Path):
    """Combine a BASE and a tiled DETAIL tangent-space normal map into one map."""
    import numpy as np

    from aobake.core.normalmap import compose_normal_maps
    from aobake.formats.images import read_normal_image

    try:
        if output.suffix.lower() not in (".png", ".exr"):
            raise click.UsageError(f"{output}: the output must be .png or .exr")
        from aobake.files import check_writable_dir

        check_writable_dir(output.parent if str(output.parent) else Path("."))
        b, b_signed = read_normal_image(base)
        d, d_signed = read_normal_image(detail)
        # compose_normal_maps works on [0, 1] encodings.
        b = b * 0.5 + 0.5 if b_signed else b
        d = d * 0.5 + 0.5 if d_signed else d
        out = compose_normal_maps(b, d, tiling, method, convention)
        if output.suffix.lower() == ".png":
            from aobake.formats.png import write_png

            write_png(output, out, bits=16)
        else:
            from aobake.formats.exr import write_exr

            write_exr(output, {"RGB": np.asarray(out, np.float32) * 2 - 1}, {"aobake:method": method}, half=False)
    except AobakeError as exc:
        _fail(exc)
    click.echo(f"wrote {output}", err=True)


def _parsed(parse_name):
    """A click callback running ``aobake.preview.<parse_name>`` (imported only when used)."""
    def callback(ctx, param, value):
        from aobake.lighting import preview

        try:
            return getattr(preview, parse_name)(value)
        except ValueError as exc:
            raise click.BadParameter(str(exc)) from None

    return callback


def _lighting_options(res_default: int):
    """The options ``light`` and ``preview`` share: environment, maps, and the bake of them."""
    options = [
        click.argument("mesh", type=click.Path(dir_okay=True, path_type=Path)),
        click.option("--env", "env_path", type=click.Path(dir_okay=False, path_type=Path), required=True,
                     help="Equirectangular environment map of linear radiance: .exr or Radiance .hdr "
                          "(row 0 = zenith, image centre = -Z for --up y, +Y for --up z)."),
        click.option("--up", type=click.Choice(["y", "z"]), default="y",
                     help="The mesh's up axis: the environment's zenith (and the ground plane's normal)."),
        click.option("--rotate", type=float, default=0.0, metavar="DEG",
                     help="Turn the environment about the up axis (counter-clockwise seen from above)."),
        click.option("--ao", "ao_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
                     help="AO map of an earlier bake of MESH (with --bent); else AO and bent normals are baked now.",
                     show_default=False),
        click.option("--bent", "bent_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
                     help="Bent-normal map of that bake (its header gives tangent/object space).", show_default=False),
        click.option("--res", type=click.IntRange(1, 16384), default=res_default, help="Bake: texture size in texels."),
        click.option("--samples", type=click.IntRange(min=1), default=64, help="Bake: rays per texel."),
        click.option("--max-distance", type=click.FloatRange(min=0, min_open=True), default=None, show_default=False,
                     help="Bake: ignore occluders farther than this, in scene units.  [default: unlimited]"),
        click.option("--ground-plane", "ground", is_flag=False, flag_value="auto", default=None, metavar="[HEIGHT]",
                     callback=_ground, show_default=False,
                     help="Bake: an infinite ground plane along --up at HEIGHT (default: the mesh's lowest point)."),
        click.option("--ignore-backfaces", is_flag=True, help="Bake: hits on the back of a face do not occlude."),
        click.option("--unwrap", is_flag=True, help="Bake: unwrap with xatlas even if the mesh has UVs."),
        click.option("--seed", type=click.IntRange(0, 2**63 - 1), default=0, help="Seed of the sample scrambling."),
        click.option("--threads", type=click.IntRange(min=0), default=0, help="Tracing threads; 0 = all cores."),
    ]

    def decorate(f):
        for option in reversed(options):
            f = option(f)
        return f

    return decorate


def _lighting_inputs(mesh, env_path, up, rotate, ao_path, bent_path, ground, **bake_options):
    """(environment, settings) for ``light`` and ``preview``; raises AobakeError/UsageError."""
    from aobake.lighting.envlight import read_env
    from aobake.settings import BakeSettings

    if (ao_path is None) != (bent_path is None):
        raise click.UsageError("--ao and --bent: give both maps of an earlier bake, or neither to bake them now")
    max_distance = bake_options.pop("max_distance")
    settings = BakeSettings(max_distance=math.inf if max_distance is None else max_distance, up=up,
                            ground_plane=ground is not None, ground_height=None if ground in (None, "auto") else ground,
                            **bake_options)
    return read_env(env_path, up=up, rotate=rotate), settings


@main.command(context_settings={"show_default": True})
@_lighting_options(res_default=1024)
@click.option("--padding", default="8", callback=_padding, help="Texels of padding around charts, or 'full'.")
@click.option("--reference/--no-reference", default=True,
              help="Also trace the lighting by rays (the ground truth) and report the approximation's error.")
@click.option("--reference-samples", type=click.IntRange(min=1), default=256, help="Rays per texel of the reference.")
@click.option("--float32", is_flag=True, help="Write full-float EXRs instead of half floats.")
@click.option("--out-dir", type=click.Path(file_okay=False, path_type=Path), default=None, show_default=False,
              help="Where to write the outputs.  [default: beside the mesh]")
@click.option("-q", "--quiet", is_flag=True, help="No summary.")
def light(mesh: Path, env_path, up, rotate, ao_path, bent_path, ground, reference, reference_samples, out_dir, quiet,
          **bake_options):
    """Bake diffuse environment lighting per texel: <stem>_light.exr = A x E(bent) / pi.

    The radiance leaving a white Lambertian surface (environment units), with E the order-2
    spherical-harmonics irradiance of ENV at the bent normal and A the accessibility. With
    --reference (default) also <stem>_light_reference.exr, traced by rays (visibility x
    environment, cosine-weighted), <stem>_light_error.exr (approximation - reference) and the
    error's RMSE and 95th percentile in <stem>_light.json.
    """
    from aobake.files import check_writable_dir

    try:
        env, settings = _lighting_inputs(mesh, env_path, up, rotate, ao_path, bent_path, ground, **bake_options)
        target = check_writable_dir(out_dir if out_dir is not None else mesh.parent)
        from aobake.lighting.light import bake_light, summary

        with _terminate_as_interrupt():
            result = bake_light(mesh, env, settings, ao=ao_path, bent=bent_path, reference=reference,
                                reference_samples=reference_samples)
            paths = result.save(target, stem=mesh.stem)
    except AobakeError as exc:
        _fail(exc)
    if not quiet:
        click.echo(summary(result.report), err=True)
        for path in paths.values():
            click.echo(f"wrote {path}", err=True)


@main.command(context_settings={"show_default": True})
@_lighting_options(res_default=512)
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True, help="The PNG to write.")
@click.option("--view", default="30,20", callback=_parsed("parse_view"), metavar="AZ,EL",
              help="Camera azimuth and elevation in degrees about the up axis (0,0 looks from +Z for --up y, "
                   "from -Y for --up z); the camera frames the mesh's bounding sphere.")
@click.option("--size", default="512x512", callback=_parsed("parse_size"), metavar="WxH",
              help="Size of each of the three panels in pixels (the PNG is 3W x H).")
@click.option("--background", default="transparent", callback=_parsed("parse_background"),
              help="'transparent', '#rrggbb' or R,G,B in 0..1.")
@click.option("--supersample", type=click.IntRange(1, 8), default=2, help="Rays per pixel along each side.")
def preview(mesh: Path, env_path, up, rotate, ao_path, bent_path, ground, output: Path, view, size, background,
            supersample, **bake_options):
    """Render MESH side by side with a constant ambient, with AO, and with bent-normal
    environment lighting (A x E(bent) / pi) into one PNG."""
    try:
        if output.suffix.lower() != ".png":
            raise click.UsageError(f"{output}: the preview is written as .png")
        from aobake.files import check_writable_dir

        check_writable_dir(output.parent if str(output.parent) else Path("."))
        env, settings = _lighting_inputs(mesh, env_path, up, rotate, ao_path, bent_path, ground, **bake_options)
        from aobake._version import __version__
        from aobake.lighting.light import bake_maps, read_maps
        from aobake.lighting.preview import render

        with _terminate_as_interrupt():
            maps = bake_maps(mesh, settings) if ao_path is None else read_maps(mesh, ao_path, bent_path)
            image = render(maps, env, view=view, size=size, supersample=supersample, background=background, up=up)
            image.save(output, text={"aobake:version": __version__, "aobake:view": f"{view[0]:g},{view[1]:g}",
                                     "aobake:panels": "constant ambient, AO, A*E(bent)/pi"})
    except AobakeError as exc:
        _fail(exc)
    click.echo(f"wrote {output}", err=True)


def _require_matplotlib():
    import importlib.util

    from aobake.errors import OutputError

    if importlib.util.find_spec("matplotlib") is None:
        raise OutputError("the convergence plot needs matplotlib: pip install 'aobake[plot]', or pass --no-plot")


def _run_bake(mesh, settings, quiet):
    from aobake.pipeline.bake import bake as run_bake

    show_bar = not quiet and sys.stderr.isatty()
    if not show_bar:
        return run_bake(mesh, settings)
    with click.progressbar(length=1, label="Tracing", file=sys.stderr) as bar:
        def progress(done, total):
            bar.length = total
            bar.update(done - bar.pos)

        return run_bake(mesh, settings, progress=progress)


def _fail(exc: AobakeError):
    click.echo(f"Error: {exc}", err=True)
    sys.exit(exc.exit_code)


class _terminate_as_interrupt:
    """Turn SIGTERM into an exit with status 143 that still runs every cleanup handler."""

    def __enter__(self):
        def handler(signum, frame):
            raise _Terminated()

        try:
            self._old = signal.signal(signal.SIGTERM, handler)
        except ValueError:  # not the main thread (embedded use): leave signals alone
            self._old = None
        return self

    def __exit__(self, exc_type, exc, tb):
        if self._old is not None:
            signal.signal(signal.SIGTERM, self._old)
        if exc_type is _Terminated:
            click.echo("aobake: terminated; no partial output was left", err=True)
            sys.exit(143)
        if exc_type is KeyboardInterrupt:
            click.echo("aobake: interrupted; no partial output was left", err=True)
            sys.exit(130)
        return False


class _Terminated(BaseException):
    pass


# ---------------------------------------------------------------------------------------------
# aobake batch (aobake/batch.py, aobake/manifest.py, docs/batch.md)


@main.command("batch", cls=ConfigCommand, context_settings={"show_default": True})
@click.argument("sources", nargs=-1, required=False, metavar="MANIFEST | MESH_OR_GLOB...",
                type=click.Path(path_type=Path))
@click.option("--workers", type=click.IntRange(min=0), default=None, show_default=False,
              help="Local worker processes, each baking one asset with cores/N threads; 0 = in this "
                   "process.  [default: the core count]")
@click.option("--scheduler", metavar="tcp://HOST:PORT", default=None, show_default=False,
              help="Bake on this Dask distributed scheduler's workers (pip install 'aobake[dask]'); "
                   "they must see the same paths.")
@click.option("--skip-existing", is_flag=True,
              help="Skip assets whose outputs exist and whose inputs (mesh and map hashes, settings, "
                   "version) match their <stem>_inputs.json.")
@click.option("--report", type=click.Path(dir_okay=False, path_type=Path), default=None, show_default=False,
              help="Write one JSON line per asset as it finishes, then a summary line.")
@click.option("--dry-run", is_flag=True, help="List what would be baked (and, with --skip-existing, what is "
                                              "current) without baking.")
def batch(sources, workers, scheduler, skip_existing, report, dry_run, quiet, **bake_options):
    """Bake many meshes: a MANIFEST (.toml/.json, see docs/batch.md) of assets with per-asset
    settings, or meshes and globs ('assets/**/*.glb', quoted) baked with the options given.

    One failing asset never stops the others. Exit status: 0 all baked (or skipped), 1 any
    failed, 2 bad manifest or usage, 130/143 interrupted. Precedence of settings: flag >
    asset > manifest defaults > AOBAKE_* > --config > default.
    """
    from aobake.batch import cli_main

    cli_main(click.get_current_context(), sources, workers=workers, scheduler=scheduler,
             skip_existing=skip_existing, report=report, dry_run=dry_run, quiet=quiet)


# Every bake option (those added later too) is also a batch option: it applies to every asset.
batch.params.extend(p for p in bake.params if isinstance(p, click.Option)
                    and p.name not in {q.name for q in batch.params})
