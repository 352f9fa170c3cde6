"""The stack's ceiling on this machine: how fast it could step, and how soon it could answer
a scan, if range detection, the planner and the controller took no time at all.

    mazebot bench ceiling [--mode lockstep|realtime] [--repeat 2] [--sim-s S]

Every variant runs the processes ``mazebot run`` starts, from the same stack plan (the
router authenticating every client and enforcing the ACL, each program with its own
credentials), started directly instead of through supervisord. Some programs are replaced
by stubs: processes that join the bus with that service's credentials, read only the stamp
of each input, and publish an output of that stamp (a fixed message, encoded per tick, on
the service's own key and QoS) as soon as the tick's inputs are in.

=================  ==========================================================================
variant            programs
=================  ==========================================================================
services           the real simulator, recorder, range detection, planner and controller
stub services      the real simulator and recorder; stubs for the three services
no recorder        the real simulator; stubs for the three services; no recorder (the
                   simulator does not wait for acknowledgements)
stub sim           stubs for everything: the simulator's stub publishes a 360-ray scan
                   and odometry per tick and steps when the tick's command is in, with
                   no physics; no recorder. This is the messaging floor: four hops a tick.
=================  ==========================================================================

``--mode realtime``: the simulator is a stub that ticks every 0.1 s of wall time and prints
the scan-to-command latency (from its put of scan k to the arrival of the command stamped
k, p50 and p99); the recorder records; the services are the real ones (in realtime mode) or
stubs that, like them, answer each odometry at once with their last other inputs, so the
command of tick k is two hops after its scan: odometry to the controller, command back.

The variants alternate, ``--repeat`` rounds. In lockstep each run is timed by one more
session (the run's own monitor, as in ``mazebot run``): from the first odometry to the one
stamped ``--sim-s``; the figure is simulated time over that wall time. The services run on
the seed maze with the ``seed`` planner and ``cell`` sensing (the robot drives; with stubs
it stands still).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import msgspec

from mazebot.common import pipeline as P
from mazebot.common import topics as T
from mazebot.common.bus import BaseBus, Bus, BusConfig, StopFlag
from mazebot.common.errors import MazebotError
from mazebot.common.mazeio import load_maze, seed_maze_path
from mazebot.common.messages import (
    LaserScan,
    Odometry,
    Plan,
    VelocityCommand,
    WallMap,
)
from mazebot.common.procwait import Child
from mazebot.services.launch.config import StackConfig, stack_plan
from mazebot.services.launch.tickprofile import p50_p99

NS = "bot"
TICK_NS = 100_000_000
VARIANTS = ("services", "stub services", "no recorder", "stub sim")
#: The tick's path (the pipeline's): the clock, then the services that answer each tick.
CLOCK = P.tick_chain()[0][0]
ANSWERING = tuple(name for name, _ in P.tick_chain()[1:])
STUBBED = {"services": (), "stub services": ANSWERING, "no recorder": ANSWERING,
           "stub sim": (*ANSWERING, CLOCK)}


class _Stamped(msgspec.Struct):
    """Only the stamp of a message: the stubs skip every other field."""

    stamp_ns: int


_stamp = msgspec.json.Decoder(_Stamped)


SEED = load_maze(seed_maze_path())
W, H = SEED.width, SEED.height

#: What a stub publishes on each answering key, given the tick's stamp (a map of the seed
#: maze's size, every wall unknown; the recorder draws it against the true maze).
MESSAGES: dict[T.Topic, Callable[[int], msgspec.Struct]] = {
    T.OBSTACLES: (lambda s: WallMap(
        stamp_ns=s, width=W, height=H, cell_size_m=SEED.cell_size_m, version=1,
        h_walls=[-1] * ((H + 1) * W), v_walls=[-1] * (H * (W + 1)), sensing="cell")),
    T.PLANNER: (lambda s: Plan(
        stamp_ns=s, status="exploring",
        path=[(0, 0), (1, 0), (2, 0), (3, 0), (4, 0), (4, 1), (4, 2), (4, 3), (4, 4)],
        next_x_m=1.5, next_y_m=0.5, planner="stub", cell=(0, 0))),
    T.CMD_VEL: (lambda s: VelocityCommand(stamp_ns=s, linear_mps=0.0, angular_radps=0.0)),
}


def _topic(suffix: str) -> T.Topic:
    return next(t for t in T.TOPICS if t.suffix == suffix)


#: Each answering service's output and the inputs a stub of it joins per tick (its
#: subscriptions, trigger first, as the real service's), from the pipeline's rows.
OUTPUTS = {name: (_topic(suffix), MESSAGES[_topic(suffix)]) for name, suffix in
           P.tick_chain()[1:]}
INPUTS = {name: tuple(_topic(k) for k in P.find(name).subscribes) for name in ANSWERING}


def run_stub(name: str, bus_cfg: BusConfig, *, realtime: bool = False) -> int:
    """One service's stub process (see :func:`stub`)."""
    stop = StopFlag().install()
    with Bus(bus_cfg, name) as bus:
        stub(name, bus, realtime=realtime)
        print(f"{name} stub ready", flush=True)
        stop.wait()
    return 0


def stub(name: str, bus: BaseBus, *, realtime: bool = False) -> None:
    """Make ``bus`` answer as service ``name`` would, at once: its output for each tick
    whose inputs are all in (in realtime, as the services do there, for each odometry: the
    other inputs are whatever came last, so the stub does not wait for them)."""
    topic, make = OUTPUTS[name]
    pub = bus.publisher(topic)
    keys = [t.key(bus.ns) for t in INPUTS[name][:1 if realtime else None]]
    seen: dict[int, set[str]] = {}
    lock = threading.Lock()

    def on_input(key: str, data: bytes, _ts: int | None) -> None:
        stamp = _stamp.decode(data).stamp_ns
        with lock:
            got = seen.setdefault(stamp, set())
            got.add(key)
            if len(got) < len(keys):
                return
            del seen[stamp]
        pub.put(make(stamp))

    for k in keys:
        bus.subscribe_raw(k, on_input)
    bus.declare_alive()


def run_stub_sim(bus_cfg: BusConfig, sim_s: float, awaited: list[str], *,
                 realtime: bool = False) -> int:
    """The simulator's stub: odometry and a 360-ray scan per tick; no physics, no recorder.
    Lockstep: the next tick when the command of this one is in. Realtime: a tick every
    0.1 s of wall time, and at the end one line with the scan-to-command latency (from the
    put of scan k to the arrival of the command stamped k)."""
    stop = StopFlag().install()
    with Bus(bus_cfg, "sim") as bus:
        odom, scan = bus.publisher(T.ODOM), bus.publisher(T.SCAN)
        got = threading.Event()
        last = [-1]
        sent: dict[int, float] = {}
        latency_ms: list[float] = []

        def on_cmd(_key: str, data: bytes, _ts: int | None) -> None:
            now = time.perf_counter()
            stamp = _stamp.decode(data).stamp_ns
            t_put = sent.pop(stamp, None)
            if t_put is not None:
                latency_ms.append((now - t_put) * 1e3)
            last[0] = stamp
            got.set()

        bus.subscribe_raw(T.CMD_VEL.key(bus.ns), on_cmd)
        missing = bus.wait_alive(awaited, timeout_s=30, stop=stop)
        if missing:
            raise MazebotError(f"stub sim: {sorted(missing)} not alive within 30 s")
        print("sim stub ready", flush=True)
        ranges = [round(1.0 + 0.5 * math.sin(i / 7.0), 6) for i in range(360)]
        ticks = round(sim_s * 1e9 / TICK_NS) + 1
        t0 = time.perf_counter()
        for k in range(ticks):
            stamp = k * TICK_NS
            if realtime:  # pacing a realtime clock, not synchronising
                stop.wait(max(0.0, t0 + stamp / 1e9 - time.perf_counter()))
            if stop.is_set():
                break
            got.clear()
            sent[stamp] = time.perf_counter()
            scan.put(LaserScan(stamp_ns=stamp, angle_min_rad=0.0,
                               angle_increment_rad=2 * math.pi / 360, range_min_m=0.12,
                               range_max_m=3.5, ranges_m=ranges))
            odom.put(Odometry(stamp_ns=stamp, x_m=0.5, y_m=0.5, yaw_rad=0.0, with_scan=True))
            while not realtime and last[0] != stamp:  # bounded by stop
                if not got.wait(5.0) and stop.is_set():
                    return 1
                got.clear()
        if realtime:
            stop.wait(0.5)  # the last command's time to arrive; it is not waited on
            p50, p99 = p50_p99(latency_ms) if latency_ms else (math.nan, math.nan)
            print(f"scan to cmd_vel over {len(latency_ms)} of {ticks} ticks: p50 {p50:.3f} ms "
                  f"p99 {p99:.3f} ms", flush=True)
        stop.wait()
    return 0


class Monitor:
    """The run's monitor: wall time from the first odometry to the one stamped ``end_ns``."""

    def __init__(self, bus: BaseBus, end_ns: int) -> None:
        self.first: float | None = None
        self.last: float | None = None
        self.end_ns = end_ns
        self.done = threading.Event()
        bus.subscribe_raw(T.ODOM.key(bus.ns), self._on_odom)

    def _on_odom(self, _key: str, data: bytes, _ts: int | None) -> None:
        now = time.perf_counter()
        stamp = _stamp.decode(data).stamp_ns
        if self.first is None:
            self.first = now
            self.first_ns = stamp
        if stamp >= self.end_ns and not self.done.is_set():
            self.last = now
            self.last_ns = stamp
            self.done.set()

    def factor(self) -> float:
        assert self.first is not None and self.last is not None
        return (self.last_ns - self.first_ns) / 1e9 / (self.last - self.first)

    def figure(self, sim_s: float, what: str) -> str:
        """Wait for the odometry stamped ``end_ns``; the run's figure as printed."""
        timeout_s = sim_s * 2 + 60
        if not self.done.wait(timeout=timeout_s):
            raise MazebotError(f"{what}: no odometry stamped {sim_s} s within "
                               f"{timeout_s:.0f} s")
        x = self.factor()
        return f"{x:6.1f}x real time over the stepping ({ms_per_tick(x):.2f} ms per tick)"


def ms_per_tick(x: float) -> float:
    """Wall milliseconds per tick at ``x`` times real time."""
    return 1e3 * TICK_NS / 1e9 / x


def awaited_by_sim(services: list[str]) -> list[str]:
    """What the simulator waits for before tick 0: the answering services and the
    recorder, those of ``services`` (real or stubs: a stub declares the same token)."""
    return [s for s in P.awaited() if s in services]


def memory_run(variant: str, sim_s: float, tmp: Path) -> str:
    """One run of ``variant`` on the in-memory bus (``mazebot run --bus memory``'s threads,
    with stub threads in place of the three services)."""
    from mazebot.common.membus import MemoryBus
    from mazebot.services.launch.inproc import ThreadLauncher
    from mazebot.services.launch.monitor import StackRun

    stubbed = STUBBED[variant]
    if "sim" in stubbed:
        raise MazebotError("the in-memory bus has no stub simulator")
    services = [*ANSWERING, CLOCK]
    if variant in ("services", "stub services"):
        services.insert(0, "recorder")
    cfg = StackConfig(services=[s for s in services if s not in stubbed],
                      max_sim_s=sim_s + 5, await_services=awaited_by_sim(services))
    run = StackRun(cfg, Path(tempfile.mkdtemp(prefix="run-", dir=tmp)), quiet=True,
                   bus="memory")
    assert isinstance(run.launcher, ThreadLauncher)
    router = run.launcher.router
    mon = Monitor(MemoryBus(router, "monitor", namespace=NS), round(sim_s * 1e9))
    for name in stubbed:
        stub(name, MemoryBus(router, name, namespace=NS))
    run.start()
    try:
        return mon.figure(sim_s, f"{variant} (memory)")
    finally:
        run.stop()


#: Realtime: the simulator is a stub (a tick every 0.1 s of wall time) with the recorder;
#: the services real or stubs. The figure is the scan-to-command latency.
RT_VARIANTS = ("services", "stub services")
RT_STUBBED = {"services": (CLOCK,), "stub services": (*ANSWERING, CLOCK)}


def one_run(variant: str, sim_s: float, tmp: Path, *, realtime: bool = False) -> str:
    """One run of ``variant``; returns its figure as printed."""
    stubbed = (RT_STUBBED if realtime else STUBBED)[variant]
    services = ["router", *ANSWERING, CLOCK]
    if realtime or variant in ("services", "stub services"):
        services.insert(1, "recorder")
    cfg = StackConfig(router="auto", services=services, max_sim_s=sim_s + 5,
                      mode="realtime" if realtime else "lockstep",
                      await_services=awaited_by_sim(services))
    run_dir = Path(tempfile.mkdtemp(prefix="run-", dir=tmp))
    plan = stack_plan(cfg, run_dir)
    plan.write()
    children: dict[str, Child] = {}
    try:
        for prog in plan.programs:
            if prog.name not in services:
                continue
            cmd = prog.command
            if prog.name in stubbed:
                cmd = [sys.executable, "-m", "mazebot.bench.ceiling", "stub", prog.name,
                       "--connect", plan.connect, "--credentials",
                       str(plan.credentials(prog.name)), "--sim-s", f"{sim_s:g}",
                       *(["--realtime"] if realtime else []),
                       "--await", *cfg.await_services]
            child = Child(prog.name, cmd, log_path=run_dir / "logs" / f"{prog.name}.log")
            children[prog.name] = child
            if prog.name == "router":
                child.wait_for("router ready", timeout_s=30)
        if realtime:
            line = children["sim"].wait_for("scan to cmd_vel over", timeout_s=sim_s + 60)
            return line[line.index("scan to cmd_vel"):].strip()
        with Bus(BusConfig(connect=[plan.connect], namespace=NS,
                           credentials=str(plan.credentials("run"))), "run",
                 connect_timeout_s=10) as bus:
            return Monitor(bus, round(sim_s * 1e9)).figure(
                sim_s, f"{variant} (logs in {run_dir / 'logs'})")
    finally:
        for child in reversed(children.values()):
            child.stop(timeout_s=10)


def bench(repeat: int, sim_s: float, *, realtime: bool, memory: bool = False) -> int:
    variants = RT_VARIANTS if realtime else VARIANTS[:-1] if memory else VARIANTS
    results: dict[str, list[str]] = {v: [] for v in variants}
    with tempfile.TemporaryDirectory(prefix="mazebot-ceiling-") as tmp:
        for r in range(repeat):
            for v in variants:
                line = (memory_run(v, sim_s, Path(tmp)) if memory
                        else one_run(v, sim_s, Path(tmp), realtime=realtime))
                results[v].append(line)
                print(f"round {r + 1}: {v:14s} {line}", flush=True)
    mode = "realtime" if realtime else "lockstep" + (", in-memory bus" if memory else "")
    print(f"\n{mode}, {sim_s:g} simulated seconds per run, {repeat} runs per variant, "
          "alternating")
    for v in variants:
        if realtime:
            print(f"{v:14s} " + "; ".join(
                line.split(": ", 1)[1] for line in results[v]))
        else:
            xs = [float(line.split("x")[0]) for line in results[v]]
            med = statistics.median(xs)
            print(f"{v:14s} median {med:5.1f}x ({ms_per_tick(med):.2f} ms per tick); runs "
                  + ", ".join(f"{x:.1f}x" for x in xs))
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mazebot bench ceiling", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd")
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--sim-s", type=float, default=None,
                   help="simulated seconds per run (default 100 lockstep, 30 realtime)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument("--bus", choices=("zenoh", "memory"), default="zenoh",
                   help="memory: the threads of mazebot run --bus memory (lockstep; no stub "
                        "simulator)")
    s = sub.add_parser("stub", help="(internal) run one stub program")
    s.add_argument("name", choices=(*OUTPUTS, CLOCK))
    s.add_argument("--connect", required=True)
    s.add_argument("--credentials", required=True)
    s.add_argument("--sim-s", type=float, required=True)
    s.add_argument("--realtime", action="store_true")
    s.add_argument("--await", dest="awaited", nargs="*", default=[])
    args = p.parse_args(argv)
    if args.cmd == "stub":
        cfg = BusConfig(connect=[args.connect], namespace=NS, credentials=args.credentials)
        if args.name == "sim":
            return run_stub_sim(cfg, args.sim_s, args.awaited, realtime=args.realtime)
        return run_stub(args.name, cfg, realtime=args.realtime)
    realtime = args.mode == "realtime"
    sim_s = args.sim_s if args.sim_s is not None else (30.0 if realtime else 100.0)
    if not (1 <= args.repeat <= 20 and 1 <= sim_s <= 3600):
        p.error("--repeat 1..20, --sim-s 1..3600")
    if realtime and args.bus == "memory":
        p.error("--bus memory is lockstep only")
    return bench(args.repeat, sim_s, realtime=realtime, memory=args.bus == "memory")


if __name__ == "__main__":
    sys.exit(main())
