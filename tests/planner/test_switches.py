"""The environment's on/off switches (planner.switches): read in one place."""

from __future__ import annotations

import pytest

from planner.switches import OFF, ON, SWITCHES, switch


@pytest.mark.parametrize("value, expected", [("1", True), (" Yes ", True), ("ON", True),
                                             ("0", False), ("false", False), ("Off ", False),
                                             ("", None), ("maybe", None), ("2", None)])
def test_a_switch_is_on_off_or_the_default(value, expected):
    assert switch("CRADLE_NLP_CODEGEN", {"CRADLE_NLP_CODEGEN": value}) is expected
    assert switch("CRADLE_NLP_CODEGEN", {}) is None


def test_every_switch_is_read_by_its_module(monkeypatch):
    """Each module's own test of its switch follows planner.switches (one list of values)."""
    from planner import function_cache, function_codegen, nlp_codegen

    assert set(SWITCHES) == {nlp_codegen.ENV_CODEGEN, function_cache.ENV, function_codegen.ENV}
    for value in OFF:
        monkeypatch.setenv(function_cache.ENV, value)
        monkeypatch.setenv(function_codegen.ENV, value)
        monkeypatch.setenv(nlp_codegen.ENV_CODEGEN, value)
        assert not function_cache.enabled() and not function_codegen.enabled()
        assert not nlp_codegen.codegen_default()
    for value in ON:
        monkeypatch.setenv(function_cache.ENV, value)
        monkeypatch.setenv(nlp_codegen.ENV_CODEGEN, value)
        assert function_cache.enabled() and nlp_codegen.codegen_default()
