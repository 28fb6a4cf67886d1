"""The bake options, made from the settings.

Every ``BakeSettings`` field declares its value type, its option's help and how its default
reads (``settings/values.Setting``, in the field's metadata); each field's click option is made from
that here (``field_option``): a ``click.Choice`` of its choices, an ``IntRange`` or
``FloatRange`` of its bounds (click's checks and messages, on the tuple and bounds
``BakeSettings`` checks against), a flag, a path, or ``SettingType`` for a value its type
parses itself (a size, a distance, padding, a UV set, maps, a memory size), through the
parser ``BakeSettings`` runs. Only what is no field is declared here: the configuration options,
``--ground-plane`` and ``--cage-distance`` (which set two fields each), ``--out-dir`` and
``--quiet``. The ``aobake`` bake command and ``aobake batch`` take these options as flags,
``options/config.py`` reads the same parameters from TOML files and ``AOBAKE_*`` variables,
and batch manifests through ``batch/manifest.py``; ``bake_settings`` turns their values into
``BakeSettings``, whose checks (combinations included) are the only ones.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import click

from aobake.options.config import ConfigCommand, remember
from aobake.settings import BakeSettings
from aobake.settings.values import Choice, FilePath, Flag, Int, Invalid, Real, Setting, Template

#: The fields of ``BakeSettings`` by name, each with its declaration (``Setting``).
FIELDS: dict[str, tuple[dataclasses.Field, Setting]] = {
    f.name: (f, f.metadata["setting"]) for f in dataclasses.fields(BakeSettings)}


class SettingType(click.ParamType):
    """The click type of a setting whose value type parses text itself (``Size``,
    ``Distance``, ``Padding``, ``UvSet``, ``MapList``, ``Memory``): the option converts
    through the value type's ``read``, so the flag, a config file, a manifest and the API
    take the same values, with the same messages."""

    name = "text"

    def __init__(self, value):
        self.value = value

    def get_metavar(self, param, ctx=None):
        return self.value.metavar

    def convert(self, value, param, ctx):
        try:
            return self.value.read(value)
        except Invalid as exc:
            self.fail(str(exc), param, ctx)


def _integer(ctx, param, value):
    return None if value is None else int(value)


def setting_type(name: str) -> click.ParamType | type | None:
    """The click type of field ``name``'s values (None: a flag, or plain text); also for the
    tool commands' options that take a bake setting."""
    value = FIELDS[name][1].value
    if isinstance(value, Choice):
        return click.Choice([str(c) for c in value.choices])
    if isinstance(value, Int):
        return click.IntRange(value.lo, value.hi)
    if isinstance(value, Real):
        if value.lo is None and value.hi is None:
            return float
        return click.FloatRange(value.lo, value.hi, min_open=value.lo_open, max_open=value.hi_open)
    if isinstance(value, FilePath):
        return click.Path(dir_okay=False, path_type=None if value.keyword else Path)
    if isinstance(value, (Flag, Template)):
        return None
    return SettingType(value)


def field_option(name: str) -> click.Option:
    """The option of field ``name``: ``--`` and the name with dashes, its type, its default
    (the field's, written as one types it: ``--padding 8``, ``--maps ao,bent``) and help.
    A field whose default depends on other settings (``Setting.default_text``) gets an option
    unset by default, which leaves the field to its own default."""
    field, spec = FIELDS[name]
    keywords: dict = {"help": spec.help, "metavar": spec.metavar or spec.value.metavar}
    if isinstance(spec.value, Flag):
        keywords["is_flag"] = True
    elif (click_type := setting_type(name)) is not None:
        keywords["type"] = click_type
    if isinstance(spec.value, Choice) and isinstance(spec.value.choices[0], int):
        keywords["callback"] = _integer  # click.Choice gives the text of an int choice
    if spec.default_text is not None:
        keywords.update(default=None, show_default=False, help=f"{spec.help}  [default: {spec.default_text}]")
    else:
        keywords["default"] = spec.value.text(field.default)
    return click.Option(["--" + name.replace("_", "-")], **keywords)


def parse_ground(ctx, param, value):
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


def parse_cage_distance(ctx, param, value):
    """``FRONT`` or ``FRONT,REAR``, each a ``cage_front``/``cage_rear`` distance -> (front, rear)."""
    if value is None:
        return None
    distance = FIELDS["cage_front"][1].value
    try:
        parts = [distance.read(v) for v in str(value).split(",")]
    except Invalid:
        parts = []
    if len(parts) not in (1, 2):
        raise click.BadParameter(f"{value!r}: give FRONT or FRONT,REAR, distances >= 0 in scene units or shares of "
                                 "the bounding-box diagonal, e.g. 0.05,0.02 or 2%,1%")
    return parts[0], parts[-1]


#: The options that are no field of ``BakeSettings``, declared here: the configuration,
#: the two that set two fields each (``Setting.via``), where the files go and the terminal.
OWN_OPTIONS: dict[str, click.Option] = {o.opts[-1]: o for o in (
    click.Option(["--config"], type=click.Path(path_type=Path), metavar="FILE", default=None, expose_value=False,
                 callback=remember, show_default=False,
                 help="TOML file of option values (keys = long flag names); flags and AOBAKE_* variables "
                      "override it.  [default: $AOBAKE_CONFIG]"),
    click.Option(["--print-config"], is_flag=True, expose_value=False, callback=remember,
                 help="Print the effective settings as TOML, with where each came from, and exit."),
    click.Option(["--ground-plane", "ground"], is_flag=False, flag_value="auto", default=None, metavar="[HEIGHT]",
                 callback=parse_ground, show_default=False,
                 help="Add an infinite ground plane under the mesh along --up, at HEIGHT (scene units; "
                      "default: the mesh's lowest point)."),
    click.Option(["--cage-distance", "cage_distance"], default=None, metavar="FRONT[,REAR]",
                 callback=parse_cage_distance, show_default=False,
                 help="High-to-low: look for the high surface this far in front of / behind MESH (scene "
                      "units, or N% of MESH's bounding-box diagonal).  [default: 2%; REAR = FRONT]"),
    click.Option(["--out-dir"], type=click.Path(file_okay=False, path_type=Path), default=None, show_default=False,
                 help="Where to write the outputs.  [default: beside the mesh]"),
    click.Option(["-q", "--quiet"], is_flag=True, help="No summary and no progress bar."),
)}

#: The order of the options in ``--help`` (within its sections, ``HELP_GROUPS``) and in
#: ``--print-config``, by long flag: every field's option (``field_option``) and ``OWN_OPTIONS``.
ORDER = (
    "--config", "--print-config", "--preset", "--res", "--samples", "--maps", "--max-distance",
    "--thickness-distance", "--target-error", "--target-rmse", "--max-samples", "--sampler", "--estimator",
    "--replicates", "--denoise", "--seed", "--threads", "--padding", "--bent-space", "--normal-convention",
    "--bent-cone", "--normal-map", "--normal-map-convention", "--normal-map-encoding", "--detail-normal-map",
    "--detail-tiling", "--detail-blend", "--format", "--dither", "--pack", "--roughness-map", "--metallic-map",
    "--gltf", "--float32", "--unwrap", "--flip-normals", "--supersample", "--ignore-backfaces", "--ground-plane",
    "--ground-height", "--up", "--falloff", "--self-occlusion", "--spread-angle", "--high", "--cage-distance",
    "--cage", "--match-names", "--per-vertex", "--vertex-fit", "--bounces", "--albedo", "--albedo-map", "--method",
    "--disk-passes", "--disk-threshold", "--uv-set", "--tiles", "--name", "--max-memory", "--out-dir", "--quiet",
)


def _option(flag: str) -> click.Option:
    name = flag[2:].replace("-", "_")
    return OWN_OPTIONS[flag] if flag in OWN_OPTIONS else field_option(name)


#: Every bake option in ``ORDER``: the parameters of the bake and batch commands.
BAKE_OPTIONS: list[click.Option] = [_option(flag) for flag in ORDER]

#: The sections of ``--help``, in order, by long flag name. Options of a command that are not
#: listed (``--help``, batch's own) come last under "Other options".
HELP_GROUPS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("Configuration", ("--config", "--print-config")),
    ("Output",
     ("--preset", "--res", "--maps", "--thickness-distance", "--format", "--dither", "--float32", "--padding",
      "--tiles", "--name", "--out-dir",
                "--bent-space", "--normal-convention", "--pack", "--roughness-map", "--metallic-map", "--gltf",
                "--quiet")),
    ("Sampling and error", ("--samples", "--target-error", "--target-rmse", "--max-samples", "--estimator",
                            "--replicates", "--sampler", "--denoise", "--seed", "--supersample", "--bent-cone")),
    ("Occlusion rules", ("--max-distance", "--falloff", "--ignore-backfaces", "--ground-plane", "--ground-height",
                         "--up", "--self-occlusion", "--spread-angle")),
    ("Normal maps", ("--normal-map", "--normal-map-convention", "--normal-map-encoding", "--detail-normal-map",
                     "--detail-tiling", "--detail-blend")),
    ("High to low", ("--high", "--cage-distance", "--cage", "--match-names")),
    ("Mesh and UVs", ("--uv-set", "--unwrap", "--flip-normals")),
    ("Methods and light", ("--method", "--disk-passes", "--disk-threshold", "--per-vertex", "--vertex-fit",
                           "--bounces", "--albedo", "--albedo-map")),
    ("Performance", ("--threads", "--max-memory")),
)


class BakeCommand(ConfigCommand):
    """The bake and batch commands: ``ConfigCommand`` with ``--help`` in sections
    (``HELP_GROUPS``) instead of one list of some 50 options."""

    def format_options(self, ctx, formatter):
        group_of = {flag: title for title, flags in HELP_GROUPS for flag in flags}
        sections: dict[str, list] = {}
        for param in self.get_params(ctx):
            record = param.get_help_record(ctx)
            if record is None:
                continue
            flag = next((o for o in param.opts if o.startswith("--")), param.name)
            sections.setdefault(group_of.get(flag, "Other options"), []).append(record)
        for title in [t for t, _ in HELP_GROUPS] + ["Other options"]:
            if title in sections:
                with formatter.section(title):
                    formatter.write_dl(sections[title])


def path_fields() -> tuple[str, ...]:
    """Settings fields whose bake option is a path (``--normal-map``, ``--high``...)."""
    fields = {f.name for f in dataclasses.fields(BakeSettings)}
    return tuple(p.name for p in BAKE_OPTIONS if isinstance(p.type, click.Path) and p.name in fields)


def bake_settings(*, ground=None, cage_distance=None, **options) -> BakeSettings:
    """The ``BakeSettings`` of the bake options' converted values (all but mesh, out_dir and
    quiet). ``bake`` and every asset of ``batch`` build their settings here. Each option is
    named as its field, but for the two of ``OWN_OPTIONS`` that set two fields; an option left
    unset (None) whose field's default depends on other settings (``Setting.default_text``)
    leaves the field to that default."""
    fields = {name: value for name, value in options.items()
              if not (value is None and FIELDS[name][1].default_text is not None)}
    if ground is not None:
        fields["ground_plane"] = True
        if ground != "auto":
            fields["ground_height"] = ground
    if cage_distance is not None:
        fields["cage_front"], fields["cage_rear"] = cage_distance
    return BakeSettings(**fields)
