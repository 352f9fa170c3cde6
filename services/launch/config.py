"""The stack's typed configuration (``deploy/stack.toml``) and the environment it gives
``deploy/supervisord.conf``."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Literal

import msgspec
from mazebot.common.config import deploy_path, load_config
from mazebot.common.mazeio import seed_maze_path

ALL_SERVICES = ("router", "recorder", "range_detect", "planner", "controller", "sim")


class StackConfig(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    maze: str = ""
    planner: str = "seed"
    diagonal: bool = False
    sensing: Literal["cell", "lidar"] = "cell"
    mode: Literal["lockstep", "realtime"] = "lockstep"
    namespace: str = "bot"
    router: str = "tcp/127.0.0.1:7447"
    connect: list[str] = msgspec.field(default_factory=list)
    #: Zenoh router config (JSON5) for this host; "" = deploy/zenoh/router.json5.
    router_config: str = ""
    services: list[str] = msgspec.field(default_factory=lambda: list(ALL_SERVICES))
    scan_hz: float = 10.0
    odom: Literal["truth", "wheel"] = "truth"
    timeout_s: float = 600.0
    max_sim_s: float = 3600.0
    stop_on_collision: bool = True
    #: A program that crashes is restarted after this delay, at most this many times.
    restart_delay_s: float = 1.0
    restart_limit: int = 5
    #: Services the simulator waits for (liveliness tokens) before its first tick.
    await_services: list[str] = msgspec.field(
        default_factory=lambda: ["range_detect", "planner", "controller", "recorder"])

    def maze_path(self) -> Path:
        return Path(self.maze).resolve() if self.maze else seed_maze_path()


def load_stack_config(path: Path | None) -> StackConfig:
    return load_config(path or deploy_path("stack.toml"), StackConfig)


def supervisor_env(cfg: StackConfig, run_dir: Path) -> dict[str, str]:
    """The MAZEBOT_* variables ``deploy/supervisord.conf`` expands."""
    unknown = set(cfg.services) - set(ALL_SERVICES)
    if unknown:
        from mazebot.common.errors import ConfigError

        raise ConfigError(f"services: unknown {sorted(unknown)}; known {list(ALL_SERVICES)}")
    router = cfg.router
    if router == "auto":
        from mazebot.common.localrouter import free_loopback_port

        router = f"tcp/127.0.0.1:{free_loopback_port()}"
    planner_flags = "--diagonal" if cfg.diagonal else ""
    sim_flags = [f"--scan-hz {cfg.scan_hz:g}", f"--odom {cfg.odom}"]
    if cfg.await_services:
        # Last: --await takes the rest of the words.
        sim_flags.append("--await " + " ".join(cfg.await_services))
    env = {
        "MAZEBOT_PYTHON": sys.executable,
        "MAZEBOT_RUN_DIR": str(run_dir),
        "MAZEBOT_ROUTER": router,
        "MAZEBOT_CONNECT": connectable(router),
        "MAZEBOT_ROUTER_FLAGS": " ".join(
            [f"--connect {c}" for c in cfg.connect]
            + ([f"--config {_project_file(cfg.router_config)}"] if cfg.router_config else [])),
        "MAZEBOT_NS": cfg.namespace,
        "MAZEBOT_MAZE": str(cfg.maze_path()),
        "MAZEBOT_PLANNER": cfg.planner,
        "MAZEBOT_PLANNER_FLAGS": planner_flags,
        "MAZEBOT_PLANNER_FLAGS_META": planner_flags or "none",
        "MAZEBOT_SENSING": cfg.sensing,
        "MAZEBOT_MODE": cfg.mode,
        "MAZEBOT_SIM_FLAGS": " ".join(sim_flags),
        "MAZEBOT_RESTART_DELAY_S": f"{cfg.restart_delay_s:g}",
        "MAZEBOT_RESTART_LIMIT": str(cfg.restart_limit),
        "PYTHONUNBUFFERED": "1",
    }
    for s in ALL_SERVICES:
        env[f"MAZEBOT_START_{s.upper()}"] = "true" if s in cfg.services else "false"
    return env


def _project_file(name: str) -> Path:
    """A path as given, or relative to the project (``deploy/...``) when it is not found."""
    p = Path(name)
    if p.is_absolute() or p.exists():
        return p.resolve()
    return deploy_path("").parent / p


def connectable(endpoint: str) -> str:
    """The endpoint a local client dials for a router listening on ``endpoint``
    (0.0.0.0 -> 127.0.0.1)."""
    return endpoint.replace("0.0.0.0", "127.0.0.1").replace("[::]", "[::1]")
