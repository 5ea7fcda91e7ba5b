"""A folder made read-only for the test's own process, as root too (tests/ is on
``sys.path``: see ``cradle_in_process``)."""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess

import pytest


@contextlib.contextmanager
def read_only(folder):
    """``folder`` made read-only for this process: its mode without write permission and,
    as root (which the mode does not stop), the immutable flag (``chattr +i``); skips the
    test where neither holds."""
    folder.chmod(0o500)
    flagged = False
    try:
        if not os.access(folder, os.W_OK):
            yield
            return
        if shutil.which("chattr") and subprocess.run(["chattr", "+i", str(folder)],
                                                      capture_output=True).returncode == 0:
            flagged = True
        if os.access(folder, os.W_OK):
            pytest.skip("no way to make a folder read-only for this process here")
        yield
    finally:
        if flagged:
            subprocess.run(["chattr", "-i", str(folder)], check=True)
        folder.chmod(0o700)
