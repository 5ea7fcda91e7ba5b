"""The pose-error saturation of the thesis's patient-level controller (3.17).

    sat(s) = s if |s| <= s_max,  sign(s) s_max otherwise                          (3.17)

with ``s_max`` = 1 mm for ``x_c, y_c`` [m] and 0.05 rad for ``phi, alpha`` [rad]. The
thesis strategy steps its offline plan by saturated pose errors; the executor saturates the
measured pose error before its correction. One constant for both.
"""

from __future__ import annotations

import numpy as np

SATURATION = np.array([0.001, 0.001, 0.05, 0.05])
"""``s_max`` of (3.17) for ``(x_c, y_c, phi, alpha)`` [m, m, rad, rad]."""


def saturate(error: np.ndarray) -> np.ndarray:
    """(3.17) applied to a pose error ``(x_c, y_c, phi, alpha)`` [m, m, rad, rad]."""
    return np.clip(error, -SATURATION, SATURATION)
