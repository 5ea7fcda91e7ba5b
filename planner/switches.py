"""The environment's on/off switches (``CRADLE_NLP_CODEGEN``, ``CRADLE_FUNCTION_CACHE``,
``CRADLE_FUNCTION_CODEGEN``): what they accept, read in one place."""

from __future__ import annotations

import os

OFF = ("0", "no", "false", "off")
ON = ("1", "yes", "true", "on")
"""What a switch accepts (any case, surrounding spaces ignored); unset or empty: the default."""
SWITCHES = ("CRADLE_NLP_CODEGEN", "CRADLE_FUNCTION_CACHE", "CRADLE_FUNCTION_CODEGEN")
"""The switches (:mod:`planner.nlp_codegen`, :mod:`planner.function_cache`,
:mod:`planner.function_codegen`)."""


def switch(name: str, env=None) -> bool | None:
    """The switch ``name`` of ``env`` (default ``os.environ``): True (one of :data:`ON`),
    False (:data:`OFF`) or None (unset, empty, or anything else: the default, which
    :func:`planner.commandline.warn_unknown_switches` warns about)."""
    value = (os.environ if env is None else env).get(name, "").strip().lower()
    return True if value in ON else False if value in OFF else None
