"""The one readiness wait for child processes (common.procwait.Child.wait_for): a line wakes
it, an exit fails it at once naming the child and its exit code, a timeout says what was
awaited; the output is copied to the log file and the pipe never fills."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest

from mazebot.common.bus import Bus, BusConfig
from mazebot.common.localrouter import local_router
from mazebot.common.procwait import Child, ChildExited, WaitTimeout


def py(code: str) -> list[str]:
    return [sys.executable, "-u", "-c", code]


def staying_up(code: str) -> list[str]:
    """A child that exits 0 on SIGINT (Child.stop), runs ``code``, then stays up."""
    return py("import signal, sys; signal.signal(signal.SIGINT, lambda *a: sys.exit(0)); "
              f"{code}; signal.pause()")


def test_a_printed_line_ends_the_wait_and_goes_to_the_log(tmp_path: Path) -> None:
    log = tmp_path / "c.log"
    c = Child("child", staying_up("print('starting'); print('child ready port=7')"),
          log_path=log)
    try:
        assert c.wait_for("ready", timeout_s=20).strip() == "child ready port=7"
        # Earlier lines count: waiting again for one already printed returns at once.
        assert c.wait_for("starting", timeout_s=0.01).strip() == "starting"
    finally:
        assert c.stop() == 0
    assert log.read_text().splitlines() == ["starting", "child ready port=7"]


def test_a_child_that_exits_first_fails_at_once_naming_it_and_its_exit_code(
        tmp_path: Path) -> None:
    c = Child("the planner", py("import sys; print('bad flag'); sys.exit(3)"),
              log_path=tmp_path / "p.log")
    t0 = time.monotonic()
    with pytest.raises(ChildExited) as e:
        c.wait_for("planner ready", timeout_s=60)
    assert time.monotonic() - t0 < 10  # at once, not after the timeout
    assert e.value.exit_code == 3
    msg = str(e.value)
    assert "the planner exited 3 before printing 'planner ready'" in msg and "bad flag" in msg
    assert str(tmp_path / "p.log") in msg


def test_the_last_line_before_an_exit_still_counts() -> None:
    c = Child("quick", py("print('done'); raise SystemExit(0)"))
    assert c.wait_for("done", timeout_s=20).strip() == "done"
    assert c.wait_exit(timeout_s=20) == 0


def test_a_timeout_says_what_was_awaited_with_the_output_tail() -> None:
    c = Child("slow", staying_up("print('still warming up')"))
    try:
        c.wait_for("warming", timeout_s=20)
        t0 = time.monotonic()
        with pytest.raises(WaitTimeout) as e:
            c.wait_for("never printed", timeout_s=0.3)
        assert time.monotonic() - t0 >= 0.3
        msg = str(e.value)
        assert "slow did not print 'never printed' within 0.3 s (still running" in msg
        assert "still warming up" in msg and e.value.exit_code is None
    finally:
        c.stop()


def test_a_chatty_child_never_blocks_on_a_full_pipe(tmp_path: Path) -> None:
    n = 50_000
    c = Child("chatty", staying_up(f"[print('line', i) for i in range({n})]; "
                                   "print('all done')"), log_path=tmp_path / "chatty.log")
    try:
        c.wait_for("all done", timeout_s=60)
    finally:
        assert c.stop() == 0
    assert len((tmp_path / "chatty.log").read_text().splitlines()) == n + 1


def test_stop_returns_the_exit_code_and_drains_the_output() -> None:
    c = Child("handler", py("import signal, sys\n"
                            "signal.signal(signal.SIGINT, lambda *a: (print('bye'), "
                            "sys.exit(0)))\nprint('up')\nsignal.pause()"))
    c.wait_for("up", timeout_s=20)
    assert c.stop() == 0
    assert c.text().splitlines() == ["up", "bye"]


def test_the_private_router_is_waited_for_on_its_ready_line() -> None:
    with local_router(ready_timeout_s=30) as endpoint, \
            Bus(BusConfig(connect=[endpoint], namespace="procwait"), "t",
                connect_timeout_s=5) as bus:
        assert "t" not in bus.alive_services(timeout_s=0.5)
