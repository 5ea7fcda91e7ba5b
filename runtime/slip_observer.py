"""The slip observer: how far the sheet has slid over the body, from the tracker and the
encoders, at each tracker record.

Slip moves sheet from one side of the body to the other and conserves its length
(:mod:`planner.model.forward`: ``l_side_1 + delta``, ``l_side_2 - delta``). The sheet state
the measured pose ``p`` and joints ``q`` imply, ``l(p, beta1, q)``
(:func:`planner.model.kinematics.sheet_lengths`, the inverse of the roller relation of the
inverse kinematics), therefore changes by ``(+delta, -delta)`` when the sheet slides. The
directions of the free segments are taken from the geometry alone — the exact tangents from
the rollers to the ellipse at the measured pose
(:func:`planner.model.kinematics.exact_segment_directions`) — not from the moment balance,
which a push or a centre of mass off would falsify; so are the tensions (the force balance
(2.1)–(2.4) holds whatever moment acts) and the tension ratio. Its antisymmetric part

    s = ((l_1 - l_1(0)) - (l_2 - l_2(0))) / 2                                   [m]

is the slip since the start. What else moves ``s`` is model mismatch: a patient larger or
smaller than entered or a centre of mass off (smooth in the tilt), and the sheet's stretch,
whose antisymmetric part is ``c (T1 L1 - T2 L2) / 2`` with the free lengths ``L_i``, the
tensions ``T_i`` of the measured state and an unknown compliance ``c``
(:mod:`planner.model.forward`). The observer identifies it as ``s_bias = c_1 phi + c_2
(T1 L1 - T2 L2) / 2`` (least squares, the compliance ``c_2`` within
``[0, SHEET_COMPLIANCE_MAX]``) while slip is physically impossible — while the tension ratio
is below what the lowest plausible friction :data:`MU_FLOOR` holds,
``|ln(T1/T2)| <= MU_FLOOR (pi - alpha)``, or below what a state held
:data:`PROVEN_LAG_RECORDS` ago without an alarm needed — and then runs a two-sided CUSUM
and a jump test on the residual ``r = s - s_bias``, a step test on ``s`` with the
present fit (a rise by :data:`STEP_THRESHOLD_M` within :data:`STEP_WINDOW_S`) and a slide
test (the residual's rise over :data:`SLIDE_WINDOW_S`, and over :data:`SLIDE_LONG_WINDOW_S`,
averaged, beyond what the measured noise explains); an alarm is slip. At the onset the capstan
condition holds with equality, so the friction is estimated as the largest
``|ln(T1/T2)| / (pi - alpha)`` held before the alarm (every held state is a lower bound on
mu).

Each tracker record is paired with the joints of its own time (it is measured 20-40 ms
before it is read: :mod:`runtime.joint_history`) and seen once (:meth:`SlipObserver.update`
with the record's time). Read twice by the 100 Hz loop, each 50 Hz record paired with two
different joints, the residual rose by up to 2.45 mm in 100 ms on the benchmark's 200 runs
without slip; seen once, 1.80 mm; paired by time as well, 1.77 mm (1.90 mm on 200 more).

What this cannot do: see slip before it starts. A sheet whose kinetic friction is below its
static friction jumps at the onset (on the virtual bed with ``mu_kinetic_factor`` 0.8, 19 to
27 mm within one tick): the observer sees it in the next tick, the executor stops, but the
jump has happened.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from planner.model import kinematics as kin
from planner.model import statics as st
from planner.params import Bed

MU_FLOOR = 0.1
"""The lowest friction coefficient a patient on a sheet plausibly has [-] (0.1 to 0.6)."""
MIN_SIGMA_M = 0.0005
"""Floor of the residual's noise estimate [m]."""
CUSUM_DRIFT_M = 0.007
"""CUSUM allowance ``k`` per record [m] (chosen when the observer ran each control tick), plus
three standard deviations: above what the mismatch model leaves unexplained on the virtual
bed's non-slipping runs (up to 7.3 mm late in a turn for a patient 10 % off in size, 20 %
off in mass and the centre of mass 1 cm off; 4 mm gave one false detection in 30 such runs,
7 mm none in 100)."""
CUSUM_THRESHOLD_M = 0.02
"""CUSUM alarm threshold ``h`` [m of accumulated excess]."""
JUMP_THRESHOLD_M = 0.009
"""A residual this large (plus three standard deviations) is slip at once [m]."""
STEP_THRESHOLD_M = 0.006
"""A rise of the raw slip by this much within :data:`STEP_WINDOW_S`, in the direction the
tension ratio slides the sheet and less what the regressors' change explains with the
present fit, is slip at once [m]: the onset of a sheet whose kinetic friction is below its
static one is a step (measured on the virtual bed: 11.6 to 28.1 mm at the 29 onsets of 36
runs at 35, 50 and 70 % of the planned friction), while a run without slip rises by at
most 2.5 mm before those onsets and 3.1 mm over 200 seeded runs without slip. Taken with
the present fit (not the residual's own change, which a fit that moves after a frozen
stretch changes by up to 6.5 mm in 30 ms), the test holds where the fit absorbs the slip:
below :data:`MU_FLOOR` the fit runs while the sheet slides (a 10 % smaller patient at 35 %
of the planned friction, seed 3 of the benchmark, was seen only by the pose check).

The step test is also run on the raw slip alone, without the fit (``raw_step``), at the
same :data:`STEP_THRESHOLD_M`. Found in session 20: below 35 % of the planned friction the
onset came early in the turn, the pose jumped with it, and the fit's regressors (phi among
them) jumped too, so that the fit explained 10.0 of the 16.6 mm raw jump away (30 %, the
default turn): the step test read 4.7 mm, the 15 mm pose check stopped the turn first, a
plain stop, 26.5-28.1 mm of slip and no onset in the log. Measured on the virtual bed (the
demo's noise, latency and push, 90/100/110 % size, 3 seeds): the raw step at the onset 8.2
to 10.7 mm at 15 %, 11.7-13.3 at 20 %, 12.9-15.9 at 25 %, 15.8-18.1 at 30 %, 17.7-20.0 at
35 %, 23.6-26.1 at 50 %; over the benchmark's 200 seeded runs without slip at most 3.09 mm,
and under a sharp push of 10 or 20 N m (a pulse or a shift of the centre of mass) that did
not make the sheet slide at most 4.8 mm."""
STEP_NOISE_SIGMAS = 5.0
"""The step tests' alarm level is at least this many standard deviations of the difference
of two records of the measurement noise, ``noise sqrt 2`` [-] (:attr:`SlipObserver.step_threshold`).
Found by a hostile test in session 23: with the tracker's noise four times the demo's
(2 mm), a fixed 6 mm level was 2.4-3.3 such deviations and the noise alone set off the
step test in 3 of 4 seeded runs without slip (estimated friction 0.035-0.094 against the
true 0.2, a relief move and a re-plan that left the patient 2 cm off the centre line); at
3 mm in 4 of 4. With the demo's noise (the raw slip's 0.43-0.49 mm) the level stays
:data:`STEP_THRESHOLD_M`."""
STEP_WINDOW_S = 0.03
"""Window of the step test [s] (two records of the 50 Hz tracker)."""
SLIDE_WINDOW_S = 0.1
"""Window of the slide test [s] (six records of the 50 Hz tracker)."""
SLIDE_MEAN_RECORDS = 3
"""The slide test compares the mean of the window's last this many residuals with the mean
of its first as many (the tracker's noise averaged) [-]."""
SLIDE_NOISE_SIGMAS = 4.0
"""Standard deviations of the slide test's statistic (the measured noise's, :attr:`SlipObserver.noise`)
added to :data:`SLIDE_THRESHOLD_M` [-]."""
SLIDE_THRESHOLD_M = 0.0008
"""A rise of the residual (with the present fit) by this much plus
:data:`SLIDE_NOISE_SIGMAS` standard deviations within :data:`SLIDE_WINDOW_S`, in the
direction the tension ratio slides the sheet, is slip [m] (:meth:`SlipObserver._slide`).
A sheet whose kinetic friction equals its static one does not jump at the onset: it slides
on as the rollers wind (on the virtual bed at ``mu_kinetic_factor`` 1, 0.4 to 1.2 mm a
control tick). Before this test the CUSUM, whose allowance covers the mismatch's drift over
a whole turn, saw that at half the planned friction only after 14-19 mm, and at 35 % never
(30 of 30 seeded runs: the pose check stopped them, at 57-63 mm). With it, measured on the
same runs' records: 7.8-9.0 mm (median per patient size; 10.1 at most) at half, 4.8-6.6
(10.5) at 35 %. On 400 seeded runs without slip (the benchmark's 200 and 200 more) the
statistic reached 1.9 mm, the alarm level with the demo's tracker noise 2.4 mm; with the
tracker's noise doubled, 3.9 mm against 4.0 (60 runs; one alarm with three standard
deviations)."""
SLIDE_LONG_WINDOW_S = 0.3
"""Window of the long slide test [s] (sixteen records of the 50 Hz tracker)."""
SLIDE_LONG_MEAN_RECORDS = 5
"""The long slide test compares the means of the window's last and first this many
residuals [-]."""
SLIDE_LONG_THRESHOLD_M = 0.002
"""A rise of the residual by this much plus :data:`SLIDE_NOISE_SIGMAS` standard deviations
of the difference of two means of :data:`SLIDE_LONG_MEAN_RECORDS` records of the noise
within :data:`SLIDE_LONG_WINDOW_S`, in the direction the tension ratio slides the sheet, is
slip too [m] (the long slide test, beside the short one of :data:`SLIDE_WINDOW_S`). Found
in session 24: the short test's level rises with the tracker's noise faster than a slide
of the default turn's rates rises in 100 ms, so that with the tracker's noise twice the
demo's (1 mm), a sheet whose kinetic friction equals its static one at 35 % of the planned
friction slid unseen until the pose check stopped the turn in 6 of 9 runs (90/100/110 %
size, 3 seeds; the stop naming "the patient slipping or pushed, or the tracker off the
chest?"), and in 9 of 9 at 1.5 and 2 mm. On the records of runs without slip the long
statistic exceeded its noise term by at most 0.53 mm on the default turn (100 of the
benchmark's seeded runs at the demo's noise, 40 at 1 mm, 40 at 1.5 mm) and by 1.05 mm on
a re-centring under the demo's push (1 mm gave a false alarm there): hence 2 mm. Measured
side by side on the virtual bed, the plain stop, max slip median/max over those 9 runs,
before -> with the long test: at 35 % 12.7/16.1 -> 10.7/12.7 mm with the demo's noise,
44.3/50.7 -> 13.9/17.2 at 1 mm, 48.4/54.6 -> 16.9/22.9 at 1.5 mm, 48.9/54.9 -> 20.3/29.6 at 2
mm, every run now seen by the observer first; at 50 % 24.2/25.6 the same with the demo's
noise and 29.1/35.1 -> 25.4/32.6 at 2 mm; the jumps of a sheet whose kinetic friction is
below its static one the same (seen by the step tests). No false alarm in the benchmark's
200 seeded runs without slip, in 40 each at 1, 1.5 and 2 mm of noise, nor in 96 runs of
other tasks (re-centrings both ways, a transfer, a recenter-turn, supine from 40 deg, turns
of 15 to 60 deg for the small, default and large patients, with and without the push)."""
SHEET_COMPLIANCE_MAX = 1.0 / 5000.0
"""The largest compliance ``1 / EA`` [1/N] the mismatch fit may give the sheet (its second
coefficient; at least 0): a sheet of 5 kN axial stiffness, whose most loaded segment on the
default turn stretches about 12 % (the virtual bed's default 20 kN: 3 %). Found in session
21: unbounded, the fit took 0.0018-0.0035 1/N (36-70 times the plant's), its stretch
regressor ``(T1 L1 - T2 L2) / 2`` growing with the winding as a slide does, and a sheet
whose kinetic friction equals its static one slid 30-40 mm unseen at 10-25 % of the planned
friction (below :data:`MU_FLOOR` the fit never stops), the pose check stopping it. Bounded:
those slides detected 80-120 ms after the onset, 13-18 mm of slip with the plain stop
(seed 0, 10-30 %), 10.0-12.4 mm with the stop towards margin (seeds 0-1, 10 and 20 %); on
the virtual bed sheets
of 5.5 to 8 kN (softer than the bound allows for, they run until the pose check stops them
at 15 mm) and 10 and 20 kN, with the tracker's noise as the demo's and doubled, raised no
alarm (36 runs), nor did the benchmark's 200 seeded runs without slip."""
MIN_NOISE_M = 0.0001
"""Floor of the measurement noise estimate [m]."""
NOISE_MEMORY_RECORDS = 200
"""Memory of the measurement noise's exponential mean [records]
(:meth:`SlipObserver._update_noise`)."""
MIN_FIT_SAMPLES = 20
"""Records of identification before the mismatch model is trusted."""
PROVEN_LAG_RECORDS = 20
"""A state held this many records ago without an alarm proves that mu is at least what it
needed; states that need no more are slip-free too and keep the identification going [-]."""
UNEXPLAINED_NEED_FACTOR = 1.5
"""An alarm whose state needs more than this many times the friction of every state held
before it (:attr:`SlipObserver.mu_low`), or whose tension ratio has the other sign than the
held state that needed the most, is not the friction's limit reached: the model's tensions
do not explain it (a push, a shifted weight) [-]
(:attr:`SlipObserver.onset_explained`). At a friction slip's onset the pose jumps as the
sheet slides and the state then needs *less* than before (measured on the virtual bed, the
demo's scenario, seed 0: 0.80 times at 35 % of the planned friction, 0.81 at 50 %); under
a sudden 20 N m shift of the centre of mass, 2.26 times, with the ratio's sign flipped (the
model put the load on side 1, the sheet's true tensions on side 2)."""


@dataclass
class SlipEstimate:
    """One record's estimate: ``slip_m`` (signed, the sheet moved to side 1 when positive,
    the mismatch removed) [m], ``rate_m_s`` [m/s], ``sigma_m`` (its standard deviation)
    [m], ``detected``, ``mu_low`` (the largest held ``|ln(T1/T2)| / (pi - alpha)``: a lower
    bound on mu, the estimate once slip is detected) [-]."""

    slip_m: float
    rate_m_s: float
    sigma_m: float
    detected: bool
    mu_low: float
    ratio: float
    """``|ln(T1/T2)| / (pi - alpha)`` of this state: the friction it needs to hold [-]."""


def build_observation(bed: Bed) -> ca.Function:
    """``observe(meas[3], q[4], pat[6]) -> (l[2], x[2], log_ratio, alpha, T[2])``: from the
    measured ``(x_c, y_c, phi)`` and the joints, the implied sheet state ``l`` [m], the
    mismatch regressors ``x = (phi, (T1 L1 - T2 L2) / 2)`` [rad, N m], ``ln(T1/T2)``, the
    sheet angle ``alpha`` [rad] and the tensions ``T = (T1, T2)`` [N] of the force balance
    (2.1)-(2.4) for the patient's mass, all with the geometric segment directions (module
    docstring; the tensions also weigh the patient, :func:`runtime.weight_check.
    measured_mass`)."""
    meas, q, pat = ca.SX.sym("meas", 3), ca.SX.sym("q", 4), ca.SX.sym("pat", 6)
    beta1, beta2 = kin.exact_segment_directions(meas[0], meas[1], meas[2], q[0], q[1], pat, bed)
    alpha = beta1 - beta2
    p = ca.vertcat(meas[0], meas[1], meas[2], alpha)
    lv = kin.sheet_lengths(p, beta1, q, pat, bed)
    L1, L2 = kin.side_geometry(p, beta1, pat, bed)["L"]
    T1, T2 = st.tensions(alpha, beta1, pat[2])
    x = ca.vertcat(meas[2], 0.5 * (T1 * L1 - T2 * L2))
    return ca.Function("observe", [meas, q, pat], [lv, x, st.log_tension_ratio(alpha, beta1),
                                                   alpha, ca.vertcat(T1, T2)])


def cached_observation(bed: Bed) -> ca.Function:
    """:func:`build_observation`, read from the cache of an earlier process when it is there
    (:func:`planner.function_cache.cached_functions`, keyed also by this file)."""
    from planner.function_cache import cached_functions

    return cached_functions("observe", bed, lambda: {"observe": build_observation(bed)},
                            sources=(__file__,), compiled=True)["observe"]


def onset_is_explained(need: float, sign: float, mu_low: float, mu_low_sign: float) -> bool:
    """Whether an alarm at a state needing ``need`` [-] with ``ln(T1/T2)`` of sign ``sign``
    is the friction's limit reached, after states held up to ``mu_low`` [-] (the one that
    needed the most with ratio sign ``mu_low_sign``; 0: none held): the state needs at most
    :data:`UNEXPLAINED_NEED_FACTOR` times ``mu_low`` and its ratio has the same sign. With
    nothing held yet there is nothing to compare: explained."""
    if not mu_low > 0.0 or mu_low_sign == 0.0:
        return True
    return need <= UNEXPLAINED_NEED_FACTOR * mu_low and sign == mu_low_sign


def friction_for_the_model(mu_observed: float, model_need_held: float) -> float:
    """The friction the bed answers a slip with [-]: the observer's estimate ``mu_observed``
    (from the geometry's tensions, :func:`build_observation`), or where lower the largest
    friction the model's own tensions (the moment balance of the entered patient, the
    quantity the tick QP's no-slip rows, the margin and the re-plan bound) needed at the
    states held before the onset, ``model_need_held`` (0: none measured).

    At the onset the true capstan condition holds with equality (2.44), so each estimate is
    the true friction as its own tensions see it. Planned with the observer's value, the
    re-planned motion keeps the *model's* need below ``mu_observed / FoS``; where the model
    needs less than the truth (the patient heavier and larger than entered, the centre of
    mass 2 cm off: on the virtual bed the model needed 0.106 at the onset where the
    geometry read 0.177 and the truth was 0.18) that left no margin at all: the re-planned
    turn reached the friction's limit again, the sheet jumped 45 mm at the second onset and
    the pose check stopped it, 91 mm in all. Planned with the model's own need, the factor of
    safety holds in the model's terms as it does in the truth's, as far as the mismatch
    scales the tensions."""
    if not model_need_held > 0.0 or not math.isfinite(model_need_held):
        return mu_observed
    return min(mu_observed, model_need_held)


class SlipObserver:
    """Slip estimate at each tracker record for one patient (``patient_vector``) on one bed."""

    def __init__(self, bed: Bed, patient_vector: np.ndarray, mu_floor: float = MU_FLOOR,
                 observation: ca.Function | None = None):
        self.observe = observation if observation is not None else cached_observation(bed)
        self.pv = np.asarray(patient_vector, float)
        self.mu_floor = mu_floor
        self.l0: np.ndarray | None = None
        self._A = np.zeros((2, 2))
        self._b = np.zeros(2)
        self._syy = 0.0
        self._n = 0
        self.c = np.zeros(2)
        self.sigma = MIN_SIGMA_M
        self.g_pos = self.g_neg = 0.0
        self.detected_at: float | None = None
        self.mu_low = 0.0
        self.mu_at_onset: float | None = None
        self._mu_low_sign = 0.0           # the sign of ln(T1/T2) of the state that set mu_low
        self._onset_sign = 0.0
        self.onset_need: float | None = None
        """``|ln(T1/T2)| / (pi - alpha)`` of the state of the alarm [-] (None before one)."""
        self.onset_explained: bool | None = None
        """Whether the alarm's state is the friction's limit reached as the model sees it
        (:data:`UNEXPLAINED_NEED_FACTOR`); None before an alarm. A slip the model does not
        explain is answered by the plain controlled stop, not by the model's direction."""
        self._last: tuple[float, float] | None = None
        self._history: list[tuple[float, float, np.ndarray]] = []   # (t, s, x) in the window
        self.step = 0.0
        self.raw_step = 0.0
        self.slide = 0.0
        self.slide_long = 0.0
        self._sample_t: float | None = None
        self._last_estimate: SlipEstimate | None = None
        self.noise = MIN_SIGMA_M
        """The measurement noise of the raw slip [m] (:meth:`_update_noise`)."""
        self._raw: list[float] = []
        self._noise_n = 0
        self._noise_var = 0.0
        self._recent: list[float] = []
        self.proven = 0.0
        self.rate = 0.0

    def unexplained_text(self) -> str:
        """Why the alarm is not the friction's limit reached (:attr:`onset_explained`
        False), in words: how many times the friction held before its state needs, and
        whether the model puts the load on the other side; empty otherwise."""
        if self.onset_explained is not False or self.onset_need is None:
            return ""
        parts = [f"its state needs {self.onset_need / self.mu_at_onset:.1f} times the "
                 f"friction held before it"] if self.mu_at_onset else []
        if self._onset_sign != self._mu_low_sign:
            parts.append("with the load on the other side")
        return ", ".join(parts)

    def _regularised(self) -> np.ndarray:
        return self._A + 1e-9 * np.diag(np.maximum(np.diag(self._A), 1e-300))

    def _solve(self, rhs: np.ndarray) -> np.ndarray:
        """``regularised(A)^-1 rhs`` for the 2x2 normal matrix, by Cramer's rule (every tick:
        ``numpy.linalg.solve`` costs tens of microseconds for two unknowns)."""
        A = self._regularised()
        (a, b), (c, d) = A.tolist()
        det = a * d - b * c
        if not (det != 0.0 and math.isfinite(det)):   # no samples yet: 1e-309 squared is 0
            return np.linalg.solve(A, rhs)
        r0, r1 = float(rhs[0]), float(rhs[1])
        return np.array([(d * r0 - b * r1) / det, (a * r1 - c * r0) / det])

    def _fit(self) -> np.ndarray:
        """The mismatch model's coefficients ``c`` (least squares on the records seen), the
        sheet's compliance ``c_2`` held within ``[0, SHEET_COMPLIANCE_MAX]``: where the
        unconstrained fit leaves that range, ``c_2`` at the bound and ``c_1`` fitted alone."""
        c = self._solve(self._b)
        hi = SHEET_COMPLIANCE_MAX
        if 0.0 <= c[1] <= hi:
            return c
        c1 = min(max(float(c[1]), 0.0), hi)
        A = self._regularised()
        return np.array([(float(self._b[0]) - float(A[0, 1]) * c1) / float(A[0, 0]), c1])

    def _slide(self, direction: float, window_s: float = SLIDE_WINDOW_S,
               m: int = SLIDE_MEAN_RECORDS) -> float:
        """The slide test's statistic [m]: over the records of the last ``window_s``
        (:data:`SLIDE_WINDOW_S`; at least the last ``2 m`` records where a slower or
        jittering tracker has fewer within it), the mean of the last ``m``
        (:data:`SLIDE_MEAN_RECORDS`) residuals with the present fit, ``s - c x``, less the
        mean of the first ``m``, in ``direction`` (+1: the sheet slides to side 1); 0 until
        ``2 m`` records have been seen."""
        h = self._history
        if len(h) < 2 * m:
            return 0.0
        t = h[-1][0]
        first = len(h) - 2 * m
        while first > 0 and t - h[first - 1][0] <= window_s + 1e-9:
            first -= 1
        c0, c1 = float(self.c[0]), float(self.c[1])
        late = sum(sv - c0 * xv[0] - c1 * xv[1] for _, sv, xv in h[-m:])
        early = sum(sv - c0 * xv[0] - c1 * xv[1] for _, sv, xv in h[first:first + m])
        return direction * (late - early) / m

    @property
    def step_threshold(self) -> float:
        """The step tests' alarm level [m]: :data:`STEP_THRESHOLD_M`, or
        :data:`STEP_NOISE_SIGMAS` standard deviations of the difference of two noisy
        records, ``noise sqrt 2`` (:attr:`noise`), where that is more (a noisier tracker)."""
        return max(STEP_THRESHOLD_M, STEP_NOISE_SIGMAS * math.sqrt(2.0) * self.noise)

    @property
    def slide_threshold(self) -> float:
        """The slide test's alarm level [m]: :data:`SLIDE_THRESHOLD_M` plus
        :data:`SLIDE_NOISE_SIGMAS` standard deviations of the difference of two means of
        :data:`SLIDE_MEAN_RECORDS` samples of the measurement noise,
        ``noise sqrt(2 / m)`` (:attr:`noise`: a noisier tracker raises it)."""
        return self._slide_level(SLIDE_THRESHOLD_M, SLIDE_MEAN_RECORDS)

    @property
    def slide_long_threshold(self) -> float:
        """The long slide test's alarm level [m]: :data:`SLIDE_LONG_THRESHOLD_M` plus
        :data:`SLIDE_NOISE_SIGMAS` standard deviations of the difference of two means of
        :data:`SLIDE_LONG_MEAN_RECORDS` samples of the measurement noise."""
        return self._slide_level(SLIDE_LONG_THRESHOLD_M, SLIDE_LONG_MEAN_RECORDS)

    def _slide_level(self, base: float, m: int) -> float:
        """A slide test's alarm level [m]: ``base`` plus :data:`SLIDE_NOISE_SIGMAS` standard
        deviations of the difference of two means of ``m`` records of the measured noise,
        ``noise sqrt(2 / m)`` (:attr:`noise`)."""
        return base + SLIDE_NOISE_SIGMAS * self.noise * math.sqrt(2.0 / m)

    def _update_noise(self, s: float) -> None:
        """The measurement noise of the raw slip, :attr:`noise` [m], from its second
        differences ``d = s_k - 2 s_(k-1) + s_(k-2)`` (``var(d) = 6 var(s)`` for white
        noise; a drift or a slide at a steady rate cancels in ``d``): an exponential mean of
        ``d^2 / 6`` over about :data:`NOISE_MEMORY_RECORDS` records (a plain mean for the
        first), not below :data:`MIN_NOISE_M`; a non-finite ``s`` is left out."""
        if not math.isfinite(s):      # a record the geometry cannot place: not noise
            return
        h = self._raw
        h.append(s)
        if len(h) > 3:
            h.pop(0)
        if len(h) == 3:
            d = h[2] - 2.0 * h[1] + h[0]
            self._noise_n += 1
            w = max(1.0 / self._noise_n, 1.0 / NOISE_MEMORY_RECORDS)
            self._noise_var += w * (d * d / 6.0 - self._noise_var)
            self.noise = max(MIN_NOISE_M, math.sqrt(self._noise_var))

    def update(self, t: float, meas: np.ndarray, q: np.ndarray,
               sample_t: float | None = None) -> SlipEstimate:
        """The estimate at time ``t`` [s] from the measured ``(x_c, y_c, phi)`` [m, m, rad]
        of the body's centre and the joints ``q`` [rad] at the time of that measurement
        (:class:`runtime.joint_history.JointHistory`). ``sample_t``: the tracker record's
        own time [s]; a record already seen (a tick between two records) changes nothing and
        returns the last estimate, so each test sees every record once."""
        if sample_t is not None and self._last_estimate is not None and \
                sample_t == self._sample_t:
            return self._last_estimate
        self._sample_t = sample_t
        estimate = self._update(t, meas, q)
        self._last_estimate = estimate
        return estimate

    def _update(self, t: float, meas: np.ndarray, q: np.ndarray) -> SlipEstimate:
        lv_dm, x_dm, lr_dm, alpha_dm, _ = self.observe(meas[:3], q, self.pv)
        lv = np.asarray(lv_dm).ravel()
        x = np.asarray(x_dm).ravel()
        log_ratio, alpha = float(lr_dm), float(alpha_dm)
        if self.l0 is None:
            self.l0 = lv
        d = lv - self.l0
        s = 0.5 * float(d[0] - d[1])
        p = np.array([meas[0], meas[1], meas[2], alpha])
        held_ratio = float(st.friction_needed(float(p[3]), log_ratio))
        if self.detected_at is None and held_ratio <= max(self.mu_floor, self.proven):
            self._A += np.outer(x, x)
            self._b += x * s
            self._syy += s * s
            self._n += 1
            self.c = self._fit()
            if self._n >= MIN_FIT_SAMPLES:   # residual variance from the running sums
                var = (self._syy - 2 * self.c @ self._b + self.c @ self._A @ self.c) / self._n
                self.sigma = max(MIN_SIGMA_M, math.sqrt(max(var, 0.0)))
        if self.detected_at is None:
            self._update_noise(s)
        r = s - float(self.c @ x)
        if self._last is not None and t > self._last[0]:
            self.rate = 0.8 * self.rate + 0.2 * (r - self._last[1]) / (t - self._last[0])
        self._last = (t, r)
        # the step test: the rise of the raw slip in the direction the tension ratio would
        # slide the sheet, less what the regressors' change explains with the present fit
        # (so that a fit that moves does not look like a step)
        self._history.append((t, s, x))
        # the longest window: SLIDE_LONG_WINDOW_S, or the last 2 SLIDE_LONG_MEAN_RECORDS
        # records where a slower or jittering tracker has fewer within it (the slide tests
        # then still run)
        while len(self._history) > 2 * SLIDE_LONG_MEAN_RECORDS and \
                t - self._history[0][0] > SLIDE_LONG_WINDOW_S + 1e-9:
            self._history.pop(0)
        direction = 1.0 if log_ratio >= 0.0 else -1.0
        window = []
        for t_old, s_old, x_old in reversed(self._history):
            if t - t_old > STEP_WINDOW_S + 1e-9:
                break
            window.append((s_old, x_old))
        self.step = max(direction * ((s - s_old) - float(self.c @ (x - x_old)))
                        for s_old, x_old in window)
        # and without the fit (RAW_STEP): a slip's jump of the pose moves the regressors
        # too, and the fit then explained up to 60 % of the jump away
        self.raw_step = max(direction * (s - s_old) for s_old, _ in window)
        self.slide = self._slide(direction)
        self.slide_long = self._slide(direction, SLIDE_LONG_WINDOW_S,
                                      SLIDE_LONG_MEAN_RECORDS)
        extrap = 0.0
        if self._n >= MIN_FIT_SAMPLES:    # the fit's uncertainty at x: sigma sqrt(x^T A^-1 x)
            extrap = self.sigma * math.sqrt(max(float(x @ self._solve(x)),
                                                0.0))
        sigma = math.hypot(self.sigma, extrap)
        if self.detected_at is None:
            fitted = self._n >= MIN_FIT_SAMPLES
            k = CUSUM_DRIFT_M + 3 * sigma
            self.g_pos = max(0.0, self.g_pos + r - k) if fitted else 0.0
            self.g_neg = max(0.0, self.g_neg - r - k) if fitted else 0.0
            jump = fitted and (abs(r) > JUMP_THRESHOLD_M + 3 * sigma
                               or self.step > self.step_threshold
                               or self.raw_step > self.step_threshold
                               or self.slide > self.slide_threshold
                               or self.slide_long > self.slide_long_threshold)
            if max(self.g_pos, self.g_neg) > CUSUM_THRESHOLD_M or jump:
                self.detected_at = t
                self.mu_at_onset = self.mu_low
                self.onset_need, self._onset_sign = held_ratio, direction
                self.onset_explained = onset_is_explained(held_ratio, direction, self.mu_low,
                                                          self._mu_low_sign)
            else:
                if held_ratio > self.mu_low:
                    self.mu_low, self._mu_low_sign = held_ratio, direction
                self._recent.append(held_ratio)
                if len(self._recent) > PROVEN_LAG_RECORDS:
                    self.proven = max(self.proven, self._recent.pop(0))
        return SlipEstimate(r, self.rate, sigma,
                            self.detected_at is not None,
                            self.mu_low if self.mu_at_onset is None else self.mu_at_onset,
                            held_ratio)
