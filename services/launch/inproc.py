"""The launcher for threads (``mazebot run --bus memory``): the whole pipeline in one
process.

The simulator core, range detection, planner, controller and the MCAP recorder each run in a
thread of their own, each on its own :class:`~mazebot.common.membus.MemoryBus` session of one
:class:`~mazebot.common.membus.MemoryRouter`, under the same node runtime and with the same
configuration as the processes that supervisord starts. No router, no supervisord, no
process start-up: tests of the pipeline run in a fraction of the time, and a run is the
same, tick for tick, as one through Zenoh (lockstep makes both deterministic).
"""

from __future__ import annotations

import functools
import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mazebot.common.bus import BaseBus, StopFlag
from mazebot.common.config import deploy_path, load_config, override
from mazebot.common.maze import Maze
from mazebot.common.membus import MemoryBus, MemoryRouter
from mazebot.common.node import Node
from mazebot.services.controller import node as controller_node
from mazebot.services.planner import node as planner_node
from mazebot.services.range_detect import node as range_node
from mazebot.services.recorder import node as recorder_node
from mazebot.sim.config import SimConfig

from .config import StackConfig, recorder_lag_s
from .launcher import ServiceFailure
from .supervise import view_line

log = logging.getLogger("mazebot.inproc")


@dataclass(frozen=True)
class PipelineConfigs:
    """Each service's configuration for one stack run: the shipped files (or a config
    folder's), with the stack's choices applied as the command-line flags would."""

    sim: SimConfig
    range_detect: range_node.RangeConfig
    planner: planner_node.PlannerConfig
    controller: controller_node.ControllerConfig
    recorder: recorder_node.RecorderConfig


def pipeline_configs(cfg: StackConfig, *, config_dir: Path | None = None) -> PipelineConfigs:
    lockstep = cfg.mode == "lockstep"

    def path(name: str) -> Path:
        return deploy_path(name, config_dir=config_dir)

    return PipelineConfigs(
        sim=override(load_config(path("sim.toml"), SimConfig), mode=cfg.mode,
                     scan_hz=cfg.scan_hz, odom=cfg.odom, await_services=cfg.await_services,
                     recorder_lag_s=recorder_lag_s(cfg), max_sim_s=cfg.max_sim_s),
        range_detect=range_node.load(path("range_detect.toml"), sensing=cfg.sensing,
                                     lockstep=lockstep),
        planner=planner_node.load(path("planner.toml"), maze=str(cfg.maze_path()),
                                  planner=cfg.planner, diagonal=cfg.diagonal,
                                  lockstep=lockstep, task=cfg.task),
        controller=controller_node.load(path("controller.toml"), lockstep=lockstep),
        recorder=load_config(path("recorder.toml"), recorder_node.RecorderConfig),
    )


class _Worker(threading.Thread):
    """One service's thread; keeps what ended it."""

    def __init__(self, name: str, target: Callable[[], int]) -> None:
        super().__init__(name=f"mazebot-{name}", daemon=True)
        self.service = name
        self._target_fn = target
        self.error: BaseException | None = None
        self.code: int | None = None

    def run(self) -> None:
        try:
            self.code = self._target_fn()
        except BaseException as e:  # noqa: BLE001 - reported by the run as a failed service
            self.error = e
            log.exception("%s failed", self.service)


class ThreadLauncher:
    """The stack's services as threads of this process, each on its own session of one
    in-memory router."""

    bus_name = "memory"

    def __init__(self, cfg: StackConfig, out: Path, maze: Maze, *,
                 config_dir: Path | None = None) -> None:
        self.cfg = cfg
        self.out = out
        self.maze = maze
        self.configs = pipeline_configs(cfg, config_dir=config_dir)
        self.config_dir = config_dir
        self.view: Any = None  # the live view (services.view.live.LiveView), when asked
        self.router = MemoryRouter()
        self.services_stop = StopFlag()
        self.recorder_stop = StopFlag()
        self.workers: list[_Worker] = []
        self.sim_summary = ""

    def _bus(self, name: str) -> MemoryBus:
        return MemoryBus(self.router, name, namespace=self.cfg.namespace)

    def start(self, say: Callable[[str], None],
              on_bus: Callable[[BaseBus], None]) -> BaseBus:
        from mazebot.sim.core import Simulation
        from mazebot.sim.node import clock_node, summary

        self.out.mkdir(parents=True, exist_ok=True)
        c = self.configs
        wanted = set(self.cfg.services)
        # The monitor subscribes before any service speaks, so it misses nothing.
        bus = self._bus("run")
        on_bus(bus)
        if "view" in wanted:
            self._start_view(say, config_dir=self.config_dir)
        if "recorder" in wanted:
            meta = {"maze": str(self.cfg.maze_path()), "planner": self.cfg.planner,
                    "sensing": self.cfg.sensing, "mode": self.cfg.mode,
                    "planner_flags": " ".join((["--diagonal"] if self.cfg.diagonal else [])
                                              + (["--task", self.cfg.task]
                                                 if self.cfg.task != "reach" else [])),
                    "bus": "memory"}
            rbus = self._bus("recorder")
            self._spawn("recorder", lambda: recorder_node.record(
                rbus, c.recorder, self.out / "run.mcap", metadata=meta,
                stop=self.recorder_stop, announce=False))
        nodes: list[tuple[str, Node]] = []
        if "range_detect" in wanted:
            nodes.append(("range_detect", Node(
                range_node.build(c.range_detect, self.maze), self._bus("range_detect"),
                lockstep=c.range_detect.lockstep, announce=False,
                fetch_timeout_s=c.range_detect.fetch_map_timeout_s)))
        if "planner" in wanted:
            nodes.append(("planner", Node(planner_node.build(c.planner), self._bus("planner"),
                                          lockstep=c.planner.lockstep, announce=False,
                                          fetch_timeout_s=c.planner.fetch_map_timeout_s)))
        if "controller" in wanted:
            nodes.append(("controller", Node(
                controller_node.ControllerService(c.controller), self._bus("controller"),
                lockstep=c.controller.lockstep, announce=False)))
        for name, node in nodes:
            self._spawn(name, functools.partial(_run_closing, node.bus, node.run,
                                                self.services_stop))
        if "sim" in wanted:
            maze = self.maze

            def run_sim() -> int:
                sim_bus = self._bus("sim")
                with Simulation(maze, c.sim) as sim:
                    clock = clock_node(sim, sim_bus, announce=False)
                    try:
                        return _run_closing(sim_bus, clock.run, self.services_stop)
                    finally:
                        self.sim_summary = summary(clock)

            self._spawn("sim", run_sim)
        return bus

    def _start_view(self, say: Callable[[str], None], *, config_dir: Path | None) -> None:
        """The live view's server (started here, so its port is known when start returns)
        and its thread; it only subscribes, nobody waits for it."""
        from mazebot.services.view import node as view_node

        vcfg = load_config(deploy_path("view.toml", config_dir=config_dir),
                           view_node.ViewConfig)
        if self.cfg.view_port is not None:
            vcfg = override(vcfg, port=self.cfg.view_port)
        self.view = view_node.start_view(vcfg, namespace=self.cfg.namespace)
        vbus, view = self._bus("view"), self.view
        self._spawn("view", lambda: view_node.serve(
            vbus, view, self.recorder_stop, maze_retry_s=vcfg.maze_retry_s, announce=False))
        say(f"  {view_line(view.url)}")

    def _spawn(self, name: str, target: Callable[[], int]) -> None:
        w = _Worker(name, target)
        self.workers.append(w)
        w.start()

    def failed(self, now: float) -> ServiceFailure | None:
        for w in self.workers:
            if not w.is_alive() and not self.services_stop.is_set():
                why = f"{type(w.error).__name__}: {w.error}" if w.error else f"exit {w.code}"
                return ServiceFailure(w.service, f"stopped: {why}")
        return None

    def poll(self, say: Callable[[str], None]) -> None:
        """Nothing to announce late: the view's port is known when it starts."""

    def stop(self) -> None:
        # The clock and the services first, then the recorder, so it records their last
        # messages before finishing the file.
        self.services_stop.set()
        for w in self.workers:
            if w.service not in ("recorder", "view"):  # these two stop on recorder_stop
                w.join(timeout=30)
        self.recorder_stop.set()
        for w in self.workers:
            w.join(timeout=60)
        stuck = [w.service for w in self.workers if w.is_alive()]
        if stuck:
            log.error("still running after stop: %s", ", ".join(stuck))


def _run_closing(bus: BaseBus, run: Callable[[StopFlag], int], stop: StopFlag) -> int:
    try:
        return run(stop)
    finally:
        bus.close()
