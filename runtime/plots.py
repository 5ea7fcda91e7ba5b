"""Pictures of an execution: planned against executed pose, corrections, margins.
matplotlib is imported lazily (planner.plots)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from planner.plots import pyplot, save_figure

from .run_result import slip_text


def execution_figure(log: list[dict], summary: dict, path: str | Path, title: str = "",
                     ended: str = "") -> Path:
    """Four panels against time: x_c, y_c [mm]; phi, alpha [deg] (planned, measured, true);
    the joint corrections [deg]; the no-slip margins (estimated, true). ``ended``: words
    after "completed" or "HALTED" in the title (" after 1 re-plan")."""
    plt = pyplot()
    t = np.array([r["t"] for r in log])
    ref = np.array([r["p_ref"] for r in log])
    meas = np.array([r["p_meas"] if r["p_meas"] is not None else [np.nan] * 4 for r in log])
    true = np.array([r.get("p_true", [np.nan] * 4) for r in log])
    corr = np.degrees(np.array([r["correction"] for r in log]))
    fig, ax = plt.subplots(2, 2, figsize=(12, 7.5), sharex=True)
    a = ax[0, 0]
    for j, (name, col) in enumerate((("x_c", "C0"), ("y_c", "C1"))):
        a.plot(t, 1e3 * ref[:, j], color=col, lw=2, label=f"{name} planned")
        a.plot(t, 1e3 * true[:, j], color=col, ls="--", label=f"{name} executed (true)")
        a.plot(t, 1e3 * meas[:, j], color=col, ls=":", alpha=0.6, label=f"{name} measured")
    a.set_ylabel("body centre [mm]")
    a.set_title("(a) centre of the body")
    a.legend(fontsize=7)
    a = ax[0, 1]
    for j, (name, col) in enumerate((("phi", "C3"), ("alpha", "C2"))):
        a.plot(t, np.degrees(ref[:, 2 + j]), color=col, lw=2, label=f"{name} planned")
        a.plot(t, np.degrees(true[:, 2 + j]), color=col, ls="--", label=f"{name} executed (true)")
        a.plot(t, np.degrees(meas[:, 2 + j]), color=col, ls=":", alpha=0.6, label=f"{name} estimated")
    a.set_ylabel("angle [deg]")
    a.set_title("(b) inclination phi and sheet angle alpha")
    a.legend(fontsize=7)
    a = ax[1, 0]
    for j, name in enumerate(("theta1", "theta2", "gamma1", "gamma2")):
        a.plot(t, corr[:, j] - corr[0, j], label=name)
    a.set_ylabel("correction added to the plan [deg]")
    a.set_xlabel("time t [s]")
    a.set_title("(c) joint corrections (relative to the start)")
    a.legend(fontsize=7)
    a = ax[1, 1]
    me = np.array([r["margin_est"] if r["margin_est"] is not None else np.nan for r in log])
    mt = np.array([r.get("margin_true", np.nan) for r in log])
    a.plot(t, me, label="estimated (configured mu, no FoS)")
    a.plot(t, mt, ls="--", label="true (true mu)")
    a.axhline(0.0, color="red", lw=1.5)
    # (a serial bed's log has no true margin: all NaN, whose nanmin warned)
    lo = min([float(np.nanmin(v)) for v in (me, mt) if np.isfinite(v).any()] + [0.0])
    a.axhspan(lo - 0.05, 0.0, color="red", alpha=0.12, label="slip")
    a.set_ylabel("no-slip margin [-]")
    a.set_xlabel("time t [s]")
    a.set_title("(d) no-slip margin")
    a.legend(fontsize=7)
    halted = (f"HALTED{ended}: {summary['halt_reason']}" if summary.get("halted")
              else f"completed{ended}")
    fig.suptitle(f"{title} {halted}; final error {summary['final_error_mm']:.2f} mm, "
                 f"{summary['final_error_deg']:.2f} deg; {slip_text(summary['max_slip_mm'])}")
    for row in ax:
        for a in row:
            a.grid(True, alpha=0.3)
    return save_figure(fig, path)
