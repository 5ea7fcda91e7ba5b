"""The bed on its serial ports (runtime.serial_bed.SerialBed), end to end through real
pseudo-terminals against the emulated bed (runtime.emulate): ``cradle emulate`` and
``cradle execute --tracker --motors`` as processes for the nominal turn; the emulator in
this process (so that faults are injected at a known moment) and ``cradle execute`` as a
process for the faults: the tracker's cable pulled, the controller gone silent, the
executor killed (the controller's watchdog).

The run is real time (6.8 s of plan + 2 s of settling): each end-to-end test takes about
10 s. What these tests measured on a loaded 2-core machine is printed with ``-s``.
"""

from __future__ import annotations

import json
import math
import subprocess
import time

import numpy as np
import pytest
from cradle_in_process import run_cradle

from runtime.executor import SETTLE_S
from runtime.serial_bed import SerialBed

from bed_processes import (
    PATIENT_FILE,
    execute_args,
    final_state,
    kill_quietly,
    read_log,
    run_execute,
    start_emulate,
    stop_emulate,
)

TICK = 0.01
RETRIES_S = 4 * 0.02            # the motor driver's 4 attempts of 20 ms
WATCHDOG_S = 0.1


def pose_error(p, goal):
    return 1e3 * math.hypot(p[0] - goal[0], p[1] - goal[1]), math.degrees(abs(p[2] - goal[2]))


def wait_for(cond, timeout, what):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.002)
    raise AssertionError(f"timed out waiting for {what}")


def set_targets(emu) -> int:
    return emu.controller.stats.requests["SET_TARGETS"]


# ------------------------------------------------------------------ SerialBed alone
def first_sample(bed: SerialBed, timeout=1.0):
    end = bed.now() + timeout
    while bed.now() < end:
        s = bed.read_tracker()
        if s is not None:
            return s
        bed.wait_until(bed.now() + TICK)
    raise AssertionError("no tracker sample")


def test_serial_bed_reads_commands_and_holds(emulator):
    emu = emulator
    with SerialBed(emu.tracker_path, emu.motors_path) as bed:
        s = first_sample(bed)
        x, y, phi = emu.plant.tracker.sensor_pose(emu.p_true)
        assert abs(s.x - x) < 2e-4 and abs(s.y - y) < 2e-4 and abs(s.phi - phi) < 1e-3
        assert 0 <= bed.now() - s.t < 0.1                      # the host's clock
        enc = bed.read_encoders()
        assert 0 <= bed.now() - enc.t < 0.01
        assert np.allclose(enc.q, emu.plant.motors.q, atol=1e-3)
        assert not emu.controller.enabled                     # enabled at the first command
        t0 = bed.now()
        for k in range(1, 31):                                # 0.3 s of ticks
            bed.wait_until(t0 + k * TICK)
            bed.command(enc.q + np.array([0.01, 0, 0, 0]), np.zeros(4))
        ticks_late = bed.now() - (t0 + 30 * TICK)
        assert emu.controller.enabled and bed.commands_sent == 30
        assert abs(bed.read_encoders().q[0] - enc.q[0] - 0.01) < 2e-3
        later = bed.read_tracker()
        assert later.t > s.t                                  # the stream goes on
        bed.hold()
        assert emu.controller.stopped and emu.controller.holding
        assert bed.faults == []
    bed.close()                                               # idempotent
    assert not emu.controller.enabled                         # close disables
    assert ticks_late < 0.02


class FakeExecutor:
    class supervisor:
        reasons: list = []

        @classmethod
        def request_stop(cls, reason):
            cls.reasons.append(reason)


def test_tracker_lost_is_a_recorded_fault_and_a_stop_request(emulator):
    """After the cable is pulled nothing raises: read_tracker returns the last good sample
    (it gets stale), the fault is recorded and a stop requested from the supervisor."""
    emu = emulator
    FakeExecutor.supervisor.reasons = []
    with SerialBed(emu.tracker_path, emu.motors_path) as bed:
        bed.tick_hook(FakeExecutor, 0.0)
        last = first_sample(bed)
        bed.wait_until(bed.now() + 0.05)
        last = bed.read_tracker()
        emu.pull_tracker_cable()
        t_pull = bed.now()
        bed.wait_until(bed.now() + 0.03)
        again = bed.read_tracker()
        assert again == last or again.t < t_pull               # nothing new after the pull
        assert [f["error"] for f in bed.faults] == ["TrackerLost"]
        assert bed.faults[0]["t"] - t_pull < 0.01
        assert len(FakeExecutor.supervisor.reasons) == 1
        assert FakeExecutor.supervisor.reasons[0].startswith("tracker fault: tracker lost on")
        assert bed.read_tracker() == again and len(bed.faults) == 1
        bed.command(bed.read_encoders().q, np.zeros(4))        # the motors still work
        assert bed.commands_sent == 1
        bed.hold()


def test_hold_disables_the_drives_at_rest_so_the_watchdog_never_trips(emulator):
    """hold() (the end of every run) stops the motors and, once the joints are at rest,
    disables the drives itself: nothing the host does afterwards (closing its log, writing
    its summary) can leave enabled drives unfed for the controller's 100 ms watchdog."""
    emu = emulator
    with SerialBed(emu.tracker_path, emu.motors_path) as bed:
        q = bed.read_encoders().q
        for k in range(50):       # a small move and its end held, as a controlled stop ends
            bed.command(q + np.array([0.0, 0.0, 0.002 * min(k, 20), 0.0]), np.zeros(4))
            bed.wait_until(bed.now() + 0.01)
        assert emu.controller.enabled
        bed.hold()
        assert not emu.controller.enabled and not bed.enabled
        assert emu.controller.speed_at_disable is not None
        assert emu.controller.speed_at_disable < 1e-3
        time.sleep(0.3)                           # the host busy elsewhere, the bed quiet
        assert not emu.controller.watchdog_tripped and not bed.faults


def test_silent_controller_is_a_bounded_fault(emulator):
    """A silent controller: read_encoders returns the last reading after the driver's
    bounded retries; afterwards no command is sent (no more waiting); nothing raises."""
    emu = emulator
    with SerialBed(emu.tracker_path, emu.motors_path) as bed:
        enc = bed.read_encoders()
        bed.command(enc.q, np.zeros(4))
        emu.silence_controller()
        t0 = time.monotonic()
        again = bed.read_encoders()
        dt = time.monotonic() - t0
        assert again is enc
        assert RETRIES_S <= dt < RETRIES_S + 0.03, dt
        assert [f["error"] for f in bed.faults] == ["ControllerUnavailable"]
        assert "after 4 attempts" in bed.faults[0]["message"]
        t0 = time.monotonic()
        bed.command(enc.q, np.zeros(4))
        assert bed.read_encoders() is enc
        assert time.monotonic() - t0 < 0.005                  # not commanded again
        t0 = time.monotonic()
        bed.hold()                                            # one bounded STOP
        assert time.monotonic() - t0 < RETRIES_S + 0.03
        assert len(bed.faults) == 1
        wait_for(lambda: emu.controller.watchdog_tripped, 0.5, "the watchdog")


def test_watchdog_trip_is_a_rejected_command(emulator):
    """More than 100 ms without a command: the controller holds by itself and refuses the
    next target (CommandRejected WATCHDOG_TRIPPED): a fault, not an exception."""
    emu = emulator
    with SerialBed(emu.tracker_path, emu.motors_path) as bed:
        q = bed.read_encoders().q
        bed.command(q, np.zeros(4))
        time.sleep(0.15)
        bed.command(q, np.zeros(4))
        assert emu.controller.watchdog_tripped
        assert [f["error"] for f in bed.faults] == ["CommandRejected"]
        assert "WATCHDOG_TRIPPED" in bed.faults[0]["message"]
        assert not bed.motors_ok


# ------------------------------------------------------------------ the CLI

@pytest.mark.parametrize("extra, word", [
    (["--tracker", "/dev/null"], "--motors"),
    (["--bed", "serial", "--motors", "/dev/null"], "--tracker"),
    (["--tracker", "/dev/null", "--motors", "/dev/null", "--scenario", "s.toml"], "--scenario"),
    # was taken for the serial bed, then asked for the other port (a hostile test)
    (["--device", "sim", "--tracker", "/dev/null"], "--device"),
    (["--device", "sim", "--motors", "/dev/null", "--dry-run"], "--device"),
])
def test_execute_serial_argument_errors(turn_plan_file, extra, word):
    code, out, err = run_cradle(["execute", str(turn_plan_file), "--json", "--patient",
                                 PATIENT_FILE, *extra])
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and word in err and "Traceback" not in err


def test_execute_on_missing_ports_is_one_line(turn_plan_file, emulator, tmp_path):
    """A port that cannot be opened: one line, exit 2 (a bad argument), nothing moved."""
    missing = str(tmp_path / "no-such-port")
    for tracker, motors, word in ((missing, emulator.motors_path, "cannot open the tracker port"),
                                  (emulator.tracker_path, missing, "motor controller on")):
        code, out, err = run_cradle(["execute", str(turn_plan_file), "--tracker", tracker,
                                     "--motors", motors, "--json", "--yes",
                                     "--patient", PATIENT_FILE])
        assert code == 2 and out == ""
        assert err.count("\n") == 1 and word in err and missing in err, err
    assert not emulator.controller.enabled


# ------------------------------------------------------------------ end to end
DEMO_TOML = """\
[patient]
a_factor = 1.1
b_factor = 1.1
mu_factor = 0.9

[tracker]
noise_pos_m = 0.0005
noise_phi_deg = 0.1

[[disturbance]]
kind = "phi_perturbation"
t_start = 3.0
duration = 1.0
moment_nm = 6.0
"""


@pytest.mark.slow
def test_execute_turn_through_ptys_on_the_demo_scenario(turn_plan_file, plan_doc, tmp_path):
    """The default turn, the whole loop through the OS's serial layer, under ``cradle emulate
    --scenario`` with the demo's mismatch (10 % larger patient, 10 % less friction), tracker
    noise and a push mid-turn: completes (exit 0) in real time, every tick of the plan and
    its settling run; the measured and the true final pose within 3 mm and 1 deg of the goal,
    without slip; the watchdog never trips; the emulator ends on SIGTERM with exit 0. (One
    run for what were two tests, the nominal turn and this one: 11 s of real time each.)"""
    sc = tmp_path / "demo.toml"
    sc.write_text(DEMO_TOML)
    proc, tracker, motors = start_emulate("--plan", str(turn_plan_file), "--scenario", str(sc))
    try:
        code, s, err, wall = run_execute(turn_plan_file, tracker, motors)
        ecode, _, out, eerr = stop_emulate(proc)
    finally:
        kill_quietly(proc)
    assert code == 0, err
    assert ecode == 0, eerr
    state = final_state(out)
    true_mm, true_deg = pose_error(state["p_true"], plan_doc["samples"]["p"][-1])
    print(f"\nserial turn, demo scenario: {wall:.1f} s wall, final error measured "
          f"{s['final_error_mm']:.3f} mm {s['final_error_deg']:.3f} deg, true {true_mm:.3f} mm "
          f"{true_deg:.3f} deg, slip {1e3 * state['slip_total_m']:.3f} mm; tick p50 "
          f"{s['tick_p50_ms']:.2f} ms p99 {s['tick_p99_ms']:.2f} ms; real-time factor "
          f"{s['realtime_factor']:.3f}; emulator physics overruns {state['physics_overruns']}")
    assert not s["halted"] and s["limit_violations"] == 0
    # the real bed does not measure the patient's slip: not reported as 0 (found by a
    # hostile test: a serial run whose patient slid 30 mm reported "slip 0.000 mm")
    assert s["max_slip_mm"] is None
    assert s["ticks"] == int(round(plan_doc["samples"]["t"][-1] / TICK)) + int(round(SETTLE_S / TICK))
    assert s["final_error_mm"] < 3.0 and s["final_error_deg"] < 1.0
    assert true_mm < 3.0 and true_deg < 1.0
    assert 0.8 < s["realtime_factor"] < 1.05
    assert state["slip_total_m"] < 0.5e-3
    assert state["watchdog_trips"] == 0 and state["physics_errors"] == 0
    assert state["requests"]["SET_TARGETS"] >= s["ticks"]   # (a retry after a late reply counts twice)
    assert state["requests"]["STOP"] == 1 and state["requests"]["DISABLE"] == 1


@pytest.mark.slow
def test_a_slip_on_the_serial_bed_is_stopped_towards_margin_and_re_planned(turn_plan_file,
                                                                          plan_doc, tmp_path):
    """The demo's scenario with 35 % of the planned friction behind the serial protocols:
    the slip is detected from the tracker and the encoders read over the ports, the stop
    turns the joints towards more margin, the re-planning process (lowered priority) plans
    the largest turn the estimate allows, and the bed completes it; the emulator's own
    figures: the sheet slid no more than on the virtual bed (22-23 mm there), its motors
    never missed the watchdog (before the re-planning process was written to by a thread of
    its own, the relief request waited 4.1 s in the control loop for the busy worker, the
    watchdog tripped and the bed stopped)."""
    sc = tmp_path / "slip35.toml"
    sc.write_text(DEMO_TOML.replace("mu_factor = 0.9", "mu_factor = 0.35"))
    log = tmp_path / "run.jsonl"
    proc, tracker, motors = start_emulate("--plan", str(turn_plan_file), "--scenario", str(sc))
    try:
        code, s, err, _ = run_execute(turn_plan_file, tracker, motors, log=log, timeout=90.0)
        ecode, _, out, eerr = stop_emulate(proc)
    finally:
        kill_quietly(proc)
    assert code == 0, (err, s and s.get("halt_reason"))
    assert ecode == 0, eerr
    assert s["slip_detected"] is True and s["outcome"] == "replanned" and s["replans"] == 1
    assert s["mu_estimate"] == pytest.approx(0.35 * plan_doc["patient"]["mu"], rel=0.10)
    assert "the largest turn the estimate allows" in s["replan_notes"][0]
    assert s["limit_violations"] == 0 and s["final_error_mm"] < 3.0
    states = [r["state"] for r in read_log(log)]
    assert "stopping" in states and states[-1] == "tracking"
    state = final_state(out)
    assert 0.010 < state["slip_total_m"] < 0.030
    assert state["watchdog_trips"] == 0


@pytest.mark.slow
def test_a_tracker_pulled_while_the_bed_holds_for_a_re_plan_keeps_it_stopped(turn_plan_file,
                                                                             tmp_path):
    """After a slip (35 % of the planned friction, through the ports) the tracker's cable is
    pulled while the bed holds for the re-plan (SIGUSR1 to ``cradle emulate``): the re-plan
    is not used, the bed stays stopped and says why (exit 5), nothing moves after the hold,
    and the controller's watchdog never trips."""
    import signal

    sc = tmp_path / "slip35.toml"
    sc.write_text(DEMO_TOML.replace("mu_factor = 0.9", "mu_factor = 0.35"))
    log = tmp_path / "run.jsonl"
    proc, tracker, motors = start_emulate("--plan", str(turn_plan_file), "--scenario", str(sc))
    execute = subprocess.Popen(execute_args(turn_plan_file, tracker, motors, log),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        pulled = False
        end = time.monotonic() + 60.0
        while not pulled and time.monotonic() < end and execute.poll() is None:
            lines = log.read_text().splitlines() if log.exists() else []
            if any('"holding (re-planning)"' in line for line in lines[-3:]):
                proc.send_signal(signal.SIGUSR1)
                pulled = True
            time.sleep(0.002)
        out, err = execute.communicate(timeout=60)
        ecode, _, eout, eerr = stop_emulate(proc)
    finally:
        kill_quietly(execute)
        kill_quietly(proc)
    assert pulled, err
    assert execute.returncode == 5, err
    s = json.loads(out)
    assert s["slip_detected"] is True and s["replans"] == 0 and s["outcome"] == "stopped"
    assert "tracker" in s["replan_refused"] and "plan the rest by hand" in s["halt_reason"]
    rows = read_log(log)
    q = np.array([r["q_cmd"] for r in rows if r["state"] != "tracking"][-5:])
    assert np.abs(q - q[0]).max() < 1e-12
    state = final_state(eout)
    assert state["watchdog_trips"] == 0 and not state["enabled"]


def start_execute(plan, emu, log):
    return subprocess.Popen(execute_args(plan, emu.tracker_path, emu.motors_path, log),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.slow
def test_tracker_cable_pulled_mid_turn(turn_plan_file, emulator, tmp_path):
    """The tracker's pty hung up 3 s into the turn: a controlled stop within two ticks,
    exit 5, the reason in the log; the motors are stopped by the host (no watchdog trip)."""
    emu, log = emulator, tmp_path / "run.jsonl"
    proc = start_execute(turn_plan_file, emu, log)
    try:
        wait_for(lambda: set_targets(emu) >= 300, 15.0, "300 ticks")
        t_pull = time.time()
        emu.pull_tracker_cable()
        out, err = proc.communicate(timeout=15.0)
    finally:
        kill_quietly(proc)
    assert proc.returncode == 5, err
    assert "Traceback" not in err and err == ""
    recs = read_log(log)
    after = [i for i, r in enumerate(recs) if r["wall"] > t_pull]
    first_stop = next(i for i, r in enumerate(recs) if r["state"] == "stopping")
    ticks = first_stop - after[0] + 1          # ticks ended after the pull, up to the stop's
    delay = recs[first_stop]["wall"] - t_pull
    reason = recs[first_stop]["halt_reason"]
    print(f"\ntracker pulled at plan t = {recs[after[0]]['t']:.2f} s: controlled stop in tick "
          f"{ticks} after it, {1e3 * delay:.1f} ms; reason: {reason}")
    assert ticks <= 2 and delay < 2 * TICK + 0.03
    assert reason.startswith("tracker fault: tracker lost on " + emu.tracker_path)
    assert all(r["halt_reason"] == reason for r in recs[first_stop:])
    assert recs[-1]["state"] == "stopping"
    assert emu.controller.stats.watchdog_trips == 0
    assert emu.controller.stats.requests["STOP"] == 1
    v = emu.snapshot()["v"]
    assert max(abs(x) for x in v) < 1e-3


@pytest.mark.slow
def test_controller_silent_mid_turn(turn_plan_file, emulator, tmp_path):
    """The controller stops answering 3 s into the turn: the driver gives up after its
    bounded retries (4 x 20 ms), the run ends in a controlled stop (exit 5) with the reason
    in the log, and the controller's own watchdog holds the motors 100 ms after the last
    request it accepted."""
    emu, log = emulator, tmp_path / "run.jsonl"
    proc = start_execute(turn_plan_file, emu, log)
    try:
        wait_for(lambda: set_targets(emu) >= 300, 15.0, "300 ticks")
        before = dict(emu.controller.stats.requests)
        t_silent = time.time()
        emu.silence_controller()
        out, err = proc.communicate(timeout=15.0)
    finally:
        kill_quietly(proc)
    assert proc.returncode == 5, err
    assert "Traceback" not in err and err == ""
    after = emu.controller.stats.requests
    attempts = {k: after[k] - before.get(k, 0) for k in after if after[k] != before.get(k, 0)}
    recs = read_log(log)
    first_stop = next(i for i, r in enumerate(recs) if r["state"] == "stopping")
    reason = recs[first_stop]["halt_reason"]
    stop_delay = recs[first_stop]["wall"] - t_silent
    c = emu.controller
    trip = c.tripped_at - c.last_valid_at
    print(f"\ncontroller silent: requests after it {attempts}; controlled stop "
          f"{1e3 * stop_delay:.0f} ms later; reason: {reason}; watchdog tripped "
          f"{1e3 * trip:.1f} ms after the last accepted request")
    assert attempts.pop("STOP") == 4                     # hold(): one bounded STOP, 4 attempts
    # the failed request: 4 attempts (plus at most one answered just before the silence)
    assert 4 in attempts.values() and sum(attempts.values()) <= 5
    assert reason.startswith("motors fault: motor controller on " + emu.motors_path)
    assert "unavailable" in reason and "after 4 attempts" in reason
    assert RETRIES_S <= stop_delay < RETRIES_S + 2 * TICK + 0.05
    assert recs[-1]["state"] == "stopping"
    assert c.watchdog_tripped and c.stats.watchdog_trips == 1
    assert WATCHDOG_S <= trip < WATCHDOG_S + 0.03


@pytest.mark.slow
def test_killed_executor_is_stopped_by_the_watchdog(turn_plan_file, emulator, tmp_path):
    """SIGKILL to the executor mid-turn: the emulated controller's watchdog holds the
    motors within 100 ms (+ a margin) of the last command; they decelerate (within the
    servo's acceleration limit) and come to rest."""
    emu = emulator
    proc = start_execute(turn_plan_file, emu, tmp_path / "run.jsonl")
    try:
        wait_for(lambda: set_targets(emu) >= 200, 15.0, "200 ticks")
        v_moving = np.abs(emu.snapshot()["v"]).max()
        proc.kill()
        t_kill = time.monotonic()
        proc.communicate(timeout=5.0)
    finally:
        kill_quietly(proc)
    c = emu.controller
    trace = []                                    # (time after the kill, max |v|)
    while time.monotonic() - t_kill < 1.5:
        trace.append((time.monotonic() - t_kill, float(np.abs(emu.snapshot()["v"]).max())))
        time.sleep(0.002)
    assert c.watchdog_tripped
    trip_after_kill = c.tripped_at - t_kill
    trip_after_last = c.tripped_at - c.last_valid_at
    slow = next(t for t, v in trace if t > trip_after_kill and v < 0.1 * v_moving)
    rest = next(t for t, v in trace if t > trip_after_kill and v < 1e-4)
    print(f"\nexecutor killed while the joints moved at up to {v_moving:.3f} rad/s: watchdog "
          f"tripped {1e3 * trip_after_last:.1f} ms after the last accepted request "
          f"({1e3 * trip_after_kill:.1f} ms after the kill); the joints below 10 % of that "
          f"speed {1e3 * slow:.0f} ms and at rest (< 1e-4 rad/s) {1e3 * rest:.0f} ms after "
          "the kill (the servo's acceleration limit and lag)")
    assert proc.returncode == -9
    assert v_moving > 1e-3                        # it was moving
    assert WATCHDOG_S <= trip_after_last < WATCHDOG_S + 0.03
    assert trip_after_kill < WATCHDOG_S + 0.03
    assert c.holding and c.stats.watchdog_trips == 1
    assert all(v <= 1.01 * v_moving for t, v in trace if t > trip_after_kill)
    assert slow < trip_after_kill + 0.4 and rest < 1.2


@pytest.mark.slow
def test_sigint_is_an_operator_stop_on_the_serial_bed(turn_plan_file, emulator, tmp_path):
    """Two SIGINTs 50 ms apart to cradle execute on the serial bed mid-turn: the controlled
    stop runs to its end (the second does not skip it; exit 5, the reason in the summary
    and the log, the last commands at rest), and the drives are disabled only once the
    joints are at rest; the host stopped them (no watchdog trip)."""
    import signal as _signal

    emu = emulator
    log = tmp_path / "run.jsonl"
    proc = start_execute(turn_plan_file, emu, log)
    try:
        wait_for(lambda: set_targets(emu) >= 150, 30.0, "150 ticks")
        proc.send_signal(_signal.SIGINT)
        time.sleep(0.05)
        proc.send_signal(_signal.SIGINT)
        out, err = proc.communicate(timeout=20.0)
    finally:
        kill_quietly(proc)
    assert proc.returncode == 5, err
    summary = json.loads(out)
    assert summary["halt_reason"] == "operator stop (SIGINT)"
    recs = read_log(log)
    assert recs[-1]["state"] == "stopping"
    assert recs[-1]["halt_reason"] == "operator stop (SIGINT)"
    q = np.array([r["q_cmd"] for r in recs])
    assert np.all(np.abs(q[-1] - q[-2]) < 1e-9)
    k = next(i for i, r in enumerate(recs) if r["state"] == "stopping")
    assert recs[-1]["t"] - recs[k]["t"] > 0.2          # the stop ran on past the 2nd SIGINT
    c = emu.controller
    assert not c.watchdog_tripped
    assert c.speed_at_disable is not None and c.speed_at_disable < 1e-3


@pytest.mark.slow
def test_lost_tracker_records_are_counted_in_the_summary(turn_plan_file, emulator, tmp_path):
    """A noisy tracker line (bytes dropped, doubled, phasing bits flipped): the driver
    resynchronises, the run completes, and the --json summary counts the records lost
    (at least one; a fault can cost two records: the one it hit and, when the phase is
    found again only at the next phasing byte or the plausibility gate drops the next,
    that one too; and the stream may start or end mid-record). The motor link gets a 50 ms
    reply timeout here ([serial] motor_timeout_s): this test is about the tracker line, and
    with the default 20 ms the controller emulated in the test process missed it now and then
    under the suite's load (READ_SENSORS unanswered 4 times: 4 of about 60 runs; the motor
    link's own timing is tested by test_controller_silent_mid_turn and the driver's tests)."""
    emu = emulator
    emu.tracker.set_faults(p_drop=0.002, p_dup=0.001, p_flip=0.001)
    config = tmp_path / "cradle.toml"
    config.write_text("[serial]\nmotor_timeout_s = 0.05\n")
    code, s, err, _ = run_execute(turn_plan_file, emu.tracker_path, emu.motors_path,
                                  config=config)
    assert code == 0, (err, s and {k: s.get(k) for k in ("halt_reason", "outcome",
                                                         "tracker_records_lost")})
    tr = emu.tracker
    injected = tr.bytes_dropped + tr.bytes_flipped + tr.bytes_duplicated + tr.overruns
    print(f"\ntracker faults injected {injected}, records lost {s['tracker_records_lost']} "
          f"of {tr.records_sent}")
    assert 1 <= s["tracker_records_lost"] <= 2 * injected + 2
    assert "qp_failures_by_status" in s


def test_one_port_for_the_tracker_and_the_motors_is_refused_before_opening(tmp_path):
    """``--tracker P --motors P`` (a port typed twice): a parameter error naming both roles,
    before either port is opened (with the ports' lock the second open would otherwise
    say another program holds it); a link to the same port is the same port."""
    from planner.errors import ParameterError
    from runtime.serial_bed import SerialBed

    link = tmp_path / "ttyLINK"
    link.symlink_to("/dev/ttyS0")
    for motors in ("/dev/ttyS0", str(link)):
        with pytest.raises(ParameterError, match="is the tracker's port too") as info:
            SerialBed("/dev/ttyS0", motors)
        assert info.value.exit_code == 2
