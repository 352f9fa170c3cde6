"""The pipeline table (common.pipeline) is the stack's one description: a service declared
in a table alone runs through both buses, with the rules the table gives it (what a real
run records against the table: tests/test_pipeline.py)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import msgspec
import pytest

from mazebot.common import pipeline as P
from mazebot.common import security as S
from mazebot.common.recording import read_bag
from mazebot.services.launch.config import ALL_SERVICES, load_stack_config
from mazebot.services.launch.monitor import StackRun
from tests.toy_service import TABLE, TOY

CORRIDOR = "o---o---o---o\n| S       G |\no---o---o---o\n"


def _counts(run: Path) -> Counter[str]:
    """Messages per key in the run's recording."""
    return Counter(m.topic for m in read_bag(run / "run.mcap").messages)


def _corridor_cfg(tmp_path: Path, services: list[str]) -> object:
    maze = tmp_path / "corridor.txt"
    maze.write_text(CORRIDOR)
    return msgspec.structs.replace(load_stack_config(None), maze=str(maze), router="auto",
                                   timeout_s=120, services=services)


def test_the_toy_service_gets_its_rules_from_its_row() -> None:
    role = S.roles("bot", services=TABLE)["toy"]
    assert role.put == ("bot/toy", "bot/events/toy") and role.receive == ("bot/odom",)
    assert "toy" not in S.roles("bot"), "the shipped table has no toy"


@pytest.mark.system
@pytest.mark.timeout(240)
@pytest.mark.parametrize("bus", ["memory", pytest.param("zenoh", marks=pytest.mark.slow)])
def test_a_service_declared_only_in_a_table_runs_through_either_bus(tmp_path: Path,
                                                                    bus: str) -> None:
    cfg = _corridor_cfg(tmp_path, [*ALL_SERVICES, "toy"])
    stack = StackRun(cfg, tmp_path / "run", quiet=True, bus=bus, table=TABLE)  # type: ignore[arg-type]
    outcome = stack.execute()
    assert outcome == "reached", stack.progress.message
    counts = _counts(tmp_path / "run")
    odoms, heard = counts.get("bot/odom", 0), counts.get("bot/toy", 0)
    # It heard every tick but the last few (stopped with the others, before the recorder).
    assert odoms > 10 and odoms - 3 <= heard <= odoms, counts


def test_the_docs_hold_the_table_as_generated() -> None:
    page = (Path(__file__).parents[1] / "docs" / "architecture.md").read_text()
    assert P.markdown() in page, "docs/architecture.md's service table is out of date: " \
                                 "paste mazebot.common.pipeline.markdown()"


def test_the_table_is_consistent() -> None:
    names = P.names()
    assert len(set(names)) == len(names)
    chain = [s.tick for s in P.PIPELINE if s.tick]
    assert sorted(chain) == list(range(1, len(chain) + 1)), "tick places 1..n"
    for s in P.PIPELINE:
        assert all(not k.startswith("events") for k in s.publishes), s.name
    assert P.find("sim").restart is False and TOY.name not in names
