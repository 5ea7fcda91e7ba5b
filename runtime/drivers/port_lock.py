"""A serial port for one program at a time.

Both drivers open their port with pyserial's ``exclusive=True`` (an advisory ``flock``,
``LOCK_EX | LOCK_NB``, held while the port is open and released when it is closed or the
process ends, even by SIGKILL). A second ``cradle execute`` or ``cradle schedule`` on the
same bed is then refused when it opens the port, before it sends a byte: two executors
interleaving SET_TARGETS on one controller (or reading one tracker's stream in turns)
would each drive the bed from half the data. Measured before: a second driver opened the
motor port of a running one without complaint.
"""

from __future__ import annotations

import errno

IN_USE_HINT = ("another program has it open (a cradle execute or cradle schedule still "
               "running?): stop that one first")


def port_in_use(exc: BaseException) -> bool:
    """Whether opening a port failed because another process holds its lock (pyserial's
    ``SerialException(errno, "Could not exclusively lock port ...")``)."""
    return getattr(exc, "errno", None) in (errno.EAGAIN, errno.EWOULDBLOCK) or \
        "exclusively lock" in str(exc)
