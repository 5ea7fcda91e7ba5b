"""The sheet left on each roller over a plan, judged from where the rollers really are.

A plan's rollers are relative to its start (the executor starts bumpless), and its
``sheet_on_roller_i`` rows (:mod:`planner.constraints`) count the sheet from ``gamma = 0``,
where the bed's :attr:`planner.params.Bed.sheet_wrap` (four turns) is wound on each roller:
its own start (or, made ``--from-plan``, the start of the plan it follows). After a
plan that does not come back (a transfer, a re-centring, a turn stopped half-way) the next
plan assumes four turns again while a roller holds less: a level transfer of 0.15 m towards
the right unwinds roller 1 by about half a turn (4.23 -> 3.74 turns by the model), a
re-centring from 0.2 m roller 2 by 0.8 turn, and no later plan's own check sees it. On the
serial bed ``cradle home`` records the encoders' angles at ``gamma = 0``
(:func:`runtime.commissioning.read_homing`), so the true roller angle at the start is
known, and with it the sheet on each roller at every sample of the plan:

    w_1(t) = w_1,plan(t) + (gamma_1,now - gamma_1,plan(0))
    w_2(t) = w_2,plan(t) - (gamma_2,now - gamma_2,plan(0))

with ``w_plan`` the plan's own sheet on the rollers, :func:`planner.model.kinematics.
sheet_on_rollers` (``W + theta1 + gamma1 - beta1 + pi/2`` and ``W - theta2 - gamma2 + beta2
+ pi/2`` [rad], the model's one expression), ``gamma_now = q_encoders - offset`` the
rollers from home [rad]. A plan whose ``min_t w_i(t)`` is below
:data:`planner.constraints.MIN_SHEET_ON_ROLLER` (one turn) is refused before anything moves
(:class:`SheetRunsOut`, exit 4): at the sheet's end the roller would pull on its fixing.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from planner.constraints import MIN_SHEET_ON_ROLLER
from planner.model import kinematics as kin

from .supervisor import PlanRefused
from .torque_ratio import WINDING_SIGN

NOT_HOMED_NOTE = ("the rollers were never homed (cradle home, with the sheet wound four turns "
                  "on each): how much sheet they hold is not known, and the plan's limit on it "
                  "assumes four turns on each at its start")
"""Said by a run on the serial bed without ``cradle home``'s record (its ``--json`` summary
has ``sheet_on_rollers_turns`` null)."""
TURN = 2.0 * math.pi


NOT_HOMED_OPTION = "--rollers-not-homed"
"""The option of ``cradle execute`` and ``cradle schedule`` that moves the serial bed
although its rollers were never homed (:func:`require_homed`)."""


class RollersNotHomed(PlanRefused):
    """The serial bed's rollers were never homed (no ``cradle home`` record), so how much
    sheet each holds is not known and the plan's limit on it, one turn
    (:data:`planner.constraints.MIN_SHEET_ON_ROLLER`), cannot be judged: refused before
    anything moves (exit 4) unless :data:`NOT_HOMED_OPTION` is given."""

    def __init__(self, command: str):
        self.command = command
        super().__init__(f"the rollers were never homed (no cradle home record): how much "
                         f"sheet they hold is not known, so whether the {command} would "
                         f"unwind a roller to its end cannot be judged")
        self.hint = (f"wind the sheet four turns on each roller and run cradle home (docs/"
                     f"hardware.md, section 4); {NOT_HOMED_OPTION} moves the bed without it")


def require_homed(roller_home, allowed: bool, command: str) -> None:
    """Refuse a motion of the serial bed whose rollers were never homed (``roller_home``
    None, :func:`runtime.commissioning.roller_home`): :class:`RollersNotHomed`, unless
    ``allowed`` (:data:`NOT_HOMED_OPTION` given; the run then says
    :data:`NOT_HOMED_NOTE`). Before (session 26), such a run only said so and moved: a
    transfer planned after another, both assuming four turns at their start, could take a
    roller below its last turn with no check seeing it."""
    if roller_home is None and not allowed:
        raise RollersNotHomed(command)


class SheetRunsOut(PlanRefused):
    """The plan would leave less than one turn of sheet on a roller, judged from the
    rollers' angles from home. Carries ``roller`` (1 or 2), ``turns_now`` and
    ``turns_min`` [turns] and ``at_s`` [s] (when in the plan)."""

    def __init__(self, roller: int, turns_now: float, turns_min: float, at_s: float):
        self.roller, self.turns_now, self.turns_min, self.at_s = roller, turns_now, turns_min, at_s
        super().__init__(
            f"roller {roller} holds {turns_now:.2f} turns of sheet now (from cradle home's "
            f"zero) and the plan would leave {turns_min:.2f} at {at_s:.1f} s, below the "
            f"{MIN_SHEET_ON_ROLLER / TURN:g} turn that must stay")
        self.hint = ("wind the sheet back to four turns on each roller and run cradle home "
                     "again, then plan from where the patient is")

    def details(self) -> dict:
        return {"roller": self.roller, "turns_now": self.turns_now,
                "turns_min": self.turns_min, "at_s": self.at_s}


_FUNCTIONS: dict = {}


def _sheet_function(bed, n: int) -> ca.Function:
    """:func:`planner.model.kinematics.sheet_on_rollers` over ``n`` samples (``q`` (4, n),
    ``beta1`` (1, n), ``alpha`` (1, n) -> (2, n) [rad]), built once per bed."""
    if bed not in _FUNCTIONS:
        q, b, a = ca.SX.sym("q", 4), ca.SX.sym("beta1"), ca.SX.sym("alpha")
        _FUNCTIONS[bed] = ca.Function("sheet_on_rollers", [q, b, a],
                                      [kin.sheet_on_rollers(q, b, a, bed)])
    return _FUNCTIONS[bed].map(n)


def sheet_on_rollers_over_plan(doc: dict, model, patient, q_now, roller_home) -> dict:
    """The sheet on each roller [rad] over the samples of the plan ``doc`` when its start is
    where the joints ``q_now`` [rad] are and the rollers' zero is at the encoder angles
    ``roller_home`` (2,) [rad] (the module docstring). Returns ``{"now": (2,), "min": (2,),
    "at_s": (2,)}``: the sheet wound now, the least over the plan and when [s]."""
    s = doc["samples"]
    q = np.asarray(s["q"], float)
    p = np.asarray(s["p"], float)
    t = np.asarray(s["t"], float)
    beta = np.asarray(model.solve_beta1(p[:, 2], p[:, 3], patient), float).ravel()
    wound = np.asarray(_sheet_function(model.bed, len(t))(q.T, beta, p[:, 3])).T   # (n, 2)
    gamma_now = np.asarray(q_now, float)[2:] - np.asarray(roller_home, float)
    shift = WINDING_SIGN * (gamma_now - q[0, 2:])   # +gamma1 winds roller 1, -gamma2 roller 2
    true = wound + shift
    i = np.argmin(true, axis=0)
    return {"now": true[0], "min": true[i, [0, 1]], "at_s": t[i]}


def check_sheet_on_rollers(doc: dict, model, patient, q_now, roller_home) -> dict:
    """Refuse (:class:`SheetRunsOut`) a plan that would leave less than
    :data:`planner.constraints.MIN_SHEET_ON_ROLLER` on a roller, judged from the joints
    ``q_now`` [rad] and the rollers' zero ``roller_home`` [rad] (:func:`sheet_on_rollers_
    over_plan`, whose answer it returns)."""
    w = sheet_on_rollers_over_plan(doc, model, patient, q_now, roller_home)
    for r in (0, 1):
        if not w["min"][r] >= MIN_SHEET_ON_ROLLER:     # NaN too
            raise SheetRunsOut(r + 1, float(w["now"][r] / TURN), float(w["min"][r] / TURN),
                               float(w["at_s"][r]))
    return w


def in_turns(w: dict) -> dict:
    """:func:`sheet_on_rollers_over_plan`'s answer as ``--json`` gives it,
    ``sheet_on_rollers_turns``: ``{"now": [2], "least": [2]}`` in turns."""
    return {"now": [float(x) / TURN for x in w["now"]],
            "least": [float(x) / TURN for x in w["min"]]}
