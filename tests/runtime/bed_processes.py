"""Helpers of the end-to-end tests over pseudo-terminals: ``cradle emulate`` and
``cradle execute`` as subprocesses (the console script of the venv), their first line,
their exit, the flight-recorder log."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

CRADLE = str(Path(sys.executable).with_name("cradle"))
"""The console script next to the interpreter running the tests (the venv's)."""
if not os.path.exists(CRADLE):  # pragma: no cover - tests run from another interpreter
    CRADLE = "/work/main/.venv/bin/cradle"
PATIENT_FILE = str(Path(__file__).with_name("data") / "patient-default.toml")
"""The default patient, the tests' plans' own, as an SI patient file: the serial bed is told
who is on it (``cradle execute`` and ``cradle schedule`` refuse to run on it without one)."""


HOME_AT_THE_DEFAULT_START_RAD = (0.97868, -0.97868)
"""The roller encoders' angles [rad] that ``cradle home`` records on an emulated bed at the
default turn's start (the patient supine at the centre; the emulator's rollers are the
model's absolute angles, its sheet taken as wound four turns there; checked by
``test_commissioning.py::test_home_records_the_roller_zero_atomically``)."""


def write_homing(log_folder, offset=HOME_AT_THE_DEFAULT_START_RAD) -> Path:
    """``homing.json`` in ``log_folder`` (the state folder) with the rollers' zero
    ``offset`` [rad]: the record ``cradle home`` writes on an emulated bed at the default
    turn's start. ``cradle execute`` and ``cradle schedule`` refuse a serial bed never
    homed."""
    folder = Path(log_folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "homing.json"
    path.write_text(json.dumps({"roller_offset_rad": [float(x) for x in offset]}))
    return path


def start_emulate(*args: str, timeout: float = 15.0):
    """Start ``cradle emulate ARGS``; return ``(process, tracker_path, motors_path)`` once
    its first line has arrived."""
    proc = subprocess.Popen([CRADLE, "emulate", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    line = read_line(proc, timeout)
    fields = dict(f.split("=", 1) for f in line.split())
    assert set(fields) == {"tracker", "motors"}, line
    return proc, fields["tracker"], fields["motors"]


def read_line(proc: subprocess.Popen, timeout: float) -> str:
    """The next stdout line of ``proc`` within ``timeout`` [s] (fails the test otherwise)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        r, _, _ = select.select([proc.stdout], [], [], 0.1)
        if r:
            line = proc.stdout.readline()
            if line:
                return line.rstrip("\n")
        if proc.poll() is not None:
            raise AssertionError(f"exited {proc.returncode}: {proc.stderr.read()}")
    proc.kill()
    raise AssertionError(f"no line within {timeout} s")


def stop_emulate(proc: subprocess.Popen, sig=signal.SIGTERM, timeout: float = 10.0):
    """Send ``sig``; return ``(exit code, seconds to exit, stdout rest, stderr)``."""
    t0 = time.monotonic()
    proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        raise AssertionError(f"no exit within {timeout} s after {sig!r}: {err}") from None
    return proc.returncode, time.monotonic() - t0, out, err


def final_state(out: str) -> dict:
    """The emulator's last line: ``{"stopped": {...}}``."""
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    assert lines, out
    return json.loads(lines[-1])["stopped"]


def execute_args(plan, tracker: str, motors: str, log=None, config=None) -> list[str]:
    args = [CRADLE, *(["--config", str(config)] if config is not None else []), "execute",
            str(plan), "--tracker", tracker, "--motors", motors, "--patient", PATIENT_FILE,
            "--json", "--yes"]
    if log is not None:
        args += ["--log", str(log)]
    return args


def run_execute(plan, tracker: str, motors: str, log=None, timeout: float = 40.0,
                config=None):
    """``cradle execute`` to its end (``config``: a cradle.toml): ``(exit code, summary or
    None, stderr, wall [s])``."""
    t0 = time.monotonic()
    p = subprocess.run(execute_args(plan, tracker, motors, log, config), capture_output=True,
                       text=True, timeout=timeout)
    try:
        summary = json.loads(p.stdout)
    except json.JSONDecodeError:
        summary = None
    return p.returncode, summary, p.stderr, time.monotonic() - t0


def read_log(path) -> list[dict]:
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def kill_quietly(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.communicate()
