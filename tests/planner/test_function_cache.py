"""The model's functions kept on disk (planner.function_cache): the same values as built,
bit for bit; a stale, corrupted, truncated or unwritable cache is never used and never an
error."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest

from planner import function_cache
from planner.constraints import StageConstraints
from planner.model.forward import ForwardModel
from planner.model.functions import BedModel
from planner.params import Bed


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CRADLE_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv(function_cache.ENV, "1")
    monkeypatch.setattr(function_cache, "_MEMORY", {})
    return tmp_path / "cache"


def _functions(obj) -> dict[str, ca.Function]:
    return {k: v for k, v in vars(obj).items() if isinstance(v, ca.Function)}


def _same_values(a: ca.Function, b: ca.Function, rng) -> None:
    assert a.n_in() == b.n_in() and a.n_out() == b.n_out() and a.name() == b.name()
    for _ in range(5):
        args = [rng.uniform(0.2, 1.8, a.sparsity_in(i).shape) for i in range(a.n_in())]
        args = [x + np.array([[1.6]]) if x.size == 1 else x for x in args]
        for ya, yb in zip(a.call(args), b.call(args)):
            np.testing.assert_array_equal(np.asarray(ya), np.asarray(yb))


def _built(monkeypatch, make):
    with monkeypatch.context() as m:
        m.setenv(function_cache.ENV, "0")
        return make()


def test_cached_functions_give_the_built_values_bit_for_bit(cache, monkeypatch, bed):
    rng = np.random.default_rng(3)
    built = _built(monkeypatch, lambda: BedModel(bed))
    BedModel(bed)                               # builds and writes the cache
    function_cache._MEMORY.clear()
    read = BedModel(bed)                        # read back from the disk
    assert len(list(cache.glob("functions-bed-model-*.bin"))) == 1
    fb, fr = _functions(built), _functions(read)
    assert set(fb) == set(fr) and len(fb) == 10
    for name in fb:
        _same_values(fb[name], fr[name], rng)
    # the forward model, the stage rows (and their names) likewise
    fwd_built = _built(monkeypatch, lambda: ForwardModel(built))
    function_cache._MEMORY.clear()
    fwd_read = ForwardModel(read)
    for name in ("_stick", "_slip", "_joints"):
        _same_values(getattr(fwd_built, name), getattr(fwd_read, name), rng)
    stage_built = _built(monkeypatch, lambda: StageConstraints(bed))
    StageConstraints(bed)
    function_cache._MEMORY.clear()
    stage_read = StageConstraints(bed)
    assert stage_read.names == stage_built.names and "no_slip_+" in stage_read.names
    _same_values(stage_built.fn, stage_read.fn, rng)
    # and a whole solve through them: the same root
    b1 = read.solve_beta1(0.5, 1.2, np.array([0.18, 0.11, 75.0, 0.2, 0.0, 0.0]))
    b0 = built.solve_beta1(0.5, 1.2, np.array([0.18, 0.11, 75.0, 0.2, 0.0, 0.0]))
    assert float(b1) == float(b0)


def test_another_bed_has_another_key(cache, bed):
    other = dataclasses.replace(bed, arm1=bed.arm1 + 0.01)
    assert function_cache.cache_key("bed-model", bed) != function_cache.cache_key("bed-model", other)
    assert function_cache.cache_key("bed-model", bed) != function_cache.cache_key("forward", bed)
    BedModel(bed)
    BedModel(other)
    assert len(list(cache.glob("functions-bed-model-*.bin"))) == 2


def kind_and_key(path):
    """``(kind, key)`` of a cache file named ``functions-<kind>-<key>.bin``."""
    kind, key = path.stem[len("functions-"):].rsplit("-", 1)
    return kind, key


def test_another_beds_file_under_this_beds_name_is_not_used(cache, monkeypatch, bed):
    """Found by a hostile test: another bed's file (arms 2 cm longer) copied in under this
    bed's file name passed its own checksum; cradle plan then planned and checked with the
    other bed's physics (VALID, exit 0; the plan 30 mm off with a good cache). The header
    names the kind and key it was written for, the checksum covers them: such a file is
    rebuilt, and the functions are this bed's."""
    other = dataclasses.replace(bed, arm1=bed.arm1 + 0.02, arm2=bed.arm2 + 0.02)
    BedModel(bed)
    BedModel(other)
    mine = cache / f"functions-bed-model-{function_cache.cache_key('bed-model', bed)}.bin"
    theirs = cache / f"functions-bed-model-{function_cache.cache_key('bed-model', other)}.bin"
    good = mine.read_bytes()
    mine.write_bytes(theirs.read_bytes())
    assert function_cache._read(mine, *kind_and_key(mine)) is None
    assert function_cache._read(theirs, *kind_and_key(theirs)) is not None
    function_cache._MEMORY.clear()
    model = BedModel(bed)                       # rebuilt from this bed, the file written again
    assert mine.read_bytes() == good
    built = _built(monkeypatch, lambda: BedModel(bed))
    _same_values(built.jac_q_p, model.jac_q_p, np.random.default_rng(0))


@pytest.mark.parametrize("damage", ["flip", "truncate", "empty", "garbage header"])
def test_a_damaged_cache_file_is_rebuilt_not_used(cache, monkeypatch, bed, damage):
    BedModel(bed)
    path = next(cache.glob("functions-bed-model-*.bin"))
    good = path.read_bytes()
    raw = bytearray(good)
    if damage == "flip":
        raw[len(raw) // 2] ^= 0x10
    elif damage == "truncate":
        raw = raw[: len(raw) - 1000]
    elif damage == "empty":
        raw = bytearray()
    else:
        raw[:1] = b"["
    path.write_bytes(bytes(raw))
    assert function_cache._read(path, *kind_and_key(path)) is None
    function_cache._MEMORY.clear()
    model = BedModel(bed)                       # rebuilt, and the file written again
    assert path.read_bytes() == good
    built = _built(monkeypatch, lambda: BedModel(bed))
    _same_values(built.jac_q_p, model.jac_q_p, np.random.default_rng(0))


def test_an_unwritable_cache_is_no_error(tmp_path, monkeypatch, bed):
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("a file where the cache directory would be")
    monkeypatch.setenv("CRADLE_CACHE_DIR", str(blocker / "cradle"))
    monkeypatch.setenv(function_cache.ENV, "1")
    monkeypatch.setattr(function_cache, "_MEMORY", {})
    model = BedModel(bed)
    assert float(model.solve_beta1(0.5, 1.2, np.array([0.18, 0.11, 75.0, 0.2, 0.0, 0.0]))) > 0


def test_the_cache_can_be_turned_off(tmp_path, monkeypatch, bed):
    monkeypatch.setenv("CRADLE_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv(function_cache.ENV, "0")
    BedModel(Bed())
    assert not (tmp_path / "cache").exists()


def test_the_executors_tick_and_observation_functions_are_cached_too(cache, monkeypatch, bed):
    from runtime.slip_observer import build_observation, cached_observation
    from runtime.tick_model import QP_ROWS, build_tick_function, cached_tick_function

    rng = np.random.default_rng(5)
    built_tick, rows = build_tick_function(bed)
    cached_tick_function(bed)
    function_cache._MEMORY.clear()
    read_tick, read_rows = cached_tick_function(bed)    # from the disk
    assert read_rows == rows == list(QP_ROWS)
    _same_values(built_tick, read_tick, rng)
    cached_observation(bed)
    function_cache._MEMORY.clear()
    _same_values(build_observation(bed), cached_observation(bed), rng)
    assert len(list(cache.glob("functions-tick-*.bin"))) == 1
    assert len(list(cache.glob("functions-observe-*.bin"))) == 1


def test_the_key_follows_the_building_modules_text(tmp_path, bed):
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("x = 1\n")
    b.write_text("x = 2\n")
    assert (function_cache.cache_key("tick", bed, (a,)) != function_cache.cache_key("tick", bed, (b,))
            != function_cache.cache_key("tick", bed))
