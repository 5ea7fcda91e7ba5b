"""Four position-servoed motors with speed and acceleration limits, a lag, and quantised
encoders (the virtual bed's actuators); the roller drives' torque measurement
(:class:`RollerTorqueSensor`)."""

from __future__ import annotations

import numpy as np

from ..torque_ratio import drive_friction

SERVO_GAIN = 20.0
"""Position loop gain of the servo [1/s]: velocity demand = feed-forward + gain * error."""


class ServoMotors:
    """State: joint angles ``q`` [rad] and rates ``v`` [rad/s] of the four motors.

    Each step of ``dt``: ``v_demand = qdot_ff + K (q_cmd - q)``, clipped to the speed limit;
    the rate follows the demand with a first-order lag ``lag_s`` and an acceleration limit;
    ``q += v dt``. Encoders read ``q`` quantised to ``2 pi / counts``.
    """

    def __init__(self, q0, vmax, amax, lag_s: float, counts: int):
        self.q = np.asarray(q0, float).copy()
        self.v = np.zeros(4)
        self.vmax = np.asarray(vmax, float)
        self.amax = np.asarray(amax, float)
        self.lag = float(lag_s)
        self.resolution = 2 * np.pi / int(counts)
        self.q_cmd = self.q.copy()
        self.qdot_ff = np.zeros(4)
        self.holding = False

    def command(self, q_cmd, qdot_ff) -> None:
        self.q_cmd = np.asarray(q_cmd, float).copy()
        self.qdot_ff = np.asarray(qdot_ff, float).copy()
        self.holding = False

    def hold(self) -> None:
        self.q_cmd = self.q.copy()
        self.qdot_ff = np.zeros(4)
        self.holding = True

    def step(self, dt: float) -> None:
        demand = np.clip(self.qdot_ff + SERVO_GAIN * (self.q_cmd - self.q), -self.vmax, self.vmax)
        dv = (demand - self.v) * min(dt / self.lag, 1.0)
        dv = np.clip(dv, -self.amax * dt, self.amax * dt)
        self.v = self.v + dv
        self.q = self.q + self.v * dt

    def advance(self, dt: float, n: int) -> None:
        """``n`` steps of ``dt``: :meth:`step` ``n`` times, computed per motor in plain
        floats (the motors are independent; the same IEEE operations in the same order, so
        the same numbers, without a dozen array operations a step)."""
        if n <= 0:
            return
        gain = min(dt / self.lag, 1.0)
        q, v = self.q.tolist(), self.v.tolist()
        ff, qc = self.qdot_ff.tolist(), self.q_cmd.tolist()
        vmax, amax = self.vmax.tolist(), self.amax.tolist()
        for i in range(len(q)):
            qi, vi, ffi, qci, vm = q[i], v[i], ff[i], qc[i], vmax[i]
            lo_v, lo_a, hi_a = -vm, -amax[i] * dt, amax[i] * dt
            for _ in range(n):
                demand = min(max(ffi + SERVO_GAIN * (qci - qi), lo_v), vm)
                dv = min(max((demand - vi) * gain, lo_a), hi_a)
                vi = vi + dv
                qi = qi + vi * dt
            q[i], v[i] = qi, vi
        self.v = np.array(v)
        self.q = np.array(q)

    def encoders(self) -> np.ndarray:
        return np.round(self.q / self.resolution) * self.resolution


class RollerTorqueSensor:
    """The roller motors' torque estimates from their currents, in the winding sense
    (positive pulls the sheet onto the roller) [N m]:

        tau_meas_i = g_i tau_i + s_i (F_c tanh(w_i / w_0) + b w_i) + noise

    with the true load torque ``tau_i = T_i r_i``, a gain ``g_i = 1 + e_i`` drawn once,
    ``e_i`` uniform in ``+-gain_error``, the drive's Coulomb friction ``F_c`` [N m] and
    viscous friction ``b`` [N m s/rad] against the roller's speed ``w_i = gamma_dot_i``
    relative to its arm (the motor supplies it in the direction of motion; ``s_i`` the
    winding sense :data:`~runtime.torque_ratio.WINDING_SIGN`), and white noise of standard
    deviation ``noise_nm``.
    ``rng``: a :class:`numpy.random.Generator` (the gains are drawn from it first)."""

    def __init__(self, rng: np.random.Generator, gain_error: float = 0.1,
                 noise_nm: float = 0.5, coulomb_nm: float = 0.3, viscous_nms: float = 0.05):
        self.rng = rng
        self.gain = 1.0 + float(gain_error) * rng.uniform(-1.0, 1.0, size=2)
        self.noise_nm = float(noise_nm)
        self.coulomb_nm = float(coulomb_nm)
        self.viscous_nms = float(viscous_nms)

    def friction(self, gamma_dot) -> np.ndarray:
        """The drives' friction in the winding sense [N m] at roller speeds ``gamma_dot``
        (:func:`runtime.torque_ratio.drive_friction`)."""
        return drive_friction(gamma_dot, self.coulomb_nm, self.viscous_nms)

    def measure(self, tau_true, gamma_dot) -> np.ndarray:
        """One reading [N m] for the true roller load torques ``tau_true`` [N m]."""
        return (self.gain * np.asarray(tau_true, float) + self.friction(gamma_dot)
                + self.noise_nm * self.rng.standard_normal(2))
