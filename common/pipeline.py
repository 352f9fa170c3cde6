"""The stack's services, declared once: :data:`PIPELINE`.

Each :class:`Service` says what it is (name, the module that runs it, its config file), what
it may say and hear on the bus (the key suffixes it publishes, subscribes to, serves and
fetches), its place in the lockstep tick, whether the simulator waits for it, and how it is
started and restarted. Everything else is derived from the table: the security roles and
the router's ACL (:func:`mazebot.common.security.roles`), the supervisord programs
(``services.launch.config.stack_plan``), the in-process launcher
(``services.launch.inproc``), the ``mazebot <service>`` commands, the stack's default
services, the order it stops in, the tick profile's chain and the table in
docs/architecture.md (:func:`markdown`).

How a service runs: its ``module`` has ``cli(argv) -> int`` (the process, started as
``python -m mazebot.common.cli <name> ...`` or, for a service outside the CLI, as ``python
-m <module> ...``) and ``thread(ctx) -> Callable[[], int]`` (the same service as a thread of
one process on the in-memory bus; ``ctx``, a :class:`~.threadctx.ThreadContext`, is the
in-process launcher's). A table is a tuple
of services: the launchers take one, so a test can declare its own.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

#: The module run as ``python -m`` for a service the ``mazebot`` command knows.
CLI_MODULE = "mazebot.common.cli"


@dataclass(frozen=True)
class Service:
    """One service of the stack."""

    name: str
    #: The module with its ``cli(argv)`` and ``thread(ctx)``.
    module: str
    #: One line for ``mazebot --help`` and the docs.
    summary: str
    #: Its config file in a config folder or ``deploy/`` ("" none).
    config: str = ""
    #: Key suffixes under the namespace it puts (its own ``events/<name>`` is implied).
    publishes: tuple[str, ...] = ()
    #: Key suffixes (or ``**``) whose samples it receives.
    subscribes: tuple[str, ...] = ()
    #: Latched state it answers queries for, and state it queries.
    serves: tuple[str, ...] = ()
    fetches: tuple[str, ...] = ()
    #: The bus identity it joins as ("" = its name; read-only tools join as "observer").
    identity: str = ""
    #: Its place on the lockstep tick's path (1 first: the simulator); 0 = off the path.
    tick: int = 0
    #: The simulator waits for its liveliness token before the first tick.
    awaited: bool = False
    #: Restarted after a crash (the simulator is not: its world and clock would restart).
    restart: bool = True
    #: Started only when asked for (``services``, ``mazebot run --view``).
    optional: bool = False
    #: Has a session on the bus (the router is the bus).
    bus: bool = True
    #: supervisord's start order (lower first) and how long a stop may take, seconds.
    priority: int = 30
    stopwaitsecs: int = 10
    #: The process's argv after the interpreter; () = ``-m mazebot.common.cli <name>``.
    process: tuple[str, ...] = ()
    #: Its own arguments after the common ones (config, bus config, router, namespace,
    #: credentials): templates filled from the stack (``{maze}``, ``{mode}``, ...; a token
    #: that is one list-valued name, e.g. ``{await}``, becomes that many arguments; see
    #: services.launch.config.stack_plan).
    args: tuple[str, ...] = ()
    #: Reaches a router the stack starts through the router's thinning socket (the live
    #: view: the router drops what it would not show).
    thinned: bool = False
    #: Whether ``mazebot <name>`` runs it (a test's service is not a CLI command).
    command: bool = True

    @property
    def bus_identity(self) -> str:
        return self.identity or self.name

    @property
    def argv(self) -> tuple[str, ...]:
        """How its process starts, after the Python interpreter: ``process``, else
        ``-m mazebot.common.cli <name>`` for a command, else ``-m <module>``."""
        if self.process:
            return self.process
        return ("-m", CLI_MODULE, self.name) if self.command else ("-m", self.module)

    @property
    def hears_everything(self) -> bool:
        """It keeps or shows every message (recorder, view)."""
        return "**" in self.subscribes

    @property
    def own_identity(self) -> bool:
        """It joins the bus as itself (its own credentials and rules)."""
        return self.bus and self.bus_identity == self.name


Table = Sequence[Service]


PIPELINE: tuple[Service, ...] = (
    Service("router", "mazebot.common.router", "run a zenoh router", bus=False, priority=10,
            args=("--config", "{router_config}", "--listen", "{router}", "{listen}",
                  "{connect}", "--secrets", "{secrets}", "--name", "{host}", "{sampled}")),
    Service("recorder", "mazebot.services.recorder.node", "record every message to MCAP",
            config="recorder.toml", publishes=("recorder/ack",), subscribes=("**",),
            fetches=("state/**",), awaited=True, priority=20, stopwaitsecs=20,
            args=("--out", "{recording}", "--rotate", "--meta", "maze={maze}", "--meta",
                  "planner={planner}", "--meta", "sensing={sensing}", "--meta", "mode={mode}",
                  # the planner's flags as one space-separated value, "" for none
                  # (services.recorder.replay_planner.recorded_planner_flags)
                  "--meta", "planner_flags={planner_flags_text}")),
    Service("range_detect", "mazebot.services.range_detect.node",
            "LIDAR scans to a tri-state wall map", config="range_detect.toml",
            publishes=("obstacles",), subscribes=("odom", "scan"), serves=("state/map",),
            fetches=("state/map",), tick=2, awaited=True,
            args=("--maze", "{maze}", "--sensing", "{sensing}", "--mode", "{mode}")),
    Service("planner", "mazebot.services.planner.node", "the planner service",
            config="planner.toml", publishes=("planner",), subscribes=("odom", "obstacles"),
            serves=("state/map",), fetches=("state/map",), tick=3, awaited=True,
            args=("--maze", "{maze}", "--planner", "{planner}", "--mode", "{mode}",
                  "{planner_flags}")),
    Service("controller", "mazebot.services.controller.node", "the PID controller service",
            config="controller.toml", publishes=("cmd_vel",),
            subscribes=("odom", "planner"), tick=4, awaited=True, args=("--mode", "{mode}")),
    Service("sim", "mazebot.sim.node", "the pybullet simulator service", config="sim.toml",
            publishes=("odom", "scan"), subscribes=("cmd_vel", "recorder/ack"),
            serves=("state/maze",), tick=1, restart=False, priority=40,
            # --await last: it takes the rest of the line
            args=("--maze", "{maze}", "--mode", "{mode}", "--scan-hz", "{scan_hz}", "--odom",
                  "{odom}", "--recorder-lag-s", "{recorder_lag_s}", "--max-sim-s",
                  "{max_sim_s}", "{await}")),
    Service("view", "mazebot.services.view.node", "watch the running stack live in Foxglove",
            config="view.toml", subscribes=("**",), fetches=("state/**",),
            identity="observer", optional=True, priority=50, thinned=True,
            # it may start before its router: no connect timeout, as the other programs
            args=("--connect-timeout", "0", "{view_port}")),
)


def find(name: str, table: Table = PIPELINE) -> Service:
    for s in table:
        if s.name == name:
            return s
    raise KeyError(f"no service {name!r} in the pipeline ({', '.join(names(table))})")


def names(table: Table = PIPELINE) -> tuple[str, ...]:
    return tuple(s.name for s in table)


def default_services(table: Table = PIPELINE) -> list[str]:
    """What a stack starts unless told otherwise: every service that is not optional."""
    return [s.name for s in table if not s.optional]


def awaited(table: Table = PIPELINE) -> list[str]:
    """The services the simulator waits for: those on the tick's path in its order, then
    the others."""
    return [s.name for s in sorted((s for s in table if s.awaited),
                                   key=lambda s: (s.tick == 0, s.tick))]


def never_restarted(table: Table = PIPELINE) -> tuple[str, ...]:
    return tuple(s.name for s in table if not s.restart)


def stop_stages(table: Table = PIPELINE) -> list[list[str]]:
    """The order a stack stops in, each stage's services at once: the clock (once it is gone
    nothing is published into a pipeline that is stopping, and it cannot re-send a tick a
    stopped service never answered), the rest of the pipeline, those that hear everything
    (so they keep the others' last messages: the recorder finishes its file), then what has
    no bus session (the router)."""
    clock = {s.name for s in table if s.tick == 1}
    stages = [[s.name for s in table if s.name in clock],
              [s.name for s in table if s.bus and s.name not in clock
               and not s.hears_everything],
              [s.name for s in table if s.bus and s.hears_everything],
              [s.name for s in table if not s.bus]]
    return [stage for stage in stages if stage]


def check_services(wanted: Sequence[str], table: Table = PIPELINE) -> None:
    """Refuse a service name the table does not know (a ValueError naming the known ones)."""
    unknown = sorted(set(wanted) - set(names(table)))
    if unknown:
        raise ValueError(f"services: unknown {unknown}; known {list(names(table))}")


def tick_chain(table: Table = PIPELINE) -> tuple[tuple[str, str], ...]:
    """``(service, the key suffix it answers the tick with)`` along the lockstep path."""
    on = sorted((s for s in table if s.tick), key=lambda s: s.tick)
    return tuple((s.name, s.publishes[0]) for s in on)


def publishers_of(suffix: str, table: Table = PIPELINE) -> tuple[str, ...]:
    """The services that put ``suffix`` (``events/<name>`` is each one's own)."""
    head, _, tail = suffix.partition("/")
    if head == "events":
        return tuple(s.name for s in table if s.own_identity and (not tail or s.name == tail))
    return tuple(s.name for s in table if suffix in s.publishes)


def published(table: Table = PIPELINE) -> tuple[str, ...]:
    """Every key suffix a service of ``table`` puts, events excepted, in table order."""
    return tuple(dict.fromkeys(k for s in table for k in s.publishes))


def markdown(table: Table = PIPELINE) -> str:
    """The table as Markdown (docs/architecture.md holds it; a test keeps the two equal)."""
    def keys(ks: tuple[str, ...]) -> str:
        return ", ".join(f"`{k}`" for k in ks) or "-"

    lines = ["| service | runs | config | publishes | subscribes | serves / fetches | tick | "
             "awaited | restarted |",
             "|---|---|---|---|---|---|---|---|---|"]
    for s in table:
        lines.append(
            f"| `{s.name}`{' (optional)' if s.optional else ''} | `{s.module}` | "
            f"{f'`{s.config}`' if s.config else '-'} | "
            f"{keys(s.publishes + ((f'events/{s.name}',) if s.own_identity else ()))} | "
            f"{keys(s.subscribes)} | {keys(s.serves)} / {keys(s.fetches)} | "
            f"{s.tick or '-'} | {'yes' if s.awaited else 'no'} | "
            f"{'yes' if s.restart else 'no'} |")
    return "\n".join(lines) + "\n"
