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
