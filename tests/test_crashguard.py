"""The crash guard's decisions (pure): restart unexpected exits after the delay, up to the
limit; ignore expected exits and other events."""

from __future__ import annotations

from collections.abc import Callable

from mazebot.services.launch.crashguard import CrashGuard


def make(limit: int = 2, exclude: frozenset[str] = frozenset()
         ) -> tuple[CrashGuard, list[tuple[float, str]], list[str], list[str]]:
    scheduled: list[tuple[float, str]] = []
    restarted: list[str] = []
    logs: list[str] = []

    def schedule(delay: float, fn: Callable[[], None]) -> None:
        before = len(restarted)
        fn()
        scheduled.append((delay, restarted[before]))

    g = CrashGuard(delay_s=1.5, limit=limit, restart=restarted.append, log=logs.append,
                   schedule=schedule, exclude=exclude)
    return g, scheduled, restarted, logs


def exited(name: str, expected: str) -> dict[str, str]:
    return {"processname": name, "groupname": name, "from_state": "RUNNING",
            "expected": expected, "pid": "42"}


def test_unexpected_exit_restarts_after_the_delay_up_to_the_limit() -> None:
    g, scheduled, restarted, logs = make(limit=2)
    for _ in range(3):
        g.on_event("PROCESS_STATE_EXITED", exited("planner", "0"))
    assert scheduled == [(1.5, "planner"), (1.5, "planner")]
    assert restarted == ["planner", "planner"]
    assert "restarting in 1.5 s (1/2)" in logs[0] and "(2/2)" in logs[1]
    assert "restart limit 2 reached" in logs[2]
    g.on_event("PROCESS_STATE_EXITED", exited("sim", "0"))  # counted per program
    assert restarted[-1] == "sim"


def test_expected_exits_and_other_events_are_left_alone() -> None:
    g, scheduled, restarted, logs = make()
    g.on_event("PROCESS_STATE_EXITED", exited("sim", "1"))
    g.on_event("PROCESS_STATE_STOPPED", exited("sim", "0"))
    g.on_event("TICK_5", {})
    assert scheduled == [] and restarted == [] and logs == []


def test_excluded_programs_are_never_restarted() -> None:
    g, scheduled, restarted, logs = make(exclude=frozenset({"sim"}))
    g.on_event("PROCESS_STATE_EXITED", exited("sim", "0"))
    assert scheduled == [] and restarted == []
    assert "sim exited unexpectedly" in logs[0] and "not restarted by design" in logs[0]
