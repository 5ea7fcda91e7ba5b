"""`cradle show` (planner.show): the plan figure, the cross-section GIF and the CLI."""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image
from test_checker import _rehashed  # a plan edited and given a new checksum

from planner.cli import main
from planner.errors import DataError, ParameterError
from planner.model.functions import BedModel
from planner.params import Bed, Patient
from planner.show import GIF_DPI, GIF_SIZE_IN, _Scene, frame_indices, plan_animation, plan_figure, task_label

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
GIF_PIXELS = (int(GIF_SIZE_IN[0] * GIF_DPI), int(GIF_SIZE_IN[1] * GIF_DPI))


def test_frame_indices():
    assert frame_indices(5, 120).tolist() == [0, 1, 2, 3, 4]
    idx = frame_indices(678, 120)
    assert idx.size == 120 and idx[0] == 0 and idx[-1] == 677
    assert np.all(np.diff(idx) > 0)
    assert frame_indices(678, 1).tolist() == [677]
    assert frame_indices(10, 2).tolist() == [0, 9]


def test_task_label():
    assert task_label({"kind": "turn", "side": "left", "angle_deg": 30.0}) == "turn left 30 deg"
    assert task_label({"kind": "transfer", "dx": 0.1, "x_start": -0.05}) == \
        "transfer +100 mm from x = -50 mm"


def test_plan_figure(plan_doc, tmp_path):
    out = plan_figure(plan_doc, tmp_path / "sub" / "plan.png")
    assert out == tmp_path / "sub" / "plan.png"
    data = out.read_bytes()
    assert data[:8] == PNG_MAGIC
    assert 30_000 < len(data) < 3_000_000
    with Image.open(out) as im:
        w, h = im.size
    assert 1000 < w < 2000 and 900 < h < 1600      # 12 x 10 in at 120 dpi, cropped tight


def test_scene_geometry_matches_the_plan(plan_doc):
    """What the GIF draws is the model's geometry: rollers where the plan's arm angles put
    them, the sheet from E1 through B1, around the body's lower side, B2 to E2."""
    n = plan_doc["samples"]["t"].size
    idx = frame_indices(n, 6)
    scene = _Scene(plan_doc, idx)
    bed = Bed.from_mapping(plan_doc["bed"])
    q = plan_doc["samples"]["q"][idx]
    for i, (pivot, arm) in enumerate(((bed.pivot1, bed.arm1), (bed.pivot2, bed.arm2))):
        expect = np.array(pivot) + arm * np.c_[np.cos(q[:, i]), np.sin(q[:, i])]
        np.testing.assert_allclose(scene.R[:, :, i], expect, atol=1e-5)
        # E_i lies on roller i's circle
        dist = np.linalg.norm(scene.E[:, :, i] - scene.R[:, :, i], axis=1)
        np.testing.assert_allclose(dist, (bed.roller1, bed.roller2)[i], atol=1e-9)
    patient = Patient.from_mapping(plan_doc["patient"])
    for k in range(idx.size):
        path = scene.sheet_path(k)
        np.testing.assert_allclose(path[:, 0], scene.E[k, :, 0])
        np.testing.assert_allclose(path[:, -1], scene.E[k, :, 1])
        np.testing.assert_allclose(path[:, 1], scene.B[k, :, 0])
        np.testing.assert_allclose(path[:, -2], scene.B[k, :, 1])
        # the arc's ends are the model's contacts, and it passes below the centre
        arc = path[:, 1:-1]
        ends = scene.body_points(k, np.array([scene.psi1[k], scene.psi2[k]]))
        np.testing.assert_allclose(ends, scene.B[k], atol=1e-9)
        xc, yc = scene.p[k, :2]
        assert arc[1].min() < yc - 0.9 * patient.b
        # the straight part E_i -> B_i is tangent to roller i: perpendicular to R_i - E_i
        for i, (e, b) in enumerate(((path[:, 0], path[:, 1]), (path[:, -1], path[:, -2]))):
            u = (b - e) / np.linalg.norm(b - e)
            radial = scene.E[k, :, i] - scene.R[k, :, i]
            assert abs(u @ radial) / np.linalg.norm(radial) < 1e-6
    (x0, x1), (y0, y1) = scene.limits()
    assert x0 < -bed.width / 2 and x1 > bed.width / 2
    assert x0 < scene.R[:, 0, :].min() and x1 > scene.R[:, 0, :].max()
    assert y0 < bed.mattress_y and y1 > scene.R[:, 1, :].max()


def test_plan_animation(plan_doc, tmp_path):
    out = plan_animation(plan_doc, tmp_path / "plan.gif", fps=5, max_frames=7)
    assert out == tmp_path / "plan.gif"
    assert out.read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    with Image.open(out) as im:
        assert im.n_frames == min(7, plan_doc["samples"]["t"].size) == 7
        assert im.size == GIF_PIXELS == (800, 500)
        assert im.info["duration"] == 200          # 1000 / fps ms
        first = np.asarray(im.convert("RGB"), dtype=int)
        im.seek(im.n_frames - 1)
        last = np.asarray(im.convert("RGB"), dtype=int)
    assert np.abs(first - last).sum() > 0            # the body has turned
    assert not list(tmp_path.glob(".plan.gif.*"))     # no temporary file left


def test_animation_single_frame_is_the_end(plan_doc, tmp_path):
    out = plan_animation(plan_doc, tmp_path / "end.gif", max_frames=1)
    with Image.open(out) as im:
        assert im.n_frames == 1


@pytest.mark.parametrize("bad", [0, -3, 2.5])
def test_animation_refuses_bad_fps(plan_doc, tmp_path, bad):
    with pytest.raises(ParameterError):
        plan_animation(plan_doc, tmp_path / "x.gif", fps=bad, max_frames=2)
    assert not (tmp_path / "x.gif").exists()


def test_unwritable_paths_raise_data_error(plan_doc):
    with pytest.raises(DataError):
        plan_figure(plan_doc, "/proc/forbidden.png")
    with pytest.raises(DataError):
        plan_animation(plan_doc, "/proc/forbidden.gif", max_frames=2)


def test_cli_show(turn_plan_file, tmp_path, capsys):
    """``cradle show`` writes the picture and the animation, with ``--frames`` frames
    (the default, 120, is :func:`frame_indices`'s, tested above; 24 here: the CLI's wiring
    in a fifth of the time)."""
    png, gif = tmp_path / "cli.png", tmp_path / "cli.gif"
    assert main(["show", str(turn_plan_file), "-o", str(png), "--gif", str(gif), "--fps", "20",
                 "--frames", "24"]) == 0
    out = capsys.readouterr().out
    assert f"wrote {png}" in out and str(gif) in out
    assert png.read_bytes()[:8] == PNG_MAGIC
    with Image.open(gif) as im:
        assert im.n_frames == 24
        assert im.size == GIF_PIXELS


def test_cli_show_unwritable(turn_plan_file, capsys):
    assert main(["show", str(turn_plan_file), "-o", "/proc/forbidden.png"]) == DataError.exit_code
    err = capsys.readouterr().err     # refused before the replay and the drawing
    assert "cannot write the output /proc/forbidden.png" in err and "takes no new file" in err


def test_model_geometry_signature(plan_doc):
    """The contract show.py relies on: geometry() gives 2x2 B, R, E; statics() psi arrays."""
    model = BedModel(Bed.from_mapping(plan_doc["bed"]))
    patient = Patient.from_mapping(plan_doc["patient"])
    g = model.geometry(plan_doc["samples"]["p"][0], np.asarray(plan_doc["sheet"]), patient)
    assert {k: v.shape for k, v in g.items()} == {"B": (2, 2), "R": (2, 2), "E": (2, 2)}
    st = model.statics(plan_doc["samples"]["p"][:3, 2], plan_doc["samples"]["p"][:3, 3], patient)
    assert st.psi1.shape == st.psi2.shape == (3,)
    assert np.all(st.psi1 < -math.pi / 2) and np.all(st.psi2 > -math.pi / 2)


def _slippery_marked_valid(doc):
    from planner.planfile import fingerprint, plan_objects

    doc["patient"]["mu"] = doc["mu"] = 0.05
    doc["summary"]["valid"] = doc["check"]["valid"] = True
    patient, bed, _ = plan_objects(doc)
    doc["fingerprint"] = fingerprint(patient, bed)


def test_show_draws_the_replays_verdict_not_the_files(turn_plan_file, tmp_path, capsys,
                                                     monkeypatch):
    """Found by a hostile test: a plan edited to mu 0.05 and marked valid (re-hashed) was
    drawn "VALID" with the file's positive margin while its replay slips 87 mm; a good plan
    marked invalid was drawn "INVALID". show now draws the replay: exit 4 for the first,
    0 for the second, and says where the file and the replay disagree."""
    import planner.show as show

    drawn = []
    real = show.plan_figure
    monkeypatch.setattr(show, "plan_figure", lambda doc, path: drawn.append(doc) or real(doc, path))
    bad = _rehashed(turn_plan_file, tmp_path, "slippery", _slippery_marked_valid)
    capsys.readouterr()
    assert main(["show", str(bad), "-o", str(tmp_path / "bad.png")]) == 4
    err = capsys.readouterr().err
    assert "the file says VALID, its replay finds it INVALID" in err and "slip" in err
    assert (tmp_path / "bad.png").read_bytes()[:8] == PNG_MAGIC
    assert drawn[-1]["summary"]["valid"] is False
    assert drawn[-1]["summary"]["min_margin_with_fos"] < 0
    assert float(np.min(drawn[-1]["samples"]["margin_with_fos"])) < 0
    good = _rehashed(turn_plan_file, tmp_path, "good",
                          lambda d: d["summary"].update(valid=False))
    assert main(["show", str(good), "-o", str(tmp_path / "good.png")]) == 0
    assert "the file says INVALID, its replay finds it VALID" in capsys.readouterr().err
    assert drawn[-1]["summary"]["valid"] is True


def test_show_of_a_plan_with_a_missing_margin_draws_the_replays(turn_plan_file, tmp_path):
    """A null in the file's margins (the loader allows them) made show exit 70 (NaN axis
    limits); the margins drawn are the replay's."""
    out = _rehashed(turn_plan_file, tmp_path, "null_margin",
                         lambda d: d["samples"]["margin"].__setitem__(3, None))
    assert main(["show", str(out), "-o", str(tmp_path / "m.png")]) == 0
    assert (tmp_path / "m.png").read_bytes()[:8] == PNG_MAGIC


@pytest.mark.parametrize("name", ["y.png", "y.mp4", "anim"])
def test_an_animation_named_other_than_gif_is_refused(turn_plan_file, tmp_path, capsys, name):
    """Found by a hostile test: ``--gif y.png`` and ``--gif y.mp4`` were written with GIF
    data under those names. Refused before anything is written, exit 2."""
    png = tmp_path / "fig.png"
    code = main(["show", str(turn_plan_file), "-o", str(png), "--gif", str(tmp_path / name)])
    err = capsys.readouterr().err
    assert code == 2 and "the animation is a GIF" in err and len(err.splitlines()) == 1
    assert not png.exists() and not (tmp_path / name).exists()
