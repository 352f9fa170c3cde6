"""Recorder throughput: messages per second recorded without loss, MB per simulated minute.

    mazebot bench recorder_throughput [--ticks 3000] [--rays 360] [--skip-e2e]

1. In process: :class:`BagWriter` fed a lockstep run like the real stack's (odom, obstacles,
   planner, cmd_vel and a 360-ray scan every 0.1 s tick, as the sim publishes them; the seed
   maze): messages/s the writer sustains (decode, Foxglove conversion, zstd MCAP) and the
   file size per minute of simulation.
2. End to end: a real router and a real ``mazebot recorder`` process; this script publishes
   the same run as fast as Zenoh takes it (tick after tick, no pacing) and checks the
   recording holds every message sent. The rate is messages sent over the time until the
   last of them was on disk (the recorder flushes every 0.1 s for this run).
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import msgspec

from mazebot.common import topics as T
from mazebot.common.bus import Bus, BusConfig
from mazebot.common.localrouter import PrivateRouter, local_router
from mazebot.common.mazeio import load_maze
from mazebot.common.messages import (
    LaserScan,
    Odometry,
    Plan,
    VelocityCommand,
    encode,
)
from mazebot.common.recording import read_bag
from mazebot.services.recorder.writer import BagWriter

TICK_NS = 100_000_000


def run(ticks: int, rays: int, scan_every: int = 1) -> Iterator[tuple[T.Topic, msgspec.Struct]]:
    maze = load_maze(None)
    known = maze.unknown_copy()
    cells = list(maze.cells())
    for k in range(ticks):
        s = k * TICK_NS
        if k % scan_every == 0:
            yield T.SCAN, LaserScan(
                stamp_ns=s, angle_min_rad=-math.pi, angle_increment_rad=2 * math.pi / rays,
                range_min_m=0.12, range_max_m=3.5,
                ranges_m=[0.3 + 3.0 * abs(math.sin(0.05 * i + 0.01 * k)) for i in range(rays)])
        a = 0.01 * k  # driving a circle of radius 2 m at 0.2 m/s (0.1 rad/s)
        yaw = math.atan2(math.cos(a), -math.sin(a))
        yield T.ODOM, Odometry(stamp_ns=s, x_m=3.0 + 2.0 * math.cos(a),
                               y_m=4.0 + 2.0 * math.sin(a), yaw_rad=yaw, v_mps=0.2, w_radps=0.1)
        if k % 20 == 0:  # a new cell sensed every 2 s
            c = cells[(k // 20) % len(cells)]
            for d in "ENWS":
                known.set_wall(c, d, maze.wall(c, d))
        yield T.OBSTACLES, known.to_wallmap(stamp_ns=s, version=k // 20, sensing="cell")
        yield T.PLANNER, Plan(stamp_ns=s, status="exploring",
                              path=[(0, 0), (1, 0), (1, 1), (2, 1), (3, 1), (4, 1), (4, 4)],
                              next_x_m=1.5, next_y_m=0.5, planner="astar", replans=k // 20)
        yield T.CMD_VEL, VelocityCommand(stamp_ns=s, linear_mps=0.2, angular_radps=0.1,
                                         distance_error_m=0.5, heading_error_rad=0.1)


def in_process(ticks: int, rays: int, out: Path) -> None:
    data = [(t.key("bot"), encode(m)) for t, m in run(ticks, rays)]
    w = BagWriter(out, namespace="bot")
    w.record_maze(load_maze(None).to_info())
    t0 = time.perf_counter()
    for key, payload in data:
        w.record(key, payload)
        w.maybe_flush()
    w.finish()
    dt = time.perf_counter() - t0
    sim_min = ticks * TICK_NS / 60e9
    size = out.stat().st_size
    raw = sum(len(p) for _, p in data)
    print(f"in-process writer: {len(data)} bus messages (+{sum(w.counts.values()) - len(data)}"
          f" Foxglove) in {dt:.2f} s = {len(data) / dt:,.0f} bus msgs/s "
          f"({ticks / dt:,.0f} ticks/s)")
    print(f"  file {size / 1e6:.2f} MB for {sim_min:.2f} min of simulation = "
          f"{size / 1e6 / sim_min:.2f} MB per simulated minute "
          f"(bus payload {raw / 1e6 / sim_min:.2f} MB/min before Foxglove channels and zstd)")


def end_to_end(ticks: int, rays: int, tmp: Path) -> None:
    # A private router that authenticates and enforces the ACL, as every router mazebot
    # starts; this script publishes as the replay identity (it may put every topic).
    with local_router(namespace="bench") as router:
        _end_to_end(ticks, rays, tmp, router)


def _end_to_end(ticks: int, rays: int, tmp: Path, router: PrivateRouter) -> None:
    ep = router.endpoint
    env = dict(os.environ, PYTHONUNBUFFERED="1", RUST_LOG="error")
    py = [sys.executable, "-m", "mazebot.common.cli"]
    logs = open(tmp / "procs.log", "wb")  # noqa: SIM115
    out = tmp / "e2e.mcap"
    rec = subprocess.Popen(py + ["recorder", "--out", str(out), "--connect", ep,
                                 "--namespace", "bench", "--flush-interval", "0.1",
                                 "--credentials", router.credentials("recorder")],
                           stdout=logs, stderr=logs, env=env, cwd=tmp)
    try:
        data = [(t, encode(m)) for t, m in run(ticks, rays)]
        with Bus(BusConfig(connect=[ep], namespace="bench",
                           credentials=router.credentials("replay")), "replay") as bus:
            if bus.wait_alive(["recorder"], timeout_s=30):
                raise SystemExit("recorder did not come up")
            pubs = {t.name: bus.publisher(t) for t in T.TOPICS}
            deadline = time.monotonic() + 10
            while not all(p.matching() for p in pubs.values()) and time.monotonic() < deadline:
                time.sleep(0.01)
            t0 = time.monotonic()
            wall0 = time.time()
            for t, payload in data:
                pubs[t.name].put_raw(payload)
            t_pub = time.monotonic() - t0
            # Wait until the file stops growing (the recorder has written everything).
            last, stable_since = -1, time.monotonic()
            give_up = time.monotonic() + 300
            while time.monotonic() - stable_since < 1.0 and time.monotonic() < give_up:
                size = out.stat().st_size if out.exists() else 0
                if size != last:
                    last, stable_since = size, time.monotonic()
                time.sleep(0.05)
            t_done = out.stat().st_mtime - wall0
        rec.send_signal(signal.SIGINT)
        rec.wait(timeout=30)
        got = Counter(m.topic for m in read_bag(out).messages)
        sent = Counter(t.key("bench") for t, _ in data)
        lost = sum(max(n - got[k], 0) for k, n in sent.items())
        print(f"end to end (router + recorder process): {len(data)} messages published in "
              f"{t_pub:.2f} s ({len(data) / t_pub:,.0f} msgs/s offered); all on disk after "
              f"{t_done:.2f} s = {len(data) / t_done:,.0f} msgs/s recorded "
              f"({ticks / t_done:,.0f} lockstep ticks/s); lost {lost}")
    finally:
        for p in (rec,):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
        logs.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mazebot bench recorder_throughput",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--ticks", type=int, default=3000, help="lockstep ticks (0.1 s each)")
    p.add_argument("--rays", type=int, default=360)
    p.add_argument("--skip-e2e", action="store_true")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        in_process(a.ticks, a.rays, Path(d) / "inproc.mcap")
        if not a.skip_e2e:
            end_to_end(a.ticks, a.rays, Path(d))
    return 0


if __name__ == "__main__":
    sys.exit(main())
