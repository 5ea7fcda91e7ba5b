"""The no-slip limit of an airborne elliptical cylinder (thesis 2.C, Fig. 2.5, Table 2.1).

Everything here is a search over the model's no-slip margin
``g = mu_eff (pi - alpha) - |ln(T1/T2)|`` (:func:`planner.model.statics.no_slip_margin_of`),
which depends on the shape only through the aspect ratio a/b: the cylinder is scaled to
``b = 1``. ``mu_eff = mu / FoS``.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from importlib import resources

import numpy as np

from .errors import DataError, ParameterError
from .model.functions import BedModel
from .model.statics import no_slip_margin_of
from .params import Patient

PHI_GRID_STEP_DEG = 0.25
"""Grid on which the first sign change of the margin in phi is located [deg]."""
ALPHA_GRID_STEP_DEG = 0.5
"""Grid on which the largest permissible alpha is located [deg]."""
REFINE_STEPS = 40
"""Bisection steps refining a bracketed sign change (to ~1e-12 of the grid step)."""
PHI_SEARCH_MAX_DEG = 89.5
"""Inclinations searched for slip-limit: [0, this] [deg]."""


def _cylinder(aspect: float) -> Patient:
    if not (math.isfinite(aspect) and aspect >= 1.0):
        raise ParameterError("aspect", aspect, "must be a finite number >= 1 (a/b)")
    return Patient(a=float(aspect), b=1.0, mass=1.0, mu=1.0)


def _check_mu_fos(mu: float, fos: float) -> float:
    if not (math.isfinite(mu) and mu > 0):
        raise ParameterError("mu", mu, "must be a finite number > 0")
    if not (math.isfinite(fos) and fos >= 1):
        raise ParameterError("fos", fos, "must be a finite number >= 1")
    return mu / fos


_MODEL: BedModel | None = None


def _model() -> BedModel:
    """The default bed's model (the airborne statics do not depend on the bed), built once."""
    global _MODEL
    if _MODEL is None:
        _MODEL = BedModel()
    return _MODEL


def phi_max(aspect: float, mu: float, alpha, fos: float = 1.0) -> np.ndarray:
    """Largest inclination before slip at segment angle(s) ``alpha`` [rad] -> [rad].

    The margin is positive at ``phi = 0`` (equal tensions); this is its first zero for
    ``phi`` in ``[0, 89.5 deg]``, located on a 0.25-degree grid and refined by bisection.
    NaN where no slip occurs in that range.
    """
    return _PhiMaxSearch(aspect, alpha).solve(_check_mu_fos(mu, fos))


class _PhiMaxSearch:
    """The equilibria on the (alpha, phi) grid, solved once; the margin for any mu_eff is
    then ``mu_eff (pi - alpha) - |ln(T1/T2)|`` without solving again."""

    def __init__(self, aspect: float, alpha):
        self.pat = _cylinder(aspect)
        self.shape = np.shape(alpha)
        self.alphas = np.atleast_1d(np.asarray(alpha, dtype=float)).ravel()
        self.phis = np.radians(np.arange(0.0, PHI_SEARCH_MAX_DEG + 1e-9, PHI_GRID_STEP_DEG))
        P, A = np.meshgrid(self.phis, self.alphas)
        self.log_ratio = _model().statics(P, A, self.pat).log_ratio
        self.alpha_grid = A

    def solve(self, mu_eff: float) -> np.ndarray:
        g = no_slip_margin_of(self.alpha_grid, self.log_ratio, mu_eff)
        out = np.full(self.alphas.shape, np.nan)
        lo = np.zeros(self.alphas.shape)
        hi = np.zeros(self.alphas.shape)
        found = np.zeros(self.alphas.shape, bool)
        for k in range(self.alphas.size):
            neg = np.nonzero(g[k] < 0)[0]
            if neg.size:
                j = neg[0]
                lo[k], hi[k], found[k] = self.phis[j - 1], self.phis[j], True
        if np.any(found):
            lo_f, hi_f, al_f = lo[found], hi[found], self.alphas[found]
            for _ in range(REFINE_STEPS):
                mid = 0.5 * (lo_f + hi_f)
                gm = _model().statics(mid, al_f, self.pat, mu_eff=mu_eff).margin
                lo_f = np.where(gm >= 0, mid, lo_f)
                hi_f = np.where(gm >= 0, hi_f, mid)
            out[found] = 0.5 * (lo_f + hi_f)
        return out.reshape(self.shape) if self.shape else out[0]


PHI_CHUNK = 10
"""Inclinations whose statics :func:`alpha_max` solves in one call (10 x 359 alphas, about
0.1 s): a Ctrl-C is seen between calls."""


def alpha_max(aspect: float, mus, phi, fos: float = 1.0) -> np.ndarray:
    """Largest permissible alpha before slip (Fig. 2.5) for each mu and inclination [rad].

    Returns an array of shape ``(len(mus), len(phi))``: the largest ``alpha`` in
    ``(0, 180 deg)`` with a non-negative margin, on a 0.5-degree grid refined by bisection;
    NaN where no alpha holds. The equilibrium does not depend on mu, so it is solved once.
    """
    pat = _cylinder(aspect)
    mus = np.atleast_1d(np.asarray(mus, dtype=float))
    mu_effs = np.array([_check_mu_fos(m, fos) for m in mus])
    phis = np.atleast_1d(np.asarray(phi, dtype=float))
    model = _model()
    alphas = np.radians(np.arange(ALPHA_GRID_STEP_DEG, 180.0 - 1e-9, ALPHA_GRID_STEP_DEG))
    P, A = np.meshgrid(phis, alphas, indexing="ij")
    # the grid's statics a slice of inclinations at a time: one CasADi call over the whole
    # grid held a Ctrl-C for 28-35 s at a 0.01-degree step (a hostile test), the signal
    # being seen only between calls
    log_ratio = np.concatenate([model.statics(P[k:k + PHI_CHUNK], A[k:k + PHI_CHUNK], pat,
                                              mu_eff=1.0).log_ratio
                                for k in range(0, phis.size, PHI_CHUNK)])
    out = np.full((mus.size, phis.size), np.nan)
    for i, me in enumerate(mu_effs):
        g = no_slip_margin_of(A, log_ratio, me)
        lo = np.full(phis.size, np.nan)
        hi = np.full(phis.size, np.nan)
        for j in range(phis.size):
            ok = np.nonzero(g[j] >= 0)[0]
            if ok.size == 0:
                continue
            k = ok[-1]
            lo[j] = alphas[k]
            hi[j] = alphas[k + 1] if k + 1 < alphas.size else np.pi - 1e-9
        sel = np.isfinite(lo)
        if not np.any(sel):
            continue
        lo_f, hi_f, ph_f = lo[sel], hi[sel], phis[sel]
        for _ in range(REFINE_STEPS):
            mid = 0.5 * (lo_f + hi_f)
            gm = model.statics(ph_f, mid, pat, mu_eff=me).margin
            lo_f = np.where(gm >= 0, mid, lo_f)
            hi_f = np.where(gm >= 0, hi_f, mid)
        out[i, sel] = 0.5 * (lo_f + hi_f)
    return out


@dataclass(frozen=True)
class TableRow:
    """One row of Table 2.1: ``alpha_deg`` and the measured largest inclination [deg]."""

    alpha_deg: float
    measured_phi_max_deg: float


TABLE_ASPECT = 2.9
"""Aspect ratio of the elliptical cylinder of Table 2.1."""
TABLE_MU = 0.2
"""Friction coefficient measured in the thesis for Table 2.1."""


def load_table() -> list[TableRow]:
    """Table 2.1 of the thesis, shipped in the package (``planner/data/table_2_1.csv``)."""
    try:
        text = resources.files("planner").joinpath("data/table_2_1.csv").read_text()
    except (FileNotFoundError, OSError) as exc:
        raise DataError(f"Table 2.1 data missing from the package: {exc}",
                        hint="reinstall the package") from None
    rows = [r for r in csv.reader(line for line in text.splitlines() if not line.startswith("#"))]
    header, body = rows[0], rows[1:]
    if header != ["alpha_deg", "phi_max_deg"]:
        raise DataError(f"unexpected Table 2.1 header {header}", hint="reinstall the package")
    return [TableRow(float(a), float(p)) for a, p in body if a and p]


def compare_table(fit_range: tuple[float, float] = (0.05, 1.0)) -> dict:
    """The model against Table 2.1: per-row error at the measured mu, RMS, and the mu that
    best fits the table (a labelled calibration, golden-section search on the RMS)."""
    rows = load_table()
    alphas = np.radians([r.alpha_deg for r in rows])
    measured = np.array([r.measured_phi_max_deg for r in rows])

    search = _PhiMaxSearch(TABLE_ASPECT, alphas)

    def model_deg(mu):
        return np.degrees(search.solve(mu))

    def rms(mu):
        err = model_deg(mu) - measured
        return float(np.sqrt(np.nanmean(err ** 2))) if np.all(np.isfinite(err)) else math.inf

    at_measured = model_deg(TABLE_MU)
    lo, hi = fit_range
    # coarse scan then golden section
    grid = np.linspace(lo, hi, 20)
    vals = [rms(m) for m in grid]
    k = int(np.argmin(vals))
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    gr = (math.sqrt(5) - 1) / 2
    c, d = b - gr * (b - a), a + gr * (b - a)
    fc, fd = rms(c), rms(d)
    while b - a > 1e-5:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - gr * (b - a)
            fc = rms(c)
        else:
            a, c, fc = c, d, fd
            d = a + gr * (b - a)
            fd = rms(d)
    fitted = 0.5 * (a + b)
    return {
        "aspect": TABLE_ASPECT,
        "measured_mu": TABLE_MU,
        "rows": [
            {"alpha_deg": r.alpha_deg, "measured_phi_max_deg": r.measured_phi_max_deg,
             "model_phi_max_deg": round(float(m), 3),
             "error_deg": round(float(m - r.measured_phi_max_deg), 3)}
            for r, m in zip(rows, at_measured)
        ],
        "rms_deg_at_measured_mu": round(float(np.sqrt(np.mean((at_measured - measured) ** 2))), 3),
        "fitted_mu": round(fitted, 4),
        "rms_deg_at_fitted_mu": round(rms(fitted), 3),
        "note": "fitted_mu is a calibration of the model to the table, not a measurement",
    }
