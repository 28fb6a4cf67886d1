"""What a bake produced: ``BakeResult`` (the maps of every tile, the report) and its writers.

Nothing is written until ``BakeResult.save``; its files are one set (``files.output_set``):
all written to temporary names, then renamed into place together with the report last, so
an interrupted or failed save leaves the folder's old files as they were.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from aobake._jit import clock
from aobake._version import __version__
from aobake.core.encode import dithered, pack, png_values
from aobake.errors import InputError, OutputError
from aobake.files import check_writable_dir, output_set, write_json
from aobake.formats.images import read_grey
from aobake.formats.meshes import (
    export_gltf_with_occlusion,
    export_mesh,
    export_vertex_bake,
)
from aobake.formats.png import read_png
from aobake.formats.registry import MESH_FORMATS, unwrapped_suffix, write_image
from aobake.geometry import MeshData
from aobake.maps import FILE_FORMATS, MAPS, PACK_DITHER_SALT, RANGE, TEXT, VERTEX_SUFFIXES
from aobake.names import output_name
from aobake.settings import BakeSettings


@dataclass
class TileBake:
    """One output image set: a UDIM tile (``udim``) or the whole layout (``udim`` None).

    images, mask, filled, error : as in ``BakeResult``.
    texel_count : texels baked.  indirect_error, thickness_error : (H, W) float32 standard
    errors of the ``indirect`` and ``thickness`` maps, or None when not baked.
    adaptive : the adaptive plan's figures, or None.
    """

    udim: int | None
    images: dict
    mask: np.ndarray
    filled: np.ndarray
    error: np.ndarray
    texel_count: int = 0
    indirect_error: np.ndarray | None = None
    adaptive: dict | None = None
    thickness_error: np.ndarray | None = None


def settings_json(settings: BakeSettings) -> str:
    """The settings as one JSON string, as file headers store them."""
    return json.dumps(settings.to_dict(), sort_keys=True)


class VertexMaps(Protocol):
    """What writing a per-vertex bake reads of it (``methods/rays/pervertex.VertexBake``,
    a layer below this one): ao (n,) and bent (n, 3), per vertex."""

    ao: np.ndarray
    bent: np.ndarray


@dataclass
class BakeResult:
    """What a bake produced.

    images : dict
        The maps asked for, each as ``aobake/maps.py`` declares it: ``"ao"`` (H, W) float32;
        ``"bent"`` (H, W, 3) float32 unit vectors, in MikkTSpace tangent space unless
        ``bent_space="object"``, (H, W, 4) with the cone aperture as alpha when ``bent_cone``;
        ``"error"`` (H, W) float32 standard error of the AO; ``"normal"`` /
        ``"object-normal"`` (H, W, 3) unit vectors; ``"height"`` (H, W) scene units;
        ``"thickness"`` (H, W) in [0, 1]. Texels outside ``filled`` hold the map's
        background (``MapSpec.background``; an object-space vector map's whole background
        holds the nearest baked texel's value).
    mask : (H, W) bool
        Texels baked from the surface (before padding).
    filled : (H, W) bool
        Texels holding data after padding (of every map but an object-space vector map,
        which is padded over its whole background).
    error : (H, W) float32
        Per-texel standard error of the AO on the baked texels (always computed: the report
        needs it); the same array as ``images["error"]`` when that map is asked for.
    report : dict
        Counts, timings and error estimates (also written as ``<stem>_bake.json``).
    tiles : list of TileBake
        One per output image set: the UDIM tiles in order when the UVs span several
        (``images``, ``mask``... are then the first tile's), else the one layout.
    """

    images: dict
    mask: np.ndarray
    filled: np.ndarray
    error: np.ndarray
    report: dict
    settings: BakeSettings
    mesh: MeshData
    unwrapped: bool = False
    source_suffix: str = ".obj"
    timings: dict = field(default_factory=dict)
    tiles: list = field(default_factory=list)
    #: ``per_vertex`` bakes: the ``pervertex.VertexBake`` (ao, bent, error per vertex).
    vertex: VertexMaps | None = None

    @classmethod
    def of_tiles(cls, tiles: list["TileBake"], report: dict, settings: BakeSettings, mesh: MeshData, *,
                 unwrapped: bool, source_suffix: str, timings: dict) -> "BakeResult":
        """A texture bake's result: ``images``, ``mask``... are the first tile's."""
        first = tiles[0]
        return cls(images=first.images, mask=first.mask, filled=first.filled, error=first.error, report=report,
                   settings=settings, mesh=mesh, unwrapped=unwrapped, source_suffix=source_suffix,
                   timings=timings, tiles=tiles)

    def save(self, out_dir: str | os.PathLike | None = None, stem: str | None = None) -> dict[str, Path]:
        """Write the maps asked for, the unwrapped mesh (if any) and ``<stem>_bake.json``.

        Defaults: ``out_dir`` beside the source mesh (else the working directory), ``stem``
        the mesh's file stem. Returns map name -> path written (also the report's
        ``outputs``), ``"report"`` for ``<stem>_bake.json``.

        The files are one set (``files.output_set``), the ``--gltf`` file included: renamed
        into place together, the report last, when all are written; concurrent saves into
        one folder (threads or processes) each leave a whole set, the last one's.
        """

        if out_dir is None:
            out_dir = Path(self.mesh.source).parent if self.mesh.source else Path.cwd()
        out_dir = check_writable_dir(out_dir)
        stem = stem or self.mesh.name
        if self.settings.gltf is not None and len(self.tiles) > 1:
            # Refused before anything is written.
            raise OutputError(f"{self.settings.gltf}: --gltf binds one occlusion texture, but the UVs span "
                              f"{len(self.tiles)} UDIM tiles; bake without --gltf, or move the UVs into one tile")
        if (self.settings.gltf is not None and self.mesh.source
                and Path(self.settings.gltf).resolve() == Path(self.mesh.source).resolve()):
            raise OutputError(f"{self.settings.gltf}: --gltf names the source mesh itself; write the baked "
                              "file under another name")
        t0 = clock()
        with output_set(out_dir):
            return self._write_set(out_dir, stem, t0)

    def _write_set(self, out_dir: Path, stem: str, t0: float) -> dict[str, Path]:
        """``save``'s files, each to its temporary name (``files.output_set`` renames them)."""
        attrs = {"aobake:version": __version__, "aobake:settings": settings_json(self.settings)}
        s = self.settings

        paths: dict[str, Path] = {}
        if self.vertex is not None:
            meta = {"aobake:version": __version__, "aobake:settings": s.to_dict()}
            for ext in (v[1:] for v in VERTEX_SUFFIXES):
                path = out_dir / output_name(s.name_template(), None, stem=stem, map="vertex", ext=ext)
                export_vertex_bake(self.mesh, self.vertex.ao, self.vertex.bent, path, meta)
                paths[f"vertex_{ext}"] = path
        fmt = FILE_FORMATS[s.file_format]
        ext = fmt.suffix[1:]
        tiles = [] if self.vertex is not None else (
            self.tiles or [TileBake(None, self.images, self.mask, self.filled, self.error)])
        for tile in tiles:
            # Keys: the map name, and ".<udim>" after it for UDIM tiles.
            suffix = "" if tile.udim is None else f".{tile.udim}"
            tile_attrs = attrs if tile.udim is None else {**attrs, "aobake:udim": str(tile.udim)}
            for name, img in tile.images.items():
                spec = MAPS[name]
                path = out_dir / output_name(s.name_template(tile.udim is not None), tile.udim, stem=stem, map=name, ext=ext)
                extra = {"aobake:map": name}
                if spec.vector:
                    extra["aobake:space"] = spec.space_of(s)
                    if spec.space_of(s) == "tangent":
                        # Object-space vectors are directions in the mesh's own axes: no green
                        # convention applies to them (docs/engines.md, "Object-space bent normals").
                        extra["aobake:convention"] = s.output_convention
                value_range = self.value_range(name)
                if value_range is not None:
                    # An 8/16-bit code 0 stands for lo and the largest code for hi.
                    extra["aobake:range"] = f"{value_range[0]!r},{value_range[1]!r}"
                header = {**tile_attrs, **extra}
                if fmt.header == TEXT:
                    # PNG text has never held the vector space and green convention; kept so.
                    header = {k: v for k, v in header.items() if k not in ("aobake:space", "aobake:convention")}
                if fmt.bits is None:
                    values = img
                else:
                    values = png_values(spec, img, value_range)
                    if s.dither:
                        values = self._dithered(values, name, tile)
                write_image(fmt, path, values, header, half=not s.float32)
                paths[name + suffix] = path
            if s.pack_target is not None:
                paths["pack" + suffix] = self._save_pack(out_dir, stem, tile, s.pack_target)
        if self.unwrapped:
            path = out_dir / f"{stem}_unwrapped{unwrapped_suffix(self.source_suffix)}"
            export_mesh(self.mesh, path)
            paths["mesh"] = path
        if s.gltf is not None:
            paths["gltf"] = self._save_gltf(Path(s.gltf))
        self.timings["write"] = clock() - t0
        self.report["timings_s"]["write"] = round(self.timings["write"], 4)
        paths["report"] = out_dir / f"{stem}_bake.json"
        # The report lists itself too: the summary's list of files written is read from it.
        self.report["outputs"] = {k: str(v) for k, v in paths.items()}
        write_json(paths["report"], self.report)
        return paths


    def value_range(self, name: str) -> tuple[float, float] | None:
        """(lo, hi) that 8- and 16-bit files of map ``name`` are normalised with (a ``RANGE``
        map's, measured over every tile and stated in the report), else None."""
        if MAPS[name].encoding != RANGE:
            return None
        lo, hi = self.report[f"{name}_map"]["range"]
        return float(lo), float(hi)

    def _dithered(self, values: np.ndarray, name: str, tile: "TileBake") -> np.ndarray:
        """``encode.dithered`` values of map ``name`` (or a packed map), except on the texels
        past the padding, whose codes stay exact: the flat normal's (128, 128, 255), which
        tools and engines compare against, AO 255. An object-space vector map is dithered
        everywhere: its background holds its charts' values. The dither only matters on
        gradients, and each texel's noise is keyed by its own index, so the texels that do
        get it get the same noise as when the whole image was dithered."""
        salt = PACK_DITHER_SALT if name == "pack" else MAPS[name].dither_salt
        noisy = dithered(values, self.settings.seed, salt)
        if name != "pack" and MAPS[name].pads_whole_background(self.settings):
            return noisy
        keep = ~tile.filled
        return np.where(keep[..., None] if values.ndim == 3 else keep, values, noisy)

    def _ao_for_export(self, images=None) -> np.ndarray:
        """The map packs and glTF bind as occlusion (``MapSpec.role``)."""
        images = self.images if images is None else images
        (name,) = (m.name for m in MAPS.values() if m.role == "occlusion")
        if name in images:
            return images[name]
        raise OutputError(f"--pack and --gltf need the {name} map: include {name} in --maps")

    def _save_pack(self, out_dir: Path, stem: str, tile: "TileBake", target: str) -> Path:
        """The engine pack ``target`` (``BakeSettings.pack_target``) of one tile."""
        s = self.settings
        extra = {}
        for key, source in (("roughness", s.roughness_map), ("metallic", s.metallic_map)):
            if source is not None and tile.udim is not None and "{udim}" in source:
                source = source.replace("{udim}", str(tile.udim))  # one map per tile
            if source is not None:
                img = read_png(source) if str(source).lower().endswith(".png") else read_grey(source)
                img = img if img.ndim == 2 else img[..., 0]
                if img.shape != self.mask.shape:
                    raise InputError(f"{source}: {key} map is {img.shape[1]}x{img.shape[0]}, the bake is "
                                     f"{self.mask.shape[1]}x{self.mask.shape[0]}; resize it or change --res")
                extra[key] = img
        packed = pack(self._ao_for_export(tile.images), target, **extra)
        packed = np.clip(packed, 0.0, 1.0)
        if s.dither:
            packed = self._dithered(packed, "pack", tile)
        fmt = FILE_FORMATS[FILE_FORMATS[s.file_format].pack]
        path = out_dir / output_name(s.name_template(tile.udim is not None), tile.udim, stem=stem, map=target,
                                     ext=fmt.suffix[1:])
        write_image(fmt, path, packed, {"aobake:version": __version__, "aobake:settings": settings_json(s),
                                        "aobake:pack": target})
        return path

    def _save_gltf(self, path: Path) -> Path:
        """The AO bound as occlusion: into the source file itself when it is a glTF/GLB
        (``formats/gltf.py``; what was done goes into the report as ``gltf``), else into a
        GLB of the mesh; ``.gltf`` or ``.glb`` by the path's suffix."""
        check_writable_dir(path.parent)
        ao8 = np.clip(np.rint(self._ao_for_export() * 255.0), 0, 255).astype(np.uint8)
        extras = {"aobake:version": __version__, "aobake:settings": self.settings.to_dict()}
        source = MESH_FORMATS.get(self.source_suffix)
        if source is not None and source.is_gltf and self.mesh.source:
            from aobake.formats.gltf import write_with_occlusion

            self.report["gltf"] = write_with_occlusion(
                self.mesh.source, path, ao8, self.mesh, unwrapped=self.unwrapped, uv_set=int(self.settings.uv_set),
                flipped=self.settings.flip_normals, orm=self.settings.pack_target in ("gltf-orm", "unreal-orm"),
                extras=extras)
        else:
            export_gltf_with_occlusion(self.mesh, ao8, path, extras=extras)
        return path
