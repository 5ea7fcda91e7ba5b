"""Progress lines written by a thread of their own (runtime.console): a terminal that takes
nothing (Ctrl-S) never holds the caller; the lines come out in order once it moves again."""

from __future__ import annotations

import threading

from runtime.console import BackgroundLines


def test_a_stuck_terminal_never_holds_the_caller_and_the_lines_keep_their_order():
    released = threading.Event()
    written: list[str] = []

    def terminal(line):          # a terminal stopped with Ctrl-S: the write waits for XON
        released.wait()
        written.append(line)

    lines = BackgroundLines(terminal)
    done = threading.Event()

    def loop():                  # the control loop's progress, 200 lines
        for k in range(200):
            lines.put(f"t = {k}")
        done.set()

    threading.Thread(target=loop, daemon=True).start()
    assert done.wait(5.0), "put waited for the stuck terminal"
    assert written == []
    released.set()                            # XON
    assert lines.close(timeout=10.0)
    assert written == [f"t = {k}" for k in range(200)]


def test_close_gives_up_on_a_terminal_that_never_moves_and_a_failing_write_is_dropped():
    never = threading.Event()
    lines = BackgroundLines(lambda line: never.wait())
    lines.put("stopped")
    assert lines.close(timeout=0.2) is False           # the caller goes on; the thread waits

    def broken(line):
        raise OSError(5, "Input/output error")

    lines = BackgroundLines(broken)
    lines.put("a")
    lines.put("b")
    assert lines.close(timeout=5.0) is True
