"""The bed as the executor sees it: the one interface that the virtual bed implements now
and the serial drivers implement later.

Times are seconds on the bed's clock (:meth:`BedDevice.now`); the executor paces itself
with :meth:`BedDevice.wait_until`, which sleeps on the real bed and advances the physics
on the virtual one. Angles in rad, lengths in m.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


def first_fault_reason(faults: list[dict]) -> str | None:
    """A device's first fault as a halt reason, ``"<device> fault: <message>"`` (None if
    ``faults`` is empty): the serial bed's port faults and the virtual bed's own
    (their ``fault_reason``), which the executor stops on."""
    if not faults:
        return None
    return f"{faults[0]['device']} fault: {faults[0]['message']}"


@dataclass(frozen=True)
class TrackerSample:
    """One record of the 6-axis magnetic tracker on the upper chest, in the bed frame:
    the sensor's position ``(x, y)`` [m] and the body's inclination ``phi`` [rad], taken at
    time ``t`` [s] (when it was measured, not when it arrived)."""

    t: float
    x: float
    y: float
    phi: float


@dataclass(frozen=True)
class EncoderSample:
    """Joint angles ``q = (theta1, theta2, gamma1, gamma2)`` [rad] read at time ``t`` [s],
    and, from a bed that measures them, the roller motors' torques ``tau = (tau_roller1,
    tau_roller2)`` [N m] (positive: winding the sheet onto the roller; raw, with the drives'
    gain error, friction and noise: :mod:`runtime.torque_ratio`), else None."""

    t: float
    q: np.ndarray
    tau: np.ndarray | None = None


class BedDevice(Protocol):
    """What the executor needs of a bed."""

    def now(self) -> float:
        """Current time on the bed's clock [s]."""

    def wait_until(self, t: float) -> None:
        """Return at time ``t`` (sleep, or advance the simulation to ``t``)."""

    def read_tracker(self) -> TrackerSample | None:
        """Latest tracker record, or None if none has arrived yet."""

    def read_encoders(self) -> EncoderSample | None:
        """Latest encoder reading, or None."""

    def command(self, q: np.ndarray, qdot_ff: np.ndarray) -> None:
        """Position targets for the four joints [rad] with velocity feed-forward [rad/s]."""

    def hold(self) -> None:
        """Hold the joints where they are (brakes on the rollers: never release the sheet)."""

    def close(self) -> None:
        """Release the device (after a hold)."""


def chest_to_centre(sample: TrackerSample, mount: tuple[float, float]) -> np.ndarray:
    """Ellipse centre and inclination ``(x_c, y_c, phi)`` from a tracker record: the
    sensor sits at body-frame point ``mount`` [m], so ``C = s - R(phi) mount``."""
    c, s = np.cos(sample.phi), np.sin(sample.phi)
    mx, my = mount
    return np.array([sample.x - (c * mx - s * my), sample.y - (s * mx + c * my), sample.phi])
