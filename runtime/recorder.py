"""The flight recorder: every control tick appended to a JSON-lines log.

Each line is one JSON object (time, measured pose, estimated alpha, reference and commanded
joints, QP status and time, margin, supervisor state, faults). The file is line-buffered,
so every complete line reaches the operating system when it is written (a run killed with
SIGKILL loses nothing but a line being written, and its last line is at most one tick
old); it is fsync'ed to the disk every :data:`SYNC_INTERVAL_S` by a thread of its own, and
at the end. Never by the control loop: an fsync waits for the disk, and while another
process writes it took 128-618 ms on this machine (measured: 20 files of 200 MB written
beside a log of 100 lines a second; 0.5-0.8 ms without). From the loop that held a tick on
the serial bed beyond the motor controller's 100 ms watchdog (measured once in four runs of
the real-time tests: ``cradle schedule``'s turn held 185 ms at t = 1.0 s, the first fsync,
the watchdog tripped and the bed stopped).
:func:`read_log` reads such a file back, ignoring a truncated last line.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import stat
import threading
import time
from pathlib import Path

import numpy as np

from planner.errors import DataError
from planner.files import LOG_MAX_BYTES, output_path, read_input_text

SYNC_INTERVAL_S = 1.0
"""How often the log is forced to the disk (fsync) while running, by the recorder's own
thread [s]."""


def clean_record(obj):
    """``obj`` as plain JSON: arrays as lists, NumPy scalars as Python ones, non-finite
    numbers as null."""
    if isinstance(obj, dict):
        return {k: clean_record(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean_record(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return clean_record(obj.tolist())
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def _try_lock(fd: int) -> bool:
    """An exclusive advisory lock (``flock``) on ``fd`` without waiting: False when another
    open file holds one (a run writing that log now)."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    except OSError:      # a file system without locks: no protection, as before
        return True
    return True


def being_written(path: Path) -> bool:
    """Whether a cradle run holds ``path`` open as its log now (its lock, :func:`_open_log`)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError:
        return False
    try:
        return not _try_lock(fd)
    finally:
        os.close(fd)        # and with it the lock taken here


def _open_log(path: Path):
    """``path`` opened for writing, line-buffered, created or truncated; a pipe is refused
    (:class:`DataError`). Opened without blocking: measured before, ``--log FIFO`` without a
    reader hung in the open (SIGTERM and SIGINT did not end it, only SIGKILL), and with a
    reader the run would have been logged into the pipe. A device is written to (the
    command refuses one before anything moves, :func:`prepare_log`; ``/dev/full`` stands
    for a full disk here)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_NONBLOCK | os.O_CLOEXEC, 0o666)
    try:
        mode = os.fstat(fd).st_mode
        if stat.S_ISFIFO(mode):
            raise DataError(f"cannot write the log {path}: it is a pipe",
                            hint="give --log the name of a file")
        os.set_blocking(fd, True)
        if stat.S_ISREG(mode):
            if not _try_lock(fd):      # held until closed, or the process ends
                raise DataError(f"cannot write the log {path}: a cradle run is writing it now",
                                hint="give --log another name, or wait for that run to end")
            os.ftruncate(fd, 0)
        return os.fdopen(fd, "w", buffering=1)
    except BaseException:
        os.close(fd)
        raise


class FlightRecorder:
    """Appends records to ``path`` (created or truncated; never a pipe).

    A write or sync that fails (the disk full, a file-size limit, the medium gone) never
    raises: :attr:`error` names it (``cannot write the log <path>: <reason>``), and later
    records are dropped (the file keeps every complete line written before). The executor
    answers it with a controlled stop (a motion is not continued unrecorded, nor cut short
    by an exception: measured before, ``--log /dev/full`` ended ``cradle execute`` with
    an "internal error", exit 70). A failed fsync of the sync thread is named the same
    way, at the next :meth:`append`."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = _open_log(self.path)
        except OSError as exc:
            raise DataError(f"cannot write the log {self.path}: {exc}",
                            hint="choose a writable place for the log (--log, or a "
                                 "schedule's --log-dir)") from None
        self.lines = 0
        self.error: str | None = None
        self.syncs = 0
        """How many times the sync thread has forced the log to the disk."""
        self._fd = self._fh.fileno()
        self._lock = threading.Lock()      # the descriptor is not closed during an fsync
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._sync_every_interval, daemon=True,
                                        name="flight-recorder-sync")
        self._thread.start()

    def append(self, record: dict) -> None:
        """One record, as a line (line-buffered: it reaches the operating system now; the
        disk at the sync thread's next fsync)."""
        if self.error is not None:
            return
        try:
            self._fh.write(json.dumps(clean_record(record), separators=(",", ":")) + "\n")
        except OSError as exc:
            self._failed(exc)
            return
        self.lines += 1

    def _sync_every_interval(self) -> None:
        """The sync thread: every :data:`SYNC_INTERVAL_S`, fsync of what the lines written
        so far put into the file (each complete line was handed to the operating system by
        its write; the file object itself is left to the writing thread)."""
        from .operator_stop import leave_signals_to_the_main_thread

        leave_signals_to_the_main_thread()
        while not self._closing.wait(SYNC_INTERVAL_S):
            with self._lock:
                if self._closing.is_set() or self.error is not None:
                    return
                try:
                    os.fsync(self._fd)
                    self.syncs += 1
                except OSError as exc:
                    self._failed(exc)
                    return
                if not self._still_at_its_path():
                    return

    def _still_at_its_path(self) -> bool:
        """Whether the file written is still the one at :attr:`path` (a regular file's inode);
        if not — the file or its folder removed, or another put in its place — :attr:`error`
        says so, and the run answers it like a full disk (found by a hostile test: a
        schedule's log folder deleted mid-run, the programme went on writing its event log
        into a deleted file and ended "completed", exit 0, its log lost)."""
        try:
            mine = os.fstat(self._fd)
            if not stat.S_ISREG(mine.st_mode):
                return True
            there = os.stat(self.path)
            if (there.st_ino, there.st_dev) == (mine.st_ino, mine.st_dev):
                return True
        except OSError:
            pass
        self.error = (f"cannot write the log {self.path}: it was removed or replaced during "
                      "the run (its folder deleted?)")
        return False

    def sync(self) -> None:
        """Force what was written to the disk, now, in the calling thread (the end of a run;
        never from the control loop)."""
        if self._fh.closed or self.error is not None:
            return
        try:
            with self._lock:
                self._fh.flush()
                os.fsync(self._fd)
        except OSError as exc:
            self._failed(exc)
            return
        self._still_at_its_path()

    def close(self) -> None:
        """Stop the sync thread, force the log to the disk and close it."""
        if not self._fh.closed:
            self._closing.set()
            self._thread.join()
            self.sync()
            try:
                self._fh.close()
            except OSError as exc:     # what the failed write left in the buffer
                if self.error is None:
                    self._failed(exc)

    def _failed(self, exc: OSError) -> None:
        self.error = f"cannot write the log {self.path}: {exc.strerror or exc}"

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


TICK_FIELDS = {"t": "number", "p_ref": "pose", "p_meas": "pose?", "correction": "pose",
               "margin_est": "number?"}
"""The fields every tick record of an execution log holds, and their types (``?``: may be
null; a pose is a list of 4 finite numbers, a number is finite, true or false or a string
is never a number): what ``cradle replay`` reads. ``p_true``, ``slip_total``,
``margin_true``, ``halt_reason``, ``friction_needed`` and ``slip_detected`` are optional
(``cradle calibrate-mu`` reads the last two), and so are the measured joints ``q_meas`` (4
numbers, like a pose) and the freshness flags ``q_meas_fresh``, ``p_meas_fresh``
(``cradle plan --from-log`` reads them), and ``run_ended``, true on the run's own last
record (``cradle replay`` reads it: a log without it was cut, the process killed)."""
OPTIONAL_TICK_FIELDS = {"p_true": "pose", "slip_total": "number?", "margin_true": "number?",
                        "halt_reason": "string?", "friction_needed": "number?",
                        "slip_detected": "boolean", "q_meas": "pose?",
                        "q_meas_fresh": "boolean", "p_meas_fresh": "boolean",
                        "run_ended": "boolean"}


def is_number(v) -> bool:
    """A finite number, not a boolean (``True`` is an int in Python; ``1e999`` reads as
    infinity)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


LOG_NUMBER_MAX = 1e12
"""The largest magnitude of a number in a run log [-]: the recorder writes times (the wall
clock, about 2e9 s), poses, joints, margins and milliseconds, all far below it. Found by a
hostile test: a margin of 1e308 ended ``cradle replay`` as an internal error (exit 70, in
matplotlib), times of 1e300 s were printed as the run's length."""


def _plausible_number(v) -> bool:
    return is_number(v) and abs(v) <= LOG_NUMBER_MAX


def _type_error(value, kind: str) -> str | None:
    """Why ``value`` is not of ``kind`` (see :data:`TICK_FIELDS`), or None."""
    if kind.endswith("?"):
        if value is None:
            return None
        kind = kind[:-1]
    if kind == "number":
        if is_number(value) and not _plausible_number(value):
            return f"is beyond any value the recorder writes (|x| <= {LOG_NUMBER_MAX:g})"
        return None if is_number(value) else "must be a number" + (
            ", not a string" if isinstance(value, str) else
            " (finite)" if isinstance(value, float) else "")
    if kind == "string":
        return None if isinstance(value, str) else "must be a string"
    if kind == "boolean":
        return None if isinstance(value, bool) else "must be true or false"
    if not (isinstance(value, list) and len(value) == 4 and all(is_number(v) for v in value)):
        return "must be a list of 4 numbers (finite, none null)"
    if not all(_plausible_number(v) for v in value):
        return f"holds a number beyond any value the recorder writes (|x| <= {LOG_NUMBER_MAX:g})"
    return None


def _shown(value) -> str:
    """``value`` as the error names it: a string as it is, anything else as JSON."""
    return value if isinstance(value, str) else json.dumps(value)


def check_tick(rec: dict, where: str) -> None:
    """Refuse (:class:`DataError`) a tick record without the fields of :data:`TICK_FIELDS`
    or with a field of the wrong type."""
    for name, kind in (*TICK_FIELDS.items(), *OPTIONAL_TICK_FIELDS.items()):
        if name not in rec:
            if name in TICK_FIELDS:
                raise DataError(f"{where} has no field {name!r}",
                                hint="this is not a run log (cradle execute --log writes them)")
            continue
        why = _type_error(rec[name], kind)
        if why is not None:
            raise DataError(f"{where}: {name} = {_shown(rec[name])[:40]} {why}",
                            hint="the log is corrupted or not an execution log")


def _is_run_log(path: Path) -> bool:
    """Whether the first line of the regular file ``path`` is a tick record (read up to
    64 kB: a tick is about 1.2 kB)."""
    try:
        with open(path, "rb") as f:
            rec = json.loads(f.read(65536).split(b"\n", 1)[0], parse_constant=_no_constant)
        check_tick(rec, str(path))
    except (OSError, ValueError, RecursionError, TypeError, DataError):
        return False
    return isinstance(rec, dict)


def prepare_log(path: str | Path, plan: str | Path | None = None, say=None,
                option: str = "--log") -> Path:
    """Where a new run log ``path`` goes, checked before anything moves so that nothing is
    lost: refused (:class:`DataError`) if something other than a regular file is there (a
    device, a pipe, a socket, a directory), if it is ``plan`` (the plan file itself) or if
    it is a file that is not a run log (another input given by mistake); an existing run
    log is moved aside to a new name beside it, ``<stem>-<its time>[-n].jsonl``, and
    ``say`` (one line) names it. An empty file is written over. Measured before: ``--log
    plan.json`` replaced the plan by the log, and a second run with the same ``--log`` lost
    the first run's log."""
    out = output_path(path, "the log")
    try:
        st = out.stat()
    except FileNotFoundError:
        return out
    except OSError as exc:
        raise DataError(f"cannot write the log {path}: {exc.strerror or exc}",
                        hint="choose a writable --log path") from None
    try:
        is_plan = plan is not None and os.path.samefile(out, plan)
    except OSError:
        is_plan = False
    if is_plan:
        raise DataError(f"the log {path} is the plan file itself: writing the log there would "
                        "lose the plan", hint="give --log another name")
    if being_written(out):      # before anything is moved: that run's log stays its own
        raise DataError(f"the log {path} is being written by a cradle run now (another execute "
                        "or schedule on this bed?)", hint="give --log another name, or wait "
                        "for that run to end")
    if st.st_size == 0:
        return out
    if not _is_run_log(out):
        raise DataError(f"the log {path} exists and is not a run log: writing the log there "
                        "would lose it", hint=f"give {option} a new name, or move that file")
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(st.st_mtime))
    names = (out.with_name(f"{out.stem}-{stamp}{'' if n == 1 else f'-{n}'}{out.suffix}")
             for n in range(1, 1000))
    aside = next((a for a in names if not a.exists()), None)
    try:
        if aside is None:
            raise OSError("too many logs of the same time beside it")
        os.rename(out, aside)      # in one folder: the file itself, under its new name
    except OSError as exc:
        raise DataError(f"cannot move the previous log {out} aside: {exc.strerror or exc}",
                        hint="move it, or give --log a new name") from None
    if say is not None:
        say(f"the log {path} exists: the previous run's log is kept as {aside}")
    return out


class _NonFinite(ValueError):
    pass


def _no_constant(name: str):
    """The recorder writes a non-finite number as null: NaN or Infinity is corruption."""
    raise _NonFinite(name)


def _not_a_log(path: Path, text: str) -> None:
    """Name what ``path``, whose first line is not JSON, is when it is one JSON document (a
    plan: ``cradle calibrate-mu plan.json`` said "line 1 is not JSON; the log is
    corrupted"); return otherwise."""
    try:
        doc = json.loads(text)
    except (json.JSONDecodeError, RecursionError):
        return
    what = ("a plan file" if isinstance(doc, dict) and "samples" in doc and "sha256" in doc
            else "one JSON document")
    raise DataError(f"{path} is {what}, not a run log (JSON lines, one record a tick)",
                    hint="give the log written by cradle execute --log")


def read_log(path: str | Path, ticks: bool = False) -> list[dict]:
    """The records of a flight-recorder log; a truncated last line (a killed run) is
    ignored, any other unparsable line is an error, and so is a line that is not a JSON
    object. ``ticks``: the log of an execution, every record a tick (:func:`check_tick`) and
    its time advancing from each record to the next."""
    p = Path(path)
    text = read_input_text(p, "log", LOG_MAX_BYTES)
    lines = text.splitlines()
    out = []
    for i, line in enumerate(lines):
        try:
            rec = json.loads(line, parse_constant=_no_constant)
        except _NonFinite as exc:
            raise DataError(f"{p} line {i + 1} holds {exc}, which the recorder never writes",
                            hint="the log is corrupted") from None
        except (json.JSONDecodeError, RecursionError):
            if i == len(lines) - 1:
                break
            if i == 0:
                _not_a_log(p, text)
            raise DataError(f"{p} line {i + 1} is not JSON", hint="the log is corrupted") from None
        if not isinstance(rec, dict):
            raise DataError(f"{p} line {i + 1} is not a JSON object", hint="the log is corrupted")
        if ticks:
            check_tick(rec, f"{p} line {i + 1}")
            if out and "run" in rec:      # the executor writes it on the first tick only
                raise DataError(f"{p} line {i + 1} starts another run (a second header)",
                                hint="give each run's log as a file of its own (were two "
                                     "logs concatenated?)")
            if not out and rec["t"] < 0:
                raise DataError(f"{p} line {i + 1}: t = {rec['t']:g} s, before the run's "
                                "start (the recorder's times begin after 0)",
                                hint="the log is corrupted")
            if out and rec["t"] <= out[-1]["t"]:
                # (a tick is a control period after the one before; found by a hostile test:
                # a log of a run cut mid-motion, every time edited to 1.0 s, had no time span
                # to show the motion in, and plan --from-log took its end for at rest)
                raise DataError(f"{p} line {i + 1}: t = {rec['t']:g} s "
                                + ("runs backwards" if rec["t"] < out[-1]["t"] else
                                   "does not advance") + f" (after {out[-1]['t']:g} s)",
                                hint="the log is corrupted, or two logs were concatenated")
        out.append(rec)
    if not out:
        if lines and lines[-1].strip():
            # (found by a hostile test: one line of 100 000 '[' read "holds no records")
            raise DataError(f"{p} holds no records: its only line is not JSON (a cut "
                            "record, or not a run log)", hint="give the log written by "
                            "cradle execute --log")
        raise DataError(f"{p} holds no records", hint="was the run started?")
    return out
