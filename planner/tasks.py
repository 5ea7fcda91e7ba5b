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
import numbers
from dataclasses import asdict, dataclass, replace

import numpy as np

from .errors import ParameterError
from .model.ellipse import lowest_point_height
from .params import Bed, Limits, Patient, check_finite_array, check_turn_deg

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
class StartState:
    """Where the patient is when a task starts, if not at the task's own level start: the
    pose ``p = (x_c, y_c, phi, alpha)`` [m, m, rad, rad] and the sheet state ``sheet =
    (l_side_1, l_side_2)`` [m] (None: the bed's zero at ``p``, both rollers at gamma = 0,
    :meth:`planner.model.functions.BedModel.reference_sheet`). The end of an earlier plan
    (:func:`start_of_plan_end`) or of a run (:func:`start_of_log`)."""

    p: tuple[float, float, float, float]
    sheet: tuple[float, float] | None = None
    source: str = ""
    """Where it came from (a plan or a log file), for the record."""

    def __post_init__(self):
        try:
            p = tuple(float(v) for v in self.p)
            sheet = None if self.sheet is None else tuple(float(v) for v in self.sheet)
        except (TypeError, ValueError):
            raise ParameterError("task.start", self.p, "must be numbers") from None
        if len(p) != 4 or not all(math.isfinite(v) for v in p):
            raise ParameterError("task.start.p", self.p, "must be 4 finite numbers")
        if sheet is not None and (len(sheet) != 2 or not all(math.isfinite(v) for v in sheet)):
            raise ParameterError("task.start.sheet", self.sheet, "must be 2 finite numbers [m]")
        object.__setattr__(self, "p", p)
        object.__setattr__(self, "sheet", sheet)

    def to_dict(self) -> dict:
        return {"p": list(self.p), "sheet": None if self.sheet is None else list(self.sheet),
                "source": self.source}

    @classmethod
    def from_dict(cls, d: dict) -> StartState:
        return cls(tuple(d["p"]), None if d.get("sheet") is None else tuple(d["sheet"]),
                   d.get("source", ""))


MIN_TRANSFER_M = 1e-3
"""The smallest sideways shift of a transfer [m]: less is within the tracker's noise."""


@dataclass(frozen=True)
class Task:
    """A repositioning request. Angles in rad, lengths in m (degrees only at the CLI).

    ``kind``: one of :data:`KINDS`; ``side``: ``left`` or ``right`` (turn, supine,
    recenter+turn); ``angle``: the tilt of a turn, or the tilt a supine task starts from
    [rad]; ``dx``: the sideways shift of a transfer [m]; ``x_start``: where the patient lies
    at the start (recenter, transfer, recenter+turn) [m]; ``start``: where the patient
    really is at the start (:class:`StartState`, None: the task's own start); with a start
    the task turns, transfers or recentres from ``start.p`` (its ``x_start`` is ignored).
    """

    kind: str = "turn"
    side: str = "left"
    angle: float = math.radians(30.0)
    dx: float = 0.0
    x_start: float = 0.0
    start: StartState | None = None

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ParameterError("task.kind", self.kind, f"must be one of {', '.join(KINDS)}")
        if self.side not in SIDES:
            raise ParameterError("task.side", self.side, "must be left or right")
        for name in ("angle", "dx", "x_start"):
            v = getattr(self, name)
            # a bool is no angle (found by a hostile test: True planned a VALID 57.3-degree
            # turn); NumPy's numbers are numbers (np.int64(30) was "not a number")
            if isinstance(v, bool) or not (isinstance(v, numbers.Real) and math.isfinite(v)):
                raise ParameterError(f"task.{name}", v, "must be a finite number")
            object.__setattr__(self, name, float(v))
        if self.start is not None and not isinstance(self.start, StartState):
            # (a tuple was an AttributeError from deep inside the planner: a hostile test)
            raise ParameterError("task.start", self.start, "must be a StartState (or None): "
                                 "planner.tasks.StartState(p, sheet), or start_of_measured")
        if self.kind in ("turn", "supine", "recenter+turn") and not (0 < self.angle <= math.radians(80)):
            raise ParameterError("task.angle", self.angle,
                                 "must lie in (0, 80] degrees (the model is airborne and quasi-static)")
        if self.kind == "transfer" and abs(self.dx) < MIN_TRANSFER_M:
            # (found by a hostile test: --dx 1e-9 planned a VALID transfer "+0 mm", half a
            # second in which nothing moved, while --dx 0 was refused)
            raise ParameterError("task.dx", self.dx, "a transfer needs a shift of at least "
                                 f"{1e3 * MIN_TRANSFER_M:g} mm (less is within the tracker's "
                                 "noise)")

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
        if self.start is None:
            del d["start"]          # plans without a start state read as before
        else:
            d["start"] = self.start.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Task:
        """The task of a plan document's ``task`` field (:meth:`to_dict`)."""
        t = {k: v for k, v in d.items() if k not in ("angle_deg", "start")}
        start = d.get("start")
        return cls(**t, start=None if start is None else StartState.from_dict(start))


def _radians(name: str, deg) -> float:
    """A turn angle given in degrees, in radians: within :data:`planner.params.MIN_TURN_DEG`
    and :data:`~planner.params.MAX_TURN_DEG` as on the command line (found by a hostile
    test: ``Task.turn("left", angle_deg=math.radians(30))`` planned a 0.52-degree turn that
    ``--angle-deg 0.5236`` refuses, naming radians given as degrees)."""
    if isinstance(deg, bool) or not isinstance(deg, numbers.Real) or not math.isfinite(deg):
        raise ParameterError(name, deg, "must be a finite number of degrees")
    return math.radians(check_turn_deg(name, float(deg)))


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
    sheet: np.ndarray | None = None
    """The sheet state at the start [m] when the task starts from a known one
    (:attr:`StartState.sheet`); None: the bed's zero at ``p_start``."""


def hang_height(patient: Patient, bed: Bed, limits: Limits, phi: float) -> float:
    """Centre height that hangs the body just clear of the mattress at inclination ``phi``
    [m]: ``mattress + sqrt(a^2 sin^2 phi + b^2 cos^2 phi) + 1.5 clearance`` (the lowest
    point, :func:`planner.model.ellipse.lowest_point_height`)."""
    low = float(lowest_point_height(patient.a, patient.b, phi))
    return bed.mattress_y + low + LIFT_CLEARANCE_FACTOR * limits.clearance


def task_spec(task: Task, patient: Patient, bed: Bed, limits: Limits,
              start_alpha: float | None = None) -> TaskSpec:
    """Start and goal of ``task``. ``start_alpha`` [rad] is the sheet angle the patient is
    held at when the task starts turned (supine); it defaults to ``alpha_max`` when flat.
    A task with a :attr:`Task.start` starts exactly there (pose and sheet state) and turns
    or transfers in place from the start's x."""
    if task.start is not None:
        x0 = task.start.p[0]
        own = task_spec(replace(task, start=None, x_start=x0), patient, bed, limits, start_alpha)
        sheet = None if task.start.sheet is None else np.array(task.start.sheet, float)
        return replace(own, p_start=np.array(task.start.p, float), sheet=sheet)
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


def start_of_plan_end(doc: dict, model=None) -> StartState:
    """Where a plan leaves the patient, as a start state: its final planned pose
    ``samples.p[-1]`` and the sheet state consistent with that pose and its final joints
    ``samples.q[-1]`` (:meth:`planner.model.functions.BedModel.sheet_for`), so a plan from it
    continues with the same joints, the rollers' windings included. ``model``: a
    :class:`~planner.model.functions.BedModel` of the plan's bed to reuse."""
    from .model.functions import BedModel

    patient = Patient.from_mapping(doc["patient"], "patient")
    bed = Bed.from_mapping(doc["bed"], "bed")
    model = model if model is not None and model.bed == bed else BedModel(bed)
    p = np.asarray(doc["samples"]["p"][-1], float)
    q = np.asarray(doc["samples"]["q"][-1], float)
    return StartState(tuple(p), tuple(model.sheet_for(p, q, patient)), "plan end")


def start_of_measured(p, q, patient: Patient, model, source: str = "log",
                      forward=None) -> StartState:
    """A start state from a measured pose ``p`` and measured joints ``q`` (the last record of
    a run's log). The joints are taken as they are (the encoders are exact); the sheet state
    is the one consistent with the measured pose and joints
    (:meth:`~planner.model.functions.BedModel.sheet_for`), and the pose is then the forward
    model's for the joints and that sheet state, from the measured pose
    (:meth:`planner.model.forward.ForwardModel.solve`), so the plan starts with exactly the
    measured joints. What is approximated: the tracker measures x, y and phi (its noise goes
    into the sheet state, a few tenths of a millimetre for the nominal tracker) and the
    patient is taken to be at rest and in equilibrium at the last record. ``forward``: a
    :class:`~planner.model.forward.ForwardModel` of ``model``'s bed to reuse (building one
    takes a few tenths of a second)."""
    from .model.forward import ForwardModel

    p = check_finite_array(p, "p_meas")
    q = check_finite_array(q, "q_meas")
    sheet = model.sheet_for(p, q, patient)
    forward = forward if forward is not None and forward.model.bed == model.bed \
        else ForwardModel(model)
    res = forward.solve(q, sheet, patient, p)
    return StartState(tuple(res.p), tuple(res.sheet), source)
