"""The bed's configuration (runtime.config) and the refusal of a plan made for another
patient or bed (cradle execute --patient)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from planner.errors import DataError, ParameterError
from planner.params import Bed
from runtime.cli import main
from runtime.config import BedConfig, search_paths
from runtime.supervisor import SupervisorConfig

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
PROFILE = (EXAMPLES / "patient-adult.toml").read_text()


def profile(tmp: Path, name: str, **changes) -> Path:
    text = PROFILE
    for key, value in changes.items():
        lines = [f"{key} = {value!r}" if ln.split("=")[0].strip() == key else ln
                 for ln in text.splitlines()]
        text = "\n".join(lines).replace("'", '"') + "\n"
    out = tmp / name
    out.write_text(text)
    return out


def test_search_order(tmp_path):
    cwd, xdg, home = tmp_path / "cwd", tmp_path / "xdg", tmp_path / "home"
    for d in (cwd, xdg / "cradle", home / ".config" / "cradle"):
        d.mkdir(parents=True)
    assert search_paths(cwd, {"XDG_CONFIG_HOME": str(xdg)}) == [
        cwd / "cradle.toml", xdg / "cradle" / "cradle.toml"]
    assert search_paths(cwd, {"HOME": str(home)})[1] == home / ".config" / "cradle" / "cradle.toml"
    assert BedConfig.load(cwd=cwd, env={"HOME": str(home)}).path is None      # defaults
    (home / ".config" / "cradle" / "cradle.toml").write_text("log_folder = 'logs'\n")
    cfg = BedConfig.load(cwd=cwd, env={"HOME": str(home)})
    assert cfg.log_folder == (home / ".config" / "cradle" / "logs").resolve()
    (cwd / "cradle.toml").write_text("[serial]\ntracker = '/dev/ttyUSB0'\n")
    cfg = BedConfig.load(cwd=cwd, env={"HOME": str(home)})
    assert cfg.path == cwd / "cradle.toml" and cfg.serial.tracker == "/dev/ttyUSB0"


def test_every_table(tmp_path):
    f = tmp_path / "bed.toml"
    f.write_text("""patient = "p.toml"
log_folder = "/var/log/cradle"
[bed]
arm1 = 0.62
sheet_wrap_deg = 1440
[serial]
tracker = "/dev/ttyUSB0"
tracker_baud = 57600
motors = "/dev/ttyUSB1"
motor_retries = 3
[tracker]
full_scale_in = 72
mount = [0.0, 0.1]
[tracker.calibration]
phi_sign = -1
[supervisor]
max_pose_error_m = 0.02
start_tolerance_deg = 2.0
""")
    cfg = BedConfig.load(f)
    assert cfg.bed == Bed(arm1=0.62) and cfg.bed_configured
    assert cfg.patient == tmp_path.resolve() / "p.toml"
    assert cfg.log_folder == Path("/var/log/cradle")
    # the motor controller's rate when none is given: the driver's 1 000 000 baud
    # (docs/protocol.md; this test had asserted 115200, at which the controller is silent)
    assert cfg.serial.bed_kwargs() == {"tracker_baudrate": 57600, "motor_baudrate": 1_000_000,
                                       "motor_retries": 3}
    assert cfg.tracker.full_scale_in == 72 and cfg.tracker.mount == (0.0, 0.1)
    assert cfg.tracker.calibration.phi_sign == -1
    assert cfg.supervisor == SupervisorConfig(max_pose_error_m=0.02,
                                              start_tolerance_rad=math.radians(2.0))


@pytest.mark.parametrize("text,name", [
    ("colour = 'red'\n", "bed.toml.colour"),
    ("[serial]\nport = '/dev/ttyS0'\n", "bed.toml.serial.port"),
    ("[bed]\narm = 0.6\n", "bed.toml.bed.arm"),
    ("[tracker]\nfull_scale_in = 48\n", "bed.toml.tracker.full_scale_in"),
    ("[tracker.calibration]\nspin = 1\n", "bed.toml.tracker.calibration.tracker calibration"),
    ("[supervisor]\nmax_pose_error = 0.02\n", "bed.toml.supervisor.max_pose_error"),
    ("[serial]\ntracker_baud = 'fast'\n", "bed.toml.serial.tracker_baud"),
    # an internal error (OverflowError in the serial driver) before: a hostile test
    ("[serial]\ntracker_baud = 3000000000\n", "bed.toml.serial.tracker_baud"),
    ("[serial]\nmotors_baud = 99999999999\n", "bed.toml.serial.motors_baud"),
])
def test_strict_keys_and_values(tmp_path, text, name):
    f = tmp_path / "bed.toml"
    f.write_text(text)
    with pytest.raises(ParameterError) as exc:
        BedConfig.load(f)
    assert exc.value.name == name and exc.value.exit_code == 2


@pytest.mark.parametrize("text,name,words", [
    ("[supervisor]\nstart_tolerance_rad = 3\n", "supervisor.start_tolerance_rad",
     "degrees given as radians"),
    ("[supervisor]\nmax_pose_error_m = 15\n", "supervisor.max_pose_error_m",
     "millimetres given as metres"),
    ("[supervisor]\nstart_tolerance_m = 10\n", "supervisor.start_tolerance_m", "0.001 to 0.03 m"),
    ("[supervisor]\nmax_pose_error_rad = 3\n", "supervisor.max_pose_error_rad", "0.5 to 15 deg"),
    ("[supervisor]\nstart_tolerance_deg = 30\n", "supervisor.start_tolerance_deg", "0.2 to 10 deg"),
    ("[supervisor]\nmin_margin = -1\n", "supervisor.min_margin", "0 to 0.5"),
    ("[supervisor]\ntracker_timeout_s = 0\n", "supervisor.tracker_timeout_s", "0.02 to 1 s"),
    ("[tracker]\nmount = [0, 110]\n", "tracker.mount[1]", "millimetres given as metres"),
    ("[tracker]\nlatency_s = 20\n", "tracker.latency_s", "milliseconds given as seconds"),
    ("[serial]\nmotor_timeout_s = 5\n", "serial.motor_timeout_s", "milliseconds given as seconds"),
    ("[supervisor]\nstart_tolerance_deg = 3\nstart_tolerance_rad = 3\n",
     "supervisor.start_tolerance_deg", "not both"),
])
def test_implausible_thresholds_are_refused_naming_the_unit(tmp_path, text, name, words):
    """Found by a hostile test: degrees and millimetres typed into radian and metre keys of
    [supervisor] loosened its checks until a supine patient was tilted by a plan that started
    30 degrees away; a mount in millimetres, a latency or a reply timeout in milliseconds were
    taken as metres and seconds (a silent controller unseen for 20 s)."""
    f = tmp_path / "bed.toml"
    f.write_text(text)
    with pytest.raises(ParameterError) as exc:
        BedConfig.load(f)
    assert exc.value.name == f"bed.toml.{name}" and words in exc.value.reason
    assert exc.value.exit_code == 2


def test_missing_given_file(tmp_path):
    with pytest.raises(DataError, match="configuration file not found"):
        BedConfig.load(tmp_path / "nope.toml")


def test_a_folder_where_the_configuration_file_is_looked_for_is_refused(tmp_path):
    """Found by a hostile test: a folder named cradle.toml in the working directory was
    passed over and the user's file (or the defaults) used without a word."""
    cwd, home = tmp_path / "cwd", tmp_path / "home"
    (cwd / "cradle.toml").mkdir(parents=True)
    (home / ".config" / "cradle").mkdir(parents=True)
    (home / ".config" / "cradle" / "cradle.toml").write_text("log_folder = 'logs'\n")
    with pytest.raises(DataError, match="is not a file") as info:
        BedConfig.load(cwd=cwd, env={"HOME": str(home)})
    assert str(cwd / "cradle.toml") in info.value.one_line() and info.value.exit_code == 2


@pytest.fixture(scope="module")
def plan_mu04(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ident")
    prof = profile(tmp, "mu04.toml", mu=0.4)
    out = tmp / "turn.json"
    assert main(["plan", "turn", "--patient", str(prof), "--knots", "40", "-o", str(out),
                 "--json"]) == 0
    return tmp, prof, out


def test_plan_for_another_patient_refused_naming_mu(plan_mu04, capsys):
    tmp, own, plan = plan_mu04
    other = profile(tmp, "mu02.toml", mu=0.2)
    capsys.readouterr()
    assert main(["execute", str(plan), "--patient", str(other), "--json"]) == 4
    err = capsys.readouterr().err
    assert "refused before anything moved" in err and "mu: plan 0.4, patient 0.2" in err
    assert main(["execute", str(plan), "--patient", str(own), "--json"]) == 0


def test_refusal_names_the_id_the_measurement_and_the_bed(plan_mu04, capsys):
    tmp, _, plan = plan_mu04
    other = profile(tmp, "other.toml", id="W9-B9-0001", mu=0.4, chest_width_cm=38.0)
    (tmp / "cradle.toml").write_text(f"patient = '{other}'\n[bed]\narm1 = 0.61\n")
    capsys.readouterr()
    assert main(["--config", str(tmp / "cradle.toml"), "execute", str(plan)]) == 4
    err = capsys.readouterr().err
    assert "patient id: the plan is for 'W3-B2-0417', the patient is 'W9-B9-0001'" in err
    assert "chest_width_cm: plan 36, patient 38" in err and "arm1 plan 0.6, this bed 0.61" in err


def test_plan_uses_the_configured_patient_and_bed(tmp_path, capsys):
    prof = profile(tmp_path, "cur.toml", id="CUR-1")
    (tmp_path / "cradle.toml").write_text(f"patient = '{prof}'\n[bed]\narm1 = 0.6\n")
    out = tmp_path / "p.json"
    assert main(["--config", str(tmp_path / "cradle.toml"), "plan", "turn", "--knots", "40",
                 "-o", str(out), "--json"]) == 0
    from planner import Plan

    assert Plan.load(out).patient_id == "CUR-1"


def test_example_configuration_loads():
    cfg = BedConfig.load(EXAMPLES / "cradle.toml")
    assert cfg.patient == (EXAMPLES / "patient-adult.toml").resolve()
    assert cfg.bed == Bed() and cfg.serial.motors == "/dev/ttyUSB1"


def test_a_plan_naming_no_patient_is_refused_for_an_identified_one(tmp_path, capsys):
    """Found by a hostile test: a plan made without a patient profile (or with its id
    deleted) ran for any identified patient whose numbers it matched, the default 75 kg
    adult among them. The patient's id must be the plan's."""
    prof = profile(tmp_path, "adult.toml")          # the default adult's numbers, with an id
    plan = tmp_path / "anonymous.json"
    assert main(["plan", "turn", "--knots", "40", "-o", str(plan), "--json"]) == 0
    capsys.readouterr()
    assert main(["execute", str(plan), "--patient", str(prof), "--json"]) == 4
    err = capsys.readouterr().err
    assert "patient id: the plan names no patient, the patient is 'W3-B2-0417'" in err


def test_the_serial_bed_needs_to_be_told_who_is_on_it(turn_plan_file, capsys):
    """Found by a hostile test: without a patient given or configured, the serial bed
    checked a plan against its own patient, and ran a plan for a patient of mu 0.5 on one
    of mu 0.2 (the dry run saying it kept a factor of safety of 1.5; the sheet slid 64 mm).
    Now both execute (and its dry run) and schedule refuse, exit 2, before any port is
    opened (these ports do not exist)."""
    for argv in (["execute", str(turn_plan_file), "--tracker", "/nonexistent/t", "--motors",
                  "/nonexistent/m", "--yes"],
                 ["execute", str(turn_plan_file), "--device", "serial", "--dry-run"],
                 ["schedule", str(EXAMPLES / "schedule_thesis.toml"), "--tracker",
                  "/nonexistent/t", "--motors", "/nonexistent/m", "--yes"]):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert "on the serial bed needs to know who is on it" in err and "--patient" in err


def test_a_patient_given_over_the_configured_one_is_warned_of(plan_mu04, capsys):
    """Found by a hostile test: --patient silently replaced cradle.toml's current patient,
    so that a plan refused for the configured patient ran once another file was given."""
    tmp, own, plan = plan_mu04
    other = profile(tmp, "configured.toml", id="W9-B9-0001")
    (tmp / "current.toml").write_text(f"patient = '{other}'\n")
    capsys.readouterr()
    assert main(["--config", str(tmp / "current.toml"), "execute", str(plan),
                 "--patient", str(own), "--json"]) == 0
    warned = capsys.readouterr().err
    assert "is not the configured current patient" in warned
    assert "W3-B2-0417" in warned and "W9-B9-0001" in warned


def test_loosened_thresholds_and_limits_are_warned_of_at_execute(tmp_path, capsys):
    """Found by a hostile test: cradle.toml could loosen a supervisor threshold to the end
    of its range (an edge distance of 0, a tracker timeout of 1 s) and a plan could carry
    ten loosened limits (its "0 limit violations" judged against them), each without a
    word at execute. Each is now a warning naming the value and the default; and the
    range's own end in degrees, 15 deg, is taken (it read 14.999999999999998 and was
    refused)."""
    (tmp_path / "loose.toml").write_text("phi_rate_deg = 8\n")
    plan = tmp_path / "loose.json"
    assert main(["plan", "turn", "--knots", "40", "--limits", str(tmp_path / "loose.toml"),
                 "-o", str(plan), "--json"]) == 0
    cfg = tmp_path / "cradle.toml"
    cfg.write_text("[supervisor]\nmin_edge_distance = 0\ntracker_timeout_s = 1.0\n"
                   "max_pose_error_deg = 15\n")
    capsys.readouterr()
    assert main(["--config", str(cfg), "execute", str(plan), "--json"]) == 0
    warned = capsys.readouterr().err.splitlines()
    assert any("supervisor.min_edge_distance = 0 m (the default 0.015 m)" in w for w in warned)
    assert any("supervisor.tracker_timeout_s = 1 s (the default 0.1 s)" in w for w in warned)
    assert any("supervisor.max_pose_error_deg = 15 deg (the default 6 deg)" in w
               for w in warned)
    assert any("the plan's limits: limits.phi_rate" in w for w in warned), warned
    assert BedConfig.load(cfg).supervisor.max_pose_error_rad == pytest.approx(math.radians(15))
    assert SupervisorConfig().less_conservative() == []


def test_check_and_show_say_when_the_plan_is_not_for_the_configured_patient(plan_mu04, capsys):
    """Found by a hostile test: with cradle.toml's current patient of mu 0.2, cradle check
    and cradle show judged a plan for mu 0.4 "VALID" by its own patient, its margins those
    of mu 0.4, without a word. The verdict stays the plan's own (exit 0), and a warning
    says that it is not for the configured patient and that execute refuses it."""
    tmp, _, plan = plan_mu04
    configured = profile(tmp, "configured-mu02.toml", mu=0.2)
    cfg = tmp / "configured.toml"
    cfg.write_text(f"patient = '{configured}'\n")
    capsys.readouterr()
    assert main(["--config", str(cfg), "check", str(plan)]) == 0
    err = capsys.readouterr().err
    assert "is not for the configured current patient" in err and "mu: plan 0.4, patient 0.2" in err
    assert main(["--config", str(cfg), "show", str(plan), "-o", str(tmp / "p.png")]) == 0
    assert "cradle execute refuses it" in capsys.readouterr().err
    assert main(["check", str(plan)]) == 0 and capsys.readouterr().err == ""
