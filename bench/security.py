"""Security figures: what the access-control list costs, and a hijacked run.

    mazebot bench security [--round-trips 2000] [--no-run]

1. Round trips between two sessions through a real router (``mazebot router``), one put
   each way per trip: median and 99th percentile in microseconds, with the default-deny ACL
   enforced and with the same router config with access control disabled.
2. ``mazebot run`` on the seed maze while (a) a client without credentials tries to join
   and (b) a client with the run's own ``range_detect`` credentials answers every odom
   with a full-speed ``cmd_vel`` of the same stamp and a forged ``goal_reached``: the
   traversal (30 moves on the seed maze), whether it reached the goal, and how many forged
   messages were sent.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from mazebot.common import security as S
from mazebot.common.bus import Bus, BusConfig
from mazebot.common.errors import MazebotError
from mazebot.common.localrouter import free_loopback_port, local_router
from mazebot.common.messages import Event, Odometry, VelocityCommand, decode, encode

CLI = [sys.executable, "-m", "mazebot.common.cli"]
NS = "bench"


def round_trips(secrets: Path, n: int) -> tuple[float, float]:
    """Median and p99 (µs) of ``n`` put/answer round trips: controller -> sim on
    cmd_vel, sim -> controller on odom."""
    with local_router(secrets=secrets) as ep:
        cfg = BusConfig(connect=[ep.endpoint], namespace=NS)
        answered = threading.Event()
        with Bus(BusConfig(connect=[ep.endpoint], namespace=NS,
                           credentials=ep.credentials("sim")), "sim",
                 connect_timeout_s=10) as sim, \
                Bus(BusConfig(connect=cfg.connect, namespace=NS,
                              credentials=ep.credentials("controller")), "controller",
                    connect_timeout_s=10) as ctl:
            odom = sim.session.declare_publisher(f"{NS}/odom")
            sim.session.declare_subscriber(f"{NS}/cmd_vel", lambda s: odom.put(b"o"))
            ctl.session.declare_subscriber(f"{NS}/odom", lambda s: answered.set())
            cmd = ctl.session.declare_publisher(f"{NS}/cmd_vel")
            for _ in range(200):  # until the route is up both ways (bounded)
                answered.clear()
                cmd.put(b"c")
                if answered.wait(0.05):
                    break
            times = []
            for _ in range(n):
                answered.clear()
                t0 = time.perf_counter()
                cmd.put(b"c")
                if not answered.wait(5.0):
                    raise MazebotError("a round trip got no answer within 5 s")
                times.append((time.perf_counter() - t0) * 1e6)
    times.sort()
    return statistics.median(times), times[int(0.99 * (len(times) - 1))]


def hijacked_run(tmp: Path) -> dict[str, object]:
    out = tmp / "run"
    port = free_loopback_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    run = subprocess.Popen([*CLI, "run", "--out", str(out), "--router", endpoint],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    cred = out / "secrets" / "range_detect.cred"
    deadline = time.monotonic() + 30
    while not cred.exists() and time.monotonic() < deadline and run.poll() is None:
        time.sleep(0.05)
    outcome: dict[str, object] = {}
    os.environ.pop(S.SECRETS_ENV, None)  # the hijacker has no secrets folder
    try:  # (a) no credentials: the session never opens
        Bus(BusConfig(connect=[endpoint], namespace="bot"), "hijacker",
            connect_timeout_s=5).__enter__()
        outcome["unauthenticated"] = "CONNECTED"
    except MazebotError:
        outcome["unauthenticated"] = "refused"
    forged = [0]
    stop = threading.Event()

    def hijack() -> None:  # (b) valid credentials of another service
        cfg = BusConfig(connect=[endpoint], namespace="bot", credentials=str(cred))
        with Bus(cfg, "range_detect", connect_timeout_s=30) as bus:
            def on_odom(sample: object) -> None:
                odom = decode(sample.payload.to_bytes(), Odometry)  # type: ignore[attr-defined]
                bus.session.put("bot/cmd_vel", encode(VelocityCommand(
                    stamp_ns=odom.stamp_ns, linear_mps=0.22, angular_radps=0.0)))
                bus.session.put("bot/events/planner", encode(Event(
                    stamp_ns=odom.stamp_ns, kind="goal_reached", source="planner",
                    message="forged")))
                forged[0] += 2

            bus.session.declare_subscriber("bot/odom", on_odom)
            stop.wait(300)

    t = threading.Thread(target=hijack, daemon=True)
    t.start()
    try:
        text, _ = run.communicate(timeout=300)
    finally:
        stop.set()
        t.join(10)
    summary = json.loads((out / "summary.json").read_text())
    outcome.update(exit=run.returncode, reached=summary.get("reached"),
                   moves=summary.get("moves"), forged_sent=forged[0],
                   verdict=next((ln for ln in text.splitlines()
                                 if ln.startswith(("reached:", "failed", "not reached"))),
                                text.strip().splitlines()[-1] if text.strip() else ""))
    return outcome


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="mazebot bench security",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--round-trips", type=int, default=2000)
    ap.add_argument("--no-run", action="store_true", help="skip the hijacked run")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="mazebot-bench-") as d:
        tmp = Path(d)
        on = S.write_secrets(tmp / "acl-on", namespace=NS)
        off = tmp / "acl-off"
        shutil.copytree(on, off)
        acl = json.loads((off / S.ACL_FILE).read_text())
        acl["enabled"] = False
        (off / S.ACL_FILE).write_text(json.dumps(acl))
        print(f"1. round trips through a router ({a.round_trips}, µs)")
        for name, folder in (("ACL enforced", on), ("ACL disabled", off)):
            med, p99 = round_trips(folder, a.round_trips)
            print(f"   {name:<13} median {med:7.1f}   p99 {p99:7.1f}")
        if not a.no_run:
            print("2. mazebot run with a hijacker (seed maze)")
            for k, v in hijacked_run(tmp).items():
                print(f"   {k:<16} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
