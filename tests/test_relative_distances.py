"""Distances given as a share of the model's bounding-box diagonal (``--max-distance 5%``)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import trimesh

import aobake
from aobake.errors import SettingsError
from aobake.settings import BakeSettings


def _diagonal(path) -> float:
    """The bounding-box diagonal of the vertices the faces use, read with trimesh alone."""
    mesh = trimesh.load(path, force="mesh", process=False)
    used = np.asarray(mesh.vertices)[np.unique(np.asarray(mesh.faces))]
    return math.sqrt(float(((used.max(axis=0) - used.min(axis=0)) ** 2).sum()))


def test_a_share_of_the_diagonal_bakes_as_that_many_scene_units(spot_path):
    kw = {"res": 48, "samples": 8, "falloff": "smooth", "threads": 1}
    relative = aobake.bake(spot_path, max_distance="7.5%", **kw)
    absolute = aobake.bake(spot_path, max_distance=0.075 * _diagonal(spot_path), **kw)
    np.testing.assert_array_equal(relative.images["ao"], absolute.images["ao"])
    assert relative.report["relative_distances"] == {
        "max_distance": {"given": "7.5%", "scene_units": absolute.settings.max_distance}}
    assert relative.settings.max_distance == absolute.settings.max_distance
    # A smaller share occludes less: the map is brighter on average, not just different.
    shorter = aobake.bake(spot_path, max_distance="2%", **kw)
    mask = relative.mask
    assert shorter.images["ao"][mask].mean() > relative.images["ao"][mask].mean()


def test_settings_accept_shares_and_refuse_nonsense():
    assert BakeSettings(max_distance="5%").max_distance == "5%"
    assert BakeSettings(max_distance=" 2.50 % ").max_distance == "2.5%"
    cage = BakeSettings(high="high.obj", cage_front="2%", cage_rear="0%")
    assert cage.relative_distances == {"cage_front": "2%", "cage_rear": "0%"}
    for bad in ("5", "five%", "-5%", "0%", "%"):
        with pytest.raises(SettingsError, match="max_distance"):
            BakeSettings(max_distance=bad)
    s = BakeSettings(max_distance="10%").with_model_distances(np.array([[0.0, 0, 0], [3.0, 4.0, 0.0]]))
    assert math.isclose(s.max_distance, 0.5)
    with pytest.raises(SettingsError, match="extent"):
        BakeSettings(max_distance="10%").with_model_distances(np.zeros((3, 3)))


def test_cli_config_and_environment_take_shares(spot_path, tmp_path):
    config = tmp_path / "bake.toml"
    config.write_text('max-distance = "5%"\ncage-distance = "3%,1%"\n')
    run = subprocess.run([sys.executable, "-m", "aobake", str(spot_path), "--config", str(config), "--print-config"],
                         capture_output=True, text=True, check=False)
    assert run.returncode == 0, run.stderr
    assert 'max-distance = "5%"' in run.stdout and 'cage-distance = ["3%", "1%"]' in run.stdout
    out = tmp_path / "out"
    run = subprocess.run([sys.executable, "-m", "aobake", str(spot_path), "--res", "32", "--samples", "4", "-q",
                          "--out-dir", str(out)], env={**__import__("os").environ, "AOBAKE_MAX_DISTANCE": "4%"},
                         capture_output=True, text=True, check=False)
    assert run.returncode == 0, run.stderr
    report = json.loads((out / "spot_bake.json").read_text())
    assert math.isclose(report["settings"]["max_distance"], 0.04 * _diagonal(spot_path))
    bad = subprocess.run([sys.executable, "-m", "aobake", str(spot_path), "--cage-distance", "2%,x"],
                         capture_output=True, text=True, check=False)
    assert bad.returncode == 2 and "--cage-distance" in bad.stderr and "Traceback" not in bad.stderr
