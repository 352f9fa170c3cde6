"""The collector's pace while nodes run: raised for as long as any node of the process runs,
put back after the last, and never lowered below what the process chose itself."""

from __future__ import annotations

import gc
import threading
from collections.abc import Iterator

import msgspec
import pytest

from mazebot.common import gcpace
from mazebot.common import topics as T
from mazebot.common.bus import StopFlag
from mazebot.common.membus import MemoryBus, MemoryRouter
from mazebot.common.messages import Odometry
from mazebot.common.node import ClockCore, ClockNode, NodeSpec
from tests.harness import NS
from tests.test_node import running_echo


@pytest.fixture(autouse=True)
def default_thresholds() -> Iterator[None]:
    saved = gc.get_threshold()
    gc.set_threshold(700, 10, 10)
    try:
        yield
    finally:
        gc.set_threshold(*saved)


def test_a_running_node_raises_the_young_threshold_and_its_stop_puts_it_back() -> None:
    with running_echo():
        assert gc.get_threshold() == (gcpace.YOUNG_THRESHOLD, 10, 10)
    assert gc.get_threshold() == (700, 10, 10)


class Clock(ClockCore):
    """A clock of three ticks that notes the collector's thresholds at each."""

    spec = NodeSpec(name="clock", trigger=T.CMD_VEL, outputs=(T.ODOM,))

    def __init__(self) -> None:
        self.k = 0
        self.seen: list[tuple[int, ...]] = []

    @property
    def stamp_ns(self) -> int:
        return self.k * 100_000_000

    @property
    def tick(self) -> int:
        return self.k

    def first(self) -> list[msgspec.Struct]:
        return [Odometry(stamp_ns=self.stamp_ns, x_m=0.5, y_m=0.5, yaw_rad=0.0)]

    def advance(self, command: object) -> list[msgspec.Struct]:
        self.seen.append(gc.get_threshold())
        self.k += 1
        return self.first()


def test_the_clock_node_steps_at_the_raised_threshold() -> None:
    clock = Clock()
    node = ClockNode(clock, MemoryBus(MemoryRouter(), "clock", namespace=NS), lockstep=False,
                     tick_s=0.001, resend_s=1.0, max_ticks=3, announce=False)
    assert node.run(StopFlag()) == 0
    assert clock.seen == [(gcpace.YOUNG_THRESHOLD, 10, 10)] * 3
    assert gc.get_threshold() == (700, 10, 10)


def test_nested_from_two_threads_the_last_one_out_restores() -> None:
    inside, leave = threading.Event(), threading.Event()

    def other() -> None:
        with gcpace.steady():
            inside.set()
            leave.wait(10)

    t = threading.Thread(target=other)
    try:
        with gcpace.steady():
            t.start()
            assert inside.wait(10), "the other thread's block did not start"
        assert gc.get_threshold()[0] == gcpace.YOUNG_THRESHOLD, "the other block still runs"
    finally:
        leave.set()
        t.join(10)
    assert gc.get_threshold() == (700, 10, 10)


@pytest.mark.parametrize("mine", [(50_000, 10, 10), (0, 10, 10)])
def test_a_threshold_the_process_set_higher_or_to_zero_is_left_alone(
        mine: tuple[int, int, int]) -> None:
    gc.set_threshold(*mine)
    with gcpace.steady():
        assert gc.get_threshold() == mine
    assert gc.get_threshold() == mine


@pytest.mark.parametrize("theirs", [(2_000, 5, 5), (gcpace.YOUNG_THRESHOLD, 5, 5)])
def test_a_change_made_during_the_block_is_not_undone(theirs: tuple[int, int, int]) -> None:
    with gcpace.steady():
        gc.set_threshold(*theirs)
    assert gc.get_threshold() == theirs


def test_a_collector_switched_off_is_left_alone() -> None:
    gc.disable()
    try:
        with gcpace.steady():
            assert gc.get_threshold() == (700, 10, 10)
        assert not gc.isenabled()
    finally:
        gc.enable()
