"""The bake options and ``BakeSettings``: every option sets a field, every field has an option,
each option's default is its field's, and the flags, files and the API take (and refuse) the
same values, with the combination checks in one place (issue 30)."""

from __future__ import annotations

import dataclasses
import math

import click
import pytest
from click.testing import CliRunner

from aobake.errors import SettingsError
from aobake.options.flags import BAKE_OPTIONS, FIELDS, ORDER, OWN_OPTIONS, bake_settings
from aobake.settings import BakeSettings

#: Parameters of the bake command that are not settings (where the files go, the terminal).
NOT_SETTINGS = {"out_dir", "quiet"}


def _ctx() -> click.Context:
    return click.Context(click.Command("bake", params=BAKE_OPTIONS), info_name="bake")


def _convert(name: str, text):
    """The value option ``name`` (a parameter name) gives for ``text`` typed after its flag."""
    ctx = _ctx()
    param = next(p for p in BAKE_OPTIONS if p.name == name)
    return param.process_value(ctx, text)


def _defaults() -> dict:
    ctx = _ctx()
    return {p.name: p.process_value(ctx, p.get_default(ctx)) for p in BAKE_OPTIONS
            if p.expose_value and p.name not in NOT_SETTINGS}


def test_every_option_sets_a_field_and_every_field_has_an_option():
    fields = {f.name for f in dataclasses.fields(BakeSettings)}
    flags = [next(o for o in p.opts if o.startswith("--")) for p in BAKE_OPTIONS]
    assert flags == list(ORDER) and len(set(flags)) == len(flags)
    own = {OWN_OPTIONS[f].name for f in OWN_OPTIONS}
    for param in BAKE_OPTIONS:
        assert param.name in fields or param.name in own, f"--{param.name}: neither a field nor declared in flags"
    for name in fields:
        via = FIELDS[name][1].via
        if via is None:
            assert f"--{name.replace('_', '-')}" in flags, f"{name}: no option"
        else:
            assert via in OWN_OPTIONS and via in flags, f"{name}: set through {via}, which is no bake option"
    # The fields left to a composite option really are set by it.
    options = _defaults()
    s = bake_settings(**{**options, "high": "high.obj", "ground": _convert("ground", "-0.5"),
                         "cage_distance": _convert("cage_distance", "3%,1")})
    assert s.ground_plane and s.ground_height == -0.5 and (s.cage_front, s.cage_rear) == ("3%", 1.0)
    assert bake_settings(**{**options, "ground": _convert("ground", "auto")}).ground_plane


def test_each_option_default_is_its_field_default():
    defaults = _defaults()
    assert bake_settings(**defaults) == BakeSettings()
    reference = BakeSettings()
    for name, (field, spec) in FIELDS.items():
        if spec.via is not None:
            continue
        value = defaults[name]
        if spec.default_text is not None:
            # A default that depends on other settings: the option starts unset.
            assert value is None, name
        else:
            assert getattr(BakeSettings(**{name: value}), name) == getattr(reference, name) == field.default, name


@pytest.mark.parametrize("name, text, api", [
    ("res", "2048x1024", (2048, 1024)), ("res", "64,64", 64), ("res", "96", 96),
    ("max_distance", "5%", "5%"), ("max_distance", "0.5", 0.5), ("max_distance", "inf", math.inf),
    ("thickness_distance", " 2.50 % ", "2.5%"),
    ("padding", "full", None), ("padding", "3", 3),
    ("uv_set", "1", 1), ("uv_set", "UVMap", "UVMap"),
    ("maps", "bent, ao", ("ao", "bent")),
    ("max_memory", "8G", 8 << 30),
    ("supersample", "4", 4), ("replicates", "8", 8), ("spread_angle", "90", 90.0),
])
def test_a_flag_and_the_api_give_the_same_settings(name, text, api):
    options = {**_defaults(), name: _convert(name, text)}
    assert bake_settings(**options) == BakeSettings(**{name: api})


@pytest.mark.parametrize("name, text", [
    ("res", "0x5"), ("res", "2048x"), ("padding", "-3"), ("padding", "70000"), ("uv_set", "8"), ("uv_set", " "),
    ("maps", "ao,shiny"), ("max_memory", "8Q"),
])
def test_a_flag_and_the_api_refuse_the_same_text_with_one_message(name, text):
    """Values whose type parses text itself: the flag's message is the API's without the
    field's name in front."""
    with pytest.raises(click.BadParameter) as flag:
        _convert(name, text)
    with pytest.raises(SettingsError) as api:
        BakeSettings(**{name: text})
    assert str(api.value) == f"{name}: {flag.value.message}"


@pytest.mark.parametrize("name, text, api", [
    ("res", "0", 0), ("res", "16385", 16385), ("max_distance", "-1", -1.0), ("max_distance", "0%", "0%"),
    ("replicates", "1", 1), ("samples", "0", 0), ("spread_angle", "0", 0.0), ("albedo", "1.5", 1.5),
])
def test_a_flag_and_the_api_refuse_the_same_values(name, text, api):
    with pytest.raises(click.BadParameter):
        _convert(name, text)
    with pytest.raises(SettingsError, match=name):
        BakeSettings(**{name: api})


def test_exclusive_targets_are_refused_by_the_settings_alone(tmp_path):
    """The command, a manifest and the API all reach the one check in BakeSettings."""
    message = "target_error and target_rmse: choose one"
    with pytest.raises(SettingsError, match=message):
        BakeSettings(target_error=0.1, target_rmse=0.1)
    from aobake.batch.manifest import Resolver

    resolver = Resolver()
    with pytest.raises(SettingsError, match=message):
        resolver.settings(resolver.convert({"target-error": 0.1, "target_rmse": 0.1}, "manifest", None))
    from aobake.cli import main

    r = CliRunner().invoke(main, ["bake", str(tmp_path / "any.obj"), "--target-error", "0.1", "--target-rmse", "0.1"])
    assert r.exit_code == 2 and message in r.output and not (tmp_path / "any_ao.exr").exists()


# ---------------------------------------------------------------------------------------------
# The settings by concern (BakeSettings.sampling, .occlusion ...)


@pytest.mark.parametrize("kwargs, group, message", [
    ({"target_error": 0.1, "target_rmse": 0.1}, "Sampling", "target_error and target_rmse: choose one"),
    ({"target_error": 0.1, "maps": ("normal",)}, "Sampling", "they place the AO's rays"),
    ({"dither": True}, "OutputFiles", "dither: only 8-bit outputs band"),
    ({"detail_normal_map": "d.png"}, "NormalMapping", "needs a base normal_map"),
    ({"falloff": "linear"}, "OcclusionRules", "give a max_distance too"),
    ({"bounces": 1, "ground_plane": True}, "IndirectLight", "bounces with ground_plane"),
    ({"denoise": "fast", "maps": ("bent",)}, "Denoising", "guided by the AO"),
    ({"method": "disks", "spread_angle": 90.0}, "DiskModel", "method disks: not with spread_angle"),
    ({"per_vertex": True, "pack": "gltf-orm"}, "PerVertex", "per_vertex with pack"),
    ({"cage_front": 0.1}, "HighToLow", "cage_front: only means something"),
    ({"high": "h.obj", "normal_map": "n.png"}, "HighToLow", "normal_map with a high mesh"),
])
def test_each_concern_checks_its_own_combinations(kwargs, group, message):
    with pytest.raises(SettingsError, match=message) as info:
        BakeSettings(**kwargs)
    frame = info.traceback[-1].frame
    assert frame.code.name == "of" and frame.f_locals["cls"].__name__ == group


def test_the_concerns_follow_the_settings():
    s = BakeSettings(res=64, samples=None, denoise=None, target_rmse=0.02, high="h.obj", cage_front="2%",
                     ground_height=-1, method="rays", format=None, preset="unreal")
    assert s.sampling.samples == s.sample_count == 64 and s.sampling.adaptive  # adaptive bakes are raw: 64 rays
    assert s.denoising.filter == "off" and not s.denoising.on and s.denoising.asked is None
    assert s.output.format == s.file_format and s.output.pack == s.pack_target
    assert s.output.normal_convention == s.output_convention and s.output.bent_space == s.bent_space
    assert s.occlusion.ground_plane and s.occlusion.ground_height == -1.0
    assert s.high_to_low.cage_front == "2%" and s.high_to_low.cage_rear is None
    again = dataclasses.replace(s, seed=5, target_rmse=None, samples=8)
    assert again.sampling.seed == 5 and again.sampling.samples == 8 and not again.sampling.adaptive
    # Not fields: equality, hashing and the settings written into every output are as before.
    import pickle

    assert pickle.loads(pickle.dumps(s)) == s and hash(again) == hash(dataclasses.replace(again))
    assert not {"sampling", "occlusion", "_groups"} & set(s.to_dict())
