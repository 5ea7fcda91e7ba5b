"""The sheet's tension ratio measured by the roller motors (issue 9, item 2).

Each roller motor holds its side of the sheet: its torque, from its current, is the load
``T_i r_i`` plus the drive's friction, through a torque constant known only to about
+-10 %. So, with the drive's friction ``f_i`` (Coulomb against the roller's motion, and
viscous) removed,

    T1 / T2 = ((tau1 - f1) / r1) / ((tau2 - f2) / r2)

— the radii cancel when they are equal (the default bed: 30 mm both) — an estimate of
``ln(T1/T2)`` that does not use the model's statics at all (no pose, no patient, no moment
balance), and with it the no-slip margin ``mu (pi - alpha) - |ln(T1/T2)|`` directly
(:func:`planner.model.statics.no_slip_margin_of`).

Its uncertainty (:class:`TorqueRatio`): the reading's noise and the friction's (the nominal
friction of :class:`DriveModel` is removed; what is left of it, and the whole Coulomb term
at rest where its sign is unknown, count as noise) propagate as ``var(ln load_i) =
var_i / load_i^2``; the gain error of each motor, uniform within ``+-gain_error``, adds a
bias ``ln(g1/g2)`` that stays the same for the whole run. ``sigma`` is the standard
uncertainty with the gains as random (``gain_error / sqrt 3`` each); ``uncertainty`` the
half-width of an interval that holds for *any* gains within the bound on 95 % of readings:
``ln((1 + e) / (1 - e)) + 1.96 sigma_random``.

The slip observer (:mod:`runtime.slip_observer`) does not use this (it works from the
tracker and the encoders); the executor logs it when the bed measures the torques
(``log_ratio_torque``, ``log_ratio_torque_unc``, ``margin_torque``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.errors import ParameterError
from planner.params import Bed

WINDING_SIGN = np.array([1.0, -1.0])
"""Sense of ``gamma_i`` that winds sheet onto roller i (``planner.model.kinematics``: the
sheet wound on roller 1 grows with ``gamma1``, on roller 2 with ``-gamma2``)."""
FRICTION_SPEED = 0.02
"""Speed [rad/s] over which the Coulomb friction turns from one sign to the other
(``tanh(w / FRICTION_SPEED)``)."""
Z95 = 1.96
"""Two-sided 95 % quantile of the normal distribution."""
MIN_LOAD_SIGMAS = 3.0
"""A roller whose load is below this many of its standard deviations gives no ratio."""


def drive_friction(gamma_dot, coulomb_nm: float, viscous_nms: float) -> np.ndarray:
    """The roller drives' friction in the winding sense [N m] at roller speeds
    ``gamma_dot`` [rad/s] (relative to the arms): the motor supplies
    ``F_c tanh(w / w_0) + b w`` in the direction of motion ``w``."""
    w = np.asarray(gamma_dot, float)
    return WINDING_SIGN * (coulomb_nm * np.tanh(w / FRICTION_SPEED) + viscous_nms * w)


@dataclass(frozen=True)
class DriveModel:
    """What the host knows of its roller drives: the nominal Coulomb ``coulomb_nm`` [N m]
    and viscous ``viscous_nms`` [N m s/rad] friction, known to ``friction_rel_sigma``
    (relative standard deviation); the bound of the torque constant's error
    ``gain_error`` [-]; the readings' noise ``noise_nm`` [N m] (standard deviation)."""

    coulomb_nm: float = 0.3
    viscous_nms: float = 0.05
    friction_rel_sigma: float = 0.3
    gain_error: float = 0.1
    noise_nm: float = 0.5

    def __post_init__(self):
        for name in ("coulomb_nm", "viscous_nms", "friction_rel_sigma", "noise_nm"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ParameterError(name, v, "must be a finite number >= 0")
        if not (isinstance(self.gain_error, (int, float)) and 0 <= self.gain_error < 1):
            raise ParameterError("gain_error", self.gain_error, "must lie in [0, 1)")


DEFAULT_DRIVE = DriveModel()
"""The drives assumed when none is given."""


@dataclass(frozen=True)
class TorqueRatio:
    """``ln(T1/T2)`` measured by the roller torques [-]; ``sigma`` its standard uncertainty
    (gain errors as random) [-]; ``uncertainty`` the 95 % half-width valid for any gains
    within the bound [-]; ``tensions`` the measured ``T_i`` [N]."""

    log_ratio: float
    sigma: float
    uncertainty: float
    tensions: tuple[float, float]

    def agrees(self, log_ratio: float) -> bool:
        """``log_ratio`` lies within :attr:`uncertainty` of the measurement."""
        return abs(float(log_ratio) - self.log_ratio) <= self.uncertainty


def torque_log_ratio(tau, gamma_dot=None, bed: Bed | None = None,
                     drive: DriveModel | None = None) -> TorqueRatio | None:
    """``ln(T1/T2)`` from the roller torques ``tau`` [N m] (winding sense, as
    :class:`~runtime.interface.EncoderSample` carries them) at roller speeds ``gamma_dot``
    [rad/s] (None: unknown, the Coulomb friction's sign too), for the rollers of ``bed``
    (default :class:`~planner.params.Bed`) and the drives ``drive``. None when a roller's
    load is not clearly positive (a slack sheet, or no data)."""
    if tau is None:
        return None
    bed = bed or Bed()
    drive = drive or DEFAULT_DRIVE
    # two rollers: plain floats (this runs every control tick; the NumPy version of the same
    # arithmetic took 0.18 ms a call for two-element arrays)
    t1, t2 = (float(x) for x in np.asarray(tau, float).reshape(2))
    if not (math.isfinite(t1) and math.isfinite(t2)):
        return None
    c, b = drive.coulomb_nm, drive.viscous_nms
    if gamma_dot is None:
        f1 = f2 = 0.0
        fv1 = fv2 = c * c
    else:
        w1, w2 = (float(x) for x in np.asarray(gamma_dot, float).reshape(2))
        h1, h2 = math.tanh(w1 / FRICTION_SPEED), math.tanh(w2 / FRICTION_SPEED)
        # drive_friction(w): the winding sense is + for roller 1, - for roller 2
        f1, f2 = c * h1 + b * w1, -(c * h2 + b * w2)
        # what the nominal friction leaves: its relative error, and at rest the Coulomb
        # term whose sign (static friction anywhere in +-F_c) the speed does not tell
        r1, r2 = c * (1.0 - abs(h1)), c * (1.0 - abs(h2))
        rel = drive.friction_rel_sigma
        fv1, fv2 = (rel * f1) ** 2 + r1 * r1, (rel * f2) ** 2 + r2 * r2
    load1, load2 = t1 - f1, t2 - f2
    n2 = drive.noise_nm ** 2
    var1, var2 = n2 + fv1, n2 + fv2
    if load1 <= MIN_LOAD_SIGMAS * math.sqrt(var1) or load2 <= MIN_LOAD_SIGMAS * math.sqrt(var2):
        return None
    T1, T2 = load1 / bed.roller1, load2 / bed.roller2
    lr = math.log(T1 / T2)
    random_var = var1 / (load1 * load1) + var2 / (load2 * load2)
    e = drive.gain_error
    sigma = math.sqrt(random_var + 2.0 * e * e / 3.0)
    bound = math.log((1.0 + e) / (1.0 - e)) + Z95 * math.sqrt(random_var)
    return TorqueRatio(lr, sigma, bound, (T1, T2))
