"""A toy service, declared only in a test's pipeline table (:data:`TABLE`): it hears the
simulator's odometry and says, on ``<ns>/toy``, how many it has heard. The stack starts it
on either bus from its row alone: a process (``python -m tests.toy_service``, with the
credentials and rules the table gives it) or a thread (:func:`thread`)."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any

import msgspec

from mazebot.common import topics as T
from mazebot.common.bus import BaseBus, Bus, StopFlag
from mazebot.common.pipeline import PIPELINE, Service
from mazebot.common.service import add_bus_args, bus_config, run_cli
from mazebot.common.threadctx import ThreadContext

TOY = Service("toy", "tests.toy_service", "a toy service (tests only)", publishes=("toy",),
              subscribes=("odom",), process=("-m", "tests.toy_service"), command=False)
TABLE = (*PIPELINE, TOY)


class Heard(msgspec.Struct, frozen=True, kw_only=True):
    stamp_ns: int
    heard: int


TOY_TOPIC = T.Topic("toy", "toy", Heard, "")


def serve(bus: BaseBus, stop: StopFlag) -> int:
    pub = bus.publisher(TOY_TOPIC)
    heard = [0]

    def on_odom(_topic: T.Topic, msg: Any) -> None:
        heard[0] += 1
        pub.put(Heard(stamp_ns=msg.stamp_ns, heard=heard[0]))

    bus.subscribe(T.ODOM, on_odom)
    bus.declare_alive()
    stop.wait()
    return 0


def thread(ctx: ThreadContext) -> Callable[[], int]:
    bus = ctx.bus()
    return ctx.loop(bus, lambda stop: serve(bus, stop))


def _main(args: argparse.Namespace) -> int:
    stop = StopFlag().install()
    with Bus(bus_config(args), "toy") as bus:
        return serve(bus, stop)


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="toy")
    add_bus_args(p)
    raise SystemExit(run_cli("toy", _main, p, None))
