"""``aobake MESH [OPTIONS]``: the bake command, a thin parser over ``aobake.bake()``."""

from __future__ import annotations

from pathlib import Path

import click

from aobake import signals
from aobake.budget import estimate, long_bake_notice
from aobake.cli.exits import announce_compiling, fail
from aobake.cli.group import main
from aobake.cli.progress import Progress
from aobake.errors import AobakeError, ResourceError
from aobake.files import output_dir
from aobake.formats.registry import mesh_families, unwrapped_suffix
from aobake.names import check_outputs
from aobake.options.flags import BAKE_OPTIONS, BakeCommand, bake_settings, path_fields

MESH = click.Argument(["mesh"], required=False, metavar="MESH", type=click.Path(dir_okay=True, path_type=Path))

#: The command's help; the formats it reads come from ``formats/registry.py``.
HELP = f"""Bake MESH ({mesh_families()}) into <stem>_ao.exr and <stem>_bent.exr.

    Bent normals are in MikkTSpace tangent space by default (--bent-space object for object
    space).

    Also writes <stem>_bake.json (counts, timings, estimated error) and, when the mesh is
    unwrapped, <stem>_unwrapped.obj (or .glb) whose UVs the maps follow.
    """


@main.command(cls=BakeCommand, context_settings={"show_default": True}, params=[MESH, *BAKE_OPTIONS], help=HELP)
def bake(mesh: Path, out_dir, quiet, **options):
    try:
        settings = bake_settings(**options)
        with output_dir(out_dir if out_dir is not None else mesh.parent) as target:
            if mesh is not None:
                check_outputs(settings, mesh.stem, target, unwrapped_suffix=unwrapped_suffix(mesh.suffix),
                              inputs=(mesh, *(getattr(settings, f) for f in path_fields() if f != "gltf")),
                              extra={"gltf": settings.gltf} if settings.gltf is not None else None)
            if not quiet:
                from aobake.warmup import run_kind

                notice = long_bake_notice(estimate(settings, faces=0, vertices=0))
                if notice:
                    click.echo(notice, err=True)

                announce_compiling(run_kind(settings))
            result = run_bake(mesh, settings, quiet)
            signals.check()  # a Ctrl-C some library swallowed: stop before writing anything
            result.save(target)
    except AobakeError as exc:
        fail(exc)
    except MemoryError:
        fail(ResourceError(f"{mesh}: the bake ran out of memory; lower --res or --samples, bake fewer --maps, "
                           "or give --max-memory the memory this machine can spare"))
    if not quiet:
        from aobake.core.report import summary

        click.echo(summary(result.report), err=True)


def run_bake(mesh, settings, quiet):
    """``pipeline.bake`` with its progress on stderr (``cli/progress.py``), none with ``-q``."""
    from aobake.pipeline.bake import bake

    if quiet:
        return bake(mesh, settings)
    with Progress() as progress:
        return bake(mesh, settings, progress=progress)
