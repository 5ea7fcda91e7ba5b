"""Reading the files a user hands to cradle: a plan, a TOML file (patient, bed, scenario,
configuration, schedule), a run log, a saved run.

Each is read through :func:`read_input_text`, which accepts a regular file of bounded size
only. A device, a FIFO or a directory given by mistake (``cradle check /dev/zero`` read
until the kernel killed it) and a file far larger than any cradle writes are refused with
a :class:`~planner.errors.DataError` that names the path and the reason, before anything
is read into memory.
"""

from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path

from .errors import DataError

MiB = 1024 * 1024
PLAN_MAX_BYTES = 256 * MiB
"""Largest plan file read [bytes]: a 6.8 s turn sampled at 100 Hz is 0.5 MB, so this is
room for plans hundreds of times longer."""
TOML_MAX_BYTES = 4 * MiB
"""Largest TOML file read [bytes] (patients, beds, scenarios and schedules are a few kB)."""
TOML_MAX_DEPTH = 32
"""Deepest nesting of tables, arrays and dotted keys read from a TOML file (cradle's nest 3
deep; a key of 10 000 dotted parts took tomllib 400 MB, one of 100 000 parts more memory
than the machine had, arrays nested 100 000 deep exhausted Python's recursion)."""
LOG_MAX_BYTES = 2048 * MiB
"""Largest run log or saved run read [bytes]: the recorder writes about 1.2 kB a tick, so
this is about four and a half hours at 100 Hz."""


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISFIFO(mode):
        return "a pipe"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def read_input_text(path: str | Path, what: str, max_bytes: int) -> str:
    """The UTF-8 text of the input file ``path``: a regular file (symbolic links followed)
    of at most ``max_bytes`` bytes. ``what`` names the kind of file in the errors ("plan
    file", "log", ...). Raises :class:`DataError`: not found, not a regular file, too
    large, unreadable or not UTF-8 text."""
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise DataError(f"{what} not found: {p}", hint="check the path") from None
    except OSError as exc:
        raise DataError(f"cannot read {what} {p}: {exc.strerror or exc}",
                        hint="check the path and its permissions") from None
    if not stat.S_ISREG(st.st_mode):
        raise DataError(f"{p} is {_kind(st.st_mode)}, not a {what}",
                        hint=f"give the path of a {what}")
    too_large = DataError(
        f"{p} is larger than any {what} cradle writes (more than {max_bytes / MiB:.0f} MiB)",
        hint=f"check that this is a {what}")
    if st.st_size > max_bytes:
        raise too_large
    try:
        with open(p, "rb") as f:
            data = f.read(max_bytes + 1)
    except OSError as exc:
        raise DataError(f"cannot read {what} {p}: {exc.strerror or exc}",
                        hint="check the file and its permissions") from None
    if len(data) > max_bytes:       # it grew since the stat
        raise too_large
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DataError(f"{p} is not a {what}: not UTF-8 text (byte {exc.start})",
                        hint=f"check that this is a {what}") from None


def output_path(path: str | Path, what: str) -> Path:
    """Where a file that cradle writes (a plan, a picture, a table) goes: ``path``, or the
    file a symbolic link there points to (the link is kept); a :class:`DataError` naming the
    path if something other than a regular file is there (a device, a pipe, a directory).

    Every output is written to a temporary file beside it and renamed over it (a crash
    leaves the old file or none). Measured before: ``cradle plan ... -o /dev/full`` run as
    root replaced the device node with the plan ("VALID plan written to /dev/full", exit
    0); ``-o /dev/null`` would have replaced ``/dev/null``."""
    if not str(path).strip():
        raise DataError(f"cannot write {what}: no file name given", hint="give the name of a file")
    out = Path(path)
    try:
        if out.is_symlink():
            out = out.resolve()
        st = out.stat()
    except FileNotFoundError:
        _writable_folder(out, what, path)
        return out
    except OSError as exc:
        raise DataError(f"cannot write {what} {path}: {exc}",
                        hint="choose a writable path") from None
    if not stat.S_ISREG(st.st_mode):
        raise DataError(f"cannot write {what} {path}: it is {_kind(st.st_mode)}",
                        hint="give the name of a file")
    return out


def not_over_data(path: Path, what: str) -> Path:
    """``path``, unless a file there holds what cradle reads: a plan or a run log (JSON, its
    first character ``{``) or a parameter file (``.toml``); then a :class:`DataError`. For
    the outputs that are not plans (pictures, animations, tables): found by a hostile test,
    ``cradle show p.json -o z.png --gif p.json`` replaced the plan it had just read by the
    animation, and ``slip-curve --csv run.jsonl`` a run log by the table (exit 0)."""
    try:
        if path.is_file() and path.stat().st_size > 0:
            with path.open("rb") as fh:
                head = fh.read(64).lstrip()
            if head.startswith(b"{") or path.suffix.lower() == ".toml":
                raise DataError(f"cannot write {what} over {path}: it holds a plan, a run log "
                                "or parameters, which would be lost",
                                hint=f"give {what} another name")
    except OSError:
        pass        # unreadable: the write itself says why
    return path


def temporary_beside(path: Path) -> Path:
    """The temporary name an output is written under before it is renamed to ``path``: in
    its folder, hidden, of this process, with ``path``'s own suffix (the picture's format
    follows the suffix; ``.out.123.part`` for ``-o out`` made matplotlib refuse the format
    'part')."""
    return path.with_name(f".{path.stem}-{os.getpid()}-part{path.suffix}")


def _writable_folder(out: Path, what: str, path) -> None:
    """Refuse (:class:`DataError`) a new file ``out`` whose folder exists but takes no new
    file, found by making and removing one there (permissions alone do not tell: as root,
    ``-o /proc/x`` was refused only after the whole plan had been computed, naming a
    temporary file). A folder that does not exist yet is made by the writer: then the
    nearest folder above it that exists is probed (found by a hostile test: ``-o
    <read-only folder>/sub/x.json`` was refused only after the plan had been computed)."""
    refused = folder_refusing_files(out.parent)
    if refused is not None:
        folder, why = refused
        raise DataError(f"cannot write {what} {path}: " + (
            f"{folder} is not a folder" if why is None else
            f"the folder {folder} takes no new file ({why})"), hint="choose a writable folder")


def folder_refusing_files(folder: Path) -> tuple[Path, str | None] | None:
    """Whether new files can be made in ``folder``, or (not there yet) in the nearest folder
    above it that exists, found by making and removing one there: None if they can, else
    ``(that folder, why)``, ``why`` None where what exists there is not a folder. The
    outputs' check (:func:`output_path`) and ``cradle schedule``'s ``--log-dir``."""
    folder = Path(folder)
    if not folder.is_dir():
        folder = next((a for a in folder.parents if a.exists()), Path("."))
        if not folder.is_dir():
            return folder, None
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".cradle-probe-")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        return folder, str(exc.strerror or exc)
    return None


def shareable(fd: int) -> None:
    """Give the file open on ``fd`` the permissions a new file gets here (``0666`` less
    the umask): a temporary file from :func:`tempfile.mkstemp` is ``0600``, and a plan or a
    picture renamed from it would be readable by its author only."""
    umask = os.umask(0)
    os.umask(umask)
    os.fchmod(fd, 0o666 & ~umask)
