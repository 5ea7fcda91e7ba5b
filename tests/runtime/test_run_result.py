"""What a run leaves (runtime/run_result.py): the slip it reports."""

from __future__ import annotations

import pytest

from runtime.run_result import max_slip_mm, slip_text


def test_the_slip_is_reported_only_where_it_is_known():
    """The virtual bed's records carry the true slip [m]; a real bed's carry none, and its
    run reports the slip as not measured, not as 0 (found by a hostile test: a serial run
    whose patient slid 30 mm by the emulator's account reported "slip 0.000 mm")."""
    assert max_slip_mm([{"slip_total": 0.0}, {"slip_total": 0.0305}]) == pytest.approx(30.5)
    assert max_slip_mm([{"slip_total": 0.0}]) == 0.0
    assert max_slip_mm([{"t": 0.01}, {"t": 0.02}]) is None
    assert max_slip_mm([]) is None
    assert slip_text(None) == "slip not measured (the real bed)"
    assert slip_text(1.5) == "slip 1.500 mm"
