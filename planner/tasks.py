"""The repositioning tasks a caregiver asks for (thesis 1.1, Fig. 1.1, and 3.2).

Each task fixes a start pose and the goal components; every plan starts and ends with the
patient just clear of the mattress (airborne) and at rest, because lift-off and set-down
are statically indeterminate (thesis 4.2) and outside the model.

Sides: the cross-section is seen from the foot of the bed; world x points to the bed's
right, roller 1 is on the left. ``turn --side left`` rolls the patient towards the left
(roller 1) side: the body turns counter-clockwise, ``phi > 0``. ``right`` is ``phi < 0``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .errors import ParameterError
from .model.ellipse import lowest_point_height
from .params import Bed, Limits, Patient

KINDS = ("turn", "supine", "recenter", "transfer", "recenter+turn")
SIDES = ("left", "right")

LIFT_CLEARANCE_FACTOR = 1.5
"""Start and end poses hang the body this many times the clearance limit above the
mattress: just clear of it, with room for the tracking error."""
LEVEL_PHI_TOLERANCE = math.radians(2.0)
"""How far a level task (recenter, transfer) may tilt the body [rad]."""
TRANSFER_ALPHA_MIN = math.radians(90.0)
"""A transfer keeps alpha near 100 degrees as in the thesis (3.2): at least this [rad]."""


@dataclass(frozen=True)
class Task:
    """A repositioning request. Angles in rad, lengths in m (degrees only at the CLI).

    ``kind``: one of :data:`KINDS`; ``side``: ``left`` or ``right`` (turn, supine,
    recenter+turn); ``angle``: the tilt of a turn, or the tilt a supine task starts from
    [rad]; ``dx``: the sideways shift of a transfer [m]; ``x_start``: where the patient lies
    at the start (recenter, transfer, recenter+turn) [m].
    """

    kind: str = "turn"
    side: str = "left"
    angle: float = math.radians(30.0)
    dx: float = 0.0
    x_start: float = 0.0

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ParameterError("task.kind", self.kind, f"must be one of {', '.join(KINDS)}")
        if self.side not in SIDES:
            raise ParameterError("task.side", self.side, "must be left or right")
        for name in ("angle", "dx", "x_start"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ParameterError(f"task.{name}", v, "must be a finite number")
        if self.kind in ("turn", "supine", "recenter+turn") and not (0 < self.angle <= math.radians(80)):
            raise ParameterError("task.angle", self.angle,
                                 "must lie in (0, 80] degrees (the model is airborne and quasi-static)")
        if self.kind == "transfer" and self.dx == 0:
            raise ParameterError("task.dx", self.dx, "a transfer needs a non-zero shift")

    @property
    def sign(self) -> float:
        """+1 for a left turn (phi > 0), -1 for a right one."""
        return 1.0 if self.side == "left" else -1.0

    # ------------------------------------------------------------------ constructors
    @classmethod
    def turn(cls, side: str = "left", angle_deg: float = 30.0, x_start: float = 0.0) -> Task:
        """Roll onto ``side`` by ``angle_deg`` degrees, in place at ``x_start`` [m]."""
        return cls("turn", side, _radians("angle_deg", angle_deg), 0.0, x_start)

    @classmethod
    def supine(cls, side: str = "left", angle_deg: float = 30.0, x_start: float = 0.0) -> Task:
        """Back to supine from a turn onto ``side`` by ``angle_deg`` degrees."""
        return cls("supine", side, _radians("angle_deg", angle_deg), 0.0, x_start)

    @classmethod
    def recenter(cls, x_start: float) -> Task:
        """To the middle of the bed from ``x_start`` [m], level."""
        return cls("recenter", x_start=x_start)

    @classmethod
    def transfer(cls, dx: float, x_start: float = 0.0) -> Task:
        """Sideways by ``dx`` [m] (+ towards the right edge), level."""
        return cls("transfer", dx=dx, x_start=x_start)

    @classmethod
    def recenter_turn(cls, side: str, angle_deg: float, x_start: float) -> Task:
        """To the middle of the bed from ``x_start`` [m] while turning onto ``side``."""
        return cls("recenter+turn", side, _radians("angle_deg", angle_deg), 0.0, x_start)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["angle_deg"] = math.degrees(self.angle)
        return d


def _radians(name: str, deg) -> float:
    if isinstance(deg, bool) or not isinstance(deg, (int, float)) or not math.isfinite(deg):
        raise ParameterError(name, deg, "must be a finite number of degrees")
    return math.radians(deg)


@dataclass(frozen=True)
class TaskSpec:
    """What the NLP needs of a task: start pose, goal pose and which goal components are
    imposed (``goal_mask``), the tilt bound ``phi_abs_max`` [rad] and an alpha lower bound
    for level tasks."""

    p_start: np.ndarray
    p_goal: np.ndarray
    goal_mask: np.ndarray
    phi_abs_max: float
    alpha_min: float


def hang_height(patient: Patient, bed: Bed, limits: Limits, phi: float) -> float:
    """Centre height that hangs the body just clear of the mattress at inclination ``phi``
    [m]: ``mattress + sqrt(a^2 sin^2 phi + b^2 cos^2 phi) + 1.5 clearance`` (the lowest
    point, :func:`planner.model.ellipse.lowest_point_height`)."""
    low = float(lowest_point_height(patient.a, patient.b, phi))
    return bed.mattress_y + low + LIFT_CLEARANCE_FACTOR * limits.clearance


def task_spec(task: Task, patient: Patient, bed: Bed, limits: Limits,
              start_alpha: float | None = None) -> TaskSpec:
    """Start and goal of ``task``. ``start_alpha`` [rad] is the sheet angle the patient is
    held at when the task starts turned (supine); it defaults to ``alpha_max`` when flat."""
    amax = limits.alpha_max
    s = task.sign
    if task.kind == "turn":
        p0 = [task.x_start, hang_height(patient, bed, limits, 0.0), 0.0, amax]
        phig = s * task.angle
        goal = [task.x_start, hang_height(patient, bed, limits, phig), phig, 0.0]
        mask = [1, 1, 1, 0]      # turn in place
        return TaskSpec(np.array(p0), np.array(goal), np.array(mask, float), math.radians(85),
                        limits.alpha_min)
    if task.kind == "supine":
        phi0 = s * task.angle
        a0 = amax if start_alpha is None else start_alpha
        p0 = [task.x_start, hang_height(patient, bed, limits, phi0), phi0, a0]
        goal = [task.x_start, hang_height(patient, bed, limits, 0.0), 0.0, amax]
        return TaskSpec(np.array(p0), np.array(goal), np.array([1, 1, 1, 1], float),
                        math.radians(85), limits.alpha_min)
    if task.kind == "recenter":
        p0 = [task.x_start, hang_height(patient, bed, limits, 0.0), 0.0, amax]
        goal = [0.0, p0[1], 0.0, amax]
        return TaskSpec(np.array(p0), np.array(goal), np.array([1, 1, 1, 0], float),
                        LEVEL_PHI_TOLERANCE, TRANSFER_ALPHA_MIN)
    if task.kind == "transfer":
        p0 = [task.x_start, hang_height(patient, bed, limits, 0.0), 0.0, amax]
        goal = [task.x_start + task.dx, p0[1], 0.0, amax]
        return TaskSpec(np.array(p0), np.array(goal), np.array([1, 1, 1, 0], float),
                        LEVEL_PHI_TOLERANCE, TRANSFER_ALPHA_MIN)
    # recenter + turn
    p0 = [task.x_start, hang_height(patient, bed, limits, 0.0), 0.0, amax]
    phig = s * task.angle
    goal = [0.0, hang_height(patient, bed, limits, phig), phig, 0.0]
    return TaskSpec(np.array(p0), np.array(goal), np.array([1, 1, 1, 0], float),
                    math.radians(85), limits.alpha_min)
