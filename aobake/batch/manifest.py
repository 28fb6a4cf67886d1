"""Batch manifests: which meshes to bake, with which settings, into which files.

A manifest (TOML or JSON, schema in docs/batch.md) has a ``defaults`` table of bake settings
and an ``assets`` array; each asset names a ``mesh`` (a path or a glob), optionally its
``id`` (its name in reports), ``stem`` and ``out-dir``, and overrides any bake setting. A list of meshes and
globs on the command line is a manifest without a file.

Every setting goes through the click parameter of the ``bake`` command's flag (through
``options/config.py``'s conversion, ``Parameter.process_value``), so a value gets exactly the checks
of the flag, and options added to ``bake`` later are accepted without an edit here. The
settings object is then built by ``flags.bake_settings``, the same function the bake command
uses.

Errors:

* ``ManifestError`` (exit 2, nothing is baked): the file cannot be read or parsed, a
  top-level key or the ``defaults`` table is wrong, ``assets`` is not a list of tables, two
  assets would write the same files, a command-line glob matches no mesh.
* A problem inside one asset entry (no ``mesh``, an unknown key, a bad value, a glob that
  matches nothing) makes that asset an ``Asset`` with ``error`` set: it is reported as failed
  and the other assets still bake.

Only the standard library and click are imported here.
"""

from __future__ import annotations

import dataclasses
import glob as _glob
import json
import os
import stat
from dataclasses import dataclass
from pathlib import Path

import click

from aobake.errors import SettingsError
from aobake.formats.registry import MESH_SUFFIXES, mesh_format, unwrapped_suffix
from aobake.names import check_outputs, planned_outputs, same_file
from aobake.options.config import (
    META_OPTIONS,
    ConfigError,
    as_cli_value,
    key_of,
    process_value,
    toml_value,
)
from aobake.options.flags import BAKE_OPTIONS, bake_settings

#: Keys of an asset entry that are not bake settings.
ASSET_KEYS = ("mesh", "id", "stem")
#: Top-level keys of a manifest.
TOP_KEYS = ("defaults", "assets")
#: Options of the bake command that a manifest cannot set (they are about the terminal).
NOT_IN_MANIFEST = tuple(META_OPTIONS) + ("quiet",)


class ManifestError(SettingsError):
    """The manifest (or the list of meshes) cannot be used at all: exit 2, one line."""


@dataclass(frozen=True)
class Asset:
    """One bake of a batch, resolved: mesh, settings and where its files go.

    ``error`` is set (and ``settings`` None) for an entry that cannot be baked; it is
    reported as failed without being sent to a worker.
    """

    index: int
    name: str
    mesh: str
    out_dir: str
    stem: str
    settings: object | None = None  # BakeSettings
    error: str | None = None

    @property
    def record_path(self) -> Path:
        """The inputs record written after all of the asset's outputs (``--skip-existing``)."""
        return Path(self.out_dir) / f"{self.stem}_inputs.json"


# ---------------------------------------------------------------------------------------------
# Settings through the bake command's click parameters


class Resolver:
    """Converts tables of settings (manifest ``defaults``, asset entries, ``run()`` keywords)
    through the bake command's click parameters, and builds each asset's ``BakeSettings``.

    ``base``: converted values of every bake option below the manifest (built-in defaults, or
    for the command line also ``AOBAKE_*`` and ``--config``); ``top``: converted values above
    it (command-line flags, ``run()`` keywords).
    """

    def __init__(self, ctx: click.Context | None = None, base: dict | None = None, top: dict | None = None):
        if ctx is None:
            ctx = click.Context(click.Command("bake", params=BAKE_OPTIONS), info_name="batch")
        self.ctx = ctx
        self.params = [p for p in BAKE_OPTIONS if p.expose_value and p.name not in NOT_IN_MANIFEST]
        self.by_key = {key_of(p): p for p in self.params}
        if base is None:
            base = {p.name: p.process_value(ctx, p.get_default(ctx)) for p in self.params}
        self.base = dict(base)
        self.top = dict(top or {})

    @property
    def names(self) -> set[str]:
        return {p.name for p in self.params}

    def convert(self, table: dict, where: str, base_dir: Path | None, extra_keys=()) -> dict:
        """``{key: value}`` as written -> ``{param name: converted value}``; raises
        ``ConfigError`` naming ``where`` and the key. Keys in ``extra_keys`` are skipped.
        ``None`` (JSON null) puts the option back to its built-in default. Relative paths of
        path options are relative to ``base_dir``."""
        out: dict[str, object] = {}
        seen: dict[str, str] = {}
        for key, value in table.items():
            flag = str(key).replace("_", "-")
            if flag in extra_keys:
                continue
            param = self.by_key.get(flag)
            if param is None:
                raise ConfigError(f"{where}: {self._unknown(key, extra_keys)}")
            if param.name in seen:
                raise ConfigError(f"{where}: {seen[param.name]} and {key}: the same setting twice")
            seen[param.name] = str(key)
            if value is None:
                out[param.name] = param.process_value(self.ctx, param.get_default(self.ctx))
                continue
            if isinstance(value, dict):
                raise ConfigError(f"{where}: {key}: expected a value or a list of values, got a table")
            if (base_dir is not None and isinstance(param.type, click.Path) and isinstance(value, str)
                    and value and not os.path.isabs(value)):
                value = str(base_dir / value)
            label = f"{where}: {key} = {toml_value(value)}"
            out[param.name] = process_value(self.ctx, param, as_cli_value(param, value, f"{where}: {key}"), label)
        return out

    def _unknown(self, key, extra_keys) -> str:
        import difflib

        flag = str(key).replace("_", "-")
        choices = list(extra_keys) + list(self.by_key)
        near = difflib.get_close_matches(flag, choices, n=1, cutoff=0.6)
        if flag in NOT_IN_MANIFEST:
            return f"'{key}' is not a bake setting a manifest can hold"
        hint = f"did you mean '{near[0]}'?" if near else "see `aobake bake --help` for the settings"
        return f"unknown key '{key}'; {hint}"

    def settings(self, *layers: dict):
        """The ``BakeSettings`` and output directory of base < layers... < top."""
        params = dict(self.base)
        for layer in layers:
            params.update(layer)
        params.update(self.top)
        out_dir = params.pop("out_dir", None)
        params.pop("quiet", None)
        return bake_settings(**params), out_dir


# ---------------------------------------------------------------------------------------------
# Sources: a manifest file, a manifest dict, or meshes and globs


def is_manifest(source) -> bool:
    return isinstance(source, dict) or (isinstance(source, (str, os.PathLike))
                                        and Path(source).suffix.lower() in (".toml", ".json"))


def read_manifest(path: str | os.PathLike) -> dict:
    """Parse a TOML or JSON manifest file; ``ManifestError`` when it cannot be read."""
    path = Path(path)
    kind = "JSON" if path.suffix.lower() == ".json" else "TOML"
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ManifestError(f"{path}: manifest not found") from None
    except IsADirectoryError:
        raise ManifestError(f"{path}: is a directory, not a manifest") from None
    except OSError as exc:
        raise ManifestError(f"{path}: cannot read the manifest ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ManifestError(f"{path}: not a valid {kind} manifest (not UTF-8 text)") from None
    try:
        if kind == "JSON":
            doc = json.loads(text)
        else:
            import tomllib

            doc = tomllib.loads(text)
    except json.JSONDecodeError as exc:
        raise ManifestError(f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    except ValueError as exc:  # tomllib.TOMLDecodeError
        raise ManifestError(f"{path}: not valid TOML ({exc})") from None
    if not isinstance(doc, dict):
        raise ManifestError(f"{path}: a manifest is a table with 'defaults' and 'assets', not a {type(doc).__name__}")
    return doc


def plan(source, resolver: Resolver) -> list[Asset]:
    """Resolve a manifest (path or dict) or a list of meshes/globs into assets.

    Raises ``ManifestError`` for a manifest that cannot be used; problems of single entries
    are returned as assets with ``error`` set."""
    if is_manifest(source):
        if isinstance(source, dict):
            doc, label, base_dir = source, "manifest", Path.cwd()
        else:
            doc, label, base_dir = read_manifest(source), str(source), Path(source).resolve().parent
        assets = _plan_manifest(doc, label, base_dir, resolver)
    else:
        sources = [source] if isinstance(source, (str, os.PathLike)) else list(source)
        if not sources:
            raise ManifestError("batch: give a manifest (.toml or .json), or meshes or globs")
        manifests = [s for s in sources if is_manifest(s)]
        if manifests:
            raise ManifestError(f"{manifests[0]}: give one manifest on its own, or meshes and globs, not both")
        assets = _plan_meshes([os.fspath(s) for s in sources], resolver)
    check_collisions(assets, str(source) if isinstance(source, (str, os.PathLike)) else "batch")
    return assets


def _plan_meshes(sources: list[str], resolver: Resolver) -> list[Asset]:
    entries = []  # (name, mesh, sub-directory below the glob's root)
    literal = [s for s in sources if not _glob.has_magic(s)]
    root = Path(os.path.commonpath([os.path.abspath(os.path.dirname(s) or ".") for s in literal])) if literal else None
    for s in sources:
        if _glob.has_magic(s):
            matches = expand_glob(s)
            if not matches:
                raise ManifestError(f"{s}: matches no mesh file ({', '.join(MESH_SUFFIXES)})")
            entries += [(_display(m), m, rel) for m, rel in matches]
        else:
            path = Path(s).absolute()
            entries.append((_display(path), path, _relative_dir(path, root)))
    try:
        settings, out_dir = resolver.settings()
    except SettingsError as exc:
        raise ManifestError(str(exc)) from None
    assets = []
    seen = set()
    for mesh, path, rel in entries:
        # The same file under two names (a symlink, a glob that also matches it) bakes once.
        if (identity := _identity(path)) in seen:
            continue
        seen.add(identity)
        assets.append(Asset(index=len(assets), name=mesh, mesh=str(path), stem=path.stem,
                            out_dir=str(_out_dir(out_dir, path, rel)), settings=settings))
    return assets


def _plan_manifest(doc: dict, label: str, base_dir: Path, resolver: Resolver) -> list[Asset]:
    for key in doc:
        if key not in TOP_KEYS:
            flag = str(key).replace("_", "-")
            if flag in resolver.by_key:
                raise ManifestError(f"{label}: {key}: bake settings go in the [defaults] table or in an asset")
            import difflib

            near = difflib.get_close_matches(str(key), TOP_KEYS, n=1, cutoff=0.6)
            hint = f"did you mean '{near[0]}'?" if near else "a manifest has 'defaults' and 'assets'"
            raise ManifestError(f"{label}: unknown key '{key}'; {hint}")
    defaults = doc.get("defaults", {})
    if not isinstance(defaults, dict):
        raise ManifestError(f"{label}: defaults: must be a table of bake settings")
    try:
        default_params = resolver.convert(defaults, f"{label}: defaults", base_dir)
    except ConfigError as exc:
        raise ManifestError(exc.message) from None
    entries = doc.get("assets")
    if entries is None:
        raise ManifestError(f"{label}: no assets; add [[assets]] tables with a mesh each")
    if not isinstance(entries, list):
        raise ManifestError(f"{label}: assets: must be an array of tables ([[assets]]) or of mesh paths")
    if not entries:
        raise ManifestError(f"{label}: assets is empty; add [[assets]] tables with a mesh each")
    assets: list[Asset] = []
    names: dict[str, int] = {}
    for i, entry in enumerate(entries):
        if isinstance(entry, str):
            entry = {"mesh": entry}
        if not isinstance(entry, dict):
            shown = toml_value(entry) if isinstance(entry, (int, float, list)) else type(entry).__name__
            raise ManifestError(f"{label}: assets[{i}]: must be a table with a mesh, or a mesh path, not {shown}")
        for a in _plan_entry(i, entry, label, base_dir, default_params, resolver):
            a = dataclasses.replace(a, index=len(assets))
            if a.error is None and a.name in names:
                first = assets[names[a.name]]
                raise ManifestError(f"{label}: assets[{i}]: asset id '{a.name}' is also the id of an earlier "
                                    f"asset ({first.mesh}); give each a distinct id")
            if a.error is None:
                names[a.name] = a.index
            assets.append(a)
    return assets


def _plan_entry(i: int, entry: dict, label: str, base_dir: Path, default_params: dict,
                resolver: Resolver) -> list[Asset]:
    given_name = entry.get("id")
    mesh = entry.get("mesh")
    tag = f"asset '{given_name}'" if isinstance(given_name, str) else (
        f"asset '{mesh}'" if isinstance(mesh, str) else "asset")
    where = f"{label}: {tag} (assets[{i}])"
    fallback = given_name if isinstance(given_name, str) else (mesh if isinstance(mesh, str) else f"assets[{i}]")
    if not isinstance(given_name, str) and isinstance(mesh, str) and isinstance(entry.get("stem"), str) \
            and entry["stem"] != Path(mesh).stem:
        fallback += f":{entry['stem']}"

    def broken(message: str) -> list[Asset]:
        return [Asset(index=i, name=str(fallback), mesh=str(base_dir / mesh) if isinstance(mesh, str) else "",
                      out_dir="", stem="", error=message)]

    if mesh is None:
        return broken(f"{where}: no 'mesh' key; give the mesh file (relative to the manifest)")
    for key in ASSET_KEYS:
        if key in entry and not (isinstance(entry[key], str) and entry[key]):
            return broken(f"{where}: {key}: must be a non-empty string")
    stem = entry.get("stem")
    if stem is not None and (os.sep in stem or "/" in stem or stem in (".", "..")):
        return broken(f"{where}: stem = {toml_value(stem)}: a file-name stem without directories; use out-dir for those")
    try:
        params = resolver.convert(entry, where, base_dir, extra_keys=ASSET_KEYS)
        settings, out_dir = resolver.settings(default_params, params)
    except ConfigError as exc:
        return broken(exc.message)
    except SettingsError as exc:
        return broken(f"{where}: {exc}")
    pattern = mesh if os.path.isabs(mesh) else str(base_dir / mesh)
    if _glob.has_magic(mesh):
        if given_name is not None or stem is not None:
            return broken(f"{where}: id and stem name one asset, but mesh = {toml_value(mesh)} is a glob; "
                          "list the asset on its own to name it")
        matches = expand_glob(pattern)
        if not matches:
            return broken(f"{where}: mesh = {toml_value(mesh)} matches no mesh file ({', '.join(MESH_SUFFIXES)})")
        return [Asset(index=i, name=_display(m, base_dir), mesh=str(m), stem=m.stem,
                      out_dir=str(_out_dir(out_dir, m, rel)), settings=settings) for m, rel in matches]
    path = Path(pattern)
    name = given_name if given_name is not None else _display(path, base_dir)
    if given_name is None and stem is not None and stem != path.stem:
        name += f":{stem}"  # the same mesh baked twice (other settings, other stem)
    return [Asset(index=i, name=name, mesh=str(path), stem=stem or path.stem,
                  out_dir=str(_out_dir(out_dir, path, Path())), settings=settings)]


def expand_glob(pattern: str) -> list[tuple[Path, Path]]:
    """Mesh files matching ``pattern`` (``**`` recursive), sorted, each with its directory
    relative to the pattern's fixed leading directories (mirrored below ``--out-dir``).

    Files that an earlier bake wrote (``X_unwrapped.obj``, ``X_vertex.glb``, a ``--gltf``
    file...: the ``outputs`` of the ``*_bake.json`` reports in the same directory) are not
    meshes to bake and are left out, so a glob can be run again over its own outputs."""
    root = _glob_root(pattern)
    out = []
    written: dict[Path, set[str]] = {}
    files: dict[tuple[int, int], Path] = {}
    # ``**`` follows directory symlinks, through a loop down to the OS's limit (40 levels:
    # one mesh found 41 times): each file is taken once, by its identity, under its shortest path.
    for m in sorted(_glob.glob(pattern, recursive=True), key=lambda m: (len(Path(m).parts), m)):
        p = Path(m)
        if mesh_format(p) is None:
            continue
        try:
            st = p.stat()
        except OSError:  # a dangling link, or a loop
            continue
        if stat.S_ISREG(st.st_mode):
            files.setdefault((st.st_dev, st.st_ino), p)
    for p in sorted(files.values()):
        p = p.absolute()
        if p.parent not in written:
            written[p.parent] = _outputs_recorded_in(p.parent)
        if os.path.normcase(str(p)) in written[p.parent]:
            continue
        out.append((p, _relative_dir(p, root)))
    return out


def _identity(path: Path):
    """What makes two paths one file: (device, inode), else the resolved path."""
    try:
        st = os.stat(path)
        return st.st_dev, st.st_ino
    except OSError:
        return os.path.realpath(path)


def _outputs_recorded_in(directory: Path) -> set[str]:
    """Absolute paths that the ``*_bake.json`` reports in ``directory`` list as outputs."""
    paths: set[str] = set()
    for report in directory.glob("*_bake.json"):
        try:
            outputs = json.loads(report.read_text(encoding="utf-8")).get("outputs", {})
        except (OSError, ValueError, AttributeError):
            continue
        if isinstance(outputs, dict):
            for value in outputs.values():
                if isinstance(value, str):
                    paths.add(os.path.normcase(os.path.abspath(directory / value)))
    return paths


def _glob_root(pattern: str) -> Path:
    parts = Path(pattern).parts
    fixed = []
    for part in parts[:-1]:
        if _glob.has_magic(part):
            break
        fixed.append(part)
    return Path(*fixed).absolute() if fixed else Path.cwd()


def _relative_dir(path: Path, root: Path | None) -> Path:
    if root is None:
        return Path()
    try:
        return path.parent.relative_to(root)
    except ValueError:
        return Path()


def _out_dir(out_dir, mesh: Path, rel: Path) -> Path:
    """An asset's output directory: ``out_dir`` (with the glob's sub-directories mirrored),
    else beside the mesh."""
    if out_dir is None:
        return mesh.parent
    return (Path(out_dir) / rel).absolute()


def _display(path: Path, base: Path | None = None) -> str:
    """``path`` relative to ``base`` (default: the working directory) when it lies below it."""
    try:
        rel = os.path.relpath(path, base or Path.cwd())
    except ValueError:  # another drive (Windows)
        return Path(path).as_posix()
    return Path(path).as_posix() if rel.startswith("..") else Path(rel).as_posix()


def check_collisions(assets: list[Asset], label: str) -> None:
    """Two assets must never write the same file: ``ManifestError`` naming both, before any
    bake. Compared are the final names of every output of every asset (its maps under its own
    ``name`` template, report, pack, unwrapped mesh, ``--gltf`` file and inputs record,
    ``names.planned_outputs``), in output folders resolved through symlinks, case-insensitively
    (macOS and Windows folders ignore case). An asset whose own outputs collide is refused
    the same way."""
    seen: dict[str, tuple[Asset, str]] = {}
    for a in assets:
        if a.error is not None:
            continue
        try:
            check_outputs(a.settings, a.stem, a.out_dir, unwrapped_suffix=unwrapped_suffix(Path(a.mesh).suffix), inputs=(a.mesh,))
        except SettingsError as exc:
            raise ManifestError(f"{label}: asset '{a.name}': {exc}") from None
        folder = os.path.realpath(a.out_dir)
        files = [name for plan in planned_outputs(a.settings, a.stem, Path(a.mesh).suffix) for name in plan.values()]
        paths = [os.path.join(folder, f) for f in files] + [os.path.realpath(a.record_path)]
        if a.settings.gltf:
            paths.append(os.path.realpath(a.settings.gltf))
        for path in dict.fromkeys(paths):
            key = same_file(path)
            if key in seen and seen[key][0] is not a:
                other, first = seen[key]
                where = f"the same file {path}" if first == path else f"{first} and {path} (one file where case is ignored)"
                raise ManifestError(f"{label}: assets '{other.name}' and '{a.name}' would both write {where}; "
                                    "give one another stem, out-dir or name")
            seen[key] = a, path
