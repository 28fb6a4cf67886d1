"""How each kind of bake setting is written and checked: one value type per kind, each with
its parser, and ``Setting``, the declaration every ``BakeSettings`` field carries.

``BakeSettings`` checks every field through its type (``parse``); ``options/flags.py`` makes
each field's option from the same declaration (its click type, default and help), and a type
that parses text itself (``read``: a size, a distance, padding, a UV set, maps, a memory size)
is the option's converter too, so flags, config files, ``AOBAKE_*`` variables, batch manifests
and the API take the same values with the same messages.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
import re
from dataclasses import dataclass

from aobake.budget import memory_size
from aobake.errors import SettingsError
from aobake.maps import MAP_NAMES
from aobake.names import check_template


class Invalid(SettingsError):
    """A value its type refuses. The message names the value, not the setting: the API puts
    ``field: `` in front of it (``SettingsError``), the command line click's ``Invalid value
    for '--flag':`` (``click.BadParameter``)."""


@dataclass(frozen=True)
class Choice:
    """One of ``choices``. On the command line a ``click.Choice`` of them (its message and its
    ``[a|b]`` in ``--help``); ``what`` replaces the API's "unknown ...; choose from" message."""

    choices: tuple
    what: str | None = None
    metavar = None

    def parse(self, value):
        if isinstance(value, bool) or value not in self.choices:
            if self.what:
                raise Invalid(f"must be {self.what}, got {value!r}")
            raise Invalid(f"unknown {value!r}; choose from {', '.join(map(str, self.choices))}")
        return type(self.choices[0])(value)

    def text(self, value):
        return None if value is None else str(value)


@dataclass(frozen=True)
class Int:
    """An integer from ``lo`` to ``hi`` (None: no bound), the range the option shows in
    ``--help`` (a ``click.IntRange``). ``most``: a guard above an open range, checked here
    but not shown (a ray count past it is a typo, not a bake)."""

    lo: int
    hi: int | None = None
    most: int | None = None
    metavar = None

    def parse(self, value):
        top = self.hi if self.hi is not None else self.most
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise Invalid(f"must be an integer, got {value!r}")
        if value < self.lo or (top is not None and value > top):
            raise Invalid(f"must be between {self.lo} and {top}, got {value}" if top is not None else
                          f"must be at least {self.lo}, got {value}")
        return int(value)

    def text(self, value):
        return value


@dataclass(frozen=True)
class Real:
    """A real number (not a bool) in the range ``lo``..``hi`` (open ends where said; None:
    no bound), stored as a float; ``finite`` refuses infinities too. ``what`` says what it
    must be in the API's message."""

    what: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    finite: bool = False
    metavar = None

    def parse(self, value):
        ok = (not isinstance(value, bool) and isinstance(value, (int, float)) and not math.isnan(value)
              and (not self.finite or math.isfinite(value))
              and (self.lo is None or (value > self.lo if self.lo_open else value >= self.lo))
              and (self.hi is None or (value < self.hi if self.hi_open else value <= self.hi)))
        if not ok:
            raise Invalid(f"must be {self.what}, got {value!r}")
        return float(value)

    def text(self, value):
        return value


@dataclass(frozen=True)
class Flag:
    """On or off: an ``is_flag`` option."""

    metavar = None

    def parse(self, value):
        return bool(value)

    def text(self, value):
        return value


@dataclass(frozen=True)
class FilePath:
    """A file's path, stored as a string; ``keyword``: a word accepted instead (so the option
    is a ``click.Path`` without ``path_type``)."""

    keyword: str | None = None
    metavar = None

    def parse(self, value):
        return os.fspath(value)

    def text(self, value):
        return value


@dataclass(frozen=True)
class Template:
    """An output file name template (``names.check_template``)."""

    metavar = "TEMPLATE"

    def parse(self, value):
        check_template(str(value))
        return value

    def text(self, value):
        return value


#: Texels per side of a map.
MAX_RES = 16384


@dataclass(frozen=True)
class Size:
    """A map size: ``texture_size``."""

    metavar = "N|WxH"

    def parse(self, value):
        return texture_size(value)

    read = parse

    def text(self, value):
        return value if isinstance(value, int) else f"{value[0]}x{value[1]}"


@dataclass(frozen=True)
class Distance:
    """A distance in scene units (a float), or a share of the bounding-box diagonal written
    ``"N%"`` (stored as ``"N%"`` with N in its shortest form), from a number or its text.
    ``positive``: more than 0, infinity allowed (an unlimited reach); else finite and >= 0."""

    positive: bool = True
    metavar = "D|N%"

    def parse(self, value):
        """A number, or a string ``"N%"``."""
        if isinstance(value, str):
            fraction = relative_fraction(value)
            if fraction is None:
                raise Invalid(f"{value!r} is not a distance: give scene units (e.g. 0.5) or a share of the "
                              "bounding-box diagonal (e.g. 5%)")
            if math.isfinite(fraction) and (fraction > 0 or not self.positive):
                return f"{100 * fraction:g}%"
        elif isinstance(value, (int, float)) and not isinstance(value, bool) and (
                value > 0 if self.positive else math.isfinite(value) and value >= 0):
            return float(value)
        raise self._refused(value)

    def read(self, value):
        """The text typed after the flag (a number or ``N%``), or a value (``parse``)."""
        if isinstance(value, str) and relative_fraction(value) is None:
            try:
                number = float(value.strip())
            except ValueError:
                raise self._refused(value) from None
            try:
                return self.parse(number)
            except Invalid:
                raise self._refused(value) from None
        try:
            return self.parse(value)
        except Invalid:
            raise self._refused(value) from None

    def _refused(self, value) -> Invalid:
        if self.positive:
            return Invalid(f"{value!r}: give a distance > 0 in scene units (e.g. 0.5) or a share of the "
                           "bounding-box diagonal (e.g. 5%)")
        return Invalid(f"{value!r}: give a distance >= 0 in scene units or a share of the bounding-box diagonal "
                       "such as 2%")

    def text(self, value):
        return value


#: The most texels of padding (``padding``); None or "full" fills the whole background.
MAX_PADDING = 1 << 16


@dataclass(frozen=True)
class Padding:
    """Texels of padding, 0 to ``MAX_PADDING``, from a number or its text; None or ``"full"``:
    the whole background (stored as None)."""

    metavar = None

    def parse(self, value):
        if value is None or value == "full":
            return None
        n = -1
        if isinstance(value, int) and not isinstance(value, bool):
            n = value
        elif isinstance(value, str) and value.strip().isascii() and value.strip().isdigit():
            n = int(value)
        if n < 0:
            raise Invalid(f"{value!r}: give a number of texels (0 or more) or 'full'")
        if n > MAX_PADDING:
            raise Invalid(f"{value!r}: at most {MAX_PADDING} texels, or 'full' to fill the whole background")
        return int(n)

    read = parse

    def text(self, value):
        return "full" if value is None else str(value)


@dataclass(frozen=True)
class UvSet:
    """A UV set: its number, 0 to 7 (an int, or its digits), or an FBX UV layer's name."""

    metavar = "N|NAME"

    def parse(self, value):
        if isinstance(value, str):
            text = value.strip()
            if not text:
                raise Invalid("give a UV set's number (0 is the first) or an FBX UV layer's name")
            if not (text.isascii() and text.isdigit()):
                return text
            value = int(text)
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise Invalid(f"must be a number or a name, got {value!r}")
        if not 0 <= value <= 7:
            raise Invalid(f"{value} is not in the range 0<=x<=7")
        return int(value)

    read = parse

    def text(self, value):
        return str(value)


@dataclass(frozen=True)
class MapList:
    """Map names (``MAP_NAMES``), a comma list or a sequence, kept in the order given."""

    metavar = None

    def parse(self, value):
        names = value.split(",") if isinstance(value, str) else list(value)
        names = tuple(n.strip() if isinstance(n, str) else n for n in names)
        names = tuple(n for n in names if n != "")
        bad = [str(n) for n in names if n not in MAP_NAMES]
        if bad or not names:
            raise Invalid(f"{', '.join(bad) or 'nothing'} is not a map; choose a comma list of {', '.join(MAP_NAMES)}")
        return names

    read = parse

    def text(self, value):
        return ",".join(value)


@dataclass(frozen=True)
class Memory:
    """A memory size in bytes (``budget.memory_size``: bytes, or ``8G``, ``512M``...)."""

    metavar = "SIZE"

    def parse(self, value):
        try:
            return memory_size(value.strip() if isinstance(value, str) else value)
        except SettingsError:
            raise Invalid(f"{value!r}: give a memory size such as 8G or 512M (powers of 1024), or bytes") from None

    read = parse

    def text(self, value):
        return value


@dataclass(frozen=True)
class Setting:
    """What a ``BakeSettings`` field is and how it is given, in the field's metadata
    (``setting``): its value type, its option's help, and:

    default_text : what ``--help`` says for a default that depends on other settings (the
        option is then unset by default: the field keeps its own default);
    metavar : the option's metavar, where not its value type's;
    via : the composite option that sets this field with others (``--ground-plane``,
        ``--cage-distance``: declared in ``options/flags.py``); the field has no option of
        its own.
    """

    value: object
    help: str = ""
    default_text: str | None = None
    metavar: str | None = None
    via: str | None = None


def setting(default, value, help: str = "", **how):
    """A ``BakeSettings`` field: ``default``, its value type and how its option reads."""
    return dataclasses.field(default=default, metadata={"setting": Setting(value, help, **how)})


_PERCENT = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*%\s*$")


def relative_fraction(value) -> float | None:
    """0.05 for ``"5%"``; None for anything that is not such a string."""
    match = _PERCENT.match(value) if isinstance(value, str) else None
    return float(match.group(1)) / 100.0 if match else None


def texture_size(value) -> int | tuple[int, int]:
    """A map size as ``BakeSettings.res`` stores it: an int (square) or ``(width, height)``.

    value : an int (square), a ``(width, height)`` pair (tuple, list or array), or a string
    ``"N"``, ``"WxH"`` or ``"W,H"`` (how a ``[W, H]`` list in a config file or manifest reaches
    the option, ``config.as_cli_value``).
    Each side must be an integer from 1 to ``MAX_RES`` (the messages are click's for an
    ``IntRange``, so the flag reads as the other integer flags do); a pair of equal sides
    becomes the int. Raises ``Invalid``.
    """
    if isinstance(value, str):
        text = value.strip()
        parts = text.lower().replace(",", "x").split("x")
        if len(parts) == 1:
            return _side(text, "")
        if len(parts) != 2 or not all(p.strip().isascii() and p.strip().isdigit() for p in parts):
            raise Invalid(f"{text!r} is not a texture size: give N (square) or WxH, width x height in texels "
                          "(e.g. 2048x1024; in a file also [2048, 1024])")
        w, h = (_side(p.strip(), f"{text}: {label} ") for label, p in zip(("width", "height"), parts))
    elif not isinstance(value, numbers.Number) and hasattr(value, "__len__"):  # a pair, list or array
        pair = tuple(value)
        if len(pair) != 2:
            raise Invalid(f"a (width, height) pair, got {len(pair)} values {pair!r}")
        w, h = (_side(side, f"{label} ") for label, side in zip(("width", "height"), pair))
    else:
        return _side(value, "")
    return w if w == h else (w, h)


def _side(value, prefix: str) -> int:
    """One side of a map size, 1 to ``MAX_RES``; ``prefix`` names it in the message."""
    if isinstance(value, str):
        try:
            value = int(value)
        except ValueError:
            raise Invalid(f"{value!r} is not a valid integer range.") from None
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise Invalid(f"{prefix}must be an integer, got {value!r}")
    if not 1 <= int(value) <= MAX_RES:
        raise Invalid(f"{prefix}{value} is not in the range 1<=x<={MAX_RES}.")
    return int(value)
