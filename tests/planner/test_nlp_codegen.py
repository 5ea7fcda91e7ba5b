"""The compiled NLP (planner.nlp_codegen): where the cache lives, what its key covers, that a
stale or corrupted library is never loaded, the fall-back to the interpreted NLP without a
C compiler, and (slow: one compile, ~20 s) the compiled and interpreted NLPs give the same
plan."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from planner import nlp_codegen as cg
from planner.nlp import DEFAULT_INTERVALS, RepositioningNLP
from planner.params import Bed, Limits, Patient
from planner.planning import Planner
from planner.tasks import Task


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv("CRADLE_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_cache_dir_precedence(tmp_path, monkeypatch):
    monkeypatch.delenv("CRADLE_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cg.cache_dir() == tmp_path / "xdg" / "cradle"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert cg.cache_dir() == Path.home() / ".cache" / "cradle"
    monkeypatch.setenv("CRADLE_CACHE_DIR", str(tmp_path / "mine"))
    assert cg.cache_dir() == tmp_path / "mine"


def test_cache_key_covers_bed_knots_and_formulation(monkeypatch):
    bed = Bed()
    key = cg.cache_key(bed, 100)
    assert key == cg.cache_key(Bed(), 100)
    assert key != cg.cache_key(bed, 60)
    assert key != cg.cache_key(dataclasses.replace(bed, arm1=0.61), 100)
    assert key != cg.cache_key(dataclasses.replace(bed, pivot2=(0.56, 0.25)), 100)
    monkeypatch.setattr(cg, "FORMULATION", cg.FORMULATION + "-next")
    assert key != cg.cache_key(bed, 100)


def test_codegen_default_follows_the_environment(monkeypatch):
    monkeypatch.setenv(cg.ENV_CODEGEN, "0")
    assert not cg.codegen_default()
    monkeypatch.setenv(cg.ENV_CODEGEN, "1")
    assert cg.codegen_default()
    monkeypatch.delenv(cg.ENV_CODEGEN)
    monkeypatch.setattr(cg, "compiler", lambda: None)
    assert not cg.codegen_default()


def test_no_compiler_falls_back_to_the_interpreted_nlp(cache, monkeypatch):
    monkeypatch.setattr(cg, "compiler", lambda: None)
    nlp = RepositioningNLP(Bed(), 10, compiled=True)
    assert not nlp.compiled and nlp.library is None
    assert nlp.codegen_status == "no C compiler found"
    assert not cache.exists() or not list(cache.glob("*.so"))


def test_a_library_that_fails_its_checksum_or_its_index_is_not_loaded(cache):
    cache.mkdir(parents=True)
    key = "k" * 24
    lib = cache / f"nlp-{key}-0123.so"
    lib.write_bytes(b"not a library")
    index = cache / f"nlp-{key}.json"
    index.write_text(json.dumps({"lib": lib.name, "sha256": "0" * 64}))
    assert cg._load(cache, key, {}, 0) is None  # checksum mismatch: never opened
    index.write_text("{corrupt")
    assert cg._load(cache, key, {}, 0) is None
    index.write_text(json.dumps({"lib": "../elsewhere.so", "sha256": "0" * 64}))
    assert cg._load(cache, key, {}, 0) is None


@pytest.mark.slow
def test_compiled_and_interpreted_nlps_give_the_same_plan(cache, planner, turn_plan, monkeypatch):
    if cg.compiler() is None:
        pytest.skip("no C compiler")
    # into this test's own cache, compiled without optimisation: the same arithmetic (IEEE,
    # no fast-math), half the compile time of make test's longest tests
    monkeypatch.setattr(cg, "CFLAGS", ("-O0", "-fPIC", "-shared"))
    task = Task("turn", "left", math.radians(30.0))
    patient, limits = Patient(), Limits()
    ref = planner                     # the session's interpreted planner (tests/conftest.py)
    assert not ref.nlp.compiled
    comp = Planner(compiled=True)
    assert comp.nlp.compiled and comp.nlp.codegen_status == "compiled", comp.nlp.codegen_status
    # the interpreted plan: the session's turn_plan (tests/conftest.py), which is
    # ref.plan(task, patient, limits) made once; each plan carries its NLP solution
    plan_ref = turn_plan
    plan_cmp = comp.plan(task, patient, limits)
    for key in ("task", "patient", "bed", "limits"):
        assert plan_cmp.doc[key] == plan_ref.doc[key], key
    sol_ref, sol_cmp = plan_ref.nlp, plan_cmp.nlp
    assert plan_ref.attempts == plan_cmp.attempts
    assert sol_ref.success and sol_cmp.success
    np.testing.assert_allclose(sol_cmp.raw["w"], sol_ref.raw["w"], rtol=0, atol=1e-9)
    assert plan_ref.summary["valid"] and plan_cmp.summary["valid"]
    assert abs(plan_ref.summary["duration_s"] - plan_cmp.summary["duration_s"]) <= 1e-9
    for name in ("p", "q"):
        np.testing.assert_allclose(plan_cmp.samples[name], plan_ref.samples[name], rtol=0,
                                   atol=1e-9)
    # the next process loads it from the cache; a corrupted library is not loaded
    again = RepositioningNLP(Bed(), DEFAULT_INTERVALS, compiled=True)
    assert again.compiled and again.codegen_status == "cache"
    key = cg.cache_key(Bed(), DEFAULT_INTERVALS)
    lib = Path(again.library or "")
    data = lib.read_bytes()
    lib.unlink()  # a new file: this process has the old one mapped
    lib.write_bytes(data[:-64] + b"\0" * 64)
    assert cg._load(cache, key, again._nlp_def, int(again._nlp_def["p"].numel())) is None


def test_build_folders_left_by_a_killed_compile_are_removed_and_a_running_one_kept(tmp_path):
    import os
    import time

    from planner.nlp_codegen import remove_stale_builds

    old, fresh = tmp_path / "build-old", tmp_path / "build-fresh"
    for d in (old, fresh):
        d.mkdir()
        (d / "nlp.c").write_text("/* generated */")
    other = tmp_path / "nlp-key.json"
    other.write_text("{}")
    past = time.time() - 3600
    os.utime(old, (past, past))
    os.utime(other, (past, past))
    assert remove_stale_builds(tmp_path, 660.0) == [old]
    assert not old.exists() and fresh.is_dir() and other.is_file()


def test_cached_only_uses_no_compiler_when_the_library_is_not_there(tmp_path, monkeypatch):
    """``compiled="cached"`` (the re-plan worker's NLP): a library missing from the cache
    is not compiled (a compile took longer than the bed's wait for a re-plan); the NLP is
    the interpreted one and says why."""
    from planner.nlp import RepositioningNLP
    from planner.params import Bed

    monkeypatch.setenv("CRADLE_CACHE_DIR", str(tmp_path))
    nlp = RepositioningNLP(Bed(), n_intervals=8, compiled="cached")
    assert nlp.compiled is False and nlp.library is None
    assert "not in the cache" in nlp.codegen_status
    # nothing compiled, no library written (the model's functions may be: planner.function_cache)
    assert [p for p in tmp_path.iterdir() if not p.name.startswith("functions-")] == []
