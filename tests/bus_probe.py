"""A tiny bus client run as a separate process by the bus tests: it subscribes to every
registered topic and prints one line per decoded message with the rejection count so far."""

from __future__ import annotations

import argparse
import sys

from mazebot.common import topics as T
from mazebot.common.bus import Bus, BusConfig, StopFlag


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True)
    p.add_argument("--namespace", default="test")
    a = p.parse_args()
    stop = StopFlag().install()
    with Bus(BusConfig(connect=[a.connect], namespace=a.namespace), "probe") as bus:
        for t in T.TOPICS:
            bus.subscribe(t)
        bus.declare_alive()
        print("probe ready", flush=True)
        for topic, msg in bus.messages(stop):
            print(f"RECV {topic.name} {type(msg).__name__} stamp={msg.stamp_ns} "
                  f"rejected={bus.rejected[topic.name]}", flush=True)
    print("probe stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
