"""The collector's pace while nodes run: raised for as long as any node of the process runs,
put back after the last, and never lowered below what the process chose itself."""

from __future__ import annotations

import gc
import threading
from collections.abc import Iterator

import pytest

from mazebot.common import gcpace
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


def test_nested_from_two_threads_the_last_one_out_restores() -> None:
    inside, leave = threading.Event(), threading.Event()

    def other() -> None:
        with gcpace.steady():
            inside.set()
            leave.wait(10)

    t = threading.Thread(target=other)
    with gcpace.steady():
        t.start()
        assert inside.wait(10), "the other thread's block did not start"
    assert gc.get_threshold()[0] == gcpace.YOUNG_THRESHOLD, "the other block still runs"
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


def test_a_change_made_during_the_block_is_not_undone() -> None:
    with gcpace.steady():
        gc.set_threshold(2_000, 5, 5)
    assert gc.get_threshold() == (2_000, 5, 5)
