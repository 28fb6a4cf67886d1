"""Output file names: the ``--name`` template and its placeholders.

A template such as ``{stem}_{map}.{udim}.{ext}`` names every map a bake writes; UDIM tiles
fill ``{udim}`` (``mesh/udim.py`` decides the tiles).
"""

from __future__ import annotations

import re
import string

from aobake.errors import SettingsError

#: Placeholders an output name template may use.
FIELDS = ("stem", "map", "udim", "ext")
DEFAULT_TEMPLATE = "{stem}_{map}.{ext}"
DEFAULT_UDIM_TEMPLATE = "{stem}_{map}.{udim}.{ext}"


def check_template(template: str) -> str:
    """Validate an output name template; returns it. Raises SettingsError."""
    try:
        fields = [f for _, f, _, _ in string.Formatter().parse(template) if f is not None]
    except ValueError as exc:
        raise SettingsError(f"name: {template!r} is not a valid template ({exc}); e.g. '{DEFAULT_UDIM_TEMPLATE}'") from exc
    bad = [f for f in fields if f not in FIELDS]
    if bad:
        raise SettingsError(f"name: unknown placeholder {{{bad[0]}}} in {template!r}; use "
                            + ", ".join("{" + f + "}" for f in FIELDS))
    if "map" not in fields:
        raise SettingsError(f"name: {template!r} has no {{map}}: the maps would overwrite each other")
    if re.search(r"[/\\]", template):
        raise SettingsError(f"name: {template!r} holds a path separator; use --out-dir for the folder")
    return template


def uses_udim(template: str | None) -> bool:
    return template is not None and "{udim}" in template


def output_name(template: str | None, udim: int | None, **fields) -> str:
    """The file name for one output; ``template`` None picks the default (with ``{udim}``
    when there is a tile number)."""
    if template is None:
        template = DEFAULT_TEMPLATE if udim is None else DEFAULT_UDIM_TEMPLATE
    return template.format(udim="" if udim is None else udim, **fields)
