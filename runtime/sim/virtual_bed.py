"""The virtual bed: the planner's forward model as the plant, behind the executor's
:class:`~runtime.interface.BedDevice` interface.

Each :meth:`VirtualBed.wait_until` advances the motors in 1 ms steps and then solves the
quasi-static body for the new joints (:class:`planner.model.forward.ForwardModel`, with slip
when the true friction is exceeded), with the true patient and the scenario's disturbances
(an external moment acts as a shift of the centre of mass by ``M / (m g)``). The tracker
samples the true pose at its own rate with latency and noise; the encoders are quantised.
The roller motors measure their torques (:class:`~runtime.sim.motors.RollerTorqueSensor`):
the true roller torques ``T_i r_i`` of the planner's model
(:func:`planner.model.trajectory.motor_torques` at the true pose) with a gain error, the
drives' friction and noise; :meth:`VirtualBed.read_encoders` returns them.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from planner.constraints import JointBox
from planner.errors import SolverError
from planner.model import kinematics as kin
from planner.model import statics as st
from planner.model.forward import ForwardModel
from planner.model.functions import BedModel
from planner.model.packed import PackedFunction
from planner.model.trajectory import motor_torques
from planner.params import Bed, Limits, Patient

from ..interface import EncoderSample, TrackerSample, first_fault_reason
from .motors import RollerTorqueSensor, ServoMotors
from .scenario import Scenario
from .tracker import SimTracker

MOTOR_STEP_S = 0.001
"""Integration step of the motors [s]."""
MOTOR_LIMIT_FACTOR = 1.25
"""The motors' own speed and acceleration limits, relative to the planning limits."""


TORQUE_SEED = 0x7042
"""Mixed with the scenario's seed for the torque sensor's own generator (so that adding it
changed no other random sequence of a seeded run)."""
_ROLLER_TORQUE_FUNCTIONS: dict[tuple, ca.Function] = {}


def roller_torque_function(bed: Bed) -> ca.Function:
    """``roller_torques(p[4], beta1, sheet[2], pat[6]) -> (tau[2], log_ratio)``: the roller
    rows of :func:`planner.model.trajectory.motor_torques` (``T_i r_i`` [N m]) and
    ``ln(T1/T2)`` at pose ``p`` with the equilibrium ``beta1`` (cached per bed)."""
    key = tuple(bed.vector())
    f = _ROLLER_TORQUE_FUNCTIONS.get(key)
    if f is None:
        p, b1 = ca.SX.sym("p", 4), ca.SX.sym("beta1")
        sheet, pat = ca.SX.sym("sheet", 2), ca.SX.sym("pat", 6)
        _, geo = kin.joint_angles(p, b1, sheet, pat, bed)
        tau, _ = motor_torques(p, b1, geo, pat, bed)
        f = ca.Function("roller_torques", [p, b1, sheet, pat],
                        [tau[2:4], st.log_tension_ratio(p[3], b1)])
        _ROLLER_TORQUE_FUNCTIONS[key] = f
    return f


class VirtualBed:
    """The plant. ``p_true`` is the true pose; ``slip_total`` the accumulated slip [m]."""

    def __init__(self, model: BedModel, planned_patient: Patient, limits: Limits,
                 scenario: Scenario, p_start, forward: ForwardModel | None = None):
        self.model = model
        self.forward = forward or ForwardModel(model)
        self.scenario = scenario
        self.patient = scenario.true_patient(planned_patient)
        self.limits = limits
        self.rng = np.random.default_rng(scenario.seed)
        self.t = 0.0
        self.p_true = np.asarray(p_start, float).copy()
        self.sheet = model.reference_sheet(self.p_true, self.patient, limits)
        model.inverse_kinematics(self.p_true, self.sheet, self.patient, limits)  # reachable?
        self.beta1 = float(model.solve_beta1(self.p_true[2], self.p_true[3], self.patient))
        # the joints that hang the body at the start on the stretched sheet
        q0 = self.forward.joints(self.p_true, self.beta1, self.sheet, self.patient,
                                 scenario.sheet_compliance)
        self.slipping = False
        box = JointBox(limits)
        self.motors = ServoMotors(q0, MOTOR_LIMIT_FACTOR * box.vmax, MOTOR_LIMIT_FACTOR * box.amax,
                                  scenario.motor_lag_s, scenario.encoder_counts)
        mount = scenario.tracker_mount or (0.0, planned_patient.b)
        self.tracker = SimTracker(scenario.tracker_rate_hz, scenario.tracker_latency_s,
                                  scenario.tracker_noise_pos_m, scenario.tracker_noise_phi,
                                  mount, self.rng, scenario.tracker_freeze_at_s)
        self.tracker_mount = mount
        # the same Function through one packed buffer (no DM conversions: 0.3 ms a tick)
        self._roller_torques = PackedFunction(roller_torque_function(model.bed))
        self.torque_sensor = RollerTorqueSensor(
            np.random.default_rng([scenario.seed, TORQUE_SEED]), scenario.torque_gain_error,
            scenario.torque_noise_nm, scenario.drive_friction_nm, scenario.drive_viscous_nms)
        self.roller_torque_true = np.zeros(2)
        """The true roller load torques ``T_i r_i`` [N m] at the present pose."""
        self.log_ratio_true = 0.0
        """The true ``ln(T1/T2)`` at the present pose [-]."""
        self.slip_total = 0.0
        self.max_step_slip = 0.0
        self.encoders_alive = True
        self.margin_true = 0.0
        self._update_torques()
        self.plant_time_s = 0.0
        """Wall time spent inside :meth:`wait_until` (motors, body, tracker) [s]: the
        plant's share of a virtual run, which the executor reports apart from its own."""
        self.faults: list[dict] = []
        """The simulation's own failures (as a serial bed's port faults): the body's
        equilibrium not found at a step (:meth:`_settle_or_fault`); the executor stops on
        the first."""
        self.tracker.update(0.0, self.p_true)

    # --------------------------------------------------------------- BedDevice
    def now(self) -> float:
        return self.t

    def wait_until(self, t: float) -> None:
        t0 = time.perf_counter()
        self.stall_if_due(t)      # (a stall within this step holds the joint for all of it)
        n = 0
        while self.t + MOTOR_STEP_S <= t + 1e-12:
            self.t += MOTOR_STEP_S
            n += 1
        self.motors.advance(MOTOR_STEP_S, n)   # n steps of MOTOR_STEP_S
        self._settle_or_fault(self.t)
        self.tracker.update(self.t, self.p_true)
        self.plant_time_s += time.perf_counter() - t0

    def stall_if_due(self, t: float) -> None:
        """The scenario's stalled motor (:attr:`Scenario.motor_stall_at_s`) at scenario time
        ``t`` [s]: from then on its joint's speed limit is 0 (it decelerates within its
        acceleration limit and stays)."""
        stall = self.scenario.motor_stall_at_s
        if stall is not None and t + 1e-12 >= stall:
            self.motors.vmax[self.scenario.motor_stall_joint - 1] = 0.0

    def fast_forward(self, t: float) -> None:
        """Jump the clock to ``t`` with the motors holding still (a dwell between motions):
        the body settles for the disturbances in force at ``t``; the tracker resumes there."""
        self.motors.hold()
        self.motors.v[:] = 0.0
        self.t = max(self.t, t)
        self._settle_or_fault(self.t)
        self.tracker.next_t = max(self.tracker.next_t, self.t)
        self.tracker.pending.clear()
        self.tracker.latest = None      # nothing measured during the jump is delivered
        self.tracker.update(self.t, self.p_true)

    def read_tracker(self) -> TrackerSample | None:
        return self.tracker.latest

    @property
    def tracker_records_lost(self) -> int:
        """Records the tracker's lossy line lost (:meth:`SimTracker.set_line_loss`)."""
        return self.tracker.records_lost

    def read_encoders(self) -> EncoderSample | None:
        if not self.encoders_alive:
            return None
        return EncoderSample(self.t, self.motors.encoders(), self.measured_roller_torques())

    def measured_roller_torques(self) -> np.ndarray:
        """One reading of the roller motors' torques [N m] (winding sense): the true ones
        through :attr:`torque_sensor` at the rollers' present speeds."""
        return self.torque_sensor.measure(self.roller_torque_true, self.motors.v[2:4])

    def command(self, q, qdot_ff) -> None:
        self.motors.command(q, qdot_ff)

    def hold(self) -> None:
        self.motors.hold()

    def close(self) -> None:
        self.motors.hold()

    # --------------------------------------------------------------- physics
    def settle(self, t: float, q: np.ndarray | None = None) -> None:
        """Settle the quasi-static body at scenario time ``t`` [s] for the joints ``q``
        (``(theta1, theta2, gamma1, gamma2)`` [rad]; default: the motors' present joints),
        with the scenario's disturbances in force at ``t``, starting from the present pose.

        Updates the true pose :attr:`p_true`, ``beta1``, the sheet, :attr:`slip_total` and
        ``max_step_slip`` (by ``|slip|`` [m] of this step) and ``margin_true``, and sets the
        clock :attr:`t` to ``t``; the motors and the simulated tracker are not touched. If
        the forward model raises, nothing changes and the exception propagates.
        """
        q = self.motors.q if q is None else q
        pv = self.patient.vector()
        pv[4:6] = self.scenario.offset_at(t, self.p_true[2], self.patient.mass)
        res = self.forward.solve(q, self.sheet, pv, self.p_true, self.beta1,
                                 self.scenario.sheet_compliance, self.scenario.mu_kinetic_factor,
                                 self.slipping)
        self.slipping = res.slipped
        self.t = t
        self.p_true, self.beta1, self.sheet = res.p, res.beta1, res.sheet
        self.slip_total += abs(res.slip)
        self.max_step_slip = max(self.max_step_slip, abs(res.slip))
        self.margin_true = res.margin
        self._update_torques()

    def _settle_or_fault(self, t: float) -> None:
        """:meth:`settle` during a run: where the forward model finds no equilibrium (a
        scenario's push beyond what the quasi-static model covers: measured, a 60 N m
        moment pulse on the default turn), the body stays where it was last solved, the
        clock moves on, and the failure is a fault of this device (:attr:`faults`,
        :attr:`fault_reason`): the executor makes a controlled stop and the run reports it,
        exit 5. Before, the error ended ``cradle execute`` mid-run with exit 1, an
        undocumented code, and advice about the start that did not apply."""
        try:
            self.settle(t)
        except SolverError as exc:
            self.t = t
            if not self.faults:
                self.faults.append({"device": "virtual bed", "t": float(t), "message": (
                    f"the simulated body found no equilibrium at t = {t:.2f} s ({exc.message}); "
                    "the scenario goes beyond what the model covers")})

    @property
    def fault_reason(self) -> str | None:
        """The first fault, as a halt reason (None if none)."""
        return first_fault_reason(self.faults)

    def _update_torques(self) -> None:
        tau, lr = self._roller_torques(self.p_true, self.beta1, self.sheet, self.patient.vector())
        self.roller_torque_true = np.array(tau, float)
        self.log_ratio_true = float(lr)
