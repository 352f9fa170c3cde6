"""The stack's typed configuration (``deploy/stack.toml``) and the supervisord configuration
generated from it for one run folder (``<run dir>/supervisord.conf``).

:func:`stack_plan` turns a :class:`StackConfig` into the process graph as data: one
:class:`Program` per service with its full command line (every config file passed as an
explicit path, resolved through the config folder), and :meth:`StackPlan.supervisord_conf`
writes it out for supervisord, every argument shell-quoted, so the file is complete in
itself: ``supervisorctl -c <run dir>/supervisord.conf status`` works, and nothing comes from
the environment.
"""

from __future__ import annotations

import math
import re
import shlex
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import msgspec

from mazebot.common import pipeline as P
from mazebot.common.config import deploy_path, load_config
from mazebot.common.errors import ConfigError
from mazebot.common.mazeio import seed_maze_path
from mazebot.common.sensing import Sensing

if TYPE_CHECKING:
    from mazebot.services.view.node import ViewConfig

#: What a stack starts unless told otherwise (the pipeline's services that are not optional).
ALL_SERVICES = tuple(P.default_services())
#: Known but not started unless asked for (``services``, ``mazebot run --view``).
OPTIONAL_SERVICES = tuple(s.name for s in P.PIPELINE if s.optional)
#: Never restarted after a crash: a new simulator would start its world and clock again at
#: tick 0.
NEVER_RESTARTED = P.never_restarted()

#: The programs' own config files in a config folder (``--config-dir``) or ``deploy/``.
SERVICE_CONFIGS = {s.name: s.config for s in P.PIPELINE if s.config}
ROUTER_CONFIG = "zenoh/router.json5"
BUS_CONFIG = "bus.toml"
CONF_NAME = "supervisord.conf"


class StackConfig(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    maze: str = ""
    planner: str = "seed"
    diagonal: bool = False
    #: "reach" (stop at the goal) or "competition" (search, prove, return, speed run).
    task: Literal["reach", "competition"] = "reach"
    sensing: Sensing = "cell"
    mode: Literal["lockstep", "realtime"] = "lockstep"
    namespace: str = "bot"
    router: str = "tcp/127.0.0.1:7447"
    connect: list[str] = msgspec.field(default_factory=list)
    #: Zenoh router config (JSON5) for this host; "" = zenoh/router.json5 of the config
    #: folder or deploy/.
    router_config: str = ""
    #: A folder whose files override the shipped deploy/ files one by one (``--config-dir``);
    #: every program is given its config files from it. "" = the shipped deploy/ only.
    config_dir: str = ""
    #: The services started (default: the pipeline's that are not optional).
    services: list[str] = msgspec.field(default_factory=P.default_services)
    scan_hz: float = 10.0
    odom: Literal["truth", "wheel"] = "truth"
    timeout_s: float = 600.0
    #: The simulator stops stepping here (a stack left running stops ticking and recording).
    max_sim_s: float = 3600.0
    #: Lockstep with a recorder: the simulator runs at most this much simulated time ahead
    #: of what the recorder has written, so a killed recorder loses at most this.
    recorder_lag_s: float = 1.0
    stop_on_collision: bool = True
    #: A program that crashes is restarted after this delay, at most this many times.
    restart_delay_s: float = 1.0
    restart_limit: int = 5
    #: The live view's WebSocket port (``--view-port``); None = view.toml's.
    view_port: int | None = None
    #: The live view declares its liveliness token only once a Foxglove client has
    #: subscribed (``--wait-for-client``; :func:`waiting_for_the_view` makes the simulator
    #: await it).
    view_wait_for_client: bool = False
    #: The live view stays up this long after the run's end (``--linger``), seconds
    #: (checked with the view's options: :func:`check_view`).
    view_linger_s: float = 0.0
    #: ``mazebot up``: stop the stack once the run has ended (the goal, the competition's
    #: speed run, no path, a failure), its recording complete and summarised ("goal"), or
    #: keep it running ("forever"). ``mazebot run`` always ends.
    until: Literal["goal", "forever"] = "goal"
    #: Services the simulator waits for (liveliness tokens) before its first tick.
    await_services: list[str] = msgspec.field(default_factory=P.awaited)
    #: How long it waits for them before it starts anyway, seconds; None = sim.toml's.
    await_timeout_s: Annotated[float, msgspec.Meta(gt=0.0)] | None = None
    #: The deployment's secrets folder (``mazebot certs``: credentials, ACL, certificates);
    #: "" = fresh credentials per run in ``<run dir>/secrets`` (docs/security.md).
    secrets: str = ""
    #: This host's router identity in the secrets folder (its certificate towards other
    #: routers); "router" for a single host.
    host: str = "router"
    #: More endpoints the router listens on (other hosts' routers dial them); beyond
    #: loopback only ``tls/``.
    listen: list[str] = msgspec.field(default_factory=list)
    #: competition: prove and drive the path of fewest "cells" or the fastest in "time"
    #: (docs/planners.md#the-time-model).
    objective: Literal["cells", "time"] = "cells"

    def __post_init__(self) -> None:
        # A nan or negative limit would start a stack that never (or at once) times out.
        for name in ("timeout_s", "max_sim_s", "scan_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value}")
        if not (math.isfinite(self.restart_delay_s) and self.restart_delay_s >= 0):
            raise ValueError(f"restart_delay_s must be a finite number >= 0, got "
                             f"{self.restart_delay_s}")
        if self.restart_limit < 0:
            raise ValueError(f"restart_limit must be >= 0, got {self.restart_limit}")

    def maze_path(self) -> Path:
        return Path(self.maze).resolve() if self.maze else seed_maze_path()

    def config_folder(self) -> Path | None:
        return Path(self.config_dir).resolve() if self.config_dir else None


def load_stack_config(path: Path | None, *, config_dir: Path | None = None) -> StackConfig:
    """``path``, or ``stack.toml`` of the config folder, or the shipped one. A config folder
    given here is recorded in the config (``config_dir``) for the programs."""
    cfg = load_config(path or deploy_path("stack.toml", config_dir=config_dir), StackConfig)
    if config_dir is not None:
        if not Path(config_dir).is_dir():
            raise ConfigError(f"--config-dir {config_dir}: not a folder")
        cfg = msgspec.structs.replace(cfg, config_dir=str(Path(config_dir).resolve()))
    return cfg


def stack_config(base: StackConfig | None = None, *, config_dir: Path | None = None,
                 **changes: Any) -> StackConfig:
    """``base`` (default: the shipped ``stack.toml``, or the config folder's) with the
    non-None ``changes`` applied and checked: a known planner, a readable maze, sane
    limits. Raises :class:`~mazebot.common.errors.ConfigError` naming the field."""
    cfg = base if base is not None else load_stack_config(None, config_dir=config_dir)
    changes = {k: v for k, v in changes.items() if v is not None}
    unknown = set(changes) - set(StackConfig.__struct_fields__)
    if unknown:
        raise ConfigError(f"unknown stack option(s) {sorted(unknown)}")
    from .preflight import check_maze, check_seconds

    if "timeout_s" in changes:
        check_seconds(changes["timeout_s"], what="timeout")
    try:
        # Decoded again, so every field is checked as from a file (a task, mode or sensing
        # that is not one of its values; the limits).
        cfg = msgspec.convert(msgspec.to_builtins(msgspec.structs.replace(cfg, **changes)),
                              StackConfig)
    except (TypeError, ValueError, msgspec.ValidationError) as e:
        raise ConfigError(f"stack config: {e}") from e
    try:
        P.check_services(cfg.services)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    from mazebot.services.planner.registry import PLANNERS

    if cfg.planner not in PLANNERS:
        raise ConfigError(f"planner: unknown planner {cfg.planner!r}; known: "
                          f"{', '.join(PLANNERS)}")
    check_maze(cfg.maze_path(), what="maze")
    return cfg


# ----- the process graph ---------------------------------------------------------------------
@dataclass(frozen=True)
class Program:
    """One supervisord program: a service and how supervisord runs it."""

    name: str
    command: list[str]
    priority: int
    autostart: bool
    startretries: int = 5
    stopwaitsecs: int = 10

    def command_line(self) -> str:
        return shlex.join(self.command)


@dataclass(frozen=True)
class StackPlan:
    """The resolved stack for one run folder: the router endpoint (a free port when "auto")
    and every program with its command line."""

    cfg: StackConfig
    run_dir: Path
    router: str
    programs: list[Program] = field(default_factory=list)
    crashguard: list[str] = field(default_factory=list)
    #: The pipeline the programs come from (its services get identities and rules).
    table: tuple[P.Service, ...] = P.PIPELINE

    @property
    def connect(self) -> str:
        """The endpoint local clients dial."""
        return connectable(self.router)

    @property
    def conf_path(self) -> Path:
        return self.run_dir / CONF_NAME

    def supervisord_conf(self) -> str:
        return render_supervisord_conf(self)

    @property
    def secrets(self) -> Path:
        """The secrets folder every program takes its credentials from."""
        return secrets_folder(self.cfg, self.run_dir)

    def credentials(self, identity: str) -> Path:
        return credentials_file(self.secrets, identity)

    def write(self) -> Path:
        """Write ``<run dir>/supervisord.conf`` (and create ``logs/``), and fresh
        credentials in ``<run dir>/secrets`` unless the stack uses a deployment's."""
        (self.run_dir / "logs").mkdir(parents=True, exist_ok=True)
        if not self.cfg.secrets:
            from mazebot.common.security import write_secrets

            write_secrets(self.secrets, namespace=self.cfg.namespace, services=self.table)
        self.conf_path.write_text(self.supervisord_conf())
        return self.conf_path


#: The program that follows a stack ``mazebot up`` started, and ends it (``until = "goal"``).
MONITOR = "monitor"


def awaiting_the_monitor(cfg: StackConfig) -> StackConfig:
    """``cfg`` whose simulator also waits for the run monitor's liveliness token (identity
    ``run``; it declares it once subscribed) before tick 0: a monitor that must hear the run
    from its first tick (the one record of it when nothing else records, the one to end
    it under ``mazebot up``)."""
    if "run" in cfg.await_services:
        return cfg
    return msgspec.structs.replace(cfg, await_services=[*cfg.await_services, "run"])


def waiting_for_the_view(cfg: StackConfig) -> StackConfig:
    """``cfg`` with the live view, whose simulator starts only once a Foxglove client has
    subscribed to the view (``mazebot run --wait-for-client``): the view holds its
    liveliness token until then, and the simulator awaits it for as long as the run may
    last (``timeout_s``), not sim.toml's ``await_timeout_s``."""
    return msgspec.structs.replace(
        cfg, view_wait_for_client=True,
        services=[*cfg.services, *(["view"] if "view" not in cfg.services else [])],
        await_services=[*cfg.await_services,
                        *(["view"] if "view" not in cfg.await_services else [])],
        await_timeout_s=max(cfg.await_timeout_s or 0.0, cfg.timeout_s))


def view_config(cfg: StackConfig) -> ViewConfig:
    """The live view's configuration in this stack: view.toml (of the config folder, or
    the shipped one) with the stack's view options (port, waiting for a client, linger)."""
    from mazebot.services.view.node import ViewConfig, in_stack

    return in_stack(load_config(deploy_path(SERVICE_CONFIGS["view"],
                                            config_dir=cfg.config_folder()), ViewConfig), cfg)


def check_view(cfg: StackConfig) -> None:
    """Refuse, before anything starts or is written, a stack with a live view that could
    not serve: its port in use, or an address beyond loopback without TLS (ConfigError)."""
    if "view" in cfg.services:
        from mazebot.services.view.node import check_can_serve

        check_can_serve(view_config(cfg))


def stack_plan(cfg: StackConfig, run_dir: Path, *,
               table: P.Table = P.PIPELINE, monitor: bool = False) -> StackPlan:
    """The process graph of ``cfg`` for ``run_dir`` (nothing is started or written): one
    program per service of ``table`` (the pipeline) the stack knows, started when
    ``cfg.services`` names it; with ``monitor``, also the run monitor's (its simulator
    should await it: :func:`awaiting_the_monitor`)."""
    try:
        P.check_services(cfg.services, table)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    run_dir = run_dir.resolve()
    conf_dir = cfg.config_folder()
    router = cfg.router
    if router == "auto":
        from mazebot.common.localrouter import free_loopback_port

        router = f"tcp/127.0.0.1:{free_loopback_port()}"
    connect = connectable(router)
    maze = str(cfg.maze_path())
    router_conf = (config_file(cfg.router_config, conf_dir) if cfg.router_config
                   else deploy_path(ROUTER_CONFIG, config_dir=conf_dir))

    secrets = secrets_folder(cfg, run_dir)
    check_stack_security(cfg, router, secrets)

    # A service that reaches a router this stack starts through its thinning socket (the
    # live view) gets only what it would show, sampled by the router itself (common.router).
    sampled: list[str] = []
    thinned_via = connect
    thinned = [s for s in table if s.thinned and s.name in cfg.services]
    if thinned and "router" in cfg.services:
        rates = view_sample_rates(cfg)
        if rates:
            sock = str(view_socket(run_dir))
            sampled = ["--sampled-socket", sock,
                       *[w for k, hz in rates.items() for w in ("--sample", f"{k}={hz:g}")]]
            thinned_via = f"unixsock-stream/{sock}"

    flags = planner_flags(cfg)
    values: dict[str, str | list[str]] = {
        "maze": maze, "planner": cfg.planner, "sensing": cfg.sensing, "mode": cfg.mode,
        "odom": cfg.odom, "scan_hz": f"{cfg.scan_hz:g}",
        "recorder_lag_s": f"{recorder_lag_s(cfg):g}", "max_sim_s": f"{cfg.max_sim_s:g}",
        # --await last: it takes the rest of the simulator's line
        "await": [*(["--await-timeout-s", f"{cfg.await_timeout_s:g}"]
                    if cfg.await_timeout_s is not None else []),
                  "--await", *cfg.await_services] if cfg.await_services else [],
        "planner_flags": flags, "planner_flags_text": " ".join(flags),
        "recording": str(run_dir / "run.mcap"),
        # the view's own flags: its port, waiting for a client, lingering
        "view_port": [*(["--port", str(cfg.view_port)] if cfg.view_port is not None else []),
                      *(["--wait-for-client"] if cfg.view_wait_for_client else []),
                      *(["--linger", f"{cfg.view_linger_s:g}"] if cfg.view_linger_s else [])],
        "router_config": str(router_conf), "router": router,
        "listen": [w for ep in cfg.listen for w in ("--listen", ep)],
        "connect": [w for c in cfg.connect for w in ("--connect", c)],
        "secrets": str(secrets), "host": cfg.host, "sampled": sampled,
    }

    def command(svc: P.Service) -> list[str]:
        return service_argv(svc, values, conf_dir=conf_dir,
                            connect=thinned_via if svc.thinned else connect,
                            namespace=cfg.namespace,
                            credentials=credentials_file(secrets, svc.bus_identity))

    programs = [Program(svc.name, command(svc), svc.priority, svc.name in cfg.services,
                        # never restarted: a new simulator starts again at tick 0
                        startretries=5 if svc.restart else 0,
                        # a lingering view is stopping all that time: not to be killed
                        stopwaitsecs=svc.stopwaitsecs + (math.ceil(cfg.view_linger_s)
                                                         if svc.name == "view" else 0))
                for svc in table
                # an optional service is a program only when asked for
                if not svc.optional or svc.name in cfg.services]
    if monitor:
        programs.append(Program(MONITOR, [sys.executable, "-m", P.CLI_MODULE, MONITOR,
                                          "--run-dir", str(run_dir)], 60, True,
                                startretries=0))
    crashguard = crashguard_argv(cfg, [*P.never_restarted(table),
                                       *([MONITOR] if monitor else [])])
    return StackPlan(cfg, run_dir, router, programs, crashguard, table=tuple(table))


def bus_argv(*, conf_dir: Path | None, connect: str, namespace: str,
             credentials: Path) -> list[str]:
    """The flags a program joins the bus with: the bus config, the router it dials, its
    namespace and its credentials file."""
    return ["--bus-config", str(deploy_path(BUS_CONFIG, config_dir=conf_dir)),
            "--connect", connect, "--namespace", namespace, "--credentials", str(credentials)]


def service_argv(svc: P.Service, values: dict[str, str | list[str]], *,
                 conf_dir: Path | None, connect: str, namespace: str,
                 credentials: Path) -> list[str]:
    """A service's command line: its module, its config file and the bus flags (when it has
    a bus session), then its own arguments filled from ``values``."""
    argv = [sys.executable, *svc.argv]
    if svc.bus:
        if svc.config:
            argv += ["--config", str(deploy_path(svc.config, config_dir=conf_dir))]
        argv += bus_argv(conf_dir=conf_dir, connect=connect, namespace=namespace,
                         credentials=credentials)
    return argv + fill(svc.args, values, service=svc.name)


def crashguard_argv(cfg: StackConfig, never: Sequence[str]) -> list[str]:
    """The crash guard's command line: restarts after the stack's delay, up to its limit,
    none of the programs ``never``."""
    return [sys.executable, "-m", "mazebot.services.launch.crashguard",
            "--delay", f"{cfg.restart_delay_s:g}", "--limit", str(cfg.restart_limit),
            # --exclude takes one program a time (repeated).
            *(arg for name in never for arg in ("--exclude", name))]


def planner_flags(cfg: StackConfig) -> list[str]:
    """The planner's flags for the stack's choices, as on its command line."""
    return (["--diagonal"] if cfg.diagonal else []) + \
        (["--task", cfg.task] if cfg.task != "reach" else []) + \
        (["--objective", cfg.objective] if cfg.objective != "cells" else [])


def fill(templates: tuple[str, ...], values: dict[str, str | list[str]], *,
         service: str) -> list[str]:
    """A service's own arguments from its templates: ``{name}`` tokens filled from
    ``values``; a token that is one list-valued name becomes its items (none when empty)."""
    out: list[str] = []
    for t in templates:
        if t.startswith("{") and t.endswith("}") and isinstance(values.get(t[1:-1]), list):
            out += values[t[1:-1]]
            continue
        try:
            out.append(t.format(**{k: v for k, v in values.items() if isinstance(v, str)}))
        except KeyError as e:
            raise ConfigError(f"service {service}: argument {t!r} names {e}, which the "
                              f"stack does not provide ({', '.join(sorted(values))})") from e
    return out


def secrets_folder(cfg: StackConfig, run_dir: Path) -> Path:
    """The stack's secrets folder: the deployment's, or the run folder's own."""
    return Path(cfg.secrets).resolve() if cfg.secrets else run_dir.resolve() / "secrets"


def check_stack_security(cfg: StackConfig, router: str, secrets: Path) -> None:
    """Refuse a stack whose router would listen or dial beyond loopback without TLS, or link
    to other hosts without a deployment's secrets folder and this host's certificate."""
    from mazebot.common import security as S

    S.check_listen([router, *cfg.listen], what="stack config (router, listen)")
    S.check_listen(cfg.connect, what="stack config (connect)")
    beyond = [ep for ep in [router, *cfg.listen, *cfg.connect] if not S.is_loopback(ep)]
    if beyond and not cfg.secrets:
        raise ConfigError(f"stack config: {beyond[0]} links hosts: set secrets = the "
                          "deployment's folder (mazebot certs --out DIR --names HOSTS), "
                          "copied to every host")
    if any(S.endpoint_host(ep)[0] == "tls" for ep in [router, *cfg.listen, *cfg.connect]):
        S.tls_settings(secrets, cfg.host)  # the host's certificate must be there


def sim_tick_ns(cfg: StackConfig) -> int:
    """The simulator's tick, from the sim.toml the stack's programs read."""
    from mazebot.sim.config import SimConfig

    return load_config(deploy_path(SERVICE_CONFIGS["sim"], config_dir=cfg.config_folder()),
                       SimConfig).tick_ns


def view_sample_rates(cfg: StackConfig) -> dict[str, float]:
    """The live view's sampled keys and rates, from its view.toml."""
    from mazebot.services.view.node import ViewConfig, sampled_rates

    vcfg = load_config(deploy_path(SERVICE_CONFIGS["view"], config_dir=cfg.config_folder()),
                       ViewConfig)
    return sampled_rates(vcfg, cfg.namespace)


def view_socket(run_dir: Path) -> Path:
    """The Unix socket of the live view's link to the router: in the run folder, or, when
    that path is too long for a socket address (108 bytes on Linux), in the temporary folder
    under a name derived from the run folder."""
    path = run_dir.resolve() / "view.sock"
    if len(str(path).encode()) <= 100:
        return path
    import hashlib
    import tempfile

    digest = hashlib.sha256(str(run_dir.resolve()).encode()).hexdigest()[:16]
    return Path(tempfile.gettempdir()) / f"mazebot-view-{digest}.sock"


def credentials_file(secrets: Path, identity: str) -> Path:
    return secrets / f"{identity}.cred"


def config_file(name: str, config_dir: Path | None) -> Path:
    """A config file named in stack.toml (e.g. ``router_config``): an absolute path as is;
    otherwise (``deploy/`` prefix optional) the config folder's file when it has one, a path
    relative to the working folder when it exists, else the shipped ``deploy/`` file."""
    p = Path(name)
    if p.is_absolute():
        return p
    rel = Path(*p.parts[1:]) if p.parts[:1] == ("deploy",) and len(p.parts) > 1 else p
    if config_dir is not None and (config_dir / rel).exists():
        return (config_dir / rel).resolve()
    if p.exists():
        return p.resolve()
    return deploy_path(str(rel))


def connectable(endpoint: str) -> str:
    """The endpoint a local client dials for a router listening on ``endpoint``
    (0.0.0.0 -> 127.0.0.1)."""
    return endpoint.replace("0.0.0.0", "127.0.0.1").replace("[::]", "[::1]")


# ----- supervisord.conf ----------------------------------------------------------------------
HEADER = """\
; mazebot stack under supervisord, generated by `mazebot run` / `mazebot up` for this run folder
; (services.launch.config); complete in itself:
;   supervisorctl -c {conf} status
; Each program:
;   - restarts when it exits unexpectedly (a crash or a SIGKILL), after a delay and at most a
;     limited number of times: supervisord restarts a running program at once and forever,
;     so programs say autorestart = false and the `crashguard` event listener restarts them
;     (restart_delay_s, restart_limit in stack.toml); the simulator is never restarted (its
;     world and clock would start again at tick 0); a program that dies within startsecs of
;     starting is retried by supervisord with its back-off (1 s, 2 s, ...) startretries
;     times, then marked FATAL;
;   - stops by SIGINT (graceful: zenoh sessions closed, MCAP finished), escalated to SIGKILL
;     after stopwaitsecs, to the whole process group;
;   - logs to {logs}/<program>.log.
; A restarted recorder continues in run.1.mcap, run.2.mcap, ... (--rotate); `mazebot run`
; summarises all of them in order.
"""

_COMMENT = re.compile(r"\s[;#]")


def conf_value(text: str, what: str) -> str:
    """``text`` as a supervisord config value: ``%`` doubled (supervisord expands
    ``%(name)s``); refused if supervisord would cut it (a newline, or `` ;`` / `` #`` which
    start an inline comment)."""
    if "\n" in text or "\r" in text or _COMMENT.search(text):
        raise ConfigError(f"{what}: {text!r} cannot go into supervisord.conf (a newline, or "
                          "a ';' or '#' after a space, which supervisord reads as a comment)")
    return text.replace("%", "%%")


def render_supervisord_conf(plan: StackPlan) -> str:
    run, logs = plan.run_dir, plan.run_dir / "logs"

    def v(text: str | Path, what: str) -> str:
        return conf_value(str(text), what)

    lines = [HEADER.format(conf=plan.conf_path, logs=logs)]
    lines += [
        "[unix_http_server]",
        f"file = {v(run / 'supervisor.sock', 'run folder')}",
        "chmod = 0700",
        "",
        "[supervisord]",
        f"logfile = {v(logs / 'supervisord.log', 'run folder')}",
        f"pidfile = {v(run / 'supervisord.pid', 'run folder')}",
        f"childlogdir = {v(logs, 'run folder')}",
        "loglevel = info",
        "nodaemon = false",
        "minfds = 1024",
        "minprocs = 200",
        "",
        "[rpcinterface:supervisor]",
        "supervisor.rpcinterface_factory = supervisor.rpcinterface:make_main_rpcinterface",
        "",
        "[supervisorctl]",
        f"serverurl = unix://{v(run / 'supervisor.sock', 'run folder')}",
        "",
        "[eventlistener:crashguard]",
        f"command = {v(shlex.join(plan.crashguard), 'crashguard command')}",
        "events = PROCESS_STATE_EXITED",
        "priority = 1",
        "autorestart = true",
        "stopsignal = TERM",
        "stdout_logfile = NONE",
        f"stderr_logfile = {v(logs / 'crashguard.log', 'run folder')}",
        "",
    ]
    for prog in plan.programs:
        lines += [
            f"[program:{prog.name}]",
            f"command = {v(prog.command_line(), f'{prog.name} command line')}",
            f"priority = {prog.priority}",
            f"autostart = {'true' if prog.autostart else 'false'}",
            "autorestart = false",
            "exitcodes = 0",
            "startsecs = 1",
            f"startretries = {prog.startretries}",
            "stopsignal = INT",
            f"stopwaitsecs = {prog.stopwaitsecs}",
            "stopasgroup = true",
            "killasgroup = true",
            "redirect_stderr = true",
            f"stdout_logfile = {v(logs / f'{prog.name}.log', 'run folder')}",
            *(["stdout_logfile_maxbytes = 10MB"] if prog.name == "router" else []),
            'environment = PYTHONUNBUFFERED="1",RUST_LOG="error"',
            "",
        ]
    return "\n".join(lines)


def recorder_lag_s(cfg: StackConfig) -> float:
    """How far the simulator may run ahead of the recorder (0: it does not wait for it,
    in realtime or without a recorder in the stack)."""
    if cfg.mode != "lockstep" or "recorder" not in cfg.services:
        return 0.0
    return cfg.recorder_lag_s
