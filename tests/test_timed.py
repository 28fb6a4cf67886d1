"""Stage times (issue 30): one helper, ``_jit.timed``; the stages of one dict disjoint, each
measured where it runs, none found by subtracting the others."""

from __future__ import annotations

import threading

import pytest

from aobake import _jit


@pytest.fixture
def fake_clock(monkeypatch):
    """``_jit.clock`` replaced by a counter the test moves: [now]."""
    now = [0.0]
    monkeypatch.setattr(_jit, "clock", lambda: now[0])
    return now


def test_a_block_inside_a_block_of_the_same_dict_counts_in_its_own_key_only(fake_clock):
    timings: dict[str, float] = {}
    breakdown: dict[str, float] = {}
    with _jit.timed(timings, "outer"):
        fake_clock[0] += 1.0
        with _jit.timed(timings, "inner"):
            fake_clock[0] += 2.0
            with _jit.timed(breakdown, "part"):  # another dict: a breakdown, counted in both
                fake_clock[0] += 0.5
        fake_clock[0] += 4.0
        with _jit.timed(timings, "inner"):  # a key timed again adds up
            fake_clock[0] += 8.0
    assert timings == {"inner": 10.5, "outer": 5.0}
    assert breakdown == {"part": 0.5}
    assert sum(timings.values()) == fake_clock[0]


def test_a_block_that_raises_is_counted_and_closed(fake_clock):
    timings: dict[str, float] = {}
    with pytest.raises(KeyError), _jit.timed(timings, "failed"):
        fake_clock[0] += 3.0
        raise KeyError("x")
    # Closed: a later block of the same dict is not taken for one inside it.
    with _jit.timed(timings, "next"):
        fake_clock[0] += 1.0
    assert timings == {"failed": 3.0, "next": 1.0}


def test_another_threads_block_is_not_taken_out_of_this_ones(fake_clock):
    timings: dict[str, float] = {}

    def other():
        with _jit.timed(timings, "other"):
            fake_clock[0] += 3.0

    with _jit.timed(timings, "mine"):
        worker = threading.Thread(target=other)
        worker.start()
        worker.join()
    assert timings == {"other": 3.0, "mine": 3.0}


#: A stage of a high-to-low, denoised rays bake with a surface map -> (module, name) of a function only that
#: stage runs (``bake_texels`` also traces the validation sample: ``RayTile.bake`` is the trace's).
STAGE_WORK = {
    "trace": ("aobake.methods.rays.bake", "RayTile.bake"),
    "raster": ("aobake.core.bands", "rasterize"),
    "project": ("aobake.core.project", "project"),
    "pad": ("aobake.core.bands", "pad"),
    "denoise": ("aobake.methods.rays.bake", "denoise_images"),
    "surface_maps": ("aobake.methods.rays.bake", "texel_maps"),
}

#: Seconds the fake clock jumps in each call of a stage's function: far above the bake's own.
JUMP = 1000.0


@pytest.mark.parametrize("stage", sorted(STAGE_WORK))
def test_time_spent_in_a_stage_lands_in_that_stage_alone(monkeypatch, spot_path, stage):
    """The clock jumps forward inside one stage's own work: the jumps all land in that stage's
    time and in no other (the trace's time once was the loop's less the other stages', and
    the ray rate with it); the wall-clock total is untouched."""
    import importlib

    import aobake

    module, name = STAGE_WORK[stage]
    real_clock, offset, calls = _jit.clock, [0.0], [0]
    monkeypatch.setattr(_jit, "clock", lambda: real_clock() + offset[0])
    target = importlib.import_module(module)
    *owner, name = name.split(".")
    for part in owner:
        target = getattr(target, part)
    real = getattr(target, name)

    def jumping(*args, **kwargs):
        calls[0] += 1
        offset[0] += JUMP
        return real(*args, **kwargs)

    monkeypatch.setattr(target, name, jumping)
    r = aobake.bake(spot_path, res=32, samples=4, high=str(spot_path), denoise="fast", threads=1,
                    maps=("ao", "bent", "height"))
    timings = r.report["timings_s"]
    jumped = calls[0] * JUMP
    assert calls[0] >= 1
    assert jumped <= timings[stage] < jumped + 60.0, timings
    others = {k: v for k, v in timings.items() if k not in (stage, "total")}
    assert all(0.0 <= v < 60.0 for v in others.values()), timings
    assert timings["total"] < 600.0
