"""The model's functions compiled to C (planner.function_codegen): the interpreted values,
a damaged, foreign or stale library never used, no compiler or codegen off: interpreted."""

from __future__ import annotations

import json
import math
import os

import casadi as ca
import numpy as np
import pytest

from planner import function_cache, function_codegen
from planner.checker import check_document
from planner.constraints import StageConstraints
from planner.model.forward import ForwardModel
from planner.model.functions import BedModel

pytestmark = pytest.mark.skipif(not function_codegen.enabled(),
                                reason="no C compiler on this machine")

PATIENT = np.array([0.18, 0.11, 75.0, 0.2, 0.0, 0.0])


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CRADLE_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv(function_cache.ENV, "1")
    monkeypatch.delenv(function_codegen.ENV, raising=False)
    monkeypatch.setattr(function_cache, "_MEMORY", {})
    monkeypatch.setattr(function_codegen, "STATUS", {})
    return tmp_path / "cache"


def _interpreted(monkeypatch, make):
    with monkeypatch.context() as m:
        m.setenv(function_codegen.ENV, "0")
        m.setattr(function_cache, "_MEMORY", {})
        return make()


def _replace(path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".new")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _is_compiled(fn: ca.Function) -> bool:
    return fn.is_a("External")


def test_the_compiled_bed_model_gives_the_interpreted_values(cache, monkeypatch, bed):
    interp = _interpreted(monkeypatch, lambda: BedModel(bed))
    model = BedModel(bed)
    assert function_codegen.STATUS["bed-model"] == "compiled"
    assert _is_compiled(model.beta1_fn) and not _is_compiled(interp.beta1_fn)
    assert len(list(cache.glob("functions-bed-model-*.so"))) == 1
    rng = np.random.default_rng(11)
    phi = rng.uniform(-1.2, 1.2, 300)
    alpha = rng.uniform(0.6, 2.4, 300)
    np.testing.assert_array_equal(model.solve_beta1(phi, alpha, PATIENT),
                                  interp.solve_beta1(phi, alpha, PATIENT))
    s_c, s_i = model.statics(phi, alpha, PATIENT), interp.statics(phi, alpha, PATIENT)
    np.testing.assert_array_equal(s_c.margin, s_i.margin)
    p = np.array([0.01, 0.19, math.radians(20.0), 1.3])
    np.testing.assert_array_equal(model.inverse_kinematics(p, np.zeros(2), PATIENT),
                                  interp.inverse_kinematics(p, np.zeros(2), PATIENT))
    # a second process reads the library instead of compiling
    function_cache._MEMORY.clear()
    function_codegen.STATUS.clear()
    again = BedModel(bed)
    assert function_codegen.STATUS["bed-model"] == "cache" and _is_compiled(again.beta1_fn)


def test_a_plans_check_is_the_same_with_compiled_and_interpreted_functions(
        cache, monkeypatch, planner, plan_doc):
    """The replay of the default turn through the forward model and the stage rows."""
    def parts():
        model = BedModel(planner.bed)
        return model, ForwardModel(model), StageConstraints(planner.bed)

    compiled = parts()
    interp = _interpreted(monkeypatch, parts)
    assert all(_is_compiled(f) for f in (compiled[0].beta1_fn, compiled[1]._stick,
                                         compiled[2].numeric))
    assert not any(_is_compiled(f) for f in (interp[0].beta1_fn, interp[1]._stick,
                                             interp[2].numeric))
    rep_c = check_document(plan_doc, *compiled)
    rep_i = check_document(plan_doc, *interp)
    assert rep_c.valid and rep_i.valid
    np.testing.assert_allclose(rep_c.p_replayed, rep_i.p_replayed, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rep_c.margin_fos_per_sample, rep_i.margin_fos_per_sample,
                               rtol=0, atol=1e-12)
    assert rep_c.max_slip_m == pytest.approx(rep_i.max_slip_m, abs=1e-12)


@pytest.mark.parametrize("damage", ["flip", "truncate", "index elsewhere", "index garbage"])
def test_a_damaged_library_is_compiled_again_not_used(cache, monkeypatch, bed, damage):
    ForwardModel(BedModel(bed))
    index = next(cache.glob("functions-forward-*.so.json"))
    lib = cache / json.loads(index.read_text())["lib"]
    # the damaged library is a new file (this process has the good one loaded: writing into
    # a loaded library's pages would crash it, as it would any program)
    if damage == "flip":
        raw = bytearray(lib.read_bytes())
        raw[len(raw) // 2] ^= 0x10
        _replace(lib, bytes(raw))
    elif damage == "truncate":
        _replace(lib, lib.read_bytes()[:1000])
    elif damage == "index elsewhere":
        index.write_text(json.dumps({"lib": "../elsewhere.so", "sha256": "0" * 64}))
    else:
        index.write_text("{not json")
    function_cache._MEMORY.clear()
    function_codegen.STATUS.clear()
    fwd = ForwardModel(BedModel(bed))
    assert function_codegen.STATUS["forward"] == "compiled"      # not "cache"
    assert _is_compiled(fwd._stick)
    interp = _interpreted(monkeypatch, lambda: ForwardModel(BedModel(bed)))
    q = interp.model.inverse_kinematics(np.array([0.0, 0.19, 0.3, 1.3]), np.zeros(2), PATIENT)
    r_c = fwd.solve(q, np.zeros(2), PATIENT, np.array([0.0, 0.19, 0.3, 1.3]))
    r_i = interp.solve(q, np.zeros(2), PATIENT, np.array([0.0, 0.19, 0.3, 1.3]))
    np.testing.assert_array_equal(r_c.p, r_i.p)


def test_a_library_that_disagrees_is_not_used(cache, monkeypatch, bed):
    """A library of other functions under this key (a key collision, an edit the key missed):
    the test points catch it."""
    StageConstraints(bed)
    index = next(cache.glob("functions-stage-*.so.json"))
    stem = index.name[: -len(".so.json")]
    model = BedModel(bed)     # compiled: a real library, of other functions
    other_index = next(cache.glob("functions-bed-model-*.so.json"))
    index.write_text(other_index.read_text())
    functions = function_cache.cached_functions(
        "stage", bed, lambda: pytest.fail("read from the .bin"), compiled=False)
    assert function_codegen._load(cache, stem, functions) is None
    assert model is not None


def test_without_a_compiler_the_interpreted_functions_are_used(cache, monkeypatch, tmp_path, bed):
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))         # neither gcc nor cc
    assert not function_codegen.enabled()
    model = BedModel(bed)
    assert not _is_compiled(model.beta1_fn)
    assert function_codegen.STATUS["bed-model"].startswith("interpreted")
    assert not list(cache.glob("*.so"))
    assert float(model.solve_beta1(0.5, 1.2, PATIENT)) > math.pi / 2


def test_codegen_can_be_turned_off(cache, monkeypatch, bed):
    monkeypatch.setenv(function_codegen.ENV, "0")
    stage = StageConstraints(bed)
    assert not _is_compiled(stage.numeric) and not _is_compiled(stage.fn)
    assert not list(cache.glob("*.so"))


def test_the_stage_rows_stay_symbolic_for_the_nlp_and_compiled_for_numbers(cache, bed):
    stage = StageConstraints(bed)
    assert stage.fn.is_a("SXFunction") and _is_compiled(stage.numeric)
    p = ca.SX.sym("p", 4)
    z = ca.DM.zeros(4)
    out = stage.fn(p, z, z, 1.8, PATIENT, 0.13, np.zeros(2), np.ones(stage.fn.size1_in(7)))
    assert ca.jacobian(out[0], p).shape == (stage.size, 4)      # differentiable


def test_turning_codegen_off_in_a_process_that_compiled_gives_the_interpreted(cache,
                                                                             monkeypatch, bed):
    assert _is_compiled(BedModel(bed).beta1_fn)
    monkeypatch.setenv(function_codegen.ENV, "0")
    assert not _is_compiled(BedModel(bed).beta1_fn)
    monkeypatch.delenv(function_codegen.ENV)
    assert _is_compiled(BedModel(bed).beta1_fn)


def test_a_cache_folder_others_may_write_is_not_trusted(cache, monkeypatch, bed):
    """A library in the cache is code the process runs: one another user could have put
    there (with its checksum) is not loaded, and nothing is compiled into that folder."""
    interp = _interpreted(monkeypatch, lambda: BedModel(bed))
    assert _is_compiled(BedModel(bed).beta1_fn)
    cache.chmod(0o777)
    function_cache._MEMORY.clear()
    function_codegen.STATUS.clear()
    model = BedModel(bed)
    assert not _is_compiled(model.beta1_fn)
    assert "writable by others" in function_codegen.STATUS["bed-model"]
    np.testing.assert_array_equal(model.solve_beta1(0.4, 1.3, PATIENT),
                                  interp.solve_beta1(0.4, 1.3, PATIENT))
    # the folder private again, the library itself writable by others: not loaded either
    cache.chmod(0o700)
    lib = next(cache.glob("functions-bed-model-*.so"))
    lib.chmod(0o777)
    function_cache._MEMORY.clear()
    stem = lib.name.rsplit("-", 1)[0]
    reference = function_cache.cached_functions("bed-model", bed, lambda: pytest.fail("built"))
    assert function_codegen._load(cache, stem, reference) is None
    lib.chmod(0o755)
    assert function_codegen._load(cache, stem, reference) is not None


def test_the_nlp_library_is_not_compiled_into_a_folder_others_may_write(cache, bed):
    from planner import nlp_codegen

    cache.mkdir(parents=True)
    cache.chmod(0o777)
    lib, why = nlp_codegen.compiled_library(bed, 100, {}, 0)
    assert lib is None and "writable by others" in why
    assert not list(cache.iterdir())
    assert not nlp_codegen.private(cache) and nlp_codegen.private(cache.parent)
    assert not nlp_codegen.private(cache / "missing")


def test_a_serialized_function_file_others_may_write_is_not_read(cache, monkeypatch, bed):
    BedModel(bed)
    path = next(cache.glob("functions-bed-model-*.bin"))
    kind, key = path.stem[len("functions-"):].rsplit("-", 1)
    path.chmod(0o666)
    assert function_cache._read(path, kind, key) is None
    path.chmod(0o644)
    assert function_cache._read(path, kind, key) is not None


def test_the_command_line_says_when_it_compiles_the_model(cache, monkeypatch, turn_plan_file):
    """A first ``cradle`` run on a fresh cache compiles the model's functions (a few
    seconds): each kind is said on stderr, and a second run compiles nothing."""
    import subprocess
    import sys

    argv = [sys.executable, "-m", "planner.cli", "check", str(turn_plan_file)]
    first = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr
    said = [ln for ln in first.stderr.splitlines() if "compiling the model's" in ln]
    assert {ln.split("model's ")[1].split(" functions")[0] for ln in said} == {
        "bed-model", "forward", "stage"}
    again = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and "compiling the model's" not in again.stderr
    assert again.stdout == first.stdout                  # the same report
    assert len(list(cache.glob("functions-*.so"))) == 3


def test_a_compiler_that_fails_leaves_the_interpreted_functions(cache, monkeypatch, bed):
    monkeypatch.setenv("CC", "false")          # found on the path, compiles nothing
    interp = _interpreted(monkeypatch, lambda: BedModel(bed))
    model = BedModel(bed)
    assert not _is_compiled(model.beta1_fn)
    assert function_codegen.STATUS["bed-model"].startswith("interpreted (compile failed")
    assert not list(cache.glob("*.so")) and not list(cache.glob("build-*"))
    np.testing.assert_array_equal(model.solve_beta1(0.4, 1.3, PATIENT),
                                  interp.solve_beta1(0.4, 1.3, PATIENT))
    # tried once a process: the next model does not run the failing compiler again
    calls = []
    real = function_codegen._compile
    monkeypatch.setattr(function_codegen, "_compile", lambda *a: calls.append(a) or real(*a))
    assert not _is_compiled(BedModel(bed).beta1_fn) and calls == []


def test_ctrl_c_during_the_first_runs_compile_ends_the_command(cache, tmp_path, turn_plan_file):
    """A Ctrl-C at the terminal reaches the compiler too (the whole foreground group): the
    killed compiler is the user's interrupt, not a failed compile after which the command
    goes on interpreted (measured before: exit 0, the plan checked to its end). Here the
    compiler is gcc behind a 3 s pause, so that the signal comes while it runs."""
    import signal
    import subprocess
    import sys
    import time

    cc = tmp_path / "slow-cc"
    cc.write_text('#!/bin/sh\nsleep 3\nexec gcc "$@"\n')
    cc.chmod(0o755)
    env = dict(os.environ, CC=str(cc))
    proc = subprocess.Popen([sys.executable, "-m", "planner.cli", "check", str(turn_plan_file)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    assert proc.stderr is not None
    seen = []
    for line in proc.stderr:              # until the first compile has started
        seen.append(line)
        if "compiling the model's" in line:
            break
    time.sleep(0.5)
    os.killpg(proc.pid, signal.SIGINT)    # as the terminal does: the compiler too
    rest, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, "".join(seen) + err
    assert "interrupted" in err and not rest.strip()
    assert not list(cache.glob("*.so")) and not list(cache.glob("build-*"))


def _interrupted_inside_casadi(*args, **kwargs):
    """What a Ctrl-C does inside a CasADi evaluation: the signal reaches Python's handler,
    CasADi catches the KeyboardInterrupt and raises its own RuntimeError instead."""
    import signal

    try:
        signal.raise_signal(signal.SIGINT)
    except KeyboardInterrupt:
        raise RuntimeError("KeyboardInterruptException") from None
    raise AssertionError("SIGINT did not reach Python's handler")


@pytest.mark.parametrize("where", ["codegen", "nlp", "cache"])
def test_a_ctrl_c_while_a_cached_library_is_checked_is_not_taken_for_a_bad_library(
        cache, monkeypatch, bed, where):
    """Measured before: a SIGINT during the check of the cached compiled functions was caught
    as a failed check (``except Exception``), the library compiled again and the plan saved,
    exit 0. Each check of a cache (compiled functions, the NLP's library, the serialized
    functions) now lets the Ctrl-C end the command."""
    from planner import nlp_codegen

    model = BedModel(bed)
    if where == "codegen":
        monkeypatch.setattr(function_codegen, "_test_point", _interrupted_inside_casadi)
        ref = {"moment": model.moment}
        with pytest.raises(KeyboardInterrupt):
            function_codegen.agrees(ref, ref)
    elif where == "nlp":
        monkeypatch.setattr(nlp_codegen.ca, "external", _interrupted_inside_casadi)
        x, p = ca.MX.sym("x", 2), ca.MX.sym("p", 1)
        with pytest.raises(KeyboardInterrupt):
            nlp_codegen.agrees("nlp.so", {"x": x, "p": p, "f": ca.sumsqr(x), "g": x * p}, 1)
    else:
        cache.mkdir(mode=0o700, parents=True, exist_ok=True)
        function_cache._write(cache / "f.bin", {"moment": model.moment}, "k", "0")
        assert function_cache._read(cache / "f.bin", "k", "0") is not None
        monkeypatch.setattr(function_cache.ca.Function, "deserialize",
                            staticmethod(_interrupted_inside_casadi))
        with pytest.raises(KeyboardInterrupt):
            function_cache._read(cache / "f.bin", "k", "0")
