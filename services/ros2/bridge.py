"""``mazebot ros2``: mazebot's bus as ROS 2 topics, CDR encoded, on the keys
zenoh-bridge-ros2dds uses (ROS 2 topic ``/a/b`` is key ``<key_prefix>/a/b``; docs/ros2.md).

- *observe*: every mazebot message (odometry, scans, commands, plans, maps, events, the
  true maze) goes out as its standard ROS 2 message (:mod:`.mapping`), so rviz2, rqt or
  ``ros2 topic echo`` behind zenoh-bridge-ros2dds see the robot.
- *robot*: no simulator. A ROS 2 robot's odometry and scans (``/odom``, ``/scan``) come in,
  are placed in the maze (``maze_in_odom`` in the config) and go out on mazebot's keys; the
  controller's commands go back to the robot's ``/cmd_vel``. Each scan is held until the
  next odometry and published just before it, stamped like it, so range detection pairs
  the two as it pairs the simulator's scan k and odometry k. Stamps are the ROS 2 header
  stamps. On stop the bridge sends one zero command.

Zenoh callbacks only queue; the conversions happen in the bridge's own loop. A sample that
does not decode is logged, counted per key and dropped.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec

from mazebot.common import pipeline as P
from mazebot.common import topics as T
from mazebot.common.bus import BaseBus, Bus, StopFlag, TypedPublisher
from mazebot.common.config import deploy_path, load_config, override
from mazebot.common.maze import Maze
from mazebot.common.membus import MemoryBus
from mazebot.common.messages import LaserScan, VelocityCommand
from mazebot.common.service import add_bus_args, bus_config, run_cli

from . import mapping as M
from . import types as R
from .config import BridgeConfig, RobotConfig
from .mapping import Topics

log = logging.getLogger("mazebot.ros2")
SERVICE = "ros2"

#: mazebot topics shown to ROS 2 in each mode (robot mode: the robot has its own odometry,
#: scans and commands).
OBSERVED = {"observe": (T.ODOM, T.SCAN, T.CMD_VEL, T.PLANNER, T.OBSTACLES, T.EVENTS),
            "robot": (T.PLANNER, T.OBSTACLES, T.EVENTS)}


def raw_putter(bus: BaseBus, key: str) -> tuple[Callable[[bytes], None], Callable[[], None]]:
    """A put of raw bytes on any key, and its undeclare (the bus's publishers are typed
    by mazebot topic; ROS 2 keys are not mazebot topics)."""
    if isinstance(bus, MemoryBus):
        return (lambda data: bus.put_raw(key, data)), (lambda: None)
    if isinstance(bus, Bus):
        import zenoh

        pub = bus.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                            reliability=zenoh.Reliability.RELIABLE)
        return pub.put, pub.undeclare
    raise TypeError(f"no raw publisher on a {type(bus).__name__}")


@dataclass
class BridgeCounters:
    to_ros: Counter[str] = field(default_factory=Counter)
    from_ros: Counter[str] = field(default_factory=Counter)
    rejected: Counter[str] = field(default_factory=Counter)


class Bridge:
    """The bridge on one bus session (see the module docstring)."""

    def __init__(self, cfg: BridgeConfig, bus: BaseBus, *,
                 robot_bus: BaseBus | None = None) -> None:
        self.cfg = cfg
        self.bus = bus
        #: Robot mode: the session that puts odometry and scans where the simulator would,
        #: under the simulator's identity (the router's access control lets only it).
        self.robot_bus = robot_bus or bus
        self.mode = cfg.mode
        rc = cfg.robot
        self.maze_in_odom = rc.maze_in_odom() if self.mode == "robot" else M.Pose2D()
        self.converter = M.Converter(namespace=bus.ns, maze_in_odom=self.maze_in_odom,
                                     cell_size_m=rc.cell_size_m, static_on_tf=True)
        self.inbox: queue.Queue[tuple[str, Any]] = queue.Queue()
        self.counters = BridgeCounters()
        self._puts: dict[str, Callable[[bytes], None]] = {}
        self._undeclare: list[Callable[[], None]] = []
        self._pending_scan: LaserScan | None = None
        self._maze_seen = False
        self._odom_pub: TypedPublisher | None = None
        self._scan_pub: TypedPublisher | None = None
        self._last_cmd_stamp = 0

    # ----- keys ---------------------------------------------------------------------------
    def key(self, ros_topic: str) -> str:
        return self.cfg.key(ros_topic)

    def _putter(self, ros_topic: str) -> Callable[[bytes], None]:
        """The raw publisher of a ROS 2 topic's key, declared on first use."""
        key = self.key(ros_topic)
        put = self._puts.get(key)
        if put is None:
            put, undeclare = raw_putter(self.bus, key)
            self._puts[key] = put
            self._undeclare.append(undeclare)
        return put

    def _put(self, ros_topic: str, data: bytes) -> None:
        self._putter(ros_topic)(data)
        self.counters.to_ros[ros_topic] += 1

    # ----- lifecycle ----------------------------------------------------------------------
    def start(self) -> None:
        """Subscribe, declare publishers, declare the liveliness token ``alive/ros2``."""
        for topic in OBSERVED[self.mode]:
            self.bus.subscribe(topic, lambda t, m: self.inbox.put((t.name, m)))
        if self.mode == "robot":
            rc = self.cfg.robot
            self._odom_pub = self.robot_bus.publisher(T.ODOM)
            self._scan_pub = self.robot_bus.publisher(T.SCAN)
            self.bus.subscribe(T.CMD_VEL, lambda t, m: self.inbox.put((t.name, m)))
            for what, ros_topic in (("ros_odom", rc.odom_topic), ("ros_scan", rc.scan_topic)):
                self.bus.subscribe_raw(self.key(ros_topic), self._raw_to_inbox(what))
            # Declared now, so a ROS 2 subscriber behind the bridge finds it at once.
            self._putter(self._cmd_topic())
        else:
            self._fetch_maze()
        self.bus.declare_alive()

    def _raw_to_inbox(self, what: str) -> Callable[[str, bytes, int | None], None]:
        """A raw subscriber's callback queueing ``(what, payload)`` for the bridge's loop."""
        def queue_it(_key: str, data: bytes, _ts: int | None) -> None:
            self.inbox.put((what, data))

        return queue_it

    def _cmd_topic(self) -> str:
        return self.cfg.robot.cmd_vel_topic

    def _fetch_maze(self, timeout_s: float = 0.5) -> None:
        info = self.bus.fetch(T.MAZE, timeout_s=timeout_s)
        if info is not None:
            self.inbox.put(("maze", info))
            self._maze_seen = True

    def close(self) -> None:
        """Stop a driven robot (one zero command), undeclare the raw publishers."""
        if self.mode == "robot" and self._undeclare:
            self._send_cmd(VelocityCommand(stamp_ns=self._last_cmd_stamp, linear_mps=0.0,
                                           angular_radps=0.0))
        for undeclare in reversed(self._undeclare):
            with contextlib.suppress(Exception):  # the session may be gone already
                undeclare()
        self._undeclare.clear()
        self._puts.clear()

    # ----- the loop -----------------------------------------------------------------------
    def handle(self, what: str, item: Any) -> None:
        if what == "ros_odom":
            self._from_ros_odom(item)
        elif what == "ros_scan":
            self._from_ros_scan(item)
        elif what == "cmd_vel" and self.mode == "robot":
            self._send_cmd(item)
        else:
            self._to_ros(item)

    def _to_ros(self, msg: msgspec.Struct) -> None:
        for m in self.converter.convert(msg):
            self._put(m.topic, m.cdr())

    def _decode(self, data: bytes, typename: str, key: str) -> Any | None:
        try:
            return R.deserialize(data, typename)
        except Exception as e:  # noqa: BLE001 - rosbags raises several kinds on bad bytes
            self.counters.rejected[key] += 1
            log.warning("%s: dropped a sample on %s that is not %s (%d so far): %s: %s",
                        SERVICE, key, typename, self.counters.rejected[key],
                        type(e).__name__, e)
            return None

    def _from_ros_scan(self, data: bytes) -> None:
        rc = self.cfg.robot
        ros = self._decode(data, R.LASER_SCAN, self.key(rc.scan_topic))
        if ros is None:
            return
        try:
            self._pending_scan = M.from_laser_scan(ros)
        except ValueError as e:
            self.counters.rejected[self.key(rc.scan_topic)] += 1
            log.warning("%s: dropped a scan: %s", SERVICE, e)
            return
        self.counters.from_ros[rc.scan_topic] += 1

    def _from_ros_odom(self, data: bytes) -> None:
        rc = self.cfg.robot
        ros = self._decode(data, R.ODOMETRY, self.key(rc.odom_topic))
        if ros is None:
            return
        try:
            odom = M.from_odometry(ros, maze_in_odom=self.maze_in_odom)
        except ValueError as e:
            self.counters.rejected[self.key(rc.odom_topic)] += 1
            log.warning("%s: dropped an odometry: %s", SERVICE, e)
            return
        self.counters.from_ros[rc.odom_topic] += 1
        assert self._odom_pub is not None and self._scan_pub is not None
        if self._pending_scan is not None:
            # Scan before odometry, stamped alike and announced by the odometry's with_scan
            # (as the simulator does): the pairing range detection expects. The two keys
            # have different priorities, so a receiver may get them in either order.
            self._scan_pub.put(msgspec.structs.replace(self._pending_scan,
                                                       stamp_ns=odom.stamp_ns))
            self._pending_scan = None
            odom = msgspec.structs.replace(odom, with_scan=True)
        self._odom_pub.put(odom)
        m = self.converter.map_to_odom(odom.stamp_ns)
        self._put(m.topic, m.cdr())

    def _send_cmd(self, cmd: VelocityCommand) -> None:
        self._last_cmd_stamp = cmd.stamp_ns
        twist = M.twist(cmd)
        if self.cfg.robot.cmd_vel_stamped:
            twist = R.new("geometry_msgs/msg/TwistStamped",
                          header=M.header(cmd.stamp_ns, M.BASE), twist=twist)
        self._put(self._cmd_topic(), R.serialize(twist))

    def drain(self) -> int:
        """Handle everything queued, in this thread; how many."""
        n = 0
        while True:
            try:
                what, item = self.inbox.get_nowait()
            except queue.Empty:
                return n
            self.handle(what, item)
            n += 1

    def run(self, stop: StopFlag, *, announce: bool = True) -> int:
        """Start, then bridge until ``stop``; exit code 0."""
        self.start()
        if announce:  # the line tests and logs wait for
            print(f"{SERVICE} ready: {self.describe()}", flush=True)
        next_maze = 0.0
        try:
            while not stop.is_set():
                if self.mode == "observe" and not self._maze_seen and \
                        time.monotonic() >= next_maze:
                    self._fetch_maze()
                    next_maze = time.monotonic() + self.cfg.maze_retry_s
                try:
                    what, item = self.inbox.get(timeout=0.1)
                except queue.Empty:
                    continue
                self.handle(what, item)
        finally:
            self.close()
            log.info("%s: stopped; to ROS 2 %s, from ROS 2 %s, malformed %s", SERVICE,
                     dict(self.counters.to_ros), dict(self.counters.from_ros),
                     dict(self.counters.rejected) or "none")
        return 0

    def describe(self) -> str:
        if self.mode == "robot":
            rc = self.cfg.robot
            return (f"robot mode: {self.key(rc.odom_topic)}, {self.key(rc.scan_topic)} in, "
                    f"{self.key(rc.cmd_vel_topic)} out; maze {rc.width}x{rc.height} "
                    f"({rc.cell_size_m} m cells) at {self.maze_in_odom} in odom")
        return f"observe mode: {self.bus.ns}/* as ROS 2 under {self.key('/') or '(root)'}"


# ----- robot mode: the pipeline without a simulator --------------------------------------
@dataclass(frozen=True)
class _RobotChoices:
    """What the services read of a stack, for a real robot: its sensing and planner, in
    realtime (the robot's clock is the wall's)."""

    sensing: str
    planner: str
    #: None: the planner's config decides (a robot takes no flags for them).
    diagonal: bool | None = None
    task: str | None = None
    objective: str | None = None
    mode: str = "realtime"


class _RobotContext:
    """A service's :class:`~mazebot.common.threadctx.ThreadContext` in robot mode: built by
    its module's ``node(ctx)``, run by :class:`RobotStack` (not as a thread of its own)."""

    def __init__(self, service: P.Service, rc: RobotConfig, maze: Maze,
                 bus_for: Callable[[str], BaseBus], config_dir: Path | None) -> None:
        self.service = service
        self.stack = _RobotChoices(sensing=rc.sensing, planner=rc.planner)
        self.maze = maze
        self.out = Path.cwd()
        self.recorder_lag_s = 0.0
        self.planner_flags: list[str] = []
        self.stop = StopFlag()
        self.handles: dict[str, Any] = {}
        self._bus_for = bus_for
        self._config_dir = config_dir

    def bus(self) -> BaseBus:
        return self._bus_for(self.service.name)

    def config_path(self) -> Path:
        return deploy_path(self.service.config, config_dir=self._config_dir)

    def loop(self, bus: BaseBus, run: Callable[[StopFlag], int]) -> Callable[[], int]:
        return lambda: run(self.stop)

    def say(self, text: str) -> None:
        print(text, flush=True)


class RobotStack:
    """Range detection, planner and controller (realtime), and the bridge in robot mode,
    each on its own bus session from ``bus_for(name)``."""

    def __init__(self, cfg: BridgeConfig, bus_for: Callable[[str], BaseBus], *,
                 config_dir: Path | None = None, bridge: bool = True) -> None:
        rc = cfg.robot
        self.maze = robot_maze(rc)
        # The services that answer the tick (common.pipeline), in its order; the robot's
        # own driver is the clock, reached through the bridge.
        answering = [P.find(name) for name, _ in P.tick_chain()[1:]]
        self.nodes = [
            importlib.import_module(svc.module).node(
                _RobotContext(svc, rc, self.maze, bus_for, config_dir))
            for svc in answering]
        clock = P.tick_chain()[0][0]
        self.bridge = Bridge(cfg, bus_for(SERVICE), robot_bus=bus_for(clock)) \
            if bridge else None

    def start(self) -> None:
        for n in self.nodes:
            n.start()
        if self.bridge is not None:
            self.bridge.start()

    def drain(self) -> int:
        """One pass in pipeline order (bridge, range detection, planner, controller, bridge):
        for a driver in one thread (tests); every message already queued is handled."""
        n = self.bridge.drain() if self.bridge else 0
        for node in self.nodes:
            n += node.drain()
        if self.bridge is not None:
            n += self.bridge.drain()
        return n

    def run(self, stop: StopFlag) -> int:
        """Each node in its own thread (each starts itself), the bridge in this one."""
        threads = [threading.Thread(target=node.run, args=(stop,), daemon=True,
                                    name=f"mazebot-{node.spec.name}") for node in self.nodes]
        for t in threads:
            t.start()
        try:
            if self.bridge is not None:
                return self.bridge.run(stop)
            stop.wait()
            return 0
        finally:
            stop.set()
            for t in threads:
                t.join(timeout=5)


def robot_maze(rc: RobotConfig) -> Maze:
    """The maze of a real robot: its size, cell size, start and goals; walls unknown."""
    return Maze.empty(rc.width, rc.height, start=tuple(rc.start),  # type: ignore[arg-type]
                      goals=[tuple(g) for g in rc.goals] or None,  # type: ignore[misc]
                      cell_size_m=rc.cell_size_m, name="robot")


# ----- the command -----------------------------------------------------------------------
def load(path: Path | None = None, **changes: Any) -> BridgeConfig:
    p = path or deploy_path("ros2/bridge.toml")
    return override(load_config(p, BridgeConfig), **changes)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mazebot ros2", description=__doc__.split("\n\n")[0])
    p.add_argument("--config", type=Path, default=None,
                   help="bridge TOML (default deploy/ros2/bridge.toml)")
    p.add_argument("--mode", dest="bridge_mode", choices=("observe", "robot"), default=None,
                   help="observe: show the mazebot run to ROS 2; robot: drive a ROS 2 robot "
                        "with range detection, planner and controller (no simulator)")
    p.add_argument("--key-prefix", default=None,
                   help="Zenoh key prefix of the ROS 2 topics (default ros2)")
    p.add_argument("--bridge-only", action="store_true",
                   help="robot mode: run the bridge alone (the services run elsewhere)")
    p.add_argument("--config-dir", type=Path, default=None,
                   help="robot mode: a folder of range_detect/planner/controller TOMLs")
    p.add_argument("--print-keys", action="store_true",
                   help="print the ROS 2 topics, types and Zenoh keys of this mode, and exit")
    add_bus_args(p)
    return p


def _run(args: argparse.Namespace) -> int:
    cfg = load(args.config, mode=args.bridge_mode, key_prefix=args.key_prefix)
    bus_cfg = bus_config(args)
    if args.print_keys:
        for topic, typ, key, way in iter_keys(cfg, bus_cfg.namespace):
            print(f"{way:<4} {topic:<24} {typ:<38} {key}")
        return 0
    stop = StopFlag().install()
    with contextlib.ExitStack() as sessions:
        def bus_for(name: str) -> BaseBus:
            return sessions.enter_context(Bus(bus_cfg, name))

        if cfg.mode == "robot" and not args.bridge_only:
            return RobotStack(cfg, bus_for, config_dir=args.config_dir).run(stop)
        robot_bus = bus_for("sim") if cfg.mode == "robot" else None
        return Bridge(cfg, bus_for(SERVICE), robot_bus=robot_bus).run(stop)


def cli(argv: list[str] | None = None) -> int:
    return run_cli("mazebot ros2", _run, parser(), argv)


def iter_keys(cfg: BridgeConfig, namespace: str) -> Iterator[tuple[str, str, str, str]]:
    """(ROS 2 topic, type, Zenoh key, "out" or "in") of everything the bridge puts on or
    takes from the ROS 2 side in ``cfg.mode``."""
    topics = M.Topics(namespace)
    types = topics.types()
    shown: tuple[str, ...]
    if cfg.mode == "robot":
        rc = cfg.robot
        yield rc.odom_topic, R.ODOMETRY, cfg.key(rc.odom_topic), "in"
        yield rc.scan_topic, R.LASER_SCAN, cfg.key(rc.scan_topic), "in"
        yield (rc.cmd_vel_topic, "geometry_msgs/msg/TwistStamped" if rc.cmd_vel_stamped
               else R.TWIST, cfg.key(rc.cmd_vel_topic), "out")
        shown = (topics.plan, topics.plan_status, topics.wall_map, topics.walls,
                 Topics.rosout, Topics.tf)
    else:
        shown = tuple(t for t in types if t != Topics.tf_static)
    for t in shown:
        yield t, types[t], cfg.key(t), "out"
