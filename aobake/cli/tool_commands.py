"""The tool commands beside the bake: ``convergence``, ``compose-normals``, ``light``, ``preview``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import click

from aobake.cli.exits import announce_compiling, fail, warn_about_cache
from aobake.cli.group import main
from aobake.errors import AobakeError, OutputError
from aobake.files import output_dir
from aobake.options.flags import parse_ground, setting_type
from aobake.settings import BakeSettings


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
@click.option("--res", type=setting_type("res"), default=256,
              help="Texture size in texels: N for N x N, or WxH (width x height).")
@click.option("--samples", default="4,8,16,32,64,128,256,512,1024", callback=_sample_list,
              help="Comma list of samples per texel to bake.")
@click.option("--reference-samples", type=click.IntRange(min=1), default=None,
              help="Samples per texel of the reference bake.  [default: 4 x the largest count]", show_default=False)
@click.option("--max-distance", type=setting_type("max_distance"), default=None, metavar="D|N%",
              help="Ignore occluders farther than this: scene units, or N% of the bounding-box diagonal.  "
                   "[default: unlimited]", show_default=False)
@click.option("--seed", type=setting_type("seed"), default=0, help="Seed of the sample scrambling.")
@click.option("--threads", type=setting_type("threads"), default=0, help="Tracing threads; 0 = all cores.")
@click.option("--unwrap", is_flag=True, help="Unwrap with xatlas even if the mesh has UVs.")
@click.option("--out-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Where to write the CSV, JSON and plot.  [default: beside the mesh]", show_default=False)
@click.option("--plot/--no-plot", default=None, show_default=False,
              help="Write the log-log PNG plot (needs matplotlib: pip install 'aobake[plot]').  "
                   "[default: when matplotlib is installed]")
def convergence(mesh: Path, res, samples, reference_samples, max_distance, seed, threads, unwrap, out_dir, plot):
    """Bake MESH at increasing sample counts and report error against time.

    Prints samples, wall seconds, rays, measured RMSE against a high-sample reference,
    reported (estimated) RMSE and the 95th-percentile texel error; writes the same as
    <stem>_convergence.csv and .json, and, where matplotlib is installed, a log-log plot
    <stem>_convergence.png.
    """
    from aobake.pipeline.convergence import PLOT_NEEDS, plot_available, table, write_outputs
    from aobake.pipeline.convergence import convergence as run

    try:
        settings = BakeSettings(res=res, max_distance=math.inf if max_distance is None else max_distance,
                                seed=seed, threads=threads, unwrap=unwrap)
        can_plot = plot_available()
        if plot and not can_plot:
            # Asked for by name: refused before the bake rather than after it.
            raise OutputError(f"{PLOT_NEEDS}, or pass --no-plot")
        with output_dir(out_dir if out_dir is not None else mesh.parent) as target:
            announce_compiling("bake")
            report = run(mesh, samples, reference_samples=reference_samples, settings=settings,
                         progress=lambda msg: click.echo(f"aobake convergence: {msg}", err=True))
            paths = write_outputs(report, target, Path(mesh).stem, plot=can_plot if plot is None else plot)
    except AobakeError as exc:
        fail(exc)
    click.echo(table(report))
    for path in paths.values():
        click.echo(f"wrote {path}", err=True)
    if plot is None and not can_plot:
        click.echo(f"aobake convergence: no plot written: {PLOT_NEEDS}", err=True)


@main.command("compose-normals", context_settings={"show_default": True})
@click.argument("base", type=click.Path(dir_okay=False, path_type=Path))
@click.argument("detail", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--tiling", type=setting_type("detail_tiling"), default=1.0,
              help="UV repeat of DETAIL over BASE.")
@click.option("--method", type=setting_type("detail_blend"), default="basis",
              help="Re-orthonormalised second perturbation, or reoriented normal mapping.")
@click.option("--convention", type=setting_type("normal_map_convention"), default="opengl",
              help="Green channel of all maps.")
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
        with output_dir(output.parent if str(output.parent) else Path(".")):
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
        fail(exc)
    click.echo(f"wrote {output}", err=True)


def _parsed(parse_name):
    """A click callback running ``lighting/preview.<parse_name>`` (imported only when used)."""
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
        click.option("--env", "env_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
                     show_default=False,
                     help="Equirectangular environment map of linear radiance: .exr or Radiance .hdr "
                          "(row 0 = zenith, image centre = -Z for --up y, +Y for --up z).  [default: a "
                          "built-in CIE overcast sky over a grey ground]"),
        click.option("--up", type=setting_type("up"), default="y",
                     help="The mesh's up axis: the environment's zenith (and the ground plane's normal)."),
        click.option("--rotate", type=float, default=0.0, metavar="DEG",
                     help="Turn the environment about the up axis (counter-clockwise seen from above)."),
        click.option("--ao", "ao_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
                     help="AO map of an earlier bake of MESH (with --bent); else AO and bent normals are baked now.",
                     show_default=False),
        click.option("--bent", "bent_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
                     help="Bent-normal map of that bake (its header gives tangent/object space).", show_default=False),
        click.option("--res", type=setting_type("res"), default=res_default,
                     help="Bake: texture size in texels, N or WxH (width x height)."),
        click.option("--samples", type=setting_type("samples"), default=None, show_default=False,
                     help="Bake: rays per texel.  [default: as aobake bake's, 16 denoised]"),
        click.option("--max-distance", type=setting_type("max_distance"), default=None, metavar="D|N%", show_default=False,
                     help="Bake: ignore occluders farther than this: scene units, or N% of the bounding-box "
                          "diagonal.  [default: unlimited]"),
        click.option("--ground-plane", "ground", is_flag=False, flag_value="auto", default=None, metavar="[HEIGHT]",
                     callback=parse_ground, show_default=False,
                     help="Bake: an infinite ground plane along --up at HEIGHT (default: the mesh's lowest point)."),
        click.option("--ignore-backfaces", is_flag=True, help="Bake: hits on the back of a face do not occlude."),
        click.option("--unwrap", is_flag=True, help="Bake: unwrap with xatlas even if the mesh has UVs."),
        click.option("--seed", type=setting_type("seed"), default=0, help="Seed of the sample scrambling."),
        click.option("--threads", type=setting_type("threads"), default=0, help="Tracing threads; 0 = all cores."),
    ]

    def decorate(f):
        for option in reversed(options):
            f = option(f)
        return f

    return decorate


def _lighting_inputs(mesh, env_path, up, rotate, ao_path, bent_path, ground, **bake_options):
    """(environment, settings) for ``light`` and ``preview``; raises AobakeError/UsageError.
    No ``env_path``: the built-in sky, which needs no file (a pip install ships none)."""
    from aobake.lighting.envlight import overcast_sky, read_env

    if (ao_path is None) != (bent_path is None):
        raise click.UsageError("--ao and --bent: give both maps of an earlier bake, or neither to bake them now")
    max_distance = bake_options.pop("max_distance")
    settings = BakeSettings(max_distance=math.inf if max_distance is None else max_distance, up=up,
                            ground_plane=ground is not None, ground_height=None if ground in (None, "auto") else ground,
                            **bake_options)
    env = overcast_sky(up=up, rotate=rotate) if env_path is None else read_env(env_path, up=up, rotate=rotate)
    return env, settings


@main.command(context_settings={"show_default": True})
@_lighting_options(res_default=1024)
@click.option("--padding", type=setting_type("padding"), default="8", help="Texels of padding around charts, or 'full'.")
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
    try:
        env, settings = _lighting_inputs(mesh, env_path, up, rotate, ao_path, bent_path, ground, **bake_options)
        from aobake.lighting.light import bake_light, summary

        with output_dir(out_dir if out_dir is not None else mesh.parent) as target:
            if not quiet:
                announce_compiling("light")
            result = bake_light(mesh, env, settings, ao=ao_path, bent=bent_path, reference=reference,
                                reference_samples=reference_samples)
            paths = result.save(target, stem=mesh.stem)
    except AobakeError as exc:
        fail(exc)
    if not quiet:
        click.echo(summary(result.report), err=True)
        for path in paths.values():
            click.echo(f"wrote {path}", err=True)


@main.command(context_settings={"show_default": True})
@_lighting_options(res_default=512)
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="The PNG to write.")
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
        env, settings = _lighting_inputs(mesh, env_path, up, rotate, ao_path, bent_path, ground, **bake_options)
        from aobake._version import __version__
        from aobake.lighting.light import bake_maps, read_maps
        from aobake.lighting.preview import render

        with output_dir(output.parent if str(output.parent) else Path(".")):
            announce_compiling("preview")
            maps = bake_maps(mesh, settings) if ao_path is None else read_maps(mesh, ao_path, bent_path)
            image = render(maps, env, view=view, size=size, supersample=supersample, background=background, up=up)
            image.save(output, text={"aobake:version": __version__, "aobake:view": f"{view[0]:g},{view[1]:g}",
                                     "aobake:panels": "constant ambient, AO, A*E(bent)/pi",
                                     # JSON: ASCII, as a tEXt chunk needs, whatever the path
                                     "aobake:environment": json.dumps({"name": env.name, "path": env.source,
                                                                       "up": env.up, "rotate": env.rotate})})
    except AobakeError as exc:
        fail(exc)
    click.echo(f"aobake preview: lit by {env.name}", err=True)
    click.echo(f"wrote {output}", err=True)


@main.command("warm-up")
@click.option("-q", "--quiet", is_flag=True, help="Print only the cache directory.")
def warm_up(quiet):
    """Compile every kernel into the cache and exit: for container images and farm installs
    (docs/install.md). Prints the cache directory on stdout."""
    from aobake import _jit, warmup

    warn_about_cache()
    location = _jit.cache_location()
    if location.path is None:
        fail(OutputError(f"no writable cache location ({'; '.join(location.rejected)}); "
                         "set NUMBA_CACHE_DIR to a writable directory"))
    if not quiet and warmup.compile_needed():
        click.echo(f"aobake: compiling every kernel once, about {warmup.WARM_UP_SECONDS} s", err=True)
    r = warmup.warm_up()
    click.echo(str(r.cache.path))
    if not quiet:
        click.echo(f"aobake: {r.compiled} kernels compiled in {r.compile_seconds:.1f} s ({r.seconds:.1f} s in all)",
                   err=True)
