"""``mazebot bench view``: what the live view costs the run, as the stack's real-time factor.

The same lockstep run (the seed maze by default) alternately without the view, with the
view and no client, and with the view and a Foxglove WebSocket client subscribed to every
channel and reading as fast as it can (needs the ``websockets`` package; skipped without
it). Each variant ``--repeat`` times, interleaved so drift in the machine's load hits all
alike. Prints each run's real-time factor (simulated time over wall time to the goal,
startup included) and, per variant, the median and its ratio to the run without the view;
``--bus zenoh`` runs the real processes under supervisord (slower, closer to production).
Exit 1 when a variant's median is more than ``--max-slowdown`` (10 %) below the baseline's
or a run's traversal differs from the baseline's.
"""

from __future__ import annotations

import argparse
import re
import statistics
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

import msgspec

from mazebot.common.bus import StopFlag
from mazebot.services.launch.config import StackConfig, load_stack_config
from mazebot.services.launch.inproc import ThreadLauncher
from mazebot.services.launch.monitor import StackRun
from mazebot.services.launch.result import BusName

VARIANTS = ("off", "view", "view+client")


class _Reader(threading.Thread):
    """A Foxglove client subscribed to every channel, reading until the run ends."""

    def __init__(self, url: str) -> None:
        super().__init__(name="bench-client", daemon=True)
        self.url = url
        self.count = 0
        self.done = threading.Event()
        self.ready = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            import time

            from mazebot.services.view.wsclient import FoxgloveClient

            # Under supervisord the view process may not listen yet: retry, bounded.
            deadline = time.monotonic() + 20.0
            while True:
                try:
                    client = FoxgloveClient(self.url)
                    break
                except OSError:
                    if time.monotonic() > deadline or self.done.wait(0.1):
                        raise
            with client as c:
                c.wait_channels([], timeout_s=5)
                self.ready.set()
                while not self.done.is_set():
                    new = set(c.channels) - c.subscribed
                    if new:  # raw channels are advertised as their first sample comes
                        c.subscribe(sorted(new))
                    for _ in c.messages(timeout_s=0.05, duration_s=0.2):
                        self.count += 1
        except BaseException as e:  # noqa: BLE001 - reported with the figures
            self.error = e
            self.ready.set()


def view_config_dir(folder: Path, settings: dict[str, float]) -> Path:
    """A ``--config-dir`` holding a view.toml that differs from the shipped one only in
    the top-level ``settings`` given."""
    from mazebot.common.config import deploy_path

    text = deploy_path("view.toml").read_text()
    for name, value in settings.items():
        line = re.compile(rf"^{name}\s*=.*$", re.MULTILINE)
        if not line.search(text):
            raise ValueError(f"view.toml has no {name} line to change")
        text = line.sub(f"{name} = {value:g}", text)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "view.toml").write_text(text)
    return folder


def one_run(cfg: StackConfig, variant: str, *, bus: BusName,
            settings: dict[str, float] | None = None) -> dict[str, Any]:
    """One run of ``variant``; its summary plus the client's message count."""
    if variant != "off":
        cfg = msgspec.structs.replace(cfg, services=[*cfg.services, "view"], view_port=0)
    with tempfile.TemporaryDirectory(prefix="mazebot-bench-view-") as d:
        if settings and variant != "off":
            cfg = msgspec.structs.replace(cfg, config_dir=str(view_config_dir(
                Path(d) / "config", settings)))
        if bus != "memory":
            cfg = msgspec.structs.replace(cfg, router="auto",
                                          view_port=cfg.view_port if variant == "off"
                                          else _free_port())
        stack = StackRun(cfg, Path(d) / "run", quiet=True, bus=bus)
        reader: _Reader | None = None
        try:
            stack.start()
            if variant == "view+client":
                # In memory the view's server is the launcher's (its port picked at start).
                view = stack.launcher.view if isinstance(stack.launcher, ThreadLauncher) \
                    else None
                port = view.port if view is not None else cfg.view_port
                reader = _Reader(f"ws://127.0.0.1:{port}")
                reader.start()
            stack.watch(StopFlag())
        finally:
            if reader is not None:
                reader.done.set()
                reader.join(timeout=10)
            stack.stop()
        s = stack.finish().as_dict()
    s["client_messages"] = reader.count if reader is not None else 0
    s["client_error"] = repr(reader.error) if reader is not None and reader.error else ""
    return s


def _free_port() -> int:
    from mazebot.common.localrouter import free_loopback_port

    return free_loopback_port()


def cli(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="mazebot bench view", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--maze", default="", help="maze file (default: the seed maze)")
    p.add_argument("--repeat", type=int, default=3, help="runs per variant (default 3)")
    p.add_argument("--bus", choices=("memory", "zenoh"), default="memory")
    p.add_argument("--max-slowdown", type=float, default=0.10, metavar="F",
                   help="allowed drop of the median real-time factor (default 0.10)")
    p.add_argument("--sample-hz", type=float, default=None, metavar="HZ",
                   help="the view's sample_hz (default: view.toml's; 0 = every sample)")
    p.add_argument("--nice", type=int, default=None, metavar="N",
                   help="the view's nice (default: view.toml's; 0 = unchanged)")
    a = p.parse_args(argv)
    settings = {k: v for k, v in (("sample_hz", a.sample_hz), ("nice", a.nice))
                if v is not None}
    variants: tuple[str, ...] = VARIANTS
    try:
        import websockets  # noqa: F401
    except ImportError:
        print("websockets not installed: the run with a client is skipped")
        variants = VARIANTS[:2]
    base = msgspec.structs.replace(load_stack_config(None), maze=a.maze, timeout_s=600)
    factors: dict[str, list[float]] = {v: [] for v in variants}
    stepping: dict[str, list[float]] = {v: [] for v in variants}
    traversal: list[Any] | None = None
    ok = True
    print(f"{'variant':<12} {'moves':>5} {'sim s':>7} {'wall s':>7} {'x real time':>11} "
          f"{'stepping s':>10} {'x stepping':>10} {'client msgs':>11}", flush=True)
    for _ in range(a.repeat):
        for v in variants:
            s = one_run(base, v, bus=a.bus, settings=settings)
            factors[v].append(s["realtime_factor"])
            step_s = float(s.get("stepping_wall_s") or 0.0)
            step_x = s["sim_time_s"] / step_s if step_s > 0 else 0.0
            stepping[v].append(step_x)
            if traversal is None:
                traversal = s["traversed"]
            elif s["traversed"] != traversal:
                ok = False
                print(f"{v}: traversal differs from the first run's")
            print(f"{v:<12} {s['moves']:>5} {s['sim_time_s']:>7.1f} {s['wall_time_s']:>7.2f} "
                  f"{s['realtime_factor']:>10.1f}x {step_s:>10.2f} {step_x:>9.1f}x "
                  f"{s['client_messages']:>11}"
                  + (f"  client error: {s['client_error']}" if s["client_error"] else ""),
                  flush=True)
    ref = statistics.median(factors["off"])
    for v in variants:
        med = statistics.median(factors[v])
        ratio = med / ref
        verdict = "" if v == "off" else (
            "  ok" if ratio >= 1 - a.max_slowdown else "  SLOWER than allowed")
        ok = ok and ratio >= 1 - a.max_slowdown
        step_ratio = statistics.median(stepping[v]) / max(statistics.median(stepping["off"]),
                                                         1e-9)
        print(f"{v:<12} median {med:6.1f}x real time over {len(factors[v])} runs, "
              f"{ratio:6.1%} of without the view{verdict}; over the stepping "
              f"{statistics.median(stepping[v]):.1f}x, {step_ratio:.1%}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(cli(sys.argv[1:]))
