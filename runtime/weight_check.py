"""Where the patient's weight lies, from the sheet's tensions at rest, and what that leaves of
the plan's factor of safety on the friction: a check made before anything moves.

At rest the moment balance (2.5) of the body on the sheet fixes the tension ratio: a centre
of mass off the chest's centre sideways loads one side of the sheet more than the other.
Two measures of ``ln(T1/T2)`` are at hand at the start: the one the tracker's pose and the
arm angles imply through the geometry alone (the exact tangents from the rollers to the
ellipse, the force balance (2.1)-(2.4): :func:`runtime.slip_observer.build_observation`),
which holds whatever moment acts, and the model's, from the moment balance with the
entered patient (:func:`runtime.tick_model.build_tick_function`, the tick QP's own). Their
difference is the moment the model does not know. It is read as an offset ``dx'`` of the
centre of mass along the body's x' axis (the component the tensions at rest see; one
unknown, found by the secant method on the model's ratio, the y' offset as entered), and
the plan's samples are then evaluated with that patient: the friction each needs,
``|ln(T1/T2)| / (pi - alpha)`` (2.44) with ``beta1`` from the moment balance of the
patient so corrected (:meth:`planner.model.functions.BedModel.solve_beta1`), and the
factor of safety the entered friction keeps over the largest, ``mu / max need``. Below
:data:`planner.params.MIN_EXECUTION_FOS` the executor refuses the plan before anything
moves (:class:`WeightOffThePlan`, exit 4).

Found in session 22 on the virtual bed (the default 30-degree left turn, the demo's noise):
of 40 patients with the centre of mass up to 2 cm off in each direction, sizes 90-110 %,
masses 80-120 %, 8 slipped with the plan's FoS 1.5, 37-58 mm at the first onset (the centre
of mass 1.5-2 cm off towards the side that carries the turn). Measured at rest, ``ln(T1/T2)``
is -0.057 per centimetre of offset (-0.063 for a patient 10 % smaller, -0.052 larger; within
0.0013 of a straight line over 140 patients) and the offset comes out within 1-2 mm of the
truth for a patient of the entered size (within 15 % of it for one 10 % off). The factor of
safety so predicted was 0.94-1.08 for 7 of the 8 that slipped and 1.14 at least for the 132
that did not but one (1.02: its centre of mass 1.8 cm off along y', which the tensions at
rest do not see and which helped it)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from planner.errors import CradleError
from planner.model import statics as st
from planner.params import MIN_EXECUTION_FOS, Patient

from .supervisor import PlanRefused

MAX_TILT_RAD = math.radians(5.0)
"""The check is made only from a start this close to level [rad]. Tilted, the tensions at
rest see the centre of mass's offset along the horizontal, a mix of its x' and y'
components, and one measurement does not tell them apart: from the 60-degree turned start
of a return to supine, the offset read as x' alone refused a patient (10 % smaller, the
centre of mass (1, -1) cm off) whose true factor of safety was 2.1 (measured on the
virtual bed in session 22; 3 of the 4 refused of 8 such patients were within 1.05 of
slipping or slid). From a level start the y' offset makes no moment."""
IMPLAUSIBLE_OFFSET_M = 0.05
"""A centre of mass measured further than this from where the plan puts it [m] is taken for
a measurement gone wrong (a tracker mounted elsewhere than configured, an arm's encoder off),
not for a body to plan for: the refusal says to check those instead."""
SECANT_STEP_M = 0.01
"""The secant method's second point [m of centre-of-mass offset] (the first: none)."""
SECANT_ITERATIONS = 6
"""Secant steps at most; the model's ratio is nearly linear in the offset (3-4 suffice)."""
SECANT_TOLERANCE = 1e-9
"""Stop when the model's ``ln(T1/T2)`` is this close to the measured one [-]."""


class WeightOffThePlan(PlanRefused):
    """The patient's weight lies where the plan keeps less than
    :data:`planner.params.MIN_EXECUTION_FOS` of the friction: ``offset_m`` [m] along the
    body's x' (at rest: towards the bed's right, world x) from the entered centre of mass,
    ``fos`` [-] the factor of safety the plan
    then keeps, ``com_offset_cm`` the centre of mass to enter (body frame, cm)."""

    def __init__(self, offset_m: float, fos: float, com_offset_cm: tuple[float, float]):
        self.offset_m, self.fos, self.com_offset_cm = offset_m, fos, com_offset_cm
        super().__init__(
            f"the patient's weight lies {100 * abs(offset_m):.1f} cm towards the bed's "
            f"{'right' if offset_m > 0 else 'left'} (seen from the foot) of where the plan "
            f"puts it, measured from the sheet's tensions at rest: with it the plan keeps a "
            f"factor of safety of "
            f"{fos:.2f} on the friction, below the {MIN_EXECUTION_FOS:g} a plan that moves a "
            f"patient needs")
        if abs(offset_m) > IMPLAUSIBLE_OFFSET_M:
            self.hint = ("an offset this large is not a body's: check the tracker's mount and "
                         "the arms' encoders, then measure again")
        else:
            self.hint = (f"centre the patient's weight on the sheet, or enter com_offset_cm = "
                         f"[{com_offset_cm[0]:.1f}, {com_offset_cm[1]:.1f}] in the patient's "
                         f"profile and plan again")

    def details(self) -> dict:
        return {"weight_offset_cm": 100 * self.offset_m, "predicted_fos": self.fos,
                "com_offset_cm": list(self.com_offset_cm)}


MASS_RATIO_LIMIT = 1.5
"""The measured weight may differ from the entered by this factor either way [-] before the
plan is refused (:class:`MassOffThePlan`). The measurement holds the motors' torque
constants (+-10 %, both may err alike) and the drives' friction at rest (about 2.5 % of the
load at the default turn's start); measured on the virtual bed, the default turn's start,
the demo's noise, three seeds a mass: 0.771-0.821 of the entered weight for a patient 20 %
lighter, 0.965-1.027 for one as entered, 1.256-1.335 for one 30 % heavier (one reading
each, 1.5-1.8 % of noise). So a patient within 35 % of the entered weight is never refused;
one of half or twice it (another patient's profile, pounds entered as kilograms) always."""


class MassOffThePlan(PlanRefused):
    """The sheet's tensions at rest, measured by the roller motors, weigh the patient at
    ``measured_kg`` [kg], more than :data:`MASS_RATIO_LIMIT` times from the plan's
    ``entered_kg`` [kg] either way: not the patient the plan was made for, or a weight
    entered wrongly (the body's size, which the tensions also depend on, may be wrong
    with it)."""

    def __init__(self, measured_kg: float, entered_kg: float):
        self.measured_kg, self.entered_kg = measured_kg, entered_kg
        super().__init__(
            f"the sheet's tensions at rest weigh the patient at about {measured_kg:.0f} kg "
            f"(the roller motors' torques, +-10 %), but the plan is for {entered_kg:.0f} kg")
        self.hint = ("check that the configured patient is the one on the bed and their "
                     "weight (kilograms, not pounds), and that the sheet carries them (clear "
                     "of the mattress), then plan again")

    def details(self) -> dict:
        return {"measured_kg": self.measured_kg, "entered_kg": self.entered_kg}


def measured_mass(bed, meas: np.ndarray, q: np.ndarray, patient: Patient,
                  tau: np.ndarray | None) -> float | None:
    """The patient's mass [kg] the roller torques ``tau`` [N m] at rest say: the entered
    ``patient.mass`` times ``(T1 + T2)_measured / (T1 + T2)_geometry`` (the measured
    tensions, :func:`runtime.torque_ratio.torque_log_ratio`, the drives' nominal friction
    removed; the geometry's, the force balance (2.1)-(2.4) with the sheet's directions from
    the measured pose ``meas`` and the arm angles of ``q`` alone, for the entered mass:
    :func:`runtime.slip_observer.build_observation`'s ``T``; the tensions scale with the
    mass, their directions do not). None without torques or where a load is not clearly
    positive."""
    from .slip_observer import cached_observation
    from .torque_ratio import torque_log_ratio

    ratio = torque_log_ratio(tau, None, bed)
    if ratio is None:
        return None
    expected = np.asarray(cached_observation(bed)(np.asarray(meas, float)[:3],
                                                  np.asarray(q, float),
                                                  patient.vector())[4], float).ravel()
    total = float(expected.sum())
    if not (math.isfinite(total) and total > 0):
        return None
    return patient.mass * float(sum(ratio.tensions)) / total


def check_mass(bed, meas, q, patient: Patient, tau) -> float | None:
    """:func:`measured_mass`, refused (:class:`MassOffThePlan`) when it lies more than
    :data:`MASS_RATIO_LIMIT` times from ``patient.mass`` either way; the mass [kg], or None
    when the bed does not measure the torques."""
    m = measured_mass(bed, meas, q, patient, tau)
    if m is not None and not (1.0 / MASS_RATIO_LIMIT <= m / patient.mass <= MASS_RATIO_LIMIT):
        raise MassOffThePlan(m, patient.mass)
    return m


@dataclasses.dataclass(frozen=True)
class WeightCheck:
    """What the check found: ``offset_m`` [m] (None: not measured, ``why`` says why) and
    ``fos`` [-], the factor of safety the plan keeps with the patient so corrected."""

    offset_m: float | None
    fos: float | None
    why: str = ""


def lateral_weight_offset(model_log_ratio, measured_log_ratio: float) -> float | None:
    """The offset ``dx`` [m] of the centre of mass along the body's x' at which the model's
    ``ln(T1/T2)`` at the rest state, ``model_log_ratio(dx)``, equals ``measured_log_ratio``
    (the geometry's): the secant method from 0 and :data:`SECANT_STEP_M`. None where it
    does not converge or a value is not finite."""
    if not math.isfinite(measured_log_ratio):
        return None
    x0, x1 = 0.0, SECANT_STEP_M
    f0 = model_log_ratio(x0) - measured_log_ratio
    f1 = model_log_ratio(x1) - measured_log_ratio
    for _ in range(SECANT_ITERATIONS):
        if not (math.isfinite(f0) and math.isfinite(f1)) or f1 == f0:
            return None
        x0, f0, x1 = x1, f1, x1 - f1 * (x1 - x0) / (f1 - f0)
        f1 = model_log_ratio(x1) - measured_log_ratio
        if abs(f1) <= SECANT_TOLERANCE:
            return x1
    return None


def plan_factor_of_safety(model, samples_p: np.ndarray, patient: Patient) -> float:
    """The factor of safety ``mu / max_k need_k`` [-] the plan's poses ``samples_p`` (rows
    ``(x_c, y_c, phi, alpha)``) keep for ``patient``: ``need = |ln(T1/T2)| / (pi -
    alpha)`` (2.44), ``beta1`` from the patient's moment balance at each pose."""
    P = np.asarray(samples_p, float)
    stat = model.statics(P[:, 2], P[:, 3], patient)     # beta1 from the moment balance
    need = float(np.max(st.friction_needed(P[:, 3], stat.log_ratio)))
    return math.inf if need <= 0.0 else patient.mu / need


def check_weight(model, samples_p: np.ndarray, patient: Patient, model_log_ratio,
                 measured_log_ratio: float, phi: float) -> WeightCheck:
    """From a start at the inclination ``phi`` [rad] within :data:`MAX_TILT_RAD` of level,
    measure the weight's offset (:func:`lateral_weight_offset`) and the factor of safety
    the plan keeps with it (:func:`plan_factor_of_safety`); raise
    :class:`WeightOffThePlan` when that is below :data:`planner.params.MIN_EXECUTION_FOS`.
    From a tilted start nothing is measured (the result says why)."""
    if not abs(phi) <= MAX_TILT_RAD:
        return WeightCheck(None, None, f"the start is turned {math.degrees(abs(phi)):.0f} deg "
                                       f"(measured only from a level start)")
    dx = lateral_weight_offset(model_log_ratio, measured_log_ratio)
    if dx is None:
        return WeightCheck(None, None, "the tensions at rest could not be matched by the model")
    ox, oy = patient.com_offset
    corrected = dataclasses.replace(patient, com_offset=(ox + dx, oy))
    try:
        fos = plan_factor_of_safety(model, samples_p, corrected)
    except CradleError as exc:    # the model cannot place the body with it: not measured
        return WeightCheck(dx, None, f"the plan could not be evaluated with it ({exc})")
    if fos < MIN_EXECUTION_FOS:
        raise WeightOffThePlan(dx, fos, (100 * (ox + dx), 100 * oy))
    return WeightCheck(dx, fos)


def check_at_rest(model, tick, observe, samples_p: np.ndarray, patient: Patient, limits,
                  sheet: np.ndarray, lim: np.ndarray, meas: np.ndarray, q: np.ndarray,
                  beta_guess: float) -> WeightCheck:
    """:func:`check_weight` at the measured rest state: ``meas`` the body's centre and
    inclination ``(x_c, y_c, phi)`` [m, m, rad], ``q`` the joints [rad]; the geometry's
    ``ln(T1/T2)`` from ``observe`` (:func:`runtime.slip_observer.build_observation`), the
    model's from ``tick`` (:func:`runtime.tick_model.build_tick_function`, its beta1 Newton
    started at ``beta_guess`` [rad]) for the patient with its centre of mass moved along
    x'; ``sheet``, ``lim`` the plan's sheet state and limit vector, as the tick takes them.
    The executor's check before its first tick and ``cradle execute --dry-run``'s."""
    meas = np.asarray(meas, float)[:3]
    q = np.asarray(q, float)
    pv = patient.vector()
    measured = float(observe(meas, q, pv)[2])
    mu_eff = patient.mu / limits.factor_of_safety

    def model_log_ratio(dx: float) -> float:
        v = pv.copy()
        v[4] += dx
        return float(tick(meas, q, beta_guess, v, mu_eff, sheet, lim)[5])

    return check_weight(model, samples_p, patient, model_log_ratio, measured, float(meas[2]))
