"""Pictures. matplotlib is imported lazily here, only when a picture is drawn."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import DataError


def pyplot():
    """matplotlib's pyplot on the non-interactive Agg backend (imported on first use)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path) -> Path:
    """Write ``fig`` to ``path`` (PNG) and close it; a :class:`DataError` if it cannot."""
    from .files import not_over_data, output_path, temporary_beside
    from .interrupts import before_commit

    try:
        out = not_over_data(output_path(path, "the picture"), "the picture")  # nor over data
    except Exception:
        pyplot().close(fig)
        raise
    tmp = temporary_beside(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        # the format of the final name (PNG without a suffix): matplotlib would infer it from
        # the temporary name, and append ".png" to one without a suffix
        fig.savefig(tmp, dpi=120, bbox_inches="tight", format=Path(path).suffix[1:] or "png")
        before_commit()           # after a Ctrl-C, no picture
        os.replace(tmp, out)      # never half a picture under the final name
    except (OSError, ValueError) as exc:
        raise DataError(f"cannot write {out}: {exc}", hint="choose a writable .png path") from None
    finally:
        pyplot().close(fig)
        if tmp.exists():
            tmp.unlink()
    return out


def slip_curve_figure(phi_deg: np.ndarray, mus: np.ndarray, alpha_deg: np.ndarray,
                      aspect: float, fos: float, path: str | Path,
                      table: list | None = None) -> Path:
    """Fig. 2.5: maximum permissible alpha against phi, one curve per mu (degrees)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 5.2))
    cmap = plt.get_cmap("viridis")
    for i, mu in enumerate(mus):
        ax.plot(phi_deg, alpha_deg[i], color=cmap(i / max(len(mus) - 1, 1)), lw=1.8,
                label=f"mu = {mu:g}")
    if table:
        ax.plot([r.measured_phi_max_deg for r in table], [r.alpha_deg for r in table], "kx",
                ms=7, label="Table 2.1 (measured, mu = 0.2)")
    ax.set_xlabel("inclination of the body phi [deg]")
    ax.set_ylabel("largest permissible alpha before slip [deg]")
    fos_txt = "" if fos == 1 else f", factor of safety {fos:g}"
    ax.set_title(f"No-slip limit of an airborne elliptical cylinder, a/b = {aspect:g}{fos_txt}\n"
                 "below a curve the sheet holds the body; above it the body slips")
    ax.set_xlim(0, 90)
    ax.set_ylim(0, 185)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))
    return save_figure(fig, path)


def table_comparison_figure(result: dict, path: str | Path) -> Path:
    """The model's largest inclination against Table 2.1, at the measured and fitted mu."""
    plt = pyplot()
    rows = result["rows"]
    alpha = [r["alpha_deg"] for r in rows]
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    ax.plot(alpha, [r["measured_phi_max_deg"] for r in rows], "ko", label="measured (Table 2.1)")
    ax.plot(alpha, [r["model_phi_max_deg"] for r in rows], "b-",
            label=f"model, mu = {result['measured_mu']} (RMS {result['rms_deg_at_measured_mu']:.2f} deg)")
    if "fitted_rows" in result:
        ax.plot(alpha, result["fitted_rows"], "g--",
                label=f"model, fitted mu = {result['fitted_mu']} "
                      f"(RMS {result['rms_deg_at_fitted_mu']:.2f} deg)")
    ax.set_xlabel("angle between the sheet segments alpha [deg]")
    ax.set_ylabel("largest inclination before slip phi [deg]")
    ax.set_title(f"Incipient slip, elliptical cylinder a/b = {result['aspect']}")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return save_figure(fig, path)
