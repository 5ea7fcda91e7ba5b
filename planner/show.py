"""Pictures of a plan for `cradle show`: the time histories and the animated cross-section.

:func:`plan_figure` draws one PNG of the plan against time: the centre ``x_c, y_c`` [mm],
``phi`` and ``alpha`` [deg] (planned, and the checker's forward-model replay dashed), the arm
angles ``theta_i`` and the roller angles ``gamma_i`` [deg], the tensions [N] and the no-slip
margins [-] with and without the factor of safety (below zero, shaded red, the body slips).

:func:`plan_animation` writes a GIF of the cross-section seen from the foot of the bed, as
a caregiver checks it before the bed moves: mattress, bed edges, arms ``M_i -> R_i``, rollers
(radius ``r_i``, with a mark at the absolute angle ``theta_i + gamma_i`` so their turning
shows), the sheet (tangent from each roller at ``E_i`` straight to the contact ``B_i``, then
around the lower side of the body from ``B1`` to ``B2``, eccentric angle increasing from
``psi1`` to ``psi2``), the body ellipse with its major axis, and the pose and margin as text.
The axes limits are fixed over the whole plan so the picture does not jump.

Data come from a loaded plan (:func:`planner.planfile.load`) as the replay found it
(:func:`as_replayed`: `cradle show` draws the check's verdict, margins and tensions, not the
file's): SI units inside, degrees and millimetres only on the pictures. matplotlib is
imported lazily (Agg backend) through :mod:`planner.plots`; an unwritable output raises
:class:`~planner.errors.DataError`.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import numpy as np

from .errors import DataError, ParameterError
from .plots import pyplot, save_figure

GIF_SIZE_IN = (8.0, 5.0)
"""Size of an animation frame [inch]; at :data:`GIF_DPI` that is 800 x 500 pixels."""
GIF_DPI = 100
"""Resolution of the animation frames [dot per inch]."""
MATTRESS_DEPTH = 0.12
"""Drawn thickness of the mattress band below its top [m] (only for the picture)."""
SHEET_ARC_POINTS = 80
"""Points of the sheet's arc around the body in each frame."""
ZOOM_HALF_WIDTH = 0.065
"""Half the side of the zoomed view around each roller [m]."""

SHEET_COLOUR = "tab:blue"
BODY_COLOUR = "#f2c9a0"
SIDE_COLOURS = ("tab:green", "tab:purple")


# ------------------------------------------------------------------------- labels
def task_label(task: dict) -> str:
    """Human-readable task of a plan document, e.g. ``turn left 30 deg``."""
    kind = task.get("kind", "?")
    side = task.get("side", "")
    angle = float(task.get("angle_deg", math.degrees(task.get("angle", 0.0))))
    angle = round(angle) if abs(angle - round(angle)) < 0.05 else round(angle, 1)
    x0 = 1000.0 * float(task.get("x_start", 0.0))
    if kind == "supine":
        text = f"supine from {side} {angle:g} deg"
    elif kind in ("turn", "recenter+turn"):
        text = f"{kind} {side} {angle:g} deg"
    elif kind == "transfer":
        text = f"transfer {1000.0 * float(task.get('dx', 0.0)):+.0f} mm"
    else:
        text = kind
    if x0 != 0.0:
        text += f" from x = {x0:.0f} mm"
    return text


def _header(doc: dict) -> str:
    summary = doc.get("summary", {})
    valid = "VALID" if summary.get("valid") else "INVALID"
    duration = summary.get("duration_s", float(doc["samples"]["t"][-1]))
    return (f"{task_label(doc.get('task', {}))}, strategy {doc.get('strategy', '?')}, "
            f"{duration:.2f} s, {valid}")


def as_replayed(doc: dict, report) -> dict:
    """The plan ``doc`` with what the replay ``report`` (:func:`planner.checker.check_document`)
    found in place of what the file says: the verdict, the margins [-], the tension [N] and
    the replayed pose of the samples, and the check. A picture shows what the bed's own check
    says, never a file's claim (found by a hostile test: a plan edited to mu 0.05 and marked
    valid, re-hashed, was drawn "VALID" with a positive margin while the replay slips 87 mm)."""
    shown = dict(doc)
    shown["samples"] = {**doc["samples"], "margin": report.margin_per_sample,
                        "margin_with_fos": report.margin_fos_per_sample,
                        "tension": report.tensions, "p_replayed": report.p_replayed}
    shown["summary"] = {**doc.get("summary", {}), "valid": bool(report.valid),
                        "min_margin": report.min_margin,
                        "min_margin_with_fos": report.min_margin_with_fos,
                        "max_tension_n": report.max_tension_n}
    shown["check"] = report.to_dict()
    return shown

# ------------------------------------------------------------------------- figure
def plan_figure(doc: dict, path: str | Path) -> Path:
    """One PNG of the plan against time (see the module docstring); returns its path."""
    plt = pyplot()
    s = doc["samples"]
    t = np.asarray(s["t"], float)
    p = np.asarray(s["p"], float)
    pr = np.asarray(s["p_replayed"], float)
    q = np.asarray(s["q"], float)
    tension = np.asarray(s["tension"], float)
    margin = np.asarray(s["margin"], float)
    margin_fos = np.asarray(s["margin_with_fos"], float)
    summary = doc.get("summary", {})

    fig, axes = plt.subplots(3, 2, figsize=(12, 10), sharex=True)
    ax_c, ax_ang, ax_th, ax_g, ax_t, ax_m = axes.ravel()

    ax_c.plot(t, 1000 * p[:, 0], color="tab:blue", lw=1.8, label="x_c planned")
    ax_c.plot(t, 1000 * pr[:, 0], color="tab:blue", lw=1.2, ls="--", label="x_c replayed")
    ax_c.plot(t, 1000 * p[:, 1], color="tab:orange", lw=1.8, label="y_c planned")
    ax_c.plot(t, 1000 * pr[:, 1], color="tab:orange", lw=1.2, ls="--", label="y_c replayed")
    ax_c.set_ylabel("body centre [mm]")
    ax_c.set_title("(a) centre of the body x_c (across), y_c (height)")

    ax_ang.plot(t, np.degrees(p[:, 2]), color="tab:red", lw=1.8, label="phi planned")
    ax_ang.plot(t, np.degrees(pr[:, 2]), color="tab:red", lw=1.2, ls="--", label="phi replayed")
    ax_ang.plot(t, np.degrees(p[:, 3]), color="tab:green", lw=1.8, label="alpha planned")
    ax_ang.plot(t, np.degrees(pr[:, 3]), color="tab:green", lw=1.2, ls="--",
                label="alpha replayed")
    ax_ang.set_ylabel("angle [deg]")
    ax_ang.set_title("(b) inclination phi, angle between the sheet segments alpha")

    for i in range(2):
        ax_th.plot(t, np.degrees(q[:, i]), color=SIDE_COLOURS[i], lw=1.8,
                   label=f"theta{i + 1} (arm {i + 1})")
        ax_g.plot(t, np.degrees(q[:, 2 + i]), color=SIDE_COLOURS[i], lw=1.8,
                  label=f"gamma{i + 1} (roller {i + 1})")
    ax_th.set_ylabel("arm angle from +x [deg]")
    ax_th.set_title("(c) arm angles theta_i")
    ax_g.set_ylabel("roller angle on its arm [deg]")
    ax_g.set_title("(d) roller angles gamma_i (counter-clockwise positive)")

    ax_t.plot(t, tension[:, 0], color=SIDE_COLOURS[0], lw=1.8, label="T1 (left segment)")
    ax_t.plot(t, tension[:, 1], color=SIDE_COLOURS[1], lw=1.8, label="T2 (right segment)")
    ax_t.set_ylabel("sheet tension [N]")
    peak = summary.get("max_tension_n", float(np.max(tension)))
    ax_t.set_title(f"(e) tensions of the free segments (max {peak:.0f} N)")

    fos = doc.get("fos", 1.0)
    ax_m.plot(t, margin, color="tab:blue", lw=1.8, label=f"without FoS (mu = {doc.get('mu', '?')})")
    ax_m.plot(t, margin_fos, color="tab:orange", lw=1.8, label=f"with FoS {fos:g}")
    lo = min(float(np.min(margin_fos)), float(np.min(margin)), 0.0)
    hi = max(float(np.max(margin)), float(np.max(margin_fos)), 0.0)
    span = max(hi - lo, 1e-3)
    ax_m.set_ylim(lo - 0.15 * span, hi + 0.08 * span)
    ax_m.axhspan(lo - 1.0 * span, 0.0, color="red", alpha=0.12, lw=0,
                 label="slip (margin < 0)")
    ax_m.axhline(0.0, color="red", lw=1.6)
    for m in (margin, margin_fos):
        ax_m.fill_between(t, m, 0.0, where=m < 0, color="red", alpha=0.45, lw=0)
    ax_m.set_ylabel("no-slip margin [-]")
    ax_m.set_title(f"(f) no-slip margin (min {float(np.min(margin)):.3f}, "
                   f"with FoS {float(np.min(margin_fos)):.3f})")

    for ax in axes.ravel():
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="best")
        ax.set_xlim(t[0], t[-1])
    for ax in axes[-1]:
        ax.set_xlabel("time t [s]")
    fig.suptitle(f"Plan: {_header(doc)}", fontsize=13,
                 color="black" if summary.get("valid") else "darkred")
    fig.tight_layout()
    return save_figure(fig, path)


# ------------------------------------------------------------------------- animation
def frame_indices(n: int, max_frames: int) -> np.ndarray:
    """Sample indices of the animation frames: all ``n`` samples if ``n <= max_frames``,
    else ``max_frames`` evenly spread ones, the first and the last always included."""
    if n < 1:
        raise DataError("the plan has no samples", hint="re-create it with cradle plan")
    if max_frames >= n:
        return np.arange(n)
    if max_frames == 1:
        return np.array([n - 1])
    return np.round(np.linspace(0, n - 1, max_frames)).astype(int)


class _Scene:
    """The cross-section geometry of every frame, in world coordinates [m]."""

    def __init__(self, doc: dict, idx: np.ndarray):
        from .model.functions import BedModel
        from .params import Bed, Patient

        self.bed = Bed.from_mapping(doc["bed"], "bed")
        self.patient = Patient.from_mapping(doc["patient"], "patient")
        model = BedModel(self.bed)
        sheet = np.asarray(doc["sheet"], float)
        s = doc["samples"]
        self.t = np.asarray(s["t"], float)[idx]
        self.p = np.asarray(s["p"], float)[idx]
        self.q = np.asarray(s["q"], float)[idx]
        self.margin_fos = np.asarray(s["margin_with_fos"], float)[idx]
        self.duration = float(np.asarray(s["t"], float)[-1])
        geo = [model.geometry(pk, sheet, self.patient) for pk in self.p]
        self.B = np.array([g["B"] for g in geo])      # (k, 2, 2): frame, coordinate, side
        self.R = np.array([g["R"] for g in geo])
        self.E = np.array([g["E"] for g in geo])
        st = model.statics(self.p[:, 2], self.p[:, 3], self.patient)
        self.psi1 = np.atleast_1d(np.asarray(st.psi1, float))
        self.psi2 = np.atleast_1d(np.asarray(st.psi2, float))
        self.pivots = np.array([self.bed.pivot1, self.bed.pivot2])     # (side, coordinate)
        self.radii = (self.bed.roller1, self.bed.roller2)

    def body_points(self, k: int, psi) -> np.ndarray:
        """World points of eccentric angles ``psi`` on the body of frame ``k``, (2, m)."""
        xc, yc, phi, _ = self.p[k]
        c, s = math.cos(phi), math.sin(phi)
        bx = self.patient.a * np.cos(psi)
        by = self.patient.b * np.sin(psi)
        return np.vstack([xc + c * bx - s * by, yc + s * bx + c * by])

    def sheet_path(self, k: int) -> np.ndarray:
        """The sheet of frame ``k``, (2, m): E1 -> B1, around the lower side of the body
        (psi increasing from psi1 to psi2) to B2, then -> E2."""
        psi1, psi2 = float(self.psi1[k]), float(self.psi2[k])
        if psi2 < psi1:
            psi2 += 2 * math.pi
        arc = self.body_points(k, np.linspace(psi1, psi2, SHEET_ARC_POINTS))
        arc[:, 0] = self.B[k, :, 0]          # the drawn contacts are the model's own
        arc[:, -1] = self.B[k, :, 1]
        return np.hstack([self.E[k, :, :1], arc, self.E[k, :, 1:2]])

    def limits(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """Fixed axes limits covering the bed, the arms, rollers and body of every frame."""
        half = self.bed.width / 2
        top = self.bed.mattress_y
        r = max(self.radii)
        a = self.patient.a
        xs = [-half, half, *self.pivots[:, 0], *(self.R[:, 0, :].ravel() - r),
              *(self.R[:, 0, :].ravel() + r), *(self.p[:, 0] - a), *(self.p[:, 0] + a)]
        ys = [top - MATTRESS_DEPTH, *self.pivots[:, 1], *(self.R[:, 1, :].ravel() + r),
              *(self.p[:, 1] + a)]
        pad = 0.06
        return ((min(xs) - pad, max(xs) + pad), (min(ys) - pad, max(ys) + pad))


def plan_animation(doc: dict, path: str | Path, fps: int = 10, max_frames: int = 120) -> Path:
    """A GIF of the cross-section over the plan (see the module docstring); returns its path.

    At most ``max_frames`` frames (:func:`frame_indices`), shown at ``fps`` frames per
    second, 800 x 500 pixels. Written through a temporary file in the target folder and
    renamed, so a failure never leaves a partial GIF under the final name.
    """
    if not (isinstance(fps, (int, np.integer)) and fps >= 1):
        raise ParameterError("fps", fps, "must be an integer >= 1")
    if not (isinstance(max_frames, (int, np.integer)) and max_frames >= 1):
        raise ParameterError("max_frames", max_frames, "must be an integer >= 1")
    from .files import not_over_data, output_path, shareable

    gif_name(path)
    out = not_over_data(output_path(path, "the animation"), "the animation")  # nor over data
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".gif")
        shareable(fd)                      # mkstemp makes it 0600; a GIF is for sharing
        os.close(fd)
    except OSError as exc:
        raise DataError(f"cannot write {out}: {exc}", hint="choose a writable .gif path") from None

    try:
        idx = frame_indices(np.asarray(doc["samples"]["t"]).size, int(max_frames))
        scene = _Scene(doc, idx)
        _render(doc, scene, tmp, int(fps))
        os.replace(tmp, out)
    except OSError as exc:
        raise DataError(f"cannot write {out}: {exc}", hint="choose a writable .gif path") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


def gif_name(path) -> None:
    """Refuse (:class:`ParameterError`) an animation's file name that does not end in
    ``.gif``: the animation is always a GIF (found by a hostile test: ``--gif y.png`` and
    ``--gif y.mp4`` were written with GIF data under those names)."""
    if Path(str(path)).suffix.lower() != ".gif":
        raise ParameterError("--gif", str(path), "the animation is a GIF: give a file name "
                             "ending in .gif")


def _gif_writer(fps: int):
    """A :class:`matplotlib.animation.PillowWriter` that maps every frame to one shared
    palette (taken from the first, middle and last frames) before writing the GIF: the
    frames hold a few hundred colours, so this is faithful, keeps colours steady from frame
    to frame and is much faster than Pillow's adaptive palette per frame."""
    from matplotlib.animation import PillowWriter
    from PIL import Image

    class SharedPaletteWriter(PillowWriter):
        def finish(self):
            frames = self._frames
            if all(im.mode == "RGB" for im in frames):
                picks = [frames[0], frames[len(frames) // 2], frames[-1]]
                w, h = picks[0].size
                sheet = Image.new("RGB", (w, h * len(picks)))
                for j, im in enumerate(picks):
                    sheet.paste(im, (0, j * h))
                palette = sheet.quantize(colors=256, method=Image.Quantize.MEDIANCUT)
                self._frames = [im.quantize(palette=palette, dither=Image.Dither.NONE)
                                for im in frames]
            super().finish()

    return SharedPaletteWriter(fps=fps)


def _render(doc: dict, scene: _Scene, outfile: str, fps: int) -> None:
    plt = pyplot()
    fig = plt.figure(figsize=GIF_SIZE_IN, dpi=GIF_DPI)
    try:
        _draw_frames(doc, scene, fig, outfile, fps)
    finally:
        plt.close(fig)


def _draw_frames(doc: dict, scene: _Scene, fig, outfile: str, fps: int) -> None:
    from matplotlib.patches import Circle, Ellipse, Rectangle

    bed = scene.bed
    half = bed.width / 2
    top = bed.mattress_y
    (x0, x1), (y0, y1) = scene.limits()
    ax = fig.add_axes((0.08, 0.09, 0.9, 0.75))
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x across the bed [m]  (seen from the foot of the bed, roller 1 on the left)")
    ax.set_ylabel("height y [m]")
    ax.grid(True, alpha=0.2)

    # static: mattress, bed edges, pivots with their posts
    ax.add_patch(Rectangle((-half, top - MATTRESS_DEPTH), bed.width, MATTRESS_DEPTH,
                           facecolor="#d9d9d9", edgecolor="0.4", lw=1.0, zorder=1))
    ax.text(0.0, top - MATTRESS_DEPTH / 2, "mattress", ha="center", va="center",
            fontsize=9, color="0.3", zorder=2)
    for x in (-half, half):
        ax.plot([x, x], [top - MATTRESS_DEPTH, top + 0.05], color="0.25", lw=3,
                solid_capstyle="butt", zorder=2)
    for i, (mx, my) in enumerate(scene.pivots):
        ax.plot([mx, mx], [y0, my], color="0.6", lw=2, zorder=1)
        ax.plot(mx, my, "o", ms=8, mfc="white", mec="black", mew=1.5, zorder=6)
        ax.annotate(f"M{i + 1}", (mx, my), textcoords="offset points",
                    xytext=(-7 if i else 7, -13), ha="right" if i else "left", fontsize=9)

    # the body, the sheet and the contacts
    body = Ellipse((0, 0), 2 * scene.patient.a, 2 * scene.patient.b, angle=0.0,
                   facecolor=BODY_COLOUR, edgecolor="saddlebrown", lw=1.2, zorder=3,
                   label="body")
    ax.add_patch(body)
    axis_line, = ax.plot([], [], color="saddlebrown", lw=1.0, ls="-.", zorder=4,
                         label="major axis")
    centre_dot, = ax.plot([], [], "+", color="saddlebrown", ms=8, zorder=4)
    sheet_line, = ax.plot([], [], color=SHEET_COLOUR, lw=2.4, zorder=5,
                          solid_capstyle="round", label="sheet")
    contacts, = ax.plot([], [], "o", color="crimson", ms=6, zorder=7,
                        label="contacts B1, B2")
    contact_labels = [ax.text(0, 0, f"B{i + 1}", fontsize=9, color="crimson", zorder=8,
                              ha="right" if i == 0 else "left", va="top") for i in range(2)]

    # zoomed views of the rollers, below each pivot (a region no arm or sheet reaches)
    zooms = []
    for i in range(2):
        mx, my = scene.pivots[i]
        left, right = (x0 + 0.01, mx - 0.05) if i == 0 else (mx + 0.05, x1 - 0.01)
        size = min(right - left, my - 0.05 - (y0 + 0.01))
        if size < 0.1:              # no room beside this pivot: no zoom for this side
            zooms.append(None)
            continue
        if i == 1:
            left = right - size
        zax = ax.inset_axes((left, y0 + 0.01, size, size), transform=ax.transData, zorder=9)
        zax.set_aspect("equal", adjustable="datalim")
        zax.set_xticks([])
        zax.set_yticks([])
        zax.set_title(f"roller {i + 1} (zoom)", fontsize=8, pad=2)
        zooms.append(zax)

    def roller_artists(axes, i, lw_scale):
        arm, = axes.plot([], [], color=SIDE_COLOURS[i], lw=4 * lw_scale, alpha=0.8,
                         zorder=4, solid_capstyle="round", label=f"arm {i + 1}")
        roller = Circle((0, 0), scene.radii[i], facecolor="0.85", edgecolor=SHEET_COLOUR,
                        lw=2.0 * lw_scale, zorder=6)
        axes.add_patch(roller)
        mark, = axes.plot([], [], color="black", lw=1.5 * lw_scale, zorder=7)
        return arm, roller, mark

    main_rollers = [roller_artists(ax, i, 1.0) for i in range(2)]
    zoom_artists = []
    for i, z in enumerate(zooms):
        if z is None:
            zoom_artists.append(None)
            continue
        zoom_artists.append((
            *roller_artists(z, i, 1.6),
            z.plot([], [], color=SHEET_COLOUR, lw=3, zorder=5)[0],
            z.plot([], [], "o", color="gold", ms=5, mec="black", mew=0.8, zorder=8,
                   label="tangent points E1, E2 (zoom)")[0],
            z.text(0.03, 0.03, "", transform=z.transAxes, fontsize=7, va="bottom", zorder=9)))
    rlabels = [ax.text(0, 0, f"R{i + 1}", fontsize=9, ha="center", va="bottom", zorder=8)
               for i in range(2)]
    handles = [sheet_line, contacts, body, axis_line, main_rollers[0][0], main_rollers[1][0]]
    handles += [z[4] for z in zoom_artists if z is not None][:1]
    fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, 0.895),
               fontsize=8, ncol=len(handles), frameon=False, handlelength=1.6,
               columnspacing=1.0, handletextpad=0.5)

    fig.text(0.5, 0.975, _header(doc), ha="center", va="top", fontsize=12,
             color="black" if doc.get("summary", {}).get("valid") else "darkred")
    status = fig.text(0.5, 0.93, "", ha="center", va="top", fontsize=10.5)

    zoom_half = ZOOM_HALF_WIDTH
    writer = _gif_writer(fps)
    with writer.saving(fig, outfile, dpi=GIF_DPI):
        for k in range(len(scene.t)):
            xc, yc, phi, alpha = scene.p[k]
            body.set_center((xc, yc))
            body.set_angle(math.degrees(phi))
            ends = scene.body_points(k, np.array([0.0, math.pi]))
            axis_line.set_data(ends[0], ends[1])
            centre_dot.set_data([xc], [yc])
            path = scene.sheet_path(k)
            sheet_line.set_data(path[0], path[1])
            contacts.set_data(scene.B[k, 0, :], scene.B[k, 1, :])
            for i in range(2):
                B = scene.B[k, :, i]
                contact_labels[i].set_position((B[0] + (-0.015 if i == 0 else 0.015),
                                                B[1] - 0.01))
                R = scene.R[k, :, i]
                E = scene.E[k, :, i]
                M = scene.pivots[i]
                turn = scene.q[k, i] + scene.q[k, 2 + i]           # theta_i + gamma_i
                r = scene.radii[i]
                drawn = [main_rollers[i]]
                if zoom_artists[i] is not None:
                    drawn.append(zoom_artists[i][:3])
                for arm, roller, mark in drawn:
                    arm.set_data([M[0], R[0]], [M[1], R[1]])
                    roller.set_center((R[0], R[1]))
                    mark.set_data([R[0], R[0] + r * math.cos(turn)],
                                  [R[1], R[1] + r * math.sin(turn)])
                rlabels[i].set_position((R[0], R[1] + r + 0.01))
                if zoom_artists[i] is not None:
                    _, _, _, zsheet, ztangent, ztext = zoom_artists[i]
                    zsheet.set_data(path[0], path[1])
                    ztangent.set_data([E[0]], [E[1]])
                    zooms[i].set_xlim(R[0] - zoom_half, R[0] + zoom_half)
                    zooms[i].set_ylim(R[1] - zoom_half, R[1] + zoom_half)
                    ztext.set_text(f"\u03b8{i + 1}+\u03b3{i + 1} = {math.degrees(turn):.0f} deg")
            m = scene.margin_fos[k]
            status.set_text(f"t = {scene.t[k]:.2f} s of {scene.duration:.2f} s     "
                            f"phi = {math.degrees(phi):.1f} deg     "
                            f"alpha = {math.degrees(alpha):.1f} deg     "
                            f"no-slip margin with FoS = {m:+.3f}"
                            + ("  SLIP" if m < 0 else ""))
            status.set_color("darkred" if m < 0 else "black")
            writer.grab_frame()


__all__ = ["plan_figure", "plan_animation", "frame_indices", "task_label"]
