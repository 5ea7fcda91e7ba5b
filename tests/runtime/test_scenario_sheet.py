"""The scenario's sheet (kinetic friction, stretch) and the virtual bed that uses it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from planner.errors import ParameterError
from runtime.sim.scenario import Scenario
from runtime.sim.virtual_bed import VirtualBed


def test_defaults_do_not_flatter_the_observer():
    s = Scenario()
    assert s.mu_kinetic_factor == 0.8 and s.sheet_stiffness_n == 20000.0
    assert s.sheet_compliance == pytest.approx(5e-5)
    assert dataclasses.replace(s, sheet_stiffness_n=math.inf).sheet_compliance == 0.0


def test_the_sheet_section_of_a_scenario_file(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("[sheet]\nmu_kinetic_factor = 0.7\nstiffness_n = 15000.0\n")
    s = Scenario.from_toml(f)
    assert s.mu_kinetic_factor == 0.7 and s.sheet_stiffness_n == 15000.0
    f.write_text("[sheet]\nstiffness = 1.0\n")
    with pytest.raises(ParameterError, match="scenario.sheet.stiffness"):
        Scenario.from_toml(f)


@pytest.mark.parametrize("kw", [dict(mu_kinetic_factor=0.0), dict(mu_kinetic_factor=1.5),
                                dict(sheet_stiffness_n=0.0), dict(sheet_stiffness_n=-5.0),
                                dict(sheet_stiffness_n=float("nan"))])
def test_bad_sheet_values_are_refused(kw):
    with pytest.raises(ParameterError):
        Scenario(**kw)


def test_the_virtual_bed_starts_where_the_plan_starts_on_a_stretched_sheet(plan_doc, sim_model,
                                                                            sim_forward):
    from planner.planfile import plan_objects

    patient, _, limits = plan_objects(plan_doc)
    p0 = plan_doc["samples"]["p"][0]
    bed = VirtualBed(sim_model, patient, limits, Scenario(), p0, sim_forward)
    stiff = VirtualBed(sim_model, patient, limits, Scenario(sheet_stiffness_n=math.inf), p0,
                       sim_forward)
    bed.wait_until(0.05)
    assert np.allclose(bed.p_true, p0, atol=1e-9)
    # the rollers are wound further to take up the stretch (gamma1 +, gamma2 -)
    dq = bed.motors.q - stiff.motors.q
    assert np.allclose(dq[:2], 0.0) and dq[2] > 0.1 and dq[3] < -0.1
