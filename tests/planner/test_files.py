"""planner.files: the bounded reader of every input file."""

from __future__ import annotations

import pytest

from planner.errors import DataError
from planner.files import read_input_text


def test_a_regular_file_is_read_whole(tmp_path):
    f = tmp_path / "a.toml"
    f.write_text("mu = 0.2\n# é\n", encoding="utf-8")
    assert read_input_text(f, "patient file", 1000) == "mu = 0.2\n# é\n"


def test_a_file_larger_than_the_bound_is_refused_before_it_is_read(tmp_path):
    f = tmp_path / "big.json"
    f.write_bytes(b"x" * 101)
    with pytest.raises(DataError) as info:
        read_input_text(f, "plan file", 100)
    assert "larger than any plan file cradle writes" in str(info.value)
    assert info.value.exit_code == 2
    assert read_input_text(f, "plan file", 101) == "x" * 101


def test_a_missing_file_is_named(tmp_path):
    with pytest.raises(DataError) as info:
        read_input_text(tmp_path / "nope.json", "plan file", 100)
    assert str(info.value).startswith(f"plan file not found: {tmp_path / 'nope.json'}")


def test_a_symbolic_link_to_a_file_is_followed_and_one_to_a_directory_is_refused(tmp_path):
    (tmp_path / "real.toml").write_text("a = 1\n")
    (tmp_path / "link.toml").symlink_to(tmp_path / "real.toml")
    assert read_input_text(tmp_path / "link.toml", "bed file", 100) == "a = 1\n"
    (tmp_path / "dirlink").symlink_to(tmp_path)
    with pytest.raises(DataError, match="is a directory, not a bed file"):
        read_input_text(tmp_path / "dirlink", "bed file", 100)


def test_an_unreadable_file_is_named_with_the_reason(tmp_path):
    import os

    f = tmp_path / "locked.json"
    f.write_text("{}")
    f.chmod(0)
    try:
        if os.access(f, os.R_OK):
            pytest.skip("running as a user who reads any file (root)")
        with pytest.raises(DataError, match="cannot read plan file .*[Pp]ermission denied"):
            read_input_text(f, "plan file", 100)
    finally:
        f.chmod(0o600)


# ---------------------------------------------------------------- what cradle writes
def _special_files(tmp_path):
    """A pipe, and (as root, who may make one) a character device like ``/dev/null``, in
    ``tmp_path``: where a regression would do its damage, not in ``/dev``."""
    import os

    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    out = [("a pipe", fifo)]
    if os.geteuid() == 0:
        dev = tmp_path / "null"
        os.mknod(dev, 0o666 | __import__("stat").S_IFCHR, os.makedev(1, 3))
        out.append(("a device", dev))
    return out


def test_a_plan_is_never_written_over_a_device_or_a_pipe(tmp_path, turn_plan):
    """``cradle plan -o /dev/null`` run as root replaced ``/dev/null`` by the plan (the
    atomic rename put a regular file where the device node was; measured with
    ``/dev/full``: "VALID plan written", exit 0). Refused now, the node left as it was."""
    import stat

    from planner import planfile

    for kind, path in _special_files(tmp_path):
        mode = path.stat().st_mode
        with pytest.raises(DataError, match=f"cannot write plan {path}: it is {kind}"):
            planfile.save(turn_plan.doc, path)
        assert path.stat().st_mode == mode and not stat.S_ISREG(path.stat().st_mode)
    with pytest.raises(DataError, match="it is a directory"):
        planfile.save(turn_plan.doc, tmp_path)


def test_cradle_plan_refuses_a_device_before_it_plans(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    fifo = _special_files(tmp_path)[0][1]
    cradle = str(Path(sys.executable).with_name("cradle"))
    p = subprocess.run([cradle, "plan", "turn", "-o", str(fifo)], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2
    assert p.stderr.strip() == (f"cradle plan: error: cannot write plan {fifo}: it is a pipe; "
                                "give the name of a file")


def test_pictures_and_tables_are_never_written_over_a_pipe(tmp_path):
    from planner.commandline import write_csv
    from planner.plots import pyplot, save_figure

    fifo = _special_files(tmp_path)[0][1]
    with pytest.raises(DataError, match="it is a pipe"):
        write_csv(fifo, ["a"], [[1]])
    with pytest.raises(DataError, match="it is a pipe"):
        save_figure(pyplot().figure(), fifo)


def test_a_plan_written_through_a_link_keeps_the_link_and_is_shareable(tmp_path, turn_plan):
    """Through a symbolic link: the file it points to is written, the link stays; the plan
    gets the permissions of a new file (0666 less the umask), not the temporary file's
    0600 (another user on the bed's computer could not read it)."""
    import os

    from planner import planfile

    target, link = tmp_path / "real.json", tmp_path / "link.json"
    link.symlink_to(target)
    out = planfile.save(turn_plan.doc, link)
    assert link.is_symlink() and out == target.resolve()
    assert planfile.load(link)["sha256"] == planfile.load(target)["sha256"]
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask


def test_a_new_folder_below_one_that_takes_no_file_is_refused_before_planning(tmp_path):
    """Found by a hostile test: ``-o <read-only folder>/sub/x.json`` was refused only after
    the plan had been computed; the nearest folder that exists is probed first now, and a
    writable one still gets its new folders."""
    from read_only_folder import read_only

    from planner.files import output_path

    ro = tmp_path / "ro"
    ro.mkdir()
    with read_only(ro):
        with pytest.raises(DataError, match=f"the folder {ro} takes no new file"):
            output_path(ro / "sub" / "x.json", "plan")
    assert list(ro.iterdir()) == []
    assert output_path(tmp_path / "new" / "sub" / "x.json", "plan") == \
        tmp_path / "new" / "sub" / "x.json"
    assert not (tmp_path / "new").exists()       # made by the writer, not by the check
